"""Loader for BROAD, the Berlin Robust Orientation Estimation Assessment Dataset (Laidig et al., 2021).

Each trial is one MATLAB v5 file (dlaidig/broad, ``data_mat/<trial>.mat``) holding, at one uniform rate:

- ``imu_gyr`` (N, 3) rad/s, ``imu_acc`` (N, 3) m/s², ``imu_mag`` (N, 3) µT: a myon aktos-t IMU, already
  calibrated by the dataset's authors (the field magnitude varies by ~1 µT std while the IMU is turned
  through all orientations);
- ``opt_quat`` (N, 4) and ``opt_pos`` (N, 3) m: the OptiTrack reference, synchronised and aligned to the
  IMU, NaN where the tracking was lost;
- ``movement`` (N,) the samples of the movement phase (the ones the benchmark scores);
- ``sampling_rate`` (285.714 Hz) and ``info`` (a description).

**Clock.** There are no timestamps: sample i is at ``t = i / sampling_rate``. By default the recording
keeps that clock exactly (``fs = sampling_rate``, no resampling); another ``fs`` resamples linearly.

**Frames.** The body frame is the IMU's own (z up when it rests on the table), not rotated into
pdrjax's RFU frame: a hand-moved IMU has no forward direction. ``opt_quat`` is scalar first
``[w, x, y, z]`` and maps IMU vectors into ENU, pdrjax's own convention: checked on
``01_undisturbed_slow_rotation_A`` and ``21_undisturbed_fast_combined``, the body rate
``vee(Rᵀ dR/dt)`` of ``R = quat_to_matrix(opt_quat)`` matches the gyroscope per axis (correlations
0.994/0.997/0.997 and 0.998/0.998/0.999; read scalar last, or as ``Rᵀ``, no axis exceeds 0.57), and
``Rᵀ [0, 0, 1]`` lies within 2° of the specific force (median over the slow trial). Seen from ENU the
magnetometer reads (−0.7, 14.6, −40.6) µT: east ≈ 0, so the reference's north is magnetic north.

**Phases.** The trials are hand-moved rotations and translations, not walks. By default:
``still`` is the rest before the first ``movement`` sample (the IMU lies on the table, ~0.01 rad/s),
``walk`` is the ``movement`` mask (the scored motion: "walk" means the part to track), and
``calibration`` is detected by rotation energy (`pdrjax.io.streams.detect_phases`: more than 1 rad/s
for 2 s), so it overlaps the movement on fast trials. Any of them can be given as a mask or
``(start, end)`` spans in seconds; ``calibration=walk`` fits the magnetometer on the whole movement.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pdrjax.io._matfile import load_mat
from pdrjax.io.streams import Span, build_recording, runs
from pdrjax.types import Recording

__all__ = ["BroadReference", "load_broad"]

_FIELDS = {
    "imu_acc": 3,
    "imu_gyr": 3,
    "imu_mag": 3,
    "opt_quat": 4,
    "opt_pos": 3,
    "movement": 1,
}


@dataclass(frozen=True)
class BroadReference:
    """The optical reference of one BROAD trial, on the file's samples (``t = i / sampling_rate``).

    With the default ``fs`` these are the recording's own samples.

    Attributes:
        trial: the file's stem (e.g. ``01_undisturbed_slow_rotation_A``).
        info: the file's description.
        sampling_rate_hz: the file's rate.
        t_s: ``(N,)`` sample times, s.
        quat: ``(N, 4)`` IMU-to-ENU quaternion, scalar first; NaN where the tracking was lost.
        position_m: ``(N, 3)`` position in the optical frame (ENU), m; NaN where lost.
        tracked: ``(N,)`` True where ``quat`` is finite.
        movement: ``(N,)`` True in the movement phase (the samples BROAD scores).
    """

    trial: str
    info: str
    sampling_rate_hz: float
    t_s: np.ndarray
    quat: np.ndarray
    position_m: np.ndarray
    tracked: np.ndarray
    movement: np.ndarray


def load_broad(
    path: str | Path,
    *,
    fs: float | None = None,
    max_gap_s: float = 0.25,
    calibration: Span | None = None,
    still: Span | None = None,
    walk: Span | None = None,
    phase_options: dict | None = None,
) -> tuple[Recording, BroadReference]:
    """Load one BROAD trial (``.mat``). Needs scipy (``pip install pdrjax[io]``).

    Args:
        path: the trial's ``.mat`` file.
        fs: the output rate, Hz; default the file's ``sampling_rate`` (no resampling).
        max_gap_s: the longest run of non-finite IMU readings accepted (isolated ones are interpolated).
        calibration, still, walk: the phases as masks or ``(start, end)`` spans in seconds; default
            still = the rest before the movement, walk = the ``movement`` samples, calibration
            detected (`pdrjax.io.streams.detect_phases`, tuned by ``phase_options``).

    Returns:
        ``(Recording, BroadReference)``.

    Raises:
        FileNotFoundError: no such file.
        ValueError: not a readable MAT file, a missing, empty or misshapen field, a bad sampling rate, a
            run of non-finite IMU readings, or a trial shorter than `pdrjax.io.streams.MIN_DURATION_S`.
        ImportError: scipy is not installed.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"load_broad: {path} does not exist")
    source = f"load_broad: {path.name}"
    variables = load_mat(path, source)
    missing = [name for name in (*_FIELDS, "sampling_rate") if name not in variables]
    if missing:
        raise ValueError(
            f"{source}: no {', '.join(missing)}; a BROAD trial holds imu_acc, imu_gyr, imu_mag, opt_quat, "
            f"opt_pos, movement and sampling_rate (the file has {sorted(variables)})"
        )
    try:
        rate = float(np.asarray(variables["sampling_rate"], float).ravel()[0])
    except (TypeError, ValueError, IndexError):
        rate = float("nan")
    if not (np.isfinite(rate) and rate > 0):
        raise ValueError(f"{source}: sampling_rate is {variables['sampling_rate']!r}, expected a rate in Hz")
    arrays = {}
    for name, width in _FIELDS.items():
        try:
            value = np.asarray(variables[name], float)
        except (TypeError, ValueError):
            raise ValueError(f"{source}: {name} is not a numeric array") from None
        if value.size == 0:
            raise ValueError(f"{source}: {name} is empty; the trial holds no samples")
        value = value.reshape(-1, 1) if width == 1 and value.ndim == 1 else value
        if value.ndim != 2 or value.shape[1] != width:
            raise ValueError(f"{source}: {name} has shape {value.shape}, expected (N, {width})")
        arrays[name] = value
    lengths = {name: value.shape[0] for name, value in arrays.items()}
    if len(set(lengths.values())) > 1:
        raise ValueError(f"{source}: the fields have different lengths {lengths}; they share one clock")

    n = lengths["imu_acc"]
    t = np.arange(n) / rate
    movement = arrays["movement"][:, 0] > 0
    half = 0.5 / rate  # spans padded by half a sample select exactly the file's samples on its own clock
    movement_runs = runs(movement)
    if walk is None:
        walk = [(t[a] - half, t[b - 1] + half) for a, b in movement_runs]
    if still is None and movement_runs:
        first = movement_runs[0][0]
        still = [(t[0] - half, t[first] - half)] if first > 0 else []
    recording = build_recording(
        {name: (t, arrays[f"imu_{name}"]) for name in ("acc", "gyr", "mag")},
        source,
        fs=rate if fs is None else fs,
        max_gap_s=max_gap_s,
        calibration=calibration,
        still=still,
        walk=walk,
        phase_options=phase_options,
    )
    quat = arrays["opt_quat"]
    info = variables.get("info", "")
    reference = BroadReference(
        trial=path.stem,
        info=str(info if isinstance(info, str) else np.asarray(info).ravel()[0] if np.size(info) else ""),
        sampling_rate_hz=rate,
        t_s=t,
        quat=quat,
        position_m=arrays["opt_pos"],
        tracked=np.isfinite(quat).all(axis=1),
        movement=movement,
    )
    return recording, reference
