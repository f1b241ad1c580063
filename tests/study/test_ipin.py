"""The ipin_eval and fit tasks on the vendored IPIN logs (small sizes)."""

import json
from pathlib import Path

import equinox as eqx
import jax
import numpy as np
import pandas as pd
import pytest
from _paths import DATA

from pdrjax.io import load_ipin
from pdrjax.magnetics import SpherePrior
from pdrjax.pdr import (
    Calibration,
    PdrParams,
    Robust,
    StillPhaseMean,
    StillPhaseVectors,
    fit_calibration,
    phone_params,
)
from pdrjax.study import compose
from pdrjax.study.config import build_params
from pdrjax.study.ipin import (
    interleave_by_route,
    ipin_eval_task,
    ipin_fit_task,
    ipin_params,
    read_fit_json,
    route_of,
)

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
    # A fit of Eq. 33's weights applies to Eq. 33; the phone preset's robust heading refuses it.
    eq33 = [*ONE_LOG, "pdr.fusion.rule=eq33", "pdr.fusion.beta=0.3", f"study.fit_json={saved}"]
    params = ipin_params(compose(eq33))
    assert float(params.length.tau) == 0.5 and float(params.fusion.alpha) == 0.7
    assert float(params.fusion.beta) == pytest.approx(0.3)
    with pytest.raises(
        ValueError,
        match=r"fit\.json does not match the composed pdr parameters \('fusion\.alpha': Robust has no field 'alpha'",
    ):
        ipin_params(compose([*ONE_LOG, f"study.fit_json={saved}"]))
    assert isinstance(ipin_params(compose(ONE_LOG)).fusion, Robust)  # configs/pdr/phone.yaml
    assert float(params.steps.threshold_mps2) == pytest.approx(0.6)  # configs/pdr/phone.yaml
    assert isinstance(params.alignment.gyro_bias, StillPhaseVectors)
    # configs/pdr/phone.yaml: the sphere prior with the library's widths; the paper preset has none.
    prior = params.calibration.prior
    assert isinstance(prior, SpherePrior)
    assert float(prior.shape_std) == pytest.approx(0.1) and float(prior.field_log_std) == pytest.approx(0.25)
    assert ipin_params(compose([*ONE_LOG, "pdr=paper"])).calibration.prior is None
    narrow = ipin_params(compose([*ONE_LOG, "pdr.calibration.shape_std=0.02"])).calibration.prior
    assert float(narrow.shape_std) == pytest.approx(0.02)


def test_the_phone_config_is_the_python_preset_that_loaded_phones_get():
    # configs/pdr/phone.yaml and pdrjax.pdr.phone_params are one preset: equal leaf by leaf.
    configured, preset = build_params(compose(["pdr=phone"]).pdr), phone_params()
    assert jax.tree.structure(configured) == jax.tree.structure(preset)
    for a, b in zip(jax.tree.leaves(configured), jax.tree.leaves(preset), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))  # NaN (the prior's field) equals NaN
    assert eqx.tree_equal(build_params(compose(["pdr=paper"]).pdr), PdrParams())
    recording, _ = load_ipin(LOGS / "IPIN2023_T3_TrainingTrial01_repetition03.txt.gz", fs=25.0)
    assert recording.pdr_preset == "phone"
    # StillPhaseVectors' window is reachable from the config; the other sources have none.
    shorter = build_params(compose(["pdr=phone", "pdr.alignment.bias_window_s=2.0"]).pdr)
    assert float(shorter.alignment.gyro_bias.window_s) == 2.0
    assert (
        build_params(compose(["pdr.alignment.bias_window_s=2.0"]).pdr).alignment.gyro_bias == StillPhaseMean()
    )


def test_the_phone_preset_calibrates_a_log_whose_plain_fit_does_not_converge():
    recording, _ = load_ipin(DATA / "ipin2023_track3" / "IPIN2023_T3_TrainingTrial01_repetition03.txt.gz")
    # The paper's plain fit does not converge here (its own test shows why); the phone preset's does.
    assert not bool(fit_calibration(recording, calibration=Calibration()).ok)
    assert bool(fit_calibration(recording).ok)  # load_ipin's recordings default to the phone preset
    fit = fit_calibration(recording, calibration=ipin_params(compose(ONE_LOG)).calibration)
    assert bool(fit.ok) and 20.0 < float(fit.field) < 70.0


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
    # Texting pose throughout: the hand turns the phone by less than a pose change (60°) on these logs.
    assert (frame.pose_correction_deg < 45.0).all() and (frame.pose_correction_deg > 0.0).all()
    assert (abs(frame.distance_m / frame.path_length_m - 1) < 0.1).all()
    # Loops of 102 and 112 m: every heading source keeps the aligned track within 10 m RMS of the landmarks.
    assert (frame.aligned_rmse_m < 10.0).all()
    assert "| phone_ahrs |" in out.markdown and (tmp_path / "table.md").exists()
    # The parameters it ran with are recorded as a sweep names them (the phone preset's).
    assert (frame["pdr.fusion"] == "robust").all() and np.allclose(frame["pdr.length.tau"], 0.45)
    assert "pdr.fusion.tests.magnitude_tol_uT" in frame and "pdr.alignment.bias_gain" in frame
    assert ipin_eval_task(config, tmp_path, progress=False).skipped


def test_fit_task_scores_each_fold_held_out_and_writes_fit_json(tmp_path, monkeypatch):
    """The task's plumbing: folds by route, each fold's fitted values scored on its held-out route with
    the exact pipeline, the fit on all logs saved. The fits themselves are faked here: the solver and the
    cross-validation are tested on simulated walks in tests/study/test_fitting.py, and on these logs by
    notebook 03."""
    from types import SimpleNamespace

    from pdrjax.study import ipin as ipin_module

    seen = {}

    def fake_cross_validate(batch, targets, names, *, folds, key, params, max_steps):
        seen["folds"], seen["start_tau"] = folds, float(params.length.tau)
        return [
            {"fold": fold, "method": method, "train_rms": 0.1, "held_out_rms": 0.2, "length.tau": tau}
            for fold in range(folds)
            for method, tau in (("gradient", 0.44), ("random", 0.47))
        ]

    def fake_fit(batch, targets, names, *, params, max_steps):
        values = {"length.tau": 0.45}
        return SimpleNamespace(
            values=values,
            std={"length.tau": 0.01},
            residual_rms=0.05,
            initial_residual_rms=0.06,
            num_steps=3,
            converged=True,
            at_bound=(),
        )

    monkeypatch.setattr(ipin_module, "cross_validate", fake_cross_validate)
    monkeypatch.setattr(ipin_module, "fit_pdr_params", fake_fit)
    config = compose(
        [
            "experiment=fit",
            f"data.path={LOGS}",
            "data.fs=25.0",
            "study.fit_names=[length.tau]",
            "study.schemes=[gyro_only]",
            "study.precision=float64",
        ]
    )
    out = ipin_fit_task(config, tmp_path, progress=False)
    assert seen == {"folds": 2, "start_tau": pytest.approx(0.45)}  # two routes; the phone preset's τ
    assert list(out.table.method) == ["gradient", "random", "gradient", "random", "all logs"]
    assert list(out.table.held_out_route[:4]) == ["01", "01", "03", "03"]
    held_out = pd.read_csv(tmp_path / "held_out_landmarks.csv")
    assert set(held_out.fitting) == {"gradient", "random"} and len(held_out) == 4 * 2  # + phone_ahrs
    assert np.isfinite(held_out.closed_loop_percent).all()
    assert json.loads((tmp_path / "fit.json").read_text())["values"] == {"length.tau": 0.45}
    assert "held-out routes, parameters from the gradient fit" in out.markdown
    assert ipin_fit_task(config, tmp_path, progress=False).skipped
    # A side file that is not whole (here the held-out table, cut short) makes the task run again.
    held = tmp_path / "held_out_landmarks.csv"
    held.write_bytes(held.read_bytes()[:100])
    again = ipin_fit_task(config, tmp_path, progress=False)
    assert not again.skipped and len(pd.read_csv(held)) == len(held_out)
    # fit.json, read by ipin_eval's study.fit_json: a damaged one is refused, naming it.
    assert read_fit_json(tmp_path / "fit.json") == {"length.tau": 0.45}
    saved = tmp_path / "fit.json"
    saved.write_text(saved.read_text().replace("0.45", "0.54"))
    with pytest.raises(
        ValueError, match=r"study\.fit_json .*fit\.json is damaged: its contents changed.*fit task"
    ):
        read_fit_json(saved)


def test_fit_json_errors_name_the_file_and_what_is_expected(tmp_path):
    with pytest.raises(ValueError, match=r"study\.fit_json .*nothing\.json does not exist"):
        read_fit_json(tmp_path / "nothing.json")
    for text in (
        '{"values": {"length.tau": 0.4',
        '{"tau": 0.4}',
        '{"values": {"length.tau": "long"}}',
        "[1]",
    ):
        (tmp_path / "fit.json").write_text(text)  # hand-written (no sidecar): parsed, not checksummed
        with pytest.raises(ValueError, match=r'fit\.json is not a fit\.json: expected JSON with "values"'):
            read_fit_json(tmp_path / "fit.json")
    (tmp_path / "fit.json").write_text('{"values": {"length.tau": 0.4}}')
    assert read_fit_json(tmp_path / "fit.json") == {"length.tau": 0.4}
    (tmp_path / "typo.json").write_text('{"values": {"lenght.tau": 0.4}}')
    with pytest.raises(
        ValueError, match=r"typo\.json does not match the composed pdr parameters \('lenght\.tau'"
    ):
        ipin_params(compose([*ONE_LOG, f"study.fit_json={tmp_path / 'typo.json'}"]))
