"""The tasks ipol_steps, tyrex_heading and disturbance_mc, in process on the vendored data (small sizes):
their tables, a rerun in the same folder loads them, and a missing data.path names the override."""

import numpy as np
import pandas as pd
import pytest
from _paths import DATA

from pdrjax.evaluate import PdrjaxRobust
from pdrjax.pdr import StillPhaseVectors
from pdrjax.study import compose, run_task
from pdrjax.study.disturbances import disturbance_setup

IPOL = DATA / "ipol_gait_lowback"
TYREX = DATA / "tyrex_walk_excerpt"
TYREX_CALIB = DATA / "tyrex_calib_mag"
# The tests run in float64 (tests/conftest.py); ipol_steps runs in float32 by default.
IPOL_STEPS = ["experiment=ipol_steps", "study.precision=float64"]


def run_twice(overrides, out_dir):
    config = compose(overrides)
    first = run_task(config, out_dir, progress=False)
    assert not first.skipped
    for name in ("results.csv", "summary.csv", "table.md", "study.json"):
        assert (out_dir / name).exists()
    again = run_task(config, out_dir, progress=False)
    assert again.skipped and again.markdown == first.markdown
    return first


def test_ipol_steps_scores_every_vendored_trial(tmp_path):
    output = run_twice([*IPOL_STEPS, f"data.path={IPOL}"], tmp_path)
    table = output.table
    assert list(table.columns[:5]) == ["trial", "subject", "f1", "precision", "recall"]
    assert sorted(table.trial) == ["1-1", "11-1", "13-5"] and sorted(table.subject) == [1, 11, 13]
    assert np.all((table[["f1", "precision", "recall"]] > 0.9) & (table[["f1", "precision", "recall"]] <= 1))
    # The detector's parameters are recorded, and the summary line is the old script's.
    assert table["pdr.steps.threshold_mps2"].iloc[0] == pytest.approx(0.2)
    assert f"3 trials in {IPOL}: mean F1 {table.f1.mean():.4f}, min {table.f1.min():.4f}" in output.markdown
    assert list(output.summary.group) == ["all", "subject 1", "subject 11", "subject 13"]


def test_ipol_steps_uses_the_configured_detector(tmp_path):
    strict = run_task(
        compose([*IPOL_STEPS, f"data.path={IPOL}", "pdr.steps.threshold_mps2=3.0"]),
        tmp_path,
        progress=False,
    )
    assert strict.table.recall.mean() < 0.9  # a 3 m/s² threshold misses steps the default finds


def test_tyrex_heading_on_the_excerpt(tmp_path):
    pytest.importorskip("imufusion")
    overrides = [
        "experiment=tyrex_heading",
        f"data.path={TYREX}",
        f"data.calibration_path={TYREX_CALIB}",
        "study.warmup_s=2.0",
    ]
    output = run_twice(overrides, tmp_path)
    table = output.table
    methods = [
        *("rv", "fus_ell", "fus_rej", "gyro"),
        *("pdrjax_robust", "pdrjax_no_detection", "pdrjax_rts", "pdrjax_rts_no_detection"),
    ]
    walk = table[table.walk == "Thibaud_Nexus5_NoDist_Texting"]
    assert list(walk.method) == methods and set(walk.calib) == {"calib_mag_Nexus5_d1"}
    pooled = table[table.walk == "pooled all"]
    assert list(pooled.method) == methods  # one walk: no NoDist / Dist groups
    scores = ["n", "rmse_deg", "max_deg", "rmse_start_deg", "rmse_1s_deg", "max_1s_deg"]
    assert np.isfinite(table[scores].to_numpy(float)).all() and (table.n > 500).all()
    assert list(output.summary.walk.unique()) == ["pooled all"]
    checks = pd.read_csv(tmp_path / "checks.csv")
    assert list(checks.walk) == ["Thibaud_Nexus5_NoDist_Texting"] and checks.scored_frames[0] > 500
    assert "pooled:" in output.markdown and "per walk:" in output.markdown
    # The parameters are recorded in the table, not shown among the scores.
    assert (table["pdr.fusion"] == "robust").all() and "pdr.fusion.tests.dip_tol_rad" in table
    assert "pdr.fusion.tests" not in output.markdown


def test_tyrex_heading_aligns_pdrjax_estimators_with_its_pdr_preset(tmp_path, monkeypatch):
    import pdrjax.study.tyrex as task

    seen = {}

    class Stop(Exception):
        pass

    def capture(walk, calibs, estimators, **_):
        seen["estimators"] = estimators
        raise Stop  # before any work

    monkeypatch.setattr(task, "evaluate_walk", capture)
    overrides = ["experiment=tyrex_heading", f"data.path={TYREX}", f"data.calibration_path={TYREX_CALIB}"]
    with pytest.raises(Stop):
        tuned = ["pdr.alignment.tilt_gain=0.07", "pdr.fusion.tests.magnitude_tol_uT=7", "study.rts_lag_s=5"]
        run_task(compose([*overrides, *tuned]), tmp_path, progress=False)
    own = {e.name: e for e in seen["estimators"] if isinstance(e, PdrjaxRobust)}
    assert set(own) == {
        *("pdrjax_robust", "pdrjax_no_detection", "pdrjax_rts", "pdrjax_rts_no_detection"),
        *("pdrjax_lag", "pdrjax_lag_no_detection"),  # study.rts_lag_s adds the fixed-lag smoother's rows
    }
    assert own["pdrjax_rts"].rts and own["pdrjax_rts_no_detection"].rts and not own["pdrjax_robust"].rts
    assert own["pdrjax_lag"].rts and own["pdrjax_lag"].lag_s == 5.0 and own["pdrjax_rts"].lag_s is None
    assert not own["pdrjax_lag_no_detection"].detection
    for estimator in own.values():  # configs/pdr/phone.yaml, with the command line's override
        assert isinstance(estimator.alignment.gyro_bias, StillPhaseVectors)
        assert float(estimator.alignment.tilt_gain) == pytest.approx(0.07)
        assert estimator.bias_filter.noise_rate_hz == 50.0  # the preset's residual-bias filter too
        assert float(estimator.fusion.tests.magnitude_tol_uT) == 7.0  # and its robust fusion's settings


def test_disturbance_mc_one_short_walk(tmp_path):
    overrides = ["experiment=disturbance_mc", "sim=tiny", "sim.walk_s=40", "study.num_walks=1"]
    output = run_twice(overrides, tmp_path)
    table = output.table
    assert len(table) == 1 and table.seed[0] == 0
    scores = ["precision", "recall", "rmse_robust_deg", "rmse_no_detection_deg", "rmse_gyro_deg"]
    assert np.isfinite(table[scores].to_numpy(float)).all()
    assert table.count_tested[0] > 0 and table["pdr.fusion"][0] == "robust"
    assert table["sim.disturbance_scale"][0] == 10.0
    assert not (tmp_path / "walks.partial.csv").exists()
    assert set(output.summary.columns) == {"metric", "mean", "median"}


def test_disturbance_mc_sets_the_detector_debounce_and_checks_it():
    base = ["experiment=disturbance_mc", "sim=tiny"]
    _, params = disturbance_setup(compose(base))
    assert float(params.fusion.tests.debounce_s) == 0.0  # off by default: the plain detector
    debounced = ["pdr.fusion.tests.debounce_s=0.5", "pdr.fusion.tests.debounce_fraction=0.8"]
    _, params = disturbance_setup(compose([*base, *debounced]))
    tests = params.fusion.tests
    assert float(tests.debounce_s) == 0.5 and float(tests.debounce_fraction) == pytest.approx(0.8)
    assert float(tests.hold_s) == 1.0  # the other thresholds stay
    with pytest.raises(ValueError, match="debounce_fraction"):
        disturbance_setup(compose([*base, "pdr.fusion.tests.debounce_fraction=0"]))


@pytest.mark.parametrize(
    ("experiment", "hint"),
    [
        ("ipol_steps", "data=ipol data.path=/path/to/ipol_gait_lowback"),
        ("tyrex_heading", "data=tyrex data.path=/path/to/tyrex_attitude"),
    ],
)
def test_a_missing_data_path_names_the_override(tmp_path, experiment, hint):
    with pytest.raises(ValueError, match=f"data.path is required for task {experiment}: pass {hint}"):
        run_task(compose([f"experiment={experiment}", "study.precision=float64"]), tmp_path, progress=False)
