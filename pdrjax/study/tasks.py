"""One experiment end to end: config → Monte Carlo table → summary, table 1 and figures on disk.

Files written to ``out_dir`` (each atomically: a temporary file, then a rename):

- ``results.csv``: the tidy table of `monte_carlo` (with the flattened config and provenance);
- ``summary.csv`` and ``table.md``: `summarize` per point and scheme, beside the paper's values;
- ``study.json``: the configuration hash, the configuration and the provenance;
- ``chunks/``: the finished chunks (what a rerun resumes from);
- figures: ``calibration.png`` (paper fig. 2), ``trajectories.png`` (fig. 4), ``errors.png`` (the
  closed-loop error distribution per scheme) and, for grids, ``sweep_<parameter>.png``.

A rerun of a finished experiment in the same directory loads ``results.csv`` and recomputes nothing.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import pandas as pd

from pdrjax.pdr import run
from pdrjax.sim import simulate
from pdrjax.study import figures
from pdrjax.study.config import Config, build, flatten
from pdrjax.study.files import atomic_write
from pdrjax.study.montecarlo import (
    apply_point,
    describe,
    grid_points,
    monte_carlo,
    prepare_out_dir,
    walk_keys,
)
from pdrjax.study.summary import PAPER_CLOSED_LOOP_PERCENT, summarize, table_markdown

__all__ = ["ExperimentOutput", "run_experiment"]


@dataclasses.dataclass
class ExperimentOutput:
    table: pd.DataFrame
    summary: pd.DataFrame
    markdown: str
    files: list[Path]
    skipped: bool


def _write_csv(frame: pd.DataFrame, path: Path) -> None:
    atomic_write(path, lambda tmp: frame.to_csv(tmp, index=False))


def _set_precision(precision: str) -> None:
    jax.config.update("jax_enable_x64", precision == "float64")


def run_experiment(config: Config, out_dir: str | Path, *, progress=True) -> ExperimentOutput:
    """Run (or, when already finished in ``out_dir``, load) the experiment a `Config` describes."""
    out_dir = Path(out_dir)
    _set_precision(config.study.precision)
    scenario, params = build(config)
    study = config.study
    flat = flatten(config)
    results_path = out_dir / "results.csv"
    if results_path.exists() and (out_dir / "study.json").exists():
        # Refuses a directory that holds another configuration's results.
        prepare_out_dir(
            out_dir,
            describe(
                scenario, params, study.schemes, study.grid, study.num_walks, study.seed, flat, study.fusion
            ),
        )
        table = pd.read_csv(results_path)
        skipped = True
    else:
        table = monte_carlo(
            scenario,
            params,
            schemes=study.schemes,
            grid=study.grid,
            num_walks=study.num_walks,
            seed=study.seed,
            chunk_size=study.chunk_size,
            out_dir=out_dir,
            config=flat,
            progress=progress,
            fusion=study.fusion,
        )
        _write_csv(table, results_path)
        skipped = False
    summary = summarize(table)
    markdown = f"# {config.experiment.name}\n\n{config.experiment.description}\n\n" + table_markdown(summary)
    _write_csv(summary, out_dir / "summary.csv")
    atomic_write(out_dir / "table.md", lambda tmp: tmp.write_text(markdown))
    files = [results_path, out_dir / "summary.csv", out_dir / "table.md"]
    if study.figures:
        files += _figures(config, scenario, params, table, summary, out_dir)
    return ExperimentOutput(table=table, summary=summary, markdown=markdown, files=files, skipped=skipped)


def _figures(config: Config, scenario, params, table, summary, out_dir: Path) -> list[Path]:
    study = config.study
    point_scenario, point_params = apply_point(scenario, params, grid_points(study.grid)[0])
    key = walk_keys(study.seed, study.figure_walk, study.figure_walk + 1)[0]
    recording, truth = simulate(point_scenario, key=key)
    results = {s: run(recording, point_params, scheme=s, max_steps=scenario.max_steps) for s in study.schemes}
    any_result = next(iter(results.values()))
    files = [
        figures.calibration_figure(recording, any_result.fit, out_dir / "calibration.png"),
        figures.trajectories_figure(results, truth, out_dir / "trajectories.png"),
        figures.error_distribution_figure(table, out_dir / "errors.png", paper=PAPER_CLOSED_LOOP_PERCENT),
    ]
    for parameter in study.grid or {}:
        if len(study.grid[parameter]) > 1:
            files.append(figures.sweep_figure(summary, parameter, out_dir / f"sweep_{parameter}.png"))
    return files
