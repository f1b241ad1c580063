"""experiments/evaluate.py and experiments/fit.py on the vendored IPIN logs (small sizes)."""

import sys
from pathlib import Path

import numpy as np
import pytest
from _paths import ROOT

sys.path.insert(0, str(ROOT / "experiments"))

import evaluate
import fit

LOGS = ROOT / "data" / "ipin2023_track3"


def test_folds_follow_the_routes():
    paths = [
        Path(f"IPIN2023_T3_TrainingTrial{t}_repetition0{r}.txt") for t in ("01", "03", "25") for r in (1, 2)
    ]
    ordered, folds = fit.interleave_by_route(paths)
    assert folds == 3
    assert [fit.route_of(p) for i, p in enumerate(ordered) if i % folds == 0] == ["01", "01"]
    assert [fit.route_of(p) for i, p in enumerate(ordered) if i % folds == 2] == ["25", "25"]


def test_params_from_defaults_fit_and_overrides(tmp_path):
    saved = tmp_path / "fit.json"
    saved.write_text('{"values": {"tau": 0.5, "alpha": 0.7}}')
    params = evaluate.ipin_params(saved, ["beta=0.3"])
    assert float(params.tau) == 0.5 and float(params.alpha) == 0.7 and float(params.beta) == 0.3
    assert float(params.threshold_mps2) == evaluate.IPIN_DEFAULTS["threshold_mps2"]
    with pytest.raises(SystemExit, match="unknown PdrParams field"):
        evaluate.ipin_params(None, ["taus=0.5"])
    with pytest.raises(SystemExit, match="no IPIN logfiles"):
        evaluate.ipin_logs([tmp_path])


def test_evaluate_one_vendored_log():
    paths = [LOGS / "IPIN2023_T3_TrainingTrial01_repetition03.txt.gz"]
    # Two schemes keep it cheap (the fit and the UKF are covered elsewhere).
    schemes = ("gyro_only", "uncalibrated")
    frame = evaluate.evaluate_ipin(paths, evaluate.ipin_params(None, []), fs=25.0, schemes=schemes)
    assert list(frame.method) == [*schemes, "phone_ahrs"]
    scores = frame[["closed_loop_percent", "landmark_rmse_m", "aligned_rmse_m"]].to_numpy()
    assert np.isfinite(scores).all()
    # Every method walks the same steps; the defaults' τ puts the distance within 10 % of the path.
    assert frame.num_steps.nunique() == 1
    assert (abs(frame.distance_m / frame.path_length_m - 1) < 0.1).all()
    # A 102 m loop: every heading source keeps the aligned track within 10 m RMS of the landmarks.
    assert (frame.aligned_rmse_m < 10.0).all()
    assert "| phone_ahrs |" in evaluate.summary_table(frame)
