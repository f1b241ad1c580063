"""Fitting PdrParams to recordings with known walked distances (least squares on run_smooth)."""

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest

from pdrjax.pdr import PdrParams, Power, run
from pdrjax.sim import Scenario, simulate
from pdrjax.study import DEFAULT_BOUNDS, fit_pdr_params, fitting

SHORT = Scenario(calibration_s=10.0, still_s=2.0, walk_s=30.0, max_steps=96)
START = PdrParams(length=Power(tau=0.15))


@pytest.fixture(scope="module")
def walks():
    return jax.vmap(lambda k: simulate(SHORT, key=k))(jr.split(jr.PRNGKey(11), 3))


def test_tau_fitted_to_walked_distances_recovers_them(walks):
    recordings, truths = walks
    fit = fit_pdr_params(
        recordings, {"distance_m": truths.distance_m}, ["length.tau"], params=START, scheme="gyro_only"
    )
    assert fit.converged and fit.num_steps > 0 and not fit.at_bound
    assert fit.residual_rms < 0.1 * fit.initial_residual_rms
    # The exact pipeline with the fitted τ walks the true distances to within a few percent.
    for i in range(3):
        one = jax.tree.map(lambda x, i=i: x[i], recordings)
        walked = float(jnp.sum(run(one, fit.params, scheme="gyro_only").lengths_m))
        np.testing.assert_allclose(walked, float(truths.distance_m[i]), rtol=0.05)
    # A standard error, small against the value, from the Gauss–Newton curvature.
    assert 0 < fit.std["length.tau"] < 0.05 * fit.values["length.tau"]


def test_bad_requests_raise_clear_errors(walks):
    recordings, truths = walks
    targets = {"distance_m": truths.distance_m}
    with pytest.raises(ValueError, match="names must be among"):
        fit_pdr_params(recordings, targets, ["length.taux"])
    with pytest.raises(ValueError, match="inside the bounds"):
        fit_pdr_params(recordings, targets, ["length.tau"], params=PdrParams(length=Power(tau=5.0)))
    with pytest.raises(ValueError, match="distance_m"):
        fit_pdr_params(recordings, {}, ["length.tau"])
    with pytest.raises(ValueError, match="end_m"):
        fit_pdr_params(recordings, {**targets, "end_m": jnp.zeros((2, 2))}, ["length.tau"])
    with pytest.raises(ValueError, match="batch"):
        fit_pdr_params(jax.tree.map(lambda x: x[0], recordings), targets, ["length.tau"])


def test_cross_validation_scores_held_out_recordings_for_both_methods(monkeypatch):
    from pdrjax.study import cross_validate, held_out_rms

    traces = {"run_smooth": 0, "run": 0}

    def counted(name, function):
        def wrapper(*args, **kwargs):
            traces[name] += 1  # Python runs this only while jax traces (compiled calls skip it)
            return function(*args, **kwargs)

        return wrapper

    monkeypatch.setattr(fitting, "run_smooth", counted("run_smooth", fitting.run_smooth))
    monkeypatch.setattr(fitting, "run", counted("run", fitting.run))
    tiny = Scenario(calibration_s=10.0, still_s=2.0, walk_s=20.0, max_steps=64)
    recordings, truths = jax.vmap(lambda k: simulate(tiny, key=k))(jr.split(jr.PRNGKey(12), 4))
    targets = {"distance_m": truths.distance_m}
    # One fit and one exact score of the whole batch compile the programs every fold then reuses.
    fit_pdr_params(recordings, targets, ["length.tau"], params=START, scheme="gyro_only")
    held_out_rms(recordings, targets, START, "gyro_only")
    compiled = dict(traces)
    assert compiled["run_smooth"] > 0 and compiled["run"] > 0
    other_start = PdrParams(length=Power(tau=0.9))
    fit_pdr_params(recordings, targets, ["length.tau"], params=other_start, scheme="gyro_only")
    assert traces == compiled  # new values, same problem: no new trace
    rows = cross_validate(
        recordings,
        {"distance_m": truths.distance_m},
        ["length.tau"],
        folds=2,
        key=jr.PRNGKey(0),
        params=START,
        scheme="gyro_only",
    )
    assert [(r["fold"], r["method"]) for r in rows] == [
        (0, "gradient"),
        (0, "random"),
        (1, "gradient"),
        (1, "random"),
    ]
    for row in rows:
        assert np.isfinite(row["held_out_rms"]) and row["evaluations"] >= 1
        assert DEFAULT_BOUNDS["length.tau"][0] < row["length.tau"] < DEFAULT_BOUNDS["length.tau"][1]
    # Random search gets the gradient fit's budget, fold by fold.
    assert (
        rows[0]["evaluations"] == rows[1]["evaluations"] and rows[2]["evaluations"] == rows[3]["evaluations"]
    )
    # The gradient fit brings the held-out distance error to a few percent (it starts at ~45 %).
    assert max(r["held_out_rms"] for r in rows if r["method"] == "gradient") < 0.1
    # Every fold, both methods and every random candidate ran on the programs compiled above: the
    # folds are padded to the batch's shape with rows of weight 0.
    assert traces == compiled
    # The padding changes nothing: fold 0's held-out score equals that of its two recordings alone.
    held = jax.tree.map(lambda x: x[::2], recordings)
    fitted = PdrParams(length=Power(tau=rows[0]["length.tau"]))
    alone = held_out_rms(held, {"distance_m": truths.distance_m[::2]}, fitted, "gyro_only")
    np.testing.assert_allclose(rows[0]["held_out_rms"], alone, rtol=1e-6)
    with pytest.raises(ValueError, match="folds"):
        cross_validate(
            recordings, {"distance_m": truths.distance_m}, ["length.tau"], folds=5, key=jr.PRNGKey(0)
        )
