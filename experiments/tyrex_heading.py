"""Heading of the phone's +y axis against Qualisys motion capture on the Tyrex texting walks.

usage:
    python experiments/tyrex_heading.py DIR [--calib CALIB_DIR ...] [--sync file|gyro] [--warmup 5]
        [--out CSV] [--json OUT]

``DIR`` holds the benchmark's ``android/<walk>/`` folders and ``qualisys/<walk>.mat``; every texting walk
with a capture is scored. Each walk is paired with the ``calib_mag_*`` folder (under ``DIR/android`` and
any ``--calib`` directory) recorded the same local day (UTC+2, ``record.properties`` StartTime), the
closest in time if several; pdrjax's ellipsoid (`pdrjax.magnetics.fit_ellipsoid`) and sphere
(`pdrjax.magnetics.fit_sphere`) are fitted on that folder's raw magnetometer.

The reference estimators (`REFERENCE_ESTIMATORS`):

- ``rv``: Android's rotation vector (``rotation-vector.txt``, ENU);
- ``fus_ell``: x-io's Fusion AHRS (``imufusion.Ahrs``, default settings but the sample rate: NWU, gain
  0.5, no rejection), raw magnetometer corrected by the ellipsoid;
- ``fus_rej``: Fusion with the rejection settings of x-io's advanced example (gyroscope range 2000 °/s,
  acceleration and magnetic rejection 10°, rejection timeout 5 s), raw magnetometer minus the sphere's
  centre;
- ``gyro``: gyroscope-only integration from the capture's attitude at the first scored frame.

Fusion runs on the walk's uniform 199 Hz `Recording` (gyroscope minus Android's drift estimate, i.e. the
benchmark's gyroscope-calibrated stream, in °/s; accelerometer in g; magnetometer in µT, linearly
interpolated onto the clock), with ``set_sample_period(1/199)`` before each update. On the two
development walks this moves the RMSE by at most 0.15° from Fusion fed the raw files' streams (198.6 Hz
gyroscope-calibrated.txt, accelerometer interpolated onto it, magnetometer sample-and-hold); pdrjax's
ellipsoid and sphere fits against purely algebraic ones move it by ≤ 0.02°. Alignment, scored
frames and errors: `pdrjax.study.mocap_heading`. Columns (degrees): ``offset`` the constant removed
(clockwise heading, so the opposite sign of a counter-clockwise yaw offset), ``rmse``/``max`` after it,
``rmse_start``/``max_start`` with the offset of the first scored second only, ``rmse_1s``/``max_1s`` the
error of 1-s heading increments.

pdrjax's own rows (`PDRJAX_ESTIMATORS`, on the same samples): ``pdrjax_robust`` =
`pdrjax.pdr.robust_heading` with its defaults (disturbance detection, residual-bias UKF held while
disturbed, heading filter with the gyro's heading-rate bias), the same ellipsoid, Android's calibrated
gyroscope; ``pdrjax_no_detection`` = the same heading filter updated by every sample (no detector, no
gate, no residual-bias filter), i.e. what the detection buys.

More estimators can be scored beside the references with `evaluate_walk`:
``evaluate_walk(walk, calibs, {**REFERENCE_ESTIMATORS, "mine": fn})``, where
``fn(recording, reference, context) -> (t (N,), quat (N, 4))`` returns body-to-world quaternions (scalar
first, any z-up world) on the phone clock; ``context`` is a `WalkContext` (the paired calibration folder's
raw magnetometer and both fits). imufusion is needed for the Fusion rows only (``pip install
pdrjax[eval]``).
"""

from __future__ import annotations

import argparse
import datetime
import functools
import json
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import equinox as eqx
import jax
import numpy as np
import pandas as pd

from pdrjax.io import TyrexReference, calibrated_gyro, load_tyrex, load_tyrex_magnetometer, tyrex_start_time
from pdrjax.magnetics import EllipsoidFit, SphereFit, fit_ellipsoid, fit_sphere
from pdrjax.pdr import robust_heading
from pdrjax.pdr.robust_heading import NO_DETECTION
from pdrjax.study.mocap_heading import (
    HeadingScore,
    MocapAlignment,
    align_tyrex,
    gyro_only_attitude,
    pooled_rows,
    score_heading,
)
from pdrjax.types import Recording

ROOT = Path(__file__).resolve().parent.parent
G0 = 9.80665
LOCAL_TZ = datetime.timezone(datetime.timedelta(hours=2))  # Grenoble, summer 2016
# x-io's Examples/Python/advanced_example.py (rejection_timeout in seconds, as AhrsSettings takes it).
REJECTION_SETTINGS = {
    "gyroscope_range": 2000.0,
    "acceleration_rejection": 10.0,
    "magnetic_rejection": 10.0,
    "rejection_timeout": 5.0,
}
COLUMNS = [
    "n",
    "offset_deg",
    "rmse_deg",
    "max_deg",
    "rmse_start_deg",
    "max_start_deg",
    "rmse_1s_deg",
    "max_1s_deg",
]


@dataclass(frozen=True)
class WalkContext:
    """What an estimator gets besides the walk's `Recording` and `TyrexReference`.

    Attributes:
        calib_name: the paired ``calib_mag_*`` folder.
        calib_mag_uT: ``(K, 3)`` its raw magnetometer readings, µT (phone axes).
        ellipsoid: pdrjax's ellipsoid fit on them (``.correct(mag)``: hard and soft iron).
        sphere: pdrjax's sphere fit on them (``.correct(mag)``: hard iron only).
        alignment: the capture on the phone's clock and axes. Truth: only a reference that starts from
            it (the gyroscope-only row) may read it; an estimator under test must not.
    """

    calib_name: str
    calib_mag_uT: np.ndarray
    ellipsoid: EllipsoidFit
    sphere: SphereFit
    alignment: MocapAlignment


Estimator = Callable[[Recording, TyrexReference, WalkContext], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class WalkEvaluation:
    """`evaluate_walk`'s result.

    Attributes:
        rows: one tidy dict per estimator: walk, method, calib and the `HeadingScore.row` columns.
        checks: the walk's side checks (alignments, X angle, gravity tilt, dropped frames, fits).
        scores: the `HeadingScore` per estimator (its errors, for pooling walks with `pooled_rows`).
    """

    rows: list[dict]
    checks: dict
    scores: dict[str, HeadingScore]


# ------------------------------------------------------------------------------------------ estimators


def _imufusion():
    try:
        import imufusion
    except ImportError:
        raise ImportError(
            "the Fusion reference rows need imufusion, an evaluation dependency of pdrjax: "
            "pip install 'pdrjax[eval]' (or pip install imufusion)"
        ) from None
    return imufusion


def run_fusion(
    t_s: np.ndarray, gyro_rad_s: np.ndarray, acc_mps2: np.ndarray, mag_uT: np.ndarray, **settings
) -> tuple[np.ndarray, np.ndarray]:
    """x-io's Fusion AHRS over uniform streams; ``settings`` go to ``imufusion.AhrsSettings``.

    Args:
        t_s: ``(T,)`` uniform times, s.
        gyro_rad_s: ``(T, 3)`` bias-corrected rates, rad/s (passed in °/s).
        acc_mps2: ``(T, 3)`` specific force, m/s² (passed in g).
        mag_uT: ``(T, 3)`` calibrated field, µT.

    Returns:
        ``(t (T,), quat (T, 4))``: sensor-to-earth quaternions, scalar first, in Fusion's world (NWU
        unless ``settings`` choose another convention).
    """
    imufusion = _imufusion()
    t_s = np.asarray(t_s, float)
    dt = float(np.median(np.diff(t_s)))
    gyro_dps = np.degrees(np.asarray(gyro_rad_s, float))
    acc_g = np.asarray(acc_mps2, float) / G0
    mag_uT = np.asarray(mag_uT, float)
    ahrs = imufusion.Ahrs()
    ahrs.set_settings(imufusion.AhrsSettings(sample_rate=1.0 / dt, **settings))
    quat = np.empty((t_s.size, 4))
    for k in range(t_s.size):
        ahrs.set_sample_period(dt)
        ahrs.update(gyro_dps[k], acc_g[k], mag_uT[k])
        quat[k] = ahrs.get_quaternion()  # w x y z
    return t_s, quat


def _fusion_on(recording: Recording, reference: TyrexReference, mag_uT, **settings):
    return run_fusion(
        np.asarray(recording.t),
        calibrated_gyro(recording, reference),
        np.asarray(recording.acc),
        np.asarray(mag_uT),
        **settings,
    )


def rotation_vector(recording: Recording, reference: TyrexReference, context: WalkContext):
    """Android's rotation vector (body to ENU)."""
    if reference.rotation_vector is None:
        raise ValueError(f"{reference.name}: no rotation-vector.txt")
    return reference.rotation_vector.t_s, reference.rotation_vector.quat


def fusion_ellipsoid(recording: Recording, reference: TyrexReference, context: WalkContext):
    """Fusion, default settings, raw magnetometer corrected by the calibration folder's ellipsoid."""
    return _fusion_on(recording, reference, context.ellipsoid.correct(recording.mag))


def fusion_rejection(recording: Recording, reference: TyrexReference, context: WalkContext):
    """Fusion with the advanced example's rejection settings, raw magnetometer minus the sphere's centre."""
    return _fusion_on(recording, reference, context.sphere.correct(recording.mag), **REJECTION_SETTINGS)


def gyro_only(recording: Recording, reference: TyrexReference, context: WalkContext):
    """Gyroscope-only, from the capture's attitude at the first scored frame (body to capture world)."""
    return gyro_only_attitude(
        context.alignment, np.asarray(recording.t), calibrated_gyro(recording, reference)
    )


REFERENCE_ESTIMATORS: dict[str, Estimator] = {
    "rv": rotation_vector,
    "fus_ell": fusion_ellipsoid,
    "fus_rej": fusion_rejection,
    "gyro": gyro_only,
}


def _phone_recording(recording: Recording, reference: TyrexReference) -> Recording:
    """The walk with Android's calibrated gyroscope (the benchmark's gyroscope-calibrated stream)."""
    gyr = jax.numpy.asarray(calibrated_gyro(recording, reference), recording.gyr.dtype)
    return eqx.tree_at(lambda r: r.gyr, recording, gyr)


def pdrjax_robust(recording: Recording, reference: TyrexReference, context: WalkContext, **options):
    """pdrjax's disturbance-aware heading (`pdrjax.pdr.robust_heading`, defaults) on the whole walk, the
    calibration folder's ellipsoid, Android's calibrated gyroscope trusted as delivered."""
    out = robust_heading(
        _phone_recording(recording, reference),
        context.ellipsoid,
        mask=np.asarray(recording.valid),
        gyro_bias="none",
        **options,
    )
    return np.asarray(recording.t), np.asarray(out.attitude)


PDRJAX_ESTIMATORS: dict[str, Estimator] = {
    "pdrjax_robust": pdrjax_robust,
    "pdrjax_no_detection": functools.partial(pdrjax_robust, **NO_DETECTION),
}


# ------------------------------------------------------------------------------------------ data


def find_walks(directory: Path) -> list[Path]:
    """The texting walks under ``directory/android`` that have ``directory/qualisys/<walk>.mat``."""
    walks = [
        d
        for d in sorted((directory / "android").glob("*Texting*"))
        if d.is_dir() and (directory / "qualisys" / f"{d.name}.mat").exists()
    ]
    if not walks:
        raise SystemExit(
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


def pick_calibration(start_unix_s: float, calib_dirs: list[Path]) -> tuple[Path, str]:
    """The calibration folder of the same local day (UTC+2), the closest in time; else the closest."""
    if not calib_dirs:
        raise ValueError("pick_calibration: no calib_mag_* folder given")
    starts = {d: tyrex_start_time(d) for d in calib_dirs}
    day = datetime.datetime.fromtimestamp(start_unix_s, LOCAL_TZ).date()
    same_day = [d for d in calib_dirs if datetime.datetime.fromtimestamp(starts[d], LOCAL_TZ).date() == day]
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
    estimators: dict[str, Estimator] = REFERENCE_ESTIMATORS,
    warmup_s: float = 5.0,
    sync: str = "file",
) -> WalkEvaluation:
    """Score every estimator on one walk against its capture.

    Args:
        walk_dir: the walk's ``android/<walk>/`` folder (its capture is found by `pdrjax.io.load_tyrex`).
        calib_dirs: candidate ``calib_mag_*`` folders; the walk's is picked by `pick_calibration`.
        estimators: name -> ``fn(recording, reference, context) -> (t (N,), quat (N, 4))``, quaternions
            body to any z-up world, scalar first, times on the phone clock.
        warmup_s, sync: see `pdrjax.study.mocap_heading.align_mocap`.

    Returns:
        A `WalkEvaluation` (tidy rows, side checks, scores).
    """
    recording, reference = load_tyrex(walk_dir, mocap=True, calibration=[], still=[], walk=[])
    alignment = align_tyrex(recording, reference, warmup_s=warmup_s, sync=sync)
    calib_dir, note = pick_calibration(reference.start_time_unix_s, list(calib_dirs))
    calib_mag, ellipsoid, sphere = calibrate(Path(calib_dir))
    context = WalkContext(calib_dir.name, calib_mag, ellipsoid, sphere, alignment)
    rows, scores = [], {}
    for name, estimator in estimators.items():
        t, attitude = estimator(recording, reference, context)
        scores[name] = score_heading(alignment, t, attitude)
        rows.append({"walk": reference.name, "method": name, "calib": calib_dir.name, **scores[name].row()})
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


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("dir", type=Path, help="folder with android/<walk>/ and qualisys/<walk>.mat")
    parser.add_argument("--calib", type=Path, nargs="*", default=[], help="more folders with calib_mag_*")
    parser.add_argument("--sync", choices=("file", "gyro"), default="file", help="time alignment scored")
    parser.add_argument("--warmup", type=float, default=5.0, help="seconds after the first sample not scored")
    parser.add_argument("--out", type=Path, default=ROOT / "outputs" / "tyrex_heading" / "heading.csv")
    parser.add_argument("--json", type=Path, default=None, help="optional JSON of rows and side checks")
    args = parser.parse_args(argv)

    jax.config.update("jax_enable_x64", True)
    calibs = find_calibrations([args.dir, *args.calib])
    evaluations = []
    for walk in find_walks(args.dir):
        estimators = {**REFERENCE_ESTIMATORS, **PDRJAX_ESTIMATORS}
        evaluations.append(evaluate_walk(walk, calibs, estimators, warmup_s=args.warmup, sync=args.sync))
        print(f"  {walk.name}: done", file=sys.stderr)
    frame = pd.DataFrame([row for e in evaluations for row in e.rows])
    pooled = pd.DataFrame(pooled_table(evaluations))
    checks = pd.DataFrame([e.checks for e in evaluations])
    print(f"heading of the phone +y axis vs Qualisys, sync={args.sync}, warm-up {args.warmup} s (degrees)")
    with pd.option_context("display.width", 200, "display.max_columns", 30):
        print(frame.round(2).to_string(index=False))
        print()
        print(pooled.round(2).to_string(index=False))
        print()
        columns = [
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
        print(checks[columns].round(3).to_string(index=False))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    pd.concat([frame, pooled], ignore_index=True).to_csv(args.out, index=False)
    print(f"saved {args.out}")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        report = {
            "sync": args.sync,
            "warmup_s": args.warmup,
            "rows": frame.to_dict("records"),
            "pooled": pooled.to_dict("records"),
            "checks": [e.checks for e in evaluations],
        }
        args.json.write_text(json.dumps(report, indent=1, default=float))
        print(f"saved {args.json}")


if __name__ == "__main__":
    main()
