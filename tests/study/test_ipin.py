"""The ipin_eval and fit tasks on the vendored IPIN logs (small sizes)."""

from pathlib import Path

import numpy as np
import pytest
from _paths import DATA

from pdrjax.study import compose
from pdrjax.study.ipin import interleave_by_route, ipin_eval_task, ipin_fit_task, ipin_params, route_of

LOGS = DATA / "ipin2023_track3"
ONE_LOG = ["experiment=ipin_eval", f"data.path={LOGS}", "data.fs=25.0"]


def test_folds_follow_the_routes():
    paths = [
        Path(f"IPIN2023_T3_TrainingTrial{t}_repetition0{r}.txt") for t in ("01", "03", "25") for r in (1, 2)
    ]
    ordered, folds = interleave_by_route(paths)
    assert folds == 3
    assert [route_of(p) for i, p in enumerate(ordered) if i % folds == 0] == ["01", "01"]
    assert [route_of(p) for i, p in enumerate(ordered) if i % folds == 2] == ["25", "25"]


def test_params_from_the_phone_preset_a_fit_and_overrides(tmp_path):
    saved = tmp_path / "fit.json"
    saved.write_text('{"values": {"length.tau": 0.5, "fusion.alpha": 0.7}}')
    params = ipin_params(compose([*ONE_LOG, "pdr.fusion.beta=0.3", f"study.fit_json={saved}"]))
    assert float(params.length.tau) == 0.5 and float(params.fusion.alpha) == 0.7
    assert float(params.fusion.beta) == pytest.approx(0.3)
    assert float(params.steps.threshold_mps2) == pytest.approx(0.6)  # configs/pdr/phone.yaml


def test_the_data_path_is_required_and_checked(tmp_path):
    with pytest.raises(
        ValueError, match=r"data\.path is required for task ipin_eval: pass data=ipin data\.path="
    ):
        ipin_eval_task(compose(["experiment=ipin_eval"]), tmp_path)
    with pytest.raises(ValueError, match="no IPIN logfiles"):
        ipin_eval_task(compose(["experiment=ipin_eval", f"data.path={tmp_path}"]), tmp_path / "out")


def test_ipin_eval_on_the_vendored_logs_and_a_rerun_loads_it(tmp_path):
    # Two schemes keep it cheap (the fit and the UKF are covered elsewhere).
    config = compose([*ONE_LOG, "study.schemes=[gyro_only,uncalibrated]", "study.precision=float64"])
    out = ipin_eval_task(config, tmp_path, progress=False)
    frame = out.table
    assert list(frame.method.unique()) == ["gyro_only", "uncalibrated", "phone_ahrs"]
    scores = frame[["closed_loop_percent", "landmark_rmse_m", "aligned_rmse_m"]].to_numpy()
    assert np.isfinite(scores).all()
    # Every method walks the same steps of a log; the preset's τ puts the distance within 10 % of the path.
    assert (frame.groupby("log").num_steps.nunique() == 1).all()
    assert (abs(frame.distance_m / frame.path_length_m - 1) < 0.1).all()
    # Loops of 102 and 112 m: every heading source keeps the aligned track within 10 m RMS of the landmarks.
    assert (frame.aligned_rmse_m < 10.0).all()
    assert "| phone_ahrs |" in out.markdown and (tmp_path / "table.md").exists()
    assert ipin_eval_task(config, tmp_path, progress=False).skipped


def test_fit_task_writes_the_cross_validation_and_fit_json(tmp_path):
    config = compose(
        [
            "experiment=fit",
            f"data.path={LOGS}",
            "data.fs=25.0",
            "study.fit_names=[length.tau]",
            "study.fit_max_steps=2",
            "study.schemes=[gyro_only]",
            "study.precision=float64",
        ]
    )
    out = ipin_fit_task(config, tmp_path, progress=False)
    assert set(out.table.method) == {"gradient", "random", "all logs"}
    assert (tmp_path / "fit.json").exists() and (tmp_path / "held_out_landmarks.csv").exists()
    assert 0.05 < out.table["length.tau"].iloc[-1] < 1.5
