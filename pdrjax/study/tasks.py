"""Tasks: every experiment is a function ``(config, out_dir) -> TaskOutput`` selected by name.

``experiments/run.py`` is the one entry point: it composes the Hydra config (`compose` does the same
from Python), applies its precision (`apply_precision`), and calls `run_task`, which picks
``TASKS[config.experiment.task]``. So Hydra's sweeps, launchers (joblib, Submitit/Slurm), deterministic
output folders, resume and provenance reach every task alike.

Every task writes, atomically (a temporary file, then a rename), at least ``results.csv`` (its tidy
table), ``summary.csv``, ``table.md`` and ``study.json`` (the configuration hash, the configuration and
the provenance) to ``out_dir``; tables and ``study.json`` get a checksum sidecar
(`pdrjax.study.files.write_checked`). A rerun of a finished task in the same folder loads its results
and recomputes nothing (figures already drawn are not drawn again), unless ``results.csv`` or another
checksummed file of the folder (a side table, ``fit.json``, a Monte Carlo chunk) is not whole: then the
task runs again, with a logged warning naming the file (a Monte Carlo recomputes only its damaged chunks).
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import warnings
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from pdrjax.params import flatten
from pdrjax.pdr import PdrParams
from pdrjax.study import figures
from pdrjax.study.config import Config, build, flatten_settings
from pdrjax.study.files import atomic_write, check_path, damaged_files, log_damage, write_checked
from pdrjax.study.montecarlo import KeptWalk, describe, monte_carlo, prepare_out_dir
from pdrjax.study.provenance import provenance
from pdrjax.study.summary import PAPER_CLOSED_LOOP_PERCENT, summarize, table_markdown

__all__ = [
    "TASKS",
    "TASK_DATA",
    "TaskOutput",
    "apply_precision",
    "finished",
    "load_tasks",
    "monte_carlo_task",
    "real_data_output",
    "register_task",
    "require_path",
    "run_task",
    "write_table",
]


@dataclasses.dataclass
class TaskOutput:
    """What a task hands back: its results table, summary, markdown table and files written."""

    table: pd.DataFrame
    summary: pd.DataFrame
    markdown: str
    files: list[Path]
    skipped: bool


Task = Callable[[Config, Path], TaskOutput]
TASKS: dict[str, Task] = {}
"""The tasks by name (``experiment.task``); the real-data and disturbance tasks register when their
modules (`TASK_MODULES`) are imported, which `run_task` does."""
TASK_MODULES = ("ipin", "ipol", "tyrex", "disturbances")
"""Modules of ``pdrjax.study`` that define tasks besides the Monte Carlo."""


TASK_DATA: dict[str, str] = {}
"""The ``data.kind`` each task that reads a recorded data set needs (``register_task(..., data=)``)."""


def register_task(name: str, *, data: str | None = None) -> Callable[[Task], Task]:
    """Decorator: make a function ``(config, out_dir) -> TaskOutput`` the task ``name``; ``data``: the
    ``data.kind`` it reads (checked by `run_task` before any work)."""

    def register(function: Task) -> Task:
        TASKS[name] = function
        if data is not None:
            TASK_DATA[name] = data
        return function

    return register


def apply_precision(config: Config) -> None:
    """Set JAX's float precision to ``config.study.precision`` (float32 or float64). Call it before any
    JAX computation, as the entry point does; the library never flips the global flag itself."""
    jax.config.update("jax_enable_x64", config.study.precision == "float64")


def _check_precision(config: Config) -> None:
    running = str(jnp.zeros(()).dtype)
    if running != config.study.precision:
        warnings.warn(
            f"study.precision is {config.study.precision} but JAX computes in {running}; call "
            "pdrjax.study.apply_precision(config) before any JAX computation (experiments/run.py does)",
            stacklevel=3,
        )


def load_tasks() -> dict[str, Task]:
    """Import every task module (registering its tasks) and return `TASKS`."""
    for module in TASK_MODULES:
        importlib.import_module(f"pdrjax.study.{module}")
    return TASKS


def run_task(config: Config, out_dir: str | Path, *, progress: bool = True) -> TaskOutput:
    """Run (or, when already finished in ``out_dir``, load) the task ``config.experiment.task``."""
    load_tasks()
    name = config.experiment.task
    if name not in TASKS:
        raise ValueError(f"config: experiment.task must be one of {sorted(TASKS)}, got {name!r}")
    needed = TASK_DATA.get(name)
    if needed is not None and config.data.kind != needed:
        raise ValueError(
            f"config: task {name} reads {needed} data, but data.kind is {config.data.kind!r}; "
            f"compose data={needed} (experiment={name} selects it unless overridden)"
        )
    _check_precision(config)
    return TASKS[name](config, Path(out_dir), progress=progress)


def require_path(config: Config, task: str, hint: str) -> Path:
    """``data.path`` as a Path, or a ValueError that names the override to give (``hint``: what the
    path should be, e.g. ``/path/to/ipin2023_track3``)."""
    if not config.data.path:
        raise ValueError(
            f"data.path is required for task {task}: pass data={config.data.kind} data.path={hint}"
        )
    path = Path(config.data.path)
    if not path.exists():
        raise ValueError(f"data.path {path} does not exist (task {task})")
    return path


def write_table(frame: pd.DataFrame, path: Path) -> Path:
    """A table as CSV, atomically, with its checksum sidecar (`pdrjax.study.files.write_checked`)."""
    return write_checked(path, lambda tmp: frame.to_csv(tmp, index=False), rows=len(frame))


def finished(out_dir: Path, description: dict) -> pd.DataFrame | None:
    """The results table of a finished task with this description in ``out_dir``, or None.

    The first call writes ``study.json`` (hash, description, provenance); a folder that holds another
    configuration's results is refused (`pdrjax.study.montecarlo.prepare_out_dir`). None, with a logged
    warning, when ``results.csv`` or another checksummed file of ``out_dir`` (a side table, ``fit.json``, a
    Monte Carlo chunk) is not whole: the task runs again (a Monte Carlo recomputes only its bad chunks)."""
    prepare_out_dir(out_dir, description)
    results = out_dir / "results.csv"
    if not results.exists() and not check_path(results).exists():
        return None
    damaged = damaged_files(out_dir)
    for path, why in damaged.items():
        log_damage(path, why, "running the task again")
    return None if damaged else pd.read_csv(results)


def _describe_config(config: Config) -> dict:
    """What identifies a real-data task's results: the whole configuration but the figures switch."""
    described = dataclasses.asdict(config)
    described["study"].pop("figures", None)
    return {"config": json.loads(json.dumps(described, default=str)), "hash_of": "config"}


def _output(
    config: Config, out_dir: Path, table: pd.DataFrame, summary: pd.DataFrame, markdown: str, skipped: bool
) -> TaskOutput:
    header = f"# {config.experiment.name}\n\n{config.experiment.description}\n\n"
    markdown = header + markdown
    files = [
        write_table(table, out_dir / "results.csv") if not skipped else out_dir / "results.csv",
        write_table(summary, out_dir / "summary.csv"),
        atomic_write(out_dir / "table.md", lambda tmp: tmp.write_text(markdown)),
    ]
    return TaskOutput(table=table, summary=summary, markdown=markdown, files=files, skipped=skipped)


@register_task("monte_carlo")
def monte_carlo_task(config: Config, out_dir: Path, *, progress: bool = True) -> TaskOutput:
    """The paper's Monte Carlo (and its sweeps): `pdrjax.study.monte_carlo` over ``config.study``'s
    walks, schemes and grid; Table 1 beside the paper's values; figures ``calibration.png`` (paper
    fig. 2), ``trajectories.png`` (fig. 4), ``errors.png`` and, for grids, ``sweep_<parameter>.png``, for
    named points ``points.png``."""
    scenario, params = build(config)
    study = config.study
    settings = flatten_settings(config)
    description = describe(
        scenario,
        params,
        study.schemes,
        study.grid,
        study.num_walks,
        study.seed,
        settings,
        points=study.points,
    )
    sweeps = [p for p, values in (study.grid or {}).items() if len(values) > 1]
    wanted = ["calibration.png", "trajectories.png", "errors.png", *(f"sweep_{p}.png" for p in sweeps)]
    wanted += ["points.png"] if study.points else []
    wanted = wanted if study.figures else []
    drawn = all((out_dir / name).exists() for name in wanted)
    table = finished(out_dir, description)
    skipped = table is not None
    if not skipped or not drawn:
        # The figure walk comes back whole from the Monte Carlo itself; with the results already on
        # disk only its chunk runs again.
        keep = [] if drawn else [study.figure_walk]
        out = monte_carlo(
            scenario,
            params,
            schemes=study.schemes,
            grid=study.grid,
            points=study.points or None,
            num_walks=study.num_walks,
            seed=study.seed,
            chunk_size=study.chunk_size,
            out_dir=out_dir,
            config=settings,
            progress=progress,
            keep_walks=keep,
        )
        table, kept = out if keep else (out, [])
    summary = summarize(table)
    output = _output(config, out_dir, table, summary, table_markdown(summary), skipped)
    if drawn:
        output.files += [out_dir / name for name in wanted]
    else:
        output.files += _figures(kept[0], table, summary, sweeps, [out_dir / name for name in wanted])
    return output


def _figures(walk: KeptWalk, table, summary, sweeps: list[str], paths: list[Path]) -> list[Path]:
    """The task's figures, of walk ``study.figure_walk`` at the first parameter point (named, with where
    its errors lie among the study's walks)."""
    any_result = next(iter(walk.results.values()))
    rows = table[table["point"] == walk.point]
    seed = int(rows["seed"].iloc[0])
    percentiles = {}
    for scheme, result in walk.results.items():
        errors = rows.loc[rows["scheme"] == scheme, "closed_loop_percent"].to_numpy(float)
        percentiles[scheme] = 100.0 * float(np.mean(errors <= float(result.closed_loop_percent)))
    name = f"walk {walk.walk}, seed {seed}"
    drawn = [
        figures.calibration_figure(walk.recording, any_result.fit, title=name),
        figures.trajectories_figure(
            walk.results,
            walk.truth,
            title=f"{name} (of {rows['walk'].nunique()} walks)",
            percentiles=percentiles,
        ),
        figures.error_distribution_figure(table, paper=PAPER_CLOSED_LOOP_PERCENT),
        *(figures.sweep_figure(summary, p) for p in sweeps),
    ]
    if "point_name" in summary:
        drawn.append(figures.points_figure(summary, paper=PAPER_CLOSED_LOOP_PERCENT))
    return [figures.save_figure(fig, path) for fig, path in zip(drawn, paths, strict=True)]


def recorded_columns(config: Config, params: PdrParams | None = None) -> dict[str, object]:
    """What `real_data_output` records beside a real-data task's own columns: the settings, the
    provenance and, given ``params``, every ``pdr.*`` parameter."""
    recorded = {**flatten_settings(config), **provenance()}
    if params is not None:
        recorded.update(flatten(params, "pdr"))
    return recorded


def real_data_output(
    config: Config,
    out_dir: Path,
    compute: Callable[[], pd.DataFrame],
    summarise: Callable[[pd.DataFrame], tuple[pd.DataFrame, str]],
    params: PdrParams | None = None,
) -> TaskOutput:
    """The common frame of a real-data task: load the finished table if the same configuration ran in
    ``out_dir``, else ``compute`` it; then summarise (``(summary, markdown)``) and write the files. The
    table records the task's settings, the provenance and, given ``params`` (what the task ran), every
    ``pdr.*`` parameter by the name a sweep gives it (`pdrjax.params.flatten`), as the Monte Carlo's do."""
    table = finished(out_dir, _describe_config(config))
    skipped = table is not None
    if not skipped:
        table = compute()
        recorded = recorded_columns(config, params)
        # One concat, not a column at a time (pandas warns of a fragmented frame otherwise).
        table = pd.concat([table, pd.DataFrame(recorded, index=table.index)], axis=1)
    summary, markdown = summarise(table)
    return _output(config, out_dir, table, summary, markdown, skipped)
