"""The Tyrex adapter: heading estimators against the Qualisys capture of the Tyrex texting walks.

`pdrjax.evaluate.mocap` scores a heading against any motion capture given as arrays; this module feeds
it a `pdrjax.io.load_tyrex` walk. `align_tyrex` puts the capture on the phone's clock and axes from
Android's calibrated gyroscope (`pdrjax.io.calibrated_gyro`); `evaluate_walk` pairs the walk with the
``calib_mag_*`` folder recorded the same local day (UTC+2, ``record.properties`` StartTime), the closest
in time if several, fits pdrjax's ellipsoid (`pdrjax.magnetics.fit_ellipsoid`) and sphere
(`pdrjax.magnetics.fit_sphere`) on that folder's raw magnetometer, and scores every `Estimator`
(`pdrjax.evaluate.estimators`: by default `REFERENCE_ESTIMATORS`) on the walk.

This module, not `pdrjax.io`, holds the adapter: `pdrjax.io` never imports `pdrjax.evaluate`.
"""

from __future__ import annotations

import datetime
import functools
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pdrjax.evaluate.estimators import REFERENCE_ESTIMATORS, Estimator, WalkContext
from pdrjax.evaluate.mocap import (
    HeadingScore,
    MocapAlignment,
    align_mocap,
    pooled_rows,
    score_detection,
    score_heading,
)
from pdrjax.io import TyrexReference, calibrated_gyro, load_tyrex, load_tyrex_magnetometer, tyrex_start_time
from pdrjax.magnetics import EllipsoidFit, SphereFit, fit_ellipsoid, fit_sphere
from pdrjax.types import Recording

__all__ = [
    "LOCAL_TZ",
    "WalkEvaluation",
    "align_tyrex",
    "calibrate",
    "evaluate_walk",
    "find_calibrations",
    "find_walks",
    "pick_calibration",
    "pooled_table",
]

LOCAL_TZ = datetime.timezone(datetime.timedelta(hours=2))  # Grenoble, summer 2016


@dataclass(frozen=True)
class WalkEvaluation:
    """`evaluate_walk`'s result.

    Attributes:
        rows: one tidy dict per estimator: walk, method, calib and the `HeadingScore.row` columns.
        checks: the walk's side checks (alignments, X angle, gravity tilt, dropped frames, fits).
        scores: the `HeadingScore` per estimator name (its errors, for pooling walks with `pooled_rows`).
    """

    rows: list[dict]
    checks: dict
    scores: dict[str, HeadingScore]


def align_tyrex(
    recording: Recording, reference: TyrexReference, *, warmup_s: float = 5.0, sync: str = "file"
) -> MocapAlignment:
    """`align_mocap` for a `pdrjax.io.load_tyrex` walk: the gyroscope is ``recording.gyr`` minus Android's
    drift estimate (the benchmark's gyroscope-calibrated stream), the span is where the recording and the
    rotation vector (when present) both have data.

    Args:
        recording: the walk's `pdrjax.types.Recording` (uniform clock).
        reference: its `pdrjax.io.TyrexReference`, with ``mocap``.
        warmup_s, sync: as in `align_mocap`.
    """
    mocap = reference.mocap
    if mocap is None:
        raise ValueError(
            f"align_tyrex: {reference.name} has no motion capture (qualisys/{reference.name}.mat)"
        )
    t = np.asarray(recording.t, float)
    span = [float(t[0]), float(t[-1])]
    if reference.rotation_vector is not None:
        span = [
            max(span[0], float(reference.rotation_vector.t_s[0])),
            min(span[1], float(reference.rotation_vector.t_s[-1])),
        ]
    return align_mocap(
        t,
        calibrated_gyro(recording, reference),
        mocap.t_s,
        mocap.rotation,
        mocap.tracked,
        time_alignment_s=mocap.time_alignment_s,
        span_s=(span[0], span[1]),
        acc=np.asarray(recording.acc, float),
        warmup_s=warmup_s,
        sync=sync,
    )


def find_walks(directory: Path) -> list[Path]:
    """The texting walks under ``directory/android`` that have ``directory/qualisys/<walk>.mat``."""
    walks = [
        d
        for d in sorted((directory / "android").glob("*Texting*"))
        if d.is_dir() and (directory / "qualisys" / f"{d.name}.mat").exists()
    ]
    if not walks:
        raise FileNotFoundError(
            f"no texting walk with a capture under {directory} (android/*Texting*, qualisys/*.mat)"
        )
    return walks


def find_calibrations(directories: list[Path]) -> list[Path]:
    """The ``calib_mag_*`` folders in the directories or their ``android/`` sub-folders."""
    return sorted(
        {
            d
            for root in directories
            for d in [*root.glob("calib_mag_*"), *root.glob("android/calib_mag_*")]
            if d.is_dir()
        }
    )


def pick_calibration(
    start_unix_s: float, calib_dirs: list[Path], *, allow_other_day: bool = False
) -> tuple[Path, str]:
    """The calibration folder recorded the same local day (UTC+2) as a walk starting at
    ``start_unix_s``, the closest in time if several: ``(folder, note)``.

    The hard-iron offset of the benchmark's phone moves by ~20 µT between days, so a walk without a
    same-day calibration is an error unless ``allow_other_day``: then the closest folder in time is
    taken and ``note`` says so (it is empty for a same-day pairing).
    """
    if not calib_dirs:
        raise ValueError("pick_calibration: no calib_mag_* folder given")
    starts = {d: tyrex_start_time(d) for d in calib_dirs}
    day = datetime.datetime.fromtimestamp(start_unix_s, LOCAL_TZ).date()
    same_day = [d for d in calib_dirs if datetime.datetime.fromtimestamp(starts[d], LOCAL_TZ).date() == day]
    if not same_day and not allow_other_day:
        days = sorted(
            {datetime.datetime.fromtimestamp(t, LOCAL_TZ).date().isoformat() for t in starts.values()}
        )
        raise ValueError(
            f"pick_calibration: no calib_mag_* folder was recorded on {day.isoformat()} (the walk's day; the "
            f"folders given are from {', '.join(days)}). Add that day's calibration folder (the task reads "
            "data.path and data.calibration_path), or pass allow_other_day=True to take the closest in time"
        )
    pool = same_day or list(calib_dirs)
    best = min(pool, key=lambda d: abs(starts[d] - start_unix_s))
    return best, "" if same_day else "no same-day calibration: closest in time"


@functools.cache
def calibrate(calib_dir: Path) -> tuple[np.ndarray, EllipsoidFit, SphereFit]:
    """Raw magnetometer of a calibration folder and pdrjax's ellipsoid and sphere fits on it."""
    _, mag, _ = load_tyrex_magnetometer(calib_dir)
    return mag, fit_ellipsoid(mag), fit_sphere(mag)


# ------------------------------------------------------------------------------------------ evaluation


def evaluate_walk(
    walk_dir: str | Path,
    calib_dirs: list[Path],
    estimators: Sequence[Estimator] = REFERENCE_ESTIMATORS,
    warmup_s: float = 5.0,
    sync: str = "file",
    allow_other_day: bool = False,
) -> WalkEvaluation:
    """Score every estimator on one walk against its capture.

    Args:
        walk_dir: the walk's ``android/<walk>/`` folder (its capture is found by `pdrjax.io.load_tyrex`).
        calib_dirs: candidate ``calib_mag_*`` folders; the walk's is picked by `pick_calibration`.
        estimators: `Estimator` objects with distinct names, each returning an `Estimate` with a ``quat``
            (body to any z-up world); more than the references: ``[*REFERENCE_ESTIMATORS, mine]``.
        warmup_s, sync: see `pdrjax.evaluate.align_mocap`.
        allow_other_day: see `pick_calibration` (default: a walk without a same-day calibration raises).

    Returns:
        A `WalkEvaluation` (tidy rows, side checks, scores). The rows of an estimator that decides per
        sample whether to use the field (`Estimate.disturbed`: pdrjax's) also score those decisions
        against the capture (`pdrjax.evaluate.score_detection`, a field off by > 5° counts as
        disturbed): ``mag_tested``, ``mag_truth_frac``, ``mag_detected_frac`` (the fraction not used),
        ``mag_precision``, ``mag_recall``.
    """
    names = [estimator.name for estimator in estimators]
    if len(set(names)) != len(names):
        raise ValueError(f"evaluate_walk: estimator names must be distinct, got {names}")
    recording, reference = load_tyrex(walk_dir, mocap=True, calibration=[], still=[], walk=[])
    alignment = align_tyrex(recording, reference, warmup_s=warmup_s, sync=sync)
    calib_dir, note = pick_calibration(
        reference.start_time_unix_s, list(calib_dirs), allow_other_day=allow_other_day
    )
    calib_mag, ellipsoid, sphere = calibrate(Path(calib_dir))
    context = WalkContext(calib_dir.name, calib_mag, ellipsoid, sphere, alignment)
    rows, scores = [], {}
    for estimator in estimators:
        name, estimate = estimator.name, estimator(recording, reference, context)
        if estimate.quat is None:
            raise ValueError(f"evaluate_walk: {name} gives no attitude to score the +y axis of")
        scores[name] = score_heading(alignment, estimate.t_s, estimate.quat)
        row = {"walk": reference.name, "method": name, "calib": calib_dir.name, **scores[name].row()}
        if estimate.disturbed is not None:
            detection = score_detection(alignment, estimate.t_s, estimate.field_uT, estimate.disturbed)
            row.update({f"mag_{key}": value for key, value in detection.row().items()})
        rows.append(row)
    checks = {
        "walk": reference.name,
        "calib": calib_dir.name + (f" ({note})" if note else ""),
        "date": datetime.datetime.fromtimestamp(reference.start_time_unix_s, LOCAL_TZ).date().isoformat(),
        **alignment.checks(),
        "sphere_center_uT": np.round(np.asarray(sphere.center_uT), 2).tolist(),
        "sphere_radius_uT": round(float(sphere.radius_uT), 2),
        "ellipsoid_b_uT": np.round(np.asarray(ellipsoid.b), 2).tolist(),
        "ellipsoid_field_uT": round(float(ellipsoid.field), 2),
        "android_bias_uT": np.round(reference.android_bias_uT[0], 2).tolist(),
    }
    return WalkEvaluation(rows, checks, scores)


def pooled_table(evaluations: list[WalkEvaluation]) -> list[dict]:
    """Rows pooling the scored frames of all walks (and of the NoDist / Dist walks when both occur)."""
    groups = {"all": evaluations}
    for tag in ("NoDist", "Dist"):
        chosen = [e for e in evaluations if f"_{tag}_" in e.checks["walk"]]
        if 0 < len(chosen) < len(evaluations):
            groups[tag] = chosen
    rows = []
    for group, members in groups.items():
        for method in members[0].scores:
            rows.append(
                {
                    "walk": f"pooled {group}",
                    "method": method,
                    **pooled_rows([e.scores[method] for e in members]),
                }
            )
    return rows
