"""Loader for the Tyrex smartphone attitude benchmark (Michel et al., Pervasive and Mobile Computing 2018).

The benchmark (tyrex-team/benchmarks-attitude-smartphones, ``datasets/``) stores each Android recording as
a folder ``android/<name>/`` of space-separated text files, one reading per line, and the motion capture
of the walks beside it as ``qualisys/<name>.mat``:

- ``accelerometer.txt``: ``t ax ay az``, specific force, m/s²;
- ``gyroscope.txt``: ``t wx wy wz dx dy dz``, the *uncalibrated* rate, rad/s, then Android's drift
  estimate (constant over a recording here);
- ``magnetometer.txt``: ``t mx my mz bx by bz``, the *uncalibrated* field, µT, then Android's running
  hard-iron estimate (≈ (58, −74, 412) µT on the Nexus 5, moving by up to ~20 µT between days);
- ``rotation-vector.txt``: ``t x y z w accuracy``, Android's attitude quaternion (vector part first)
  and its heading accuracy, rad; ``game-rotation-vector.txt`` in the same layout when a folder has it
  (none of the published Nexus 5 folders does);
- ``record.properties``: an INI file, ``[Device]`` Manufacturer/Model and ``[Time] StartTime`` (Unix
  seconds) at which the phone clock's zero lies;
- ``timeAlignment.txt``: one number, the mocap time minus the phone time, s;
- ``*-calibrated.txt``, ``linear-acceleration.txt``: Android's own corrected streams, not read.

**Unreadable lines** (`pdrjax.io._text`). In the stream and rotation-vector files a line that is not
text (binary garbage) and the last line when it is cut short (a recording copied while being written)
are dropped with a warning and listed in `TyrexReference.dropped_lines`; the gaps they leave are bridged
up to ``max_gap_s``. Any other line that does not hold the file's columns of numbers is an error naming
its line and column.

The ``calib_mag_*`` folders record the phone turned through all orientations (Android's calibration
motion); the published ones hold the accelerometer and gyroscope too and load with `load_tyrex`, a
folder with only ``magnetometer.txt`` loads with `load_tyrex_magnetometer`.

**Clock.** Every stream is timestamped in seconds on the phone's clock, zero at ``StartTime``; the
accelerometer and gyroscope run at ~198.6 Hz, the magnetometer at ~49.6 Hz. The recording's ``t`` is
that phone time, on a uniform clock at ``fs`` (default 199 Hz, the accelerometer's rate rounded) by
linear interpolation (`pdrjax.io.streams.build_recording`).

**Frame.** Android's device frame (x right, y up the screen, z out of the screen) is pdrjax's RFU body
frame for a phone held flat in front of the walker, as in the texting walks; no rotation is applied.
``Recording.gyr`` and ``Recording.mag`` are the raw (uncalibrated) readings; Android's drift and
hard-iron estimates are in `TyrexReference`.

**Motion capture.** The Qualisys export holds, per frame at ``FrameRate`` (60 Hz), the rigid body's
``Positions`` (3, N) in mm and ``Rotations`` (9, N). Column k of ``Rotations`` read column-major into a
3×3 matrix (MATLAB's ``reshape(R(:, k), 3, 3)``; its transpose is the DCM the benchmark's code feeds to
``dcm2quat``) is the body-to-mocap rotation ``v_mocap = R v_body``, mocap z up. Checked on both walks:
the body rate ``vee(Rᵀ dR/dt)`` matches the gyroscope per axis (correlations 0.99/0.97/1.00 on
Thibaud_Nexus5_NoDist_Texting, 0.95/0.88/1.00 on the disturbed walk; the row-major reading gives
0.00/0.00/−1.00) and the rigid body's axes lie within 2° of the phone's. The mocap's yaw origin is the
room's, not north (on the clean walk Android's heading is 3° off it, median): compare headings after
removing a constant offset. Frame i is at mocap time
``(StartFrame − 1 + i) / FrameRate`` (the benchmark's code takes ``(i) / FrameRate``, StartFrame being 1);
the loader puts it on the recording's clock as ``mocap time − timeAlignment``, exactly the file's
alignment. That alignment is ~30 ms late against the gyro: the rate residual is smallest with the mocap
frames 28 ms (clean walk) / 30 ms (disturbed walk) later on the phone clock, where the per-axis
correlations above are reached (with the file's alignment alone: 0.67/0.82/0.99 and 0.73/0.70/0.98);
pass ``mocap_offset_s = timeAlignment − 0.028`` to correct it. Frames where the tracking was lost are NaN.

**Phases.** The walks have no calibration motion (the clean walk walks from the first second, the
disturbed one after ~4 s of rest) and the calibration folders are one rotation. By default all three
phases are found by `pdrjax.io.streams.detect_phases`; any of them can be given as a mask or
``(start, end)`` spans in seconds of phone time. Detection flags the fastest turns of a texting walk
(> 1 rad/s for 2 s) as calibration: pass ``calibration=[]`` for a walk, and fit the magnetometer on the
``calib_mag_*`` folder of the same day (`TyrexReference.start_datetime_utc`).
"""

from __future__ import annotations

import configparser
import datetime
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pdrjax.geometry import quat_from_matrix
from pdrjax.io._matfile import load_mat
from pdrjax.io._text import TextLines, dropped_lines, parse_table
from pdrjax.io.streams import Span, build_recording, check_duration, check_stream, resample
from pdrjax.types import Recording

__all__ = [
    "TyrexAttitude",
    "TyrexMocap",
    "TyrexReference",
    "calibrated_gyro",
    "load_tyrex",
    "load_tyrex_magnetometer",
    "tyrex_start_time",
]

_ACC = ("accelerometer.txt", 4, "t, specific force x y z (m/s²)")
_GYR = ("gyroscope.txt", 7, "t, raw rate x y z (rad/s), Android drift x y z (rad/s)")
_MAG = ("magnetometer.txt", 7, "t, raw field x y z (µT), Android hard-iron estimate x y z (µT)")
_ROTATION = ("rotation-vector.txt", 5, "t, quaternion x y z w[, heading accuracy (rad)]")
_GAME_ROTATION = ("game-rotation-vector.txt", 5, "t, quaternion x y z w")


@dataclass(frozen=True)
class TyrexAttitude:
    """Android's own attitude estimate (rotation vector or game rotation vector).

    Attributes:
        t_s: ``(R,)`` sample times on the recording's clock, s.
        quat: ``(R, 4)`` body-to-world quaternion, scalar first ``[w, x, y, z]``, sign w ≥ 0. For the
            rotation vector the world is Android's (x east, y magnetic north, z up); the game rotation
            vector's yaw origin is arbitrary.
        accuracy_rad: ``(R,)`` Android's heading accuracy estimate, rad; None when the file has no
            such column.
    """

    t_s: np.ndarray
    quat: np.ndarray
    accuracy_rad: np.ndarray | None


@dataclass(frozen=True)
class TyrexMocap:
    """Qualisys motion capture of the phone's rigid body, on the recording's clock.

    Attributes:
        t_s: ``(M,)`` frame times on the recording's (phone) clock, s: ``mocap time − time_alignment_s``.
        position_m: ``(M, 3)`` rigid-body position in the mocap frame (z up), m; NaN where tracking was lost.
        rotation: ``(M, 3, 3)`` body-to-mocap rotation matrices, ``v_mocap = R v_body``; NaN where lost.
        quat: ``(M, 4)`` the same as quaternions, scalar first, sign w ≥ 0; NaN where lost.
        tracked: ``(M,)`` True where the pose is finite.
        frame_rate_hz: the capture rate.
        time_alignment_s: the mocap time minus the phone time that was applied, s.
        body_name: the rigid body's name in the capture.
    """

    t_s: np.ndarray
    position_m: np.ndarray
    rotation: np.ndarray
    quat: np.ndarray
    tracked: np.ndarray
    frame_rate_hz: float
    time_alignment_s: float
    body_name: str


@dataclass(frozen=True)
class TyrexReference:
    """What a Tyrex recording folder offers besides the raw streams.

    Attributes:
        name: the folder's name (e.g. ``Thibaud_Nexus5_NoDist_Texting``).
        device: manufacturer and model from ``record.properties``.
        start_time_unix_s: Unix time of the phone clock's zero (``StartTime``); None without
            ``record.properties``.
        android_bias_uT: ``(T, 3)`` Android's hard-iron estimate on the recording's clock, µT (linearly
            interpolated from the magnetometer's samples).
        gyro_drift_rad_s: ``(T, 3)`` Android's gyroscope drift estimate on the recording's clock, rad/s.
        rotation_vector: Android's rotation vector (``rotation-vector.txt``); None without the file.
        game_rotation_vector: Android's game rotation vector (``game-rotation-vector.txt``); None
            without the file.
        mocap: the motion capture; None when the folder has none (or ``mocap=False``).
        dropped_lines: ``{file name: line numbers}`` (1-based) of the lines dropped as unreadable (binary
            garbage, a last line cut short) from the stream and rotation-vector files; empty when none was.
    """

    name: str
    device: str
    start_time_unix_s: float | None
    android_bias_uT: np.ndarray
    gyro_drift_rad_s: np.ndarray
    rotation_vector: TyrexAttitude | None
    game_rotation_vector: TyrexAttitude | None
    mocap: TyrexMocap | None
    dropped_lines: dict[str, tuple[int, ...]] = field(default_factory=dict)

    @property
    def start_datetime_utc(self) -> datetime.datetime | None:
        """The start time as a UTC datetime (pair a walk with the calibration folder of its day)."""
        if self.start_time_unix_s is None:
            return None
        return datetime.datetime.fromtimestamp(self.start_time_unix_s, tz=datetime.UTC)


# ----------------------------------------------------------------------------------------------- files


def _read_table(path: Path, spec: tuple[str, int, str], source: str) -> tuple[np.ndarray, TextLines]:
    """A space-separated numeric table ``(N, C ≥ columns)`` and the file's lines: the first ``columns``
    must be numbers, any further ones are kept (NaN where not numeric)."""
    name, columns, layout = spec
    if not path.exists():
        raise FileNotFoundError(f"{source}: {name} is missing in {path.parent}")
    text = TextLines(path, f"{source}: {name}")
    table, _ = parse_table(text, columns, layout)
    if table.shape[0] == 0:
        state = "holds no readable line" if text.dropped else "is empty"
        raise ValueError(f"{text.where} {state} (expected {columns} columns: {layout})")
    return table, text


def _read_properties(path: Path, source: str) -> tuple[str, float | None]:
    if not path.exists():
        return "", None
    parser = configparser.ConfigParser()
    try:
        parser.read_string(path.read_text(errors="replace"))
    except configparser.Error as exc:
        raise ValueError(f"{source}: record.properties is not an INI file ({exc})") from None
    device = " ".join(parser.get("Device", key, fallback="") for key in ("Manufacturer", "Model")).strip()
    start = parser.get("Time", "StartTime", fallback=None)
    if start is None:
        return device, None
    try:
        return device, float(start)
    except ValueError:
        raise ValueError(
            f"{source}: record.properties: StartTime = {start!r} is not a Unix time in seconds"
        ) from None


def _read_attitude(
    path: Path, spec: tuple[str, int, str], source: str
) -> tuple[TyrexAttitude | None, TextLines | None]:
    if not path.exists():
        return None, None
    table, text = _read_table(path, spec, source)
    # Android stores (x, y, z, w); pdrjax is scalar first.
    quat = table[:, [4, 1, 2, 3]]
    quat = np.where(quat[:, :1] < 0, -quat, quat)
    accuracy = table[:, 5] if spec[0] == _ROTATION[0] and table.shape[1] > 5 else None
    return TyrexAttitude(t_s=table[:, 0], quat=quat, accuracy_rad=accuracy), text


def _find_mocap(directory: Path) -> Path | None:
    """``<dir>/qualisys/<name>.mat`` (or its only .mat), else the benchmark's ``../../qualisys/<name>.mat``."""
    inside = directory / "qualisys"
    if (inside / f"{directory.name}.mat").exists():
        return inside / f"{directory.name}.mat"
    candidates = sorted(inside.glob("*.mat")) if inside.is_dir() else []
    if len(candidates) == 1:
        return candidates[0]
    if len(candidates) > 1:
        raise ValueError(
            f"load_tyrex: {directory.name}: qualisys/ holds {len(candidates)} .mat files and none is named "
            f"{directory.name}.mat; pass mocap=<path>"
        )
    beside = directory.parent.parent / "qualisys" / f"{directory.name}.mat"
    return beside if beside.exists() else None


def _read_mocap(path: Path, offset_s: float, source: str) -> TyrexMocap:
    variables = load_mat(path, source)
    capture = next((v for v in variables.values() if isinstance(v, dict) and "RigidBodies" in v), None)
    if capture is None:
        raise ValueError(
            f"{source}: {path.name} holds no Qualisys capture (a struct with a RigidBodies field); its "
            f"variables: {sorted(variables)}"
        )
    bodies = capture["RigidBodies"]
    try:
        frame_rate = float(np.asarray(capture["FrameRate"]).ravel()[0])
        start_frame = float(np.asarray(capture.get("StartFrame", 1.0)).ravel()[0])
        rotations = np.asarray(bodies["Rotations"], float)
        positions = np.asarray(bodies["Positions"], float)
    except (KeyError, TypeError, ValueError, IndexError):
        raise ValueError(
            f"{source}: {path.name}: a Qualisys capture needs FrameRate, RigidBodies.Rotations (9, N) and "
            "RigidBodies.Positions (3, N)"
        ) from None
    n = rotations.shape[-1] if rotations.ndim else 0
    if n == 0 or rotations.size % (9 * n) or positions.shape[-1] != n or positions.size % (3 * n):
        raise ValueError(
            f"{source}: {path.name}: RigidBodies.Rotations has shape {rotations.shape} and Positions "
            f"{positions.shape}; expected (9, N) and (3, N) (per rigid body)"
        )
    if not frame_rate > 0:
        raise ValueError(f"{source}: {path.name}: FrameRate is {frame_rate}, expected a positive rate")
    # The first rigid body is the phone (the benchmark's captures hold one).
    rotations, positions = rotations.reshape(-1, 9, n)[0], positions.reshape(-1, 3, n)[0]
    # Column k read column-major: R[k][:, j] = rotations[3j:3j+3, k] (the body's axis j in mocap coordinates).
    rotation = rotations.T.reshape(n, 3, 3).transpose(0, 2, 1)
    position = positions.T / 1000.0
    tracked = np.isfinite(rotation).all(axis=(1, 2)) & np.isfinite(position).all(axis=1)
    rotation = np.where(tracked[:, None, None], rotation, np.nan)
    position = np.where(tracked[:, None], position, np.nan)
    quat = np.full((n, 4), np.nan)
    if tracked.any():
        quat[tracked] = np.asarray(quat_from_matrix(rotation[tracked]), float)
    name = bodies.get("Name", "")
    name = str(name if isinstance(name, str) else np.asarray(name).ravel()[0]) if np.size(name) else ""
    return TyrexMocap(
        t_s=(start_frame - 1.0 + np.arange(n)) / frame_rate - offset_s,
        position_m=position,
        rotation=rotation,
        quat=quat,
        tracked=tracked,
        frame_rate_hz=frame_rate,
        time_alignment_s=offset_s,
        body_name=name,
    )


def _directory(directory: str | Path, function: str) -> Path:
    directory = Path(directory)
    if not directory.exists():
        raise FileNotFoundError(f"{function}: {directory} does not exist")
    if not directory.is_dir():
        raise ValueError(
            f"{function}: {directory.name}: expected a Tyrex recording folder (holding accelerometer.txt, "
            "gyroscope.txt, magnetometer.txt, …), got a file"
        )
    return directory


# ----------------------------------------------------------------------------------------------- loaders


def load_tyrex(
    directory: str | Path,
    *,
    mocap: str | Path | bool | None = None,
    mocap_offset_s: float | None = None,
    fs: float | None = None,
    max_gap_s: float = 0.25,
    calibration: Span | None = None,
    still: Span | None = None,
    walk: Span | None = None,
    phase_options: dict | None = None,
) -> tuple[Recording, TyrexReference]:
    """Load one Tyrex Android recording folder (``…/android/<name>/``).

    Args:
        directory: the folder with ``accelerometer.txt``, ``gyroscope.txt`` and ``magnetometer.txt``.
        mocap: the Qualisys ``.mat`` file; default (None) ``<directory>/qualisys/<name>.mat`` or the
            benchmark's ``<directory>/../../qualisys/<name>.mat`` when one exists; True the same but
            an error when there is none; False skips it. Reading it needs scipy (``pip install pdrjax[io]``).
        mocap_offset_s: mocap time minus phone time, s; default the folder's ``timeAlignment.txt``.
        fs: the common rate, Hz; default the fastest stream's median rate rounded (199 Hz).
        max_gap_s: the longest gap a stream may have.
        calibration, still, walk: the phases as masks or ``(start, end)`` spans in seconds of phone
            time; default detected (`pdrjax.io.streams.detect_phases`, tuned by ``phase_options``).

    Returns:
        ``(Recording, TyrexReference)``; the recording's gyroscope and magnetometer are raw.

    Raises:
        FileNotFoundError: no such folder, a missing stream file, or a missing ``mocap`` file.
        ValueError: a malformed file (with its line and the layout expected), bad timestamps, a gap, a
            recording shorter than `pdrjax.io.streams.MIN_DURATION_S`, a folder with only the magnetometer
            (use `load_tyrex_magnetometer`), or mocap without an alignment.
        ImportError: the folder has mocap and scipy is not installed (pass ``mocap=False`` to skip it).

    Warns:
        UserWarning: lines dropped as unreadable (see the module docstring), per file with their count and
            the first one; they are listed in `TyrexReference.dropped_lines`.
    """
    directory = _directory(directory, "load_tyrex")
    source = f"load_tyrex: {directory.name}"
    absent = [spec[0] for spec in (_ACC, _GYR) if not (directory / spec[0]).exists()]
    # Only a folder without both is a magnetometer calibration; one missing file is just missing.
    if len(absent) == 2 and (directory / _MAG[0]).exists():
        raise ValueError(
            f"{source}: no {' or '.join(absent)}; this folder holds only the magnetometer (a Tyrex "
            "magnetometer calibration), load it with load_tyrex_magnetometer(directory)"
        )
    (acc, acc_text), (gyr, gyr_text), (mag, mag_text) = (
        _read_table(directory / spec[0], spec, source) for spec in (_ACC, _GYR, _MAG)
    )
    rotation, rotation_text = _read_attitude(directory / _ROTATION[0], _ROTATION, source)
    game, game_text = _read_attitude(directory / _GAME_ROTATION[0], _GAME_ROTATION, source)
    texts = (acc_text, gyr_text, mag_text, rotation_text, game_text)
    for text in texts:
        if text is not None:
            text.warn()
    recording = build_recording(
        {"acc": (acc[:, 0], acc[:, 1:4]), "gyr": (gyr[:, 0], gyr[:, 1:4]), "mag": (mag[:, 0], mag[:, 1:4])},
        source,
        fs=fs,
        max_gap_s=max_gap_s,
        calibration=calibration,
        still=still,
        walk=walk,
        phase_options=phase_options,
        pdr_preset="phone",
    )
    grid = np.asarray(recording.t)
    device, start = _read_properties(directory / "record.properties", source)

    if mocap is False:
        mocap_path = None
    elif mocap is None or mocap is True:
        mocap_path = _find_mocap(directory)
        if mocap is True and mocap_path is None:
            raise FileNotFoundError(f"{source}: mocap=True but no qualisys/{directory.name}.mat was found")
    else:
        mocap_path = Path(mocap)
    motion = None
    if mocap_path is not None:
        if not mocap_path.exists():
            raise FileNotFoundError(f"{source}: the mocap file {mocap_path} does not exist")
        if mocap_offset_s is None:
            alignment = directory / "timeAlignment.txt"
            if not alignment.exists():
                raise ValueError(
                    f"{source}: mocap {mocap_path.name} but no timeAlignment.txt to put it on the phone "
                    "clock; pass mocap_offset_s (mocap time − phone time, s), or mocap=False"
                )
            content = alignment.read_text(errors="replace")
            try:
                mocap_offset_s = float(content.split()[0])
            except (ValueError, IndexError):
                raise ValueError(
                    f"{source}: timeAlignment.txt should hold one number (mocap time − phone time, s), "
                    f"got {content[:40]!r}"
                ) from None
        motion = _read_mocap(mocap_path, float(mocap_offset_s), source)

    reference = TyrexReference(
        name=directory.name,
        device=device,
        start_time_unix_s=start,
        android_bias_uT=_on_grid(mag[:, 0], mag[:, 4:7], grid),
        gyro_drift_rad_s=_on_grid(gyr[:, 0], gyr[:, 4:7], grid),
        rotation_vector=rotation,
        game_rotation_vector=game,
        mocap=motion,
        dropped_lines=dropped_lines(*texts),
    )
    return recording, reference


def calibrated_gyro(recording: Recording, reference: TyrexReference) -> np.ndarray:
    """``(T, 3)`` the walk's gyroscope minus Android's drift estimate, rad/s: the benchmark's
    ``gyroscope-calibrated`` stream on the recording's clock (``recording.gyr`` is the raw one)."""
    return np.asarray(recording.gyr) - np.asarray(reference.gyro_drift_rad_s)


def tyrex_start_time(directory: str | Path) -> float:
    """``record.properties`` [Time] StartTime of a Tyrex folder, Unix s (e.g. to pair a walk with the
    calibration folder of its day).

    Raises:
        ValueError: no ``record.properties``, or one without a StartTime.
    """
    directory = Path(directory)
    _, start = _read_properties(directory / "record.properties", f"tyrex_start_time: {directory.name}")
    if start is None:
        raise ValueError(f"tyrex_start_time: {directory} has no record.properties with a [Time] StartTime")
    return start


def _on_grid(t: np.ndarray, values: np.ndarray, grid: np.ndarray) -> np.ndarray:
    keep = np.isfinite(t) & np.isfinite(values).all(axis=1)
    if keep.sum() < 2:
        return np.full((grid.shape[0], values.shape[1]), np.nan)
    return resample(t[keep], values[keep], grid)


def load_tyrex_magnetometer(
    directory: str | Path, *, max_gap_s: float = 0.25
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The raw magnetometer of a Tyrex folder (e.g. a ``calib_mag_*`` folder with only ``magnetometer.txt``).

    Args:
        directory: the recording folder.
        max_gap_s: the longest gap (or run of unreadable readings) accepted.

    Returns:
        ``(t, mag_uT, android_bias_uT)``: ``(N,)`` phone time, s; ``(N, 3)`` raw field, µT; ``(N, 3)``
        Android's hard-iron estimate, µT. Rows with a non-finite value are dropped.

    Raises:
        FileNotFoundError: no such folder or no ``magnetometer.txt``.
        ValueError: a malformed file, timestamps not increasing, a gap, or a recording shorter than
            `pdrjax.io.streams.MIN_DURATION_S`.

    Warns:
        UserWarning: lines dropped as unreadable (see the module docstring), with their count and the first
            one (there is no reference to list them in).
    """
    directory = _directory(directory, "load_tyrex_magnetometer")
    source = f"load_tyrex_magnetometer: {directory.name}"
    table, text = _read_table(directory / _MAG[0], _MAG, source)
    text.warn(listed=False)
    t, values = check_stream(table[:, 0], table[:, 1:7], "mag", source, max_gap_s=max_gap_s)
    check_duration(t[-1] - t[0], source, what="the magnetometer stream lasts")
    return t, values[:, :3], values[:, 3:]
