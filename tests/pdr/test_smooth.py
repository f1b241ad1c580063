"""The smooth relaxation of the PDR pipeline: hard limit, closeness, gradients, batching."""

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest
from _motion import short_session

from pdrjax.params import get_path, set_paths
from pdrjax.pdr import (
    STEP_LENGTH_MODELS,
    Alignment,
    Eq33,
    PdrParams,
    Power,
    Robust,
    StepDetection,
    run,
    run_smooth,
)
from pdrjax.sim import simulate

SHORT = short_session()


@pytest.fixture(scope="module")
def walk():
    recording, truth = simulate(SHORT, key=jr.PRNGKey(1))
    return recording, truth


@pytest.mark.parametrize("scheme", ["uncalibrated", "online", "gyro_only", "mag_only"])
def test_zero_widths_reproduce_the_hard_pipeline(walk, scheme):
    recording, _ = walk
    hard = run(recording, scheme=scheme)
    relaxed = run_smooth(recording, PdrParams().hardened(), scheme=scheme)
    steps = np.asarray(hard.steps.index)[np.asarray(hard.steps.mask)]
    weight = np.asarray(relaxed.step_weight)
    np.testing.assert_array_equal(np.flatnonzero(weight), steps)
    np.testing.assert_array_equal(weight[steps], 1.0)
    np.testing.assert_allclose(relaxed.positions_m[-1], hard.positions_m[-1], rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(relaxed.distance_m, jnp.sum(hard.lengths_m), rtol=1e-12)
    np.testing.assert_allclose(relaxed.positions_m[steps], hard.positions_m[: steps.size], atol=1e-9)


@pytest.mark.parametrize("model", ["kim", "constant"])
def test_zero_widths_reproduce_the_other_step_models(walk, model):
    recording, _ = walk
    params = PdrParams(length=STEP_LENGTH_MODELS[model]())
    hard = run(recording, params, scheme="initial")
    relaxed = run_smooth(recording, params.hardened(), scheme="initial")
    np.testing.assert_allclose(relaxed.distance_m, jnp.sum(hard.lengths_m), rtol=1e-12)
    np.testing.assert_allclose(relaxed.positions_m[-1], hard.positions_m[-1], atol=1e-9)


def test_default_widths_stay_close_to_the_hard_result(walk):
    recording, _ = walk
    hard = run(recording, scheme="online")
    relaxed = run_smooth(recording, scheme="online")
    # A blurred peak still counts as one step: the soft count is within a step of the hard one.
    assert abs(float(relaxed.num_steps) - int(hard.steps.num_steps)) < 1.0
    distance = float(jnp.sum(hard.lengths_m))
    assert abs(float(relaxed.distance_m) - distance) < 0.002 * distance
    # Eq. 33's gates flip with where a step is sampled, so the end points differ by about 1 %.
    gap = float(jnp.linalg.norm(relaxed.positions_m[-1] - hard.positions_m[-1]))
    assert gap < 0.02 * distance, gap


NAMES = [
    "length.tau",
    "length.exponent",
    "fusion.alpha",
    "fusion.beta",
    "fusion.lam",
    "steps.threshold_mps2",
    "steps.min_interval_s",
    "bias_filter.process_std_uT",
    "bias_filter.measurement_std_uT",
    "alignment.tilt_gain",
]


def test_gradients_match_finite_differences(walk):
    recording, truth = walk
    base = PdrParams(alignment=Alignment(tilt_gain=0.02))
    values = jnp.array([float(get_path(base, name)) for name in NAMES])
    true_end = truth.position_m[jnp.flatnonzero(recording.walk)[-1], :2]

    @jax.jit
    def loss(v):
        params = set_paths(base, dict(zip(NAMES, v, strict=True)))
        result = run_smooth(recording, params, scheme="online")
        # Final-position error: depends on every parameter (unlike the scale-blind closed-loop error).
        return jnp.sum((result.positions_m[-1] - true_end) ** 2)

    gradient = jax.grad(loss)(values)
    assert np.all(np.isfinite(gradient))
    for i, name in enumerate(NAMES):
        h = 1e-6 * max(abs(float(values[i])), 0.01)
        e = jnp.zeros_like(values).at[i].set(h)
        fd = (loss(values + e) - loss(values - e)) / (2 * h)
        np.testing.assert_allclose(gradient[i], fd, rtol=1e-4, atol=1e-6 * float(loss(values)), err_msg=name)
    # The parameters that shape the walk most must matter.
    assert abs(float(gradient[NAMES.index("length.tau")])) > 0
    assert abs(float(gradient[NAMES.index("fusion.alpha")])) > 0


def test_closed_loop_error_is_blind_to_the_step_scale(walk):
    recording, _ = walk

    def loss(tau):
        return run_smooth(recording, PdrParams(length=Power(tau=tau)), scheme="gyro_only").closed_loop_percent

    np.testing.assert_allclose(jax.grad(loss)(0.28), 0.0, atol=1e-9)


def test_vmap_over_parameter_points_matches_a_loop(walk):
    recording, _ = walk
    taus, alphas = jnp.array([0.25, 0.3]), jnp.array([0.7, 0.9])

    def params(tau, alpha):
        return PdrParams(length=Power(tau=tau), fusion=Eq33(alpha=alpha, beta=1 - alpha))

    batched = jax.vmap(lambda tau, alpha: run_smooth(recording, params(tau, alpha)).positions_m[-1])(
        taus, alphas
    )
    hard = jax.vmap(lambda tau: run(recording, params(tau, 0.8)).closed_loop_percent)(taus)
    for i in range(2):
        single = run_smooth(recording, params(taus[i], alphas[i])).positions_m[-1]
        np.testing.assert_allclose(batched[i], single, rtol=1e-9)
        np.testing.assert_allclose(
            hard[i], run(recording, params(taus[i], 0.8)).closed_loop_percent, rtol=1e-9
        )


def test_too_small_interval_window_raises(walk):
    recording, _ = walk
    with pytest.raises(ValueError, match="interval_window"):
        run_smooth(recording, PdrParams(steps=StepDetection(min_interval_s=2.0)))


@pytest.mark.parametrize("smoothed", [False, True], ids=["causal", "smoothed"])
def test_robust_fusion_in_the_relaxed_pipeline(walk, smoothed):
    """With every width 0 the relaxed pipeline reproduces the exact one with the robust fusion too (its
    filter causal or smoothed), and the step-length parameters keep their gradients."""
    recording, _ = walk
    params = PdrParams(fusion=Robust(rts=smoothed))
    hard = run(recording, params, scheme="online")
    relaxed = run_smooth(recording, params.hardened(), scheme="online")
    np.testing.assert_allclose(relaxed.positions_m[-1], hard.positions_m[-1], atol=1e-9)

    def distance(tau):
        return run_smooth(recording, set_paths(params, {"length.tau": tau}), scheme="online").distance_m

    np.testing.assert_allclose(jax.grad(distance)(0.28), distance(0.28) / 0.28, rtol=1e-9)
