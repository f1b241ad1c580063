"""Hydra configs and entry points: composition, validation, an end-to-end run, a Submitit multirun."""

import os
import subprocess
import sys

import pandas as pd
import pytest
from _paths import ROOT
from hydra import compose, initialize_config_dir
from hydra.core.config_store import ConfigStore
from hydra.core.global_hydra import GlobalHydra
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf
from omegaconf.errors import ValidationError

from pdrjax.study.config import Config, build, validate

CONFIGS = ROOT / "configs"
EXPERIMENTS = sorted(p.stem for p in (CONFIGS / "experiment").glob("*.yaml"))

ConfigStore.instance().store(name="schema", node=Config)


def _compose(overrides=()):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        return compose(config_name="config", overrides=list(overrides))


def test_the_seven_experiments_exist():
    assert EXPERIMENTS == [
        "coverage",
        "disturbances",
        "paper",
        "stress_drift",
        "stress_noise",
        "sweep_thresholds",
        "sweep_weights",
    ]


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_every_experiment_composes_and_builds(experiment):
    cfg = _compose([f"experiment={experiment}"])
    config = OmegaConf.to_object(cfg)
    assert isinstance(config, Config) and config.experiment.name == experiment
    scenario, params = build(config)
    from pdrjax.study import apply_point, grid_points

    for point in grid_points(config.study.grid):  # every grid point applies to the built objects
        apply_point(scenario, params, point)


def test_paper_defaults_are_the_librarys():
    from pdrjax.pdr import PdrParams
    from pdrjax.sim import Scenario

    scenario, params = build(OmegaConf.to_object(_compose()))
    assert scenario.walk_s == Scenario().walk_s and float(params.alpha) == float(PdrParams().alpha)
    # The declination defaults to the simulated site's, as a user would enter the local value.
    assert float(params.declination_rad) == pytest.approx(float(Scenario().field_declination_rad))


def test_a_typo_fails_at_compose_time():
    with pytest.raises(ConfigCompositionException):
        _compose(["study.num_walk=3"])
    with pytest.raises((ConfigCompositionException, ValidationError)):
        _compose(["study.num_walks=many"])


def test_impossible_values_raise_clear_errors():
    config = OmegaConf.to_object(_compose(["study.num_walks=0"]))
    with pytest.raises(ValueError, match="num_walks must be ≥ 1"):
        validate(config)
    config = OmegaConf.to_object(_compose(["study.schemes=[uncalibrated,magic]"]))
    with pytest.raises(ValueError, match="schemes must be"):
        validate(config)
    config = OmegaConf.to_object(_compose(["sim.sensors=XYZ"]))
    with pytest.raises(ValueError, match=r"sim\.sensors"):
        build(config)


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


def test_end_to_end_run_writes_the_table_and_figures_and_a_rerun_skips(tmp_path):
    args = ["sim=tiny", "study=tiny", f"hydra.run.dir={tmp_path / 'run'}"]
    done = _run(args, tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    out = tmp_path / "run"
    for name in [
        "results.csv",
        "summary.csv",
        "table.md",
        "study.json",
        "calibration.png",
        "trajectories.png",
        "errors.png",
    ]:
        assert (out / name).exists(), name
    table = pd.read_csv(out / "results.csv")
    assert len(table) == 2 * 3 and "config.pdr.alpha" in table and "git_commit" in table
    assert "| uncalibrated |" in (out / "table.md").read_text() and "6.51" in done.stdout
    again = _run(args, tmp_path)
    assert again.returncode == 0 and "already finished" in again.stdout
    bad = _run(
        ["sim=tiny", "study=tiny", "study.schemes=[magic]", f"hydra.run.dir={tmp_path / 'bad'}"], tmp_path
    )
    assert bad.returncode == 2 and "schemes must be" in bad.stderr


def test_multirun_through_submitit_local_and_collect(tmp_path):
    sweep = tmp_path / "sweep"
    args = [
        "-m",
        "hydra/launcher=local_submitit",
        "sim=tiny",
        "study=tiny",
        "study.num_walks=1",
        "study.figures=false",
        "pdr.alpha=0.7,0.9",
        f"hydra.sweep.dir={sweep}",
    ]
    done = _run(args, tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    from pdrjax.study import collect

    merged = collect(sweep)
    assert merged["job"].nunique() == 2 and len(merged) == 2 * 3
    assert sorted(set(merged["config.pdr.alpha"])) == [0.7, 0.9]
