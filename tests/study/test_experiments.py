"""Hydra configs and the one entry point: composition, strict keys, validation, one end-to-end multirun."""

import os
import subprocess
import sys

import equinox as eqx
import pandas as pd
import pytest
from _paths import ROOT
from hydra import compose as hydra_compose
from hydra import initialize_config_dir
from hydra.core.global_hydra import GlobalHydra

from pdrjax.study import TASKS, Config, apply_point, build, collect, compose, run_task
from pdrjax.study import montecarlo as montecarlo_module
from pdrjax.study.compose import CONFIG_DIR, register_schema

EXPERIMENTS = sorted(p.stem for p in (CONFIG_DIR / "experiment").glob("*.yaml"))
SIMULATED = [
    "coverage",
    "disturbances",
    "paper",
    "stress_drift",
    "stress_noise",
    "sweep_thresholds",
    "sweep_weights",
]


def test_the_simulated_experiments_exist():
    assert set(SIMULATED) <= set(EXPERIMENTS)


@pytest.mark.parametrize("experiment", SIMULATED)
def test_every_simulated_experiment_composes_and_builds(experiment):
    config = compose([f"experiment={experiment}"])
    assert isinstance(config, Config) and config.experiment.name == experiment
    assert config.experiment.task in TASKS
    scenario, params = build(config)
    from pdrjax.study import apply_point, grid_points

    for point in grid_points(config.study.grid):  # every grid point applies to the built objects
        apply_point(scenario, params, point)


def test_paper_defaults_are_the_librarys():
    from pdrjax.pdr import PdrParams
    from pdrjax.sim import Scenario

    scenario, params = build(compose())
    assert scenario.walk_s == Scenario().walk_s
    assert float(params.fusion.alpha) == float(PdrParams().fusion.alpha)
    assert float(params.bias_filter.process_std_uT) == float(PdrParams().bias_filter.process_std_uT)
    # The declination defaults to the simulated site's, as a user would enter the local value.
    assert float(params.alignment.declination_rad) == pytest.approx(float(Scenario().field_declination_rad))


def test_strategies_are_chosen_by_name():
    from pdrjax.pdr import FactoryCalibrated, Kim, Robust

    _, params = build(
        compose(["pdr.length.model=kim", "pdr.fusion.rule=robust", "pdr.alignment.gyro_bias=none"])
    )
    assert isinstance(params.length, Kim) and isinstance(params.fusion, Robust)
    assert isinstance(params.alignment.gyro_bias, FactoryCalibrated)
    _, phone = build(compose(["pdr=phone"]))
    assert float(phone.steps.threshold_mps2) == pytest.approx(0.6) and float(phone.length.exponent) == 0.25
    assert not phone.fusion.rts
    _, smoothed = build(compose(["pdr=phone", "pdr.fusion.rts=true"]))
    assert isinstance(smoothed.fusion, Robust) and smoothed.fusion.rts
    _, real_time = build(compose(["pdr=phone", "pdr.walking_direction.mode=trailing"]))
    assert real_time.walking_direction.mode == "trailing"
    with pytest.raises(ValueError, match=r"pdr\.fusion\.rts .*pdr\.fusion\.rule=robust"):
        compose(["pdr.fusion.rts=true"])  # the paper preset's Eq. 33 has no filter to smooth


def test_the_robust_fusions_detector_and_filter_are_configured_by_their_fields():
    from pdrjax.params import set_paths
    from pdrjax.pdr import DisturbanceTests, HeadingFilterParams, Robust

    _, phone = build(compose(["pdr=phone"]))
    assert eqx.tree_equal(phone.fusion, Robust())  # the config's defaults are the library's
    overrides = ["pdr.fusion.tests.magnitude_tol_uT=8", "pdr.fusion.filter.mag_std_window_s=10"]
    _, tuned = build(compose(["pdr=phone", *overrides]))
    assert isinstance(tuned.fusion.tests, DisturbanceTests)
    assert isinstance(tuned.fusion.filter, HeadingFilterParams)
    assert float(tuned.fusion.tests.magnitude_tol_uT) == 8.0 and float(tuned.fusion.tests.hold_s) == 1.0
    assert float(tuned.fusion.filter.mag_std_window_s) == 10.0
    # The same dotted names in grids, fits and set_paths.
    swept = set_paths(phone, {"fusion.tests.magnitude_tol_uT": 3.0, "fusion.filter.mag_correlation_s": 2.0})
    assert (
        float(swept.fusion.tests.magnitude_tol_uT) == 3.0
        and float(swept.fusion.filter.mag_correlation_s) == 2.0
    )
    with pytest.raises(ValueError, match=r"pdr\.fusion\.tests\.magnitude_tol_uT .*pdr\.fusion\.rule=robust"):
        compose(["pdr.fusion.tests.magnitude_tol_uT=8"])  # Eq. 33 has no detector
    with pytest.raises(ValueError, match=r"pdr\.fusion\.filter\.gyro_noise_rad_sqrt_s .*rule=robust"):
        compose(["pdr.fusion.filter.gyro_noise_rad_sqrt_s=0.01"])
    with pytest.raises(ValueError, match="HeadingFilterParams: mag_std_window_s must be ≥ 0"):
        build(compose(["pdr=phone", "pdr.fusion.filter.mag_std_window_s=-1"]))


def test_the_error_budget_removes_one_source_per_point_and_all_of_them_last():
    config = compose(["experiment=error_budget"])
    points = config.study.points
    assert next(iter(points)) == "all_errors" and points["all_errors"] == {}
    removed = {
        name: value
        for label, p in points.items()
        if label not in ("all_errors", "none")
        for name, value in p.items()
    }
    assert points["none"] == removed and set(removed.values()) == {0.0}
    with pytest.raises(ValueError, match=r"study\.grid and study\.points exclude each other"):
        compose(["experiment=error_budget", "+study.grid={pdr.fusion.alpha:[0.5]}"])
    # Every named parameter exists where the Monte Carlo applies it (checked before any work).
    scenario, params = build(config)
    for overrides in points.values():
        apply_point(scenario, params, overrides)


def test_each_reading_of_the_paper_changes_what_it_says_and_nothing_else():
    """configs/reading: the interpretation ledger's alternatives, one change each from the defaults."""
    from pdrjax.params import flatten

    readings = sorted(p.stem for p in (CONFIG_DIR / "reading").glob("*.yaml"))
    assert "ours" in readings and len(readings) >= 10
    _, ours = build(compose([]))
    base = flatten(ours, "pdr")
    assert flatten(build(compose(["reading=ours"]))[1], "pdr") == base
    changed = {}
    for reading in readings:
        params = flatten(build(compose([f"reading={reading}"]))[1], "pdr")
        changed[reading] = {k: v for k, v in params.items() if base.get(k) != v}
    assert changed["ours"] == {}
    assert changed["gate_as_written"] == {"pdr.fusion.gate": "as_written"}
    assert changed["eq17_propagated_sigma_points"] == {"pdr.bias_filter.redraw": False}
    assert set(changed["weights_90_10"]) == {"pdr.fusion.alpha", "pdr.fusion.beta"}
    assert changed["no_still_phase_gyro_bias"] == {"pdr.alignment.gyro_bias": "none"}
    assert all(changed[r] for r in readings if r != "ours")


def test_a_typo_fails_at_compose_time_even_with_plus():
    with pytest.raises(Exception, match="num_walk"):
        compose(["study.num_walk=3"])
    # Hydra's own hint for a typo, "+key=value", must not be accepted silently either.
    with pytest.raises(ValueError, match=r"unknown key 'study\.num_walk'.*num_walks"):
        compose(["+study.num_walk=5"])
    with pytest.raises(ValueError, match=r"unknown key 'pdr\.fusion\.gamma'"):
        compose(["+pdr.fusion.gamma=1"])
    with pytest.raises(Exception, match="num_walks"):
        compose(["study.num_walks=many"])


def test_impossible_values_raise_clear_errors():
    with pytest.raises(ValueError, match="num_walks must be ≥ 1"):
        compose(["study.num_walks=0"])
    with pytest.raises(ValueError, match="schemes must be"):
        compose(["study.schemes=[uncalibrated,magic]"])
    with pytest.raises(ValueError, match=r"sim\.sensors\.preset"):
        compose(["sim.sensors.preset=XYZ"])
    with pytest.raises(ValueError, match=r"pdr\.length\.model must be one of"):
        compose(["pdr.length.model=weinberg"])
    with pytest.raises(ValueError, match=r"pdr\.calibration\.prior must be one of"):
        compose(["pdr.calibration.prior=ellipsoid"])
    # Values are checked by the library Module they feed, which names itself and the field.
    with pytest.raises(ValueError, match="Eq33: alpha must be ≥ 0"):
        build(compose(["pdr.fusion.alpha=-1"]))
    with pytest.raises(ValueError, match=r"experiment\.task must be one of"):
        run_task(compose(["experiment.task=magic"]), "unused")


def test_bad_data_and_preset_choices_fail_before_any_work(tmp_path):
    """Unknown groups and kinds, a data set the task does not read, paths that do not exist: each a
    message naming the setting, before anything is loaded or written."""
    for group, choices in (("pdr", "phone"), ("data", "tyrex"), ("experiment", "ipin_eval")):
        with pytest.raises(
            Exception, match=rf"Could not find '{group}/magic'(.|\n)*Available options(.|\n)*{choices}"
        ):
            compose([f"{group}=magic"])
    with pytest.raises(ValueError, match=r"data\.kind must be one of \['broad', 'csv', 'ipin'.*got 'magic'"):
        compose(["data.kind=magic"])
    logs = ROOT / "data" / "ipin2023_track3"
    mismatched = compose(["experiment=ipin_eval", "data=tyrex", f"data.path={logs}"])
    with pytest.raises(
        ValueError, match=r"task ipin_eval reads ipin data, but data\.kind is 'tyrex'; compose data=ipin"
    ):
        run_task(mismatched, tmp_path / "a", progress=False)
    with pytest.raises(ValueError, match=r"data\.path /nowhere/logs does not exist \(task ipin_eval\)"):
        run_task(compose(["experiment=ipin_eval", "data.path=/nowhere/logs"]), tmp_path / "b", progress=False)
    with pytest.raises(ValueError, match=rf"no IPIN logfiles \(IPIN\*\.txt, IPIN\*\.txt\.gz\) in {tmp_path}"):
        run_task(compose(["experiment=ipin_eval", f"data.path={tmp_path}"]), tmp_path / "c", progress=False)
    with pytest.raises(ValueError, match=r"study\.fit_json /nowhere/fit\.json does not exist"):
        run_task(
            compose(["experiment=ipin_eval", f"data.path={logs}", "study.fit_json=/nowhere/fit.json"]),
            tmp_path / "d",
            progress=False,
        )
    walks = ROOT / "data" / "tyrex_walk_excerpt"
    with pytest.raises(ValueError, match=r"data\.calibration_path /nowhere is not a folder"):
        tyrex = compose(["experiment=tyrex_heading", f"data.path={walks}", "data.calibration_path=/nowhere"])
        run_task(tyrex, tmp_path / "e", progress=False)
    assert not [p for p in tmp_path.rglob("*") if p.is_file()]  # nothing written


def test_a_task_with_named_points_labels_them_and_draws_them(tmp_path):
    """study.points through the task: one row per point and scheme in the summary, named, and points.png.
    Sim-only points keep the resume test's shapes (float64, tiny walks): nothing new to compile."""
    config = compose(
        [
            "sim=tiny",
            "study=tiny",
            "study.precision=float64",
            "+study.points={base:{},still:{sim.drift_std_uT:0.0}}",
        ]
    )
    output = run_task(config, tmp_path, progress=False)
    assert list(dict.fromkeys(output.summary["point_name"])) == ["base", "still"]
    assert "| still | online |" in output.markdown
    assert (tmp_path / "points.png").exists() and tmp_path / "points.png" in output.files
    assert set(output.table.loc[output.table.point_name == "still", "sim.drift_std_uT"]) == {0.0}


@pytest.mark.parametrize("launcher", ["local_parallel", "local_submitit", "slurm"])
def test_the_launcher_presets_compose(launcher):
    register_schema()
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        cfg = hydra_compose(
            config_name="config", overrides=[f"hydra/launcher={launcher}"], return_hydra_config=True
        )
    GlobalHydra.instance().clear()
    assert "_target_" in cfg.hydra.launcher


def _run(args, cwd):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, str(ROOT / "experiments" / "run.py"), *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )


def test_end_to_end_multirun_writes_tables_and_figures_and_a_rerun_skips(tmp_path, monkeypatch, caplog):
    """One process of the entry point: a two-point multirun (the basic launcher runs the jobs in turn
    in this process, so the pipeline compiles once), then the same task resumed in-process."""
    sweep = tmp_path / "sweep"
    # float64 as in this test process, so that the in-process resume below sees the same parameters.
    point = ["sim=tiny", "study=tiny", "study.precision=float64"]
    args = ["-m", *point, "pdr.fusion.alpha=0.7,0.9", f"hydra.sweep.dir={sweep}"]
    done = _run(args, tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    jobs = sorted(p for p in sweep.iterdir() if p.is_dir() and (p / "results.csv").exists())
    assert len(jobs) == 2 and all(
        f"pdr.fusion.alpha={a}," in j.name for j, a in zip(jobs, (0.7, 0.9), strict=True)
    )
    for name in [
        "results.csv",
        "summary.csv",
        "table.md",
        "study.json",
        "calibration.png",
        "trajectories.png",
        "errors.png",
    ]:
        assert (jobs[0] / name).exists(), name
    table = pd.read_csv(jobs[0] / "results.csv")
    assert len(table) == 2 * 3 and "git_commit" in table
    assert set(table["pdr.fusion.alpha"]) == {0.7} and "config.pdr.fusion.alpha" not in table
    assert "| uncalibrated |" in (jobs[0] / "table.md").read_text() and "6.51" in done.stdout
    # The multirun says which point each printed table belongs to.
    for job in jobs:
        assert f"[paper: {job.name}]" in done.stdout
    merged = collect(sweep)
    assert merged["job"].nunique() == 2 and len(merged) == 2 * 2 * 3
    assert sorted(set(merged["pdr.fusion.alpha"])) == [0.7, 0.9]
    # Collected from the command line: the raw rows and the per-point summary beside them.
    collected = subprocess.run(
        [sys.executable, "-m", "pdrjax.study.collect", str(sweep)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert collected.returncode == 0, collected.stderr[-2000:]
    summary = pd.read_csv(sweep / "collected_summary.csv")
    assert len(summary) == 2 * 3 and set(summary["pdr.fusion.alpha"]) == {0.7, 0.9}
    assert (sweep / "collected.png").exists()  # medians per job, the shared overrides left out
    # Resume: the finished job is loaded, not recomputed.
    again = run_task(compose([*point, "pdr.fusion.alpha=0.7"]), jobs[0], progress=False)
    assert again.skipped and len(again.table) == len(table)
    # A results.csv cut short is not trusted: the table is made again from the (whole) chunks, nothing
    # is simulated, and the log names the file.
    results = jobs[0] / "results.csv"
    results.write_bytes(results.read_bytes()[: results.stat().st_size // 2])

    def no_simulation(*args):
        raise AssertionError("a whole chunk was simulated again")

    monkeypatch.setattr(montecarlo_module, "_simulate_batch", no_simulation)
    with caplog.at_level("WARNING", logger="pdrjax.study"):
        repaired = run_task(compose([*point, "pdr.fusion.alpha=0.7"]), jobs[0], progress=False)
    assert not repaired.skipped
    assert any(f"{results} is damaged: it has" in r.getMessage() for r in caplog.records), caplog.text
    pd.testing.assert_frame_equal(pd.read_csv(results), table)
