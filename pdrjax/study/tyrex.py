"""Task ``tyrex_heading``: heading of the phone's +y axis against Qualisys motion capture on the Tyrex
texting walks (`pdrjax.evaluate.evaluate_walk`).

``data.path`` holds the benchmark's ``android/<walk>/`` folders and ``qualisys/<walk>.mat``; every texting
walk with a capture is scored. Each walk is paired with the ``calib_mag_*`` folder (under ``data.path``,
its ``android/`` and the optional ``data.calibration_path``) recorded the same local day (UTC+2,
``record.properties`` StartTime), the closest in time if several (`pdrjax.evaluate.pick_calibration`); a
walk without a same-day folder is an error, and the folder each walk used is printed. pdrjax's ellipsoid
and sphere are fitted on that folder's raw magnetometer. ``study.sync`` (``file`` or ``gyro``) picks the
capture time alignment scored, ``study.warmup_s`` the seconds not scored after the first sample.

Estimators: the references (`pdrjax.evaluate.REFERENCE_ESTIMATORS`: Android's rotation vector ``rv``,
x-io's Fusion AHRS ``fus_ell`` and ``fus_rej``, gyroscope-only ``gyro``) and pdrjax's
(`pdrjax.evaluate.PDRJAX_ESTIMATORS`: ``pdrjax_robust``, ``pdrjax_no_detection`` and their offline
smoothed forms ``pdrjax_rts``, ``pdrjax_rts_no_detection``), each with its own
settings (see `pdrjax.evaluate.estimators`); pdrjax's take the ``pdr`` preset's `Alignment` and
residual-bias filter (the experiment selects ``pdr=phone``: on walks without a still phase its gyro bias
is zero; its UKF noise levels are quoted at 50 Hz and scaled to the walks' 199 Hz). The Fusion rows
need ``imufusion`` (``pip install 'pdrjax[eval]'``).

Table: one row per walk × estimator (walk, method, calib, n and the `pdrjax.evaluate.HeadingScore`
columns in degrees: ``offset``, ``rmse``/``max`` after it, ``*_start`` with the offset of the first
scored second, ``*_1s`` the error of 1-s increments; pdrjax's rows add ``mag_*``, their per-sample use
of the field scored against the capture, `pdrjax.evaluate.score_detection`), then the pooled rows
(``walk`` = ``pooled all``, and ``pooled NoDist`` / ``pooled Dist`` when both kinds occur;
`pdrjax.evaluate.pooled_table`). The
walks' side checks (time alignments, capture-to-phone axes, gravity tilt, dropped frames, fits) are
written to ``checks.csv``. Run in float64 (``study.precision: float64`` in the experiment).
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import pandas as pd

from pdrjax.evaluate import (
    PDRJAX_ESTIMATORS,
    REFERENCE_ESTIMATORS,
    PdrjaxRobust,
    evaluate_walk,
    pooled_table,
)
from pdrjax.evaluate.tyrex import find_calibrations, find_walks
from pdrjax.magnetics import ResidualBiasFilter
from pdrjax.pdr import Alignment, Robust
from pdrjax.study.config import Config, build_params
from pdrjax.study.summary import frame_markdown
from pdrjax.study.tasks import (
    TaskOutput,
    real_data_output,
    recorded_columns,
    register_task,
    require_path,
    write_table,
)

__all__ = ["CHECK_COLUMNS", "evaluate_tyrex", "tyrex_heading_task"]

CHECK_COLUMNS = [
    "walk",
    "calib",
    "time_alignment_file_s",
    "time_alignment_gyro_s",
    "lag_ms",
    "body_to_phone_deg",
    "gravity_tilt_deg",
    "untracked_frames",
    "glitch_frames",
    "dropped_frames",
    "max_departure_deg",
]
"""The side checks the markdown shows (``checks.csv`` holds them all)."""
TYREX_HINT = (
    "/path/to/tyrex_attitude (the folder with android/<walk>/ and qualisys/<walk>.mat; the repository "
    "vendors a 15 s excerpt in data/tyrex_walk_excerpt, with data.calibration_path=data/tyrex_calib_mag)"
)


def evaluate_tyrex(
    directory: Path,
    calibration_dirs: list[Path],
    *,
    sync: str = "file",
    warmup_s: float = 5.0,
    alignment: Alignment | None = None,
    bias_filter: ResidualBiasFilter | None = None,
    fusion: Robust | None = None,
    lag_s: float | None = None,
    progress: bool = True,
) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """Every texting walk of ``directory`` scored: ``(per-walk rows, pooled rows, side checks)``; pdrjax's
    estimators with ``alignment``, ``bias_filter`` and ``fusion``'s detector and filter (`PdrjaxRobust`'s
    defaults when None); with ``lag_s`` two more rows, ``pdrjax_lag`` and ``pdrjax_lag_no_detection``:
    the RTS rows' smoothers over only the ``lag_s`` seconds after each sample (fixed-lag)."""
    try:
        walks = find_walks(directory)
    except FileNotFoundError as error:
        raise ValueError(str(error)) from None
    calibs = find_calibrations([directory, *calibration_dirs])
    if not calibs:
        raise ValueError(
            f"no calib_mag_* folder under {directory} or data.calibration_path {calibration_dirs or None}"
        )
    own = list(PDRJAX_ESTIMATORS)
    if lag_s is not None:
        own += [
            PdrjaxRobust("pdrjax_lag", rts=True, lag_s=lag_s),
            PdrjaxRobust("pdrjax_lag_no_detection", detection=False, rts=True, lag_s=lag_s),
        ]
    estimators = [
        *REFERENCE_ESTIMATORS,
        *(
            dataclasses.replace(estimator, alignment=alignment, bias_filter=bias_filter, fusion=fusion)
            for estimator in own
        ),
    ]
    evaluations = []
    for walk in walks:
        evaluation = evaluate_walk(walk, calibs, estimators, warmup_s=warmup_s, sync=sync)
        evaluations.append(evaluation)
        if progress:
            checks = evaluation.checks
            print(f"  {walk.name} ({checks['date']}): calibration {checks['calib']}", file=sys.stderr)
    rows = pd.DataFrame([row for e in evaluations for row in e.rows])
    pooled = pd.DataFrame(pooled_table(evaluations))
    checks = pd.DataFrame([e.checks for e in evaluations])
    return rows, pooled, checks


@register_task("tyrex_heading", data="tyrex")
def tyrex_heading_task(config: Config, out_dir: Path, *, progress: bool = True) -> TaskOutput:
    """Heading vs Qualisys on the Tyrex texting walks (module docstring)."""
    directory = require_path(config, "tyrex_heading", TYREX_HINT)
    extra = [Path(config.data.calibration_path)] if config.data.calibration_path else []
    if extra and not extra[0].is_dir():
        raise ValueError(
            f"data.calibration_path {extra[0]} is not a folder (task tyrex_heading: the folder that holds "
            "the calib_mag_* days, when they are not under data.path)"
        )
    study = config.study

    params = build_params(config.pdr)

    def compute() -> pd.DataFrame:
        rows, pooled, checks = evaluate_tyrex(
            directory,
            extra,
            sync=study.sync,
            warmup_s=study.warmup_s,
            alignment=params.alignment,
            bias_filter=params.bias_filter,
            fusion=Robust.of(params.fusion),
            lag_s=study.rts_lag_s,
            progress=progress,
        )
        write_table(checks, out_dir / "checks.csv")
        return pd.concat([rows, pooled], ignore_index=True)

    def summarise(table: pd.DataFrame):
        recorded = recorded_columns(config, params)
        scores = table[[c for c in table.columns if c not in recorded]]
        is_pooled = scores.walk.astype(str).str.startswith("pooled ")
        pooled = scores[is_pooled].dropna(axis=1, how="all").reset_index(drop=True)
        per_walk = scores[~is_pooled]
        checks = pd.read_csv(out_dir / "checks.csv")
        markdown = (
            f"heading of the phone +y axis vs Qualisys, sync={study.sync}, warm-up {study.warmup_s} s "
            "(degrees)\n\npooled:\n\n"
            + frame_markdown(pooled, 2)
            + "\nper walk:\n\n"
            + frame_markdown(per_walk, 2)
            + f"\nside checks (all of them in {out_dir / 'checks.csv'}):\n\n"
            + frame_markdown(checks[CHECK_COLUMNS], 3)
        )
        return pooled, markdown

    return real_data_output(config, out_dir, compute, summarise, params=params)
