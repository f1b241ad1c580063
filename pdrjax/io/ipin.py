"""Loader for IPIN competition logfiles (the LOPSI 'GetSensorData' Android app, e.g. IPIN 2023 Track 3).

A logfile is ``;``-separated text, one reading per line, ``%`` comment lines in the header:

- ``ACCE;AppTs;SensorTs;x;y;z;accuracy`` specific force, m/s²; ``GYRO;…`` rate, rad/s; ``MAGN;…`` field,
  µT (already calibrated by Android);
- ``AHRS;AppTs;SensorTs;pitch;roll;yaw;q2;q3;q4;accuracy`` Android's own orientation, degrees;
- ``POSI;AppTs;counter;lat;lon;floor;building`` a landmark reached at that time.

Other record types (WIFI, BLE4, PRES, GNSS, …) are ignored.

**Unreadable lines** (`pdrjax.io._text`). A line that is not text (binary garbage) or holds no record
(no ``TYPE;`` at its start), and the last line when it is cut short, are dropped with a warning and listed
in `IpinReference.dropped_lines`; the gaps they leave are bridged up to ``max_gap_s``. Any other malformed
ACCE/GYRO/MAGN/AHRS/POSI line is an error naming its line. A ``.gz`` that ends early is refused.

**Clock.** ``SensorTs`` is the sensor's own clock (accurate sample intervals, so the inertial streams
are integrated on it); ``AppTs`` is when the app read the sample, common to all streams and to the POSI
lines. Each stream is moved onto the AppTs clock by its median ``AppTs − SensorTs`` (the median, not the
minimum, because the read latency is a few ms with rare long stalls); the recording's ``t`` is then AppTs,
the clock of the landmarks.

**Frame.** Android's device frame (x right, y up the screen, z out of the screen) is pdrjax's RFU body
frame when the phone is held flat in front of the walker, as in these logs; no rotation is applied.

**Phases.** The logs start with 20–40 s of waving the phone (calibration), then rest in the hand, then the
walk from the first to the last landmark. By default the walk is that landmark span and the calibration
and rest are found by `pdrjax.io.streams.detect_phases`; any of them can be given. A detected
calibration phase keeps only readings Android flags with accuracy ≥ ``calibration_min_accuracy`` (3,
high): while the flag is lower, Android is still re-estimating its own calibration and the output jumps
by tens of µT (two of the eight IPIN 2023 development logs start that way).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from pdrjax.geometry import wrap_angle
from pdrjax.io._text import TextLines, dropped_lines, first_bad
from pdrjax.io.streams import Span, StreamInfo, build_recording, stream_info
from pdrjax.types import Recording

__all__ = ["IpinReference", "load_ipin"]

_EARTH_RADIUS_M = 6378137.0  # WGS-84 equatorial radius; a local tangent plane suffices over 100 m
_SENSORS = {"ACCE": "acc", "GYRO": "gyr", "MAGN": "mag"}
_LAYOUTS = {
    "ACCE": "AppTs;SensorTs;x;y;z",
    "GYRO": "AppTs;SensorTs;x;y;z",
    "MAGN": "AppTs;SensorTs;x;;y;z;accuracy",
    "AHRS": "AppTs;SensorTs;pitch;roll;yaw",
    "POSI": "AppTs;counter;lat;lon;floor;building",
}
# A record line of any type starts with its four-character type and ';' (WIFI, BLE4, PRES, …, not read).
_RECORD = re.compile(r"[A-Z][A-Z0-9]{3};")
_NOT_A_RECORD = "not an IPIN record (no 'TYPE;' at its start)"


@dataclass(frozen=True)
class IpinReference:
    """What an IPIN logfile offers besides the inertial streams, on the recording's clock (s).

    Attributes:
        landmark_t_s: ``(K,)`` times the landmarks were reached.
        landmarks_en_m: ``(K, 2)`` their (east, north) position, m, relative to the first landmark.
        landmarks_latlon_deg: ``(K, 2)`` their latitude and longitude.
        floor, building: ``(K,)`` ids of each landmark.
        ahrs_t_s: ``(A,)`` times of Android's orientation samples.
        ahrs_heading_rad: ``(A,)`` Android's orientation as a heading, rad clockwise from magnetic
            north, wrapped: ``−yaw``. The logged yaw grows with a counter-clockwise turn (checked on the
            IPIN 2023 logs: its change over 6 s windows matches the gyro's vertical rate integrated,
            and ``−yaw`` agrees with the tilt-compensated magnetometer heading to a few degrees).
        ahrs_pitch_rad, ahrs_roll_rad: ``(A,)`` Android's pitch (about x) and roll (about y), rad.
        mag_accuracy: ``(T,)`` Android's magnetometer accuracy flag on the recording's clock (0
            unreliable … 3 high; the value of the latest reading at or before each sample).
        phone: the phone model from the header, if stated.
        streams: ``{name: StreamInfo}`` of ``acc``, ``gyr``, ``mag`` (sensor clock against the logging
            clock) and ``ahrs``, as in the file, before any resampling.
        dropped_lines: ``{file name: line numbers}`` (1-based) of the lines dropped as unreadable (binary
            garbage, text that is no record, the last line cut short); empty when none was.
    """

    landmark_t_s: np.ndarray
    landmarks_en_m: np.ndarray
    landmarks_latlon_deg: np.ndarray
    floor: np.ndarray
    building: np.ndarray
    ahrs_t_s: np.ndarray
    ahrs_heading_rad: np.ndarray
    ahrs_pitch_rad: np.ndarray
    ahrs_roll_rad: np.ndarray
    mag_accuracy: np.ndarray
    phone: str
    streams: dict[str, StreamInfo] = field(default_factory=dict)
    dropped_lines: dict[str, tuple[int, ...]] = field(default_factory=dict)

    @property
    def path_length_m(self) -> float:
        """Length of the polyline through the landmarks, m (the walked distance the logs define)."""
        return float(np.linalg.norm(np.diff(self.landmarks_en_m, axis=0), axis=1).sum())

    @property
    def is_closed_loop(self) -> bool:
        """True when the first and last landmark coincide (within 0.5 m)."""
        return bool(np.linalg.norm(self.landmarks_en_m[-1] - self.landmarks_en_m[0]) < 0.5)


def _parse(path: Path, source: str) -> tuple[dict[str, list[list[float]]], str, TextLines]:
    records: dict[str, list[list[float]]] = {key: [] for key in (*_SENSORS, "AHRS", "POSI")}
    phone, model = "", ""
    text = TextLines(path, source)
    if not text.last:
        raise ValueError(f"{source}: the file is empty")
    for number, line in text.data():
        if line.startswith("%"):
            if "Manufacturer:" in line:
                phone = line.split(":", 1)[1].strip()
            elif "Model:" in line:
                model = line.split(":", 1)[1].strip()
            continue
        if text.drop_if_garbled(number):
            continue
        key = line[:4]
        if key not in records:
            if not _RECORD.match(line):  # not a record of any type: garbage, dropped (and reported)
                text.dropped[number] = _NOT_A_RECORD
            continue
        # The MAGN header documents an empty field after x ("Mag_X;;Mag_Y"); drop empty fields.
        columns = line.strip().split(";")
        fields = [x for x in columns[1:] if x != ""]
        needed = 6 if key in ("POSI", "MAGN") else 5  # MAGN: with its accuracy flag
        try:
            values = [float(x) for x in fields[:needed]]
        except ValueError:
            values = None
        if values is not None and len(values) == needed:
            records[key].append(values)
            continue
        if text.cut_short(number, fields, needed):
            continue
        expected = f"{needed} ';'-separated numbers after '{key};' ({_LAYOUTS[key]})"
        if values is None:
            bad = first_bad(fields[:needed])
            # The field's 1-based column in the line (the type is column 1; empty fields count).
            positions = [i + 1 for i, x in enumerate(columns) if i and x != ""]
            raise ValueError(
                f"{source}, line {number}, column {positions[bad]}: {fields[bad]!r} is not a number; expected "
                f"{expected}: {line.strip()[:80]!r}"
            )
        raise ValueError(
            f"{source}, line {number}: expected {expected}, got {len(values)}: {line.strip()[:80]!r} "
            "(truncated line or wrong delimiter?)"
        )
    return records, f"{phone} {model}".strip(), text


def _landmarks_en(latlon_deg: np.ndarray) -> np.ndarray:
    lat, lon = np.radians(latlon_deg[:, 0]), np.radians(latlon_deg[:, 1])
    east = _EARTH_RADIUS_M * (lon - lon[0]) * np.cos(lat[0])
    north = _EARTH_RADIUS_M * (lat - lat[0])
    return np.stack([east, north], axis=1)


def load_ipin(
    path: str | Path,
    *,
    fs: float | None = None,
    max_gap_s: float = 0.25,
    calibration: Span | None = None,
    still: Span | None = None,
    walk: Span | None = None,
    phase_options: dict | None = None,
    calibration_min_accuracy: int = 3,
) -> tuple[Recording, IpinReference]:
    """Load one IPIN logfile (``.txt``, or ``.txt.gz``).

    Args:
        path: the logfile.
        fs: the common rate, Hz; default the fastest inertial stream's (100 Hz where the gyroscope
            runs at 100 Hz, the accelerometer and magnetometer at 50).
        max_gap_s: the longest gap a stream may have.
        calibration, still, walk: the phases as masks or ``(start, end)`` spans in seconds on AppTs;
            default walk = first to last landmark, the others detected
            (`pdrjax.io.streams.detect_phases`, tuned by ``phase_options``).
        calibration_min_accuracy: the lowest Android magnetometer accuracy flag a detected
            calibration sample may have (see the module docstring).

    Returns:
        ``(Recording, IpinReference)``.

    Raises:
        FileNotFoundError: no such file.
        ValueError: an empty file, a truncated or corrupt ``.gz``, a missing sensor, a malformed line
            (with its number and the layout expected), bad timestamps, a gap, a recording shorter than
            `pdrjax.io.streams.MIN_DURATION_S`, or fewer than two landmarks when the walk is to come from
            them.

    Warns:
        UserWarning: lines dropped as unreadable (see the module docstring), with their count and the
            first one; they are listed in `IpinReference.dropped_lines`.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"load_ipin: {path} does not exist")
    source = f"load_ipin: {path.name}"
    records, phone, text = _parse(path, source)
    text.warn()
    missing = [key for key in _SENSORS if not records[key]]
    if missing:
        raise ValueError(
            f"{source}: no {', '.join(missing)} lines; an IPIN logfile needs ACCE, GYRO and MAGN records "
            "(is this an IPIN logfile?)"
        )
    streams, times, info = {}, {}, {}
    for key, name in _SENSORS.items():
        raw = np.asarray(records[key])
        info[name] = stream_info(name, raw[:, 1], logged_t=raw[:, 0])
        times[name] = raw[:, 1] + info[name].clock_offset_s  # SensorTs on the AppTs clock
        streams[name] = (times[name], raw[:, 2:5])

    posi = np.asarray(records["POSI"]).reshape(-1, 6)
    if walk is None:
        if posi.shape[0] < 2:
            raise ValueError(
                f"{source}: {posi.shape[0]} POSI landmark(s); the walk runs from the first to the last "
                "landmark, so give walk=(start, end) in seconds for a log without them"
            )
        walk = (float(posi[0, 0]), float(posi[-1, 0]))
    recording = build_recording(
        streams,
        source,
        fs=fs,
        max_gap_s=max_gap_s,
        calibration=calibration,
        still=still,
        walk=walk,
        phase_options=phase_options,
        pdr_preset="phone",
    )
    t = np.asarray(recording.t)
    mag_raw = np.asarray(records["MAGN"])
    latest = np.clip(np.searchsorted(times["mag"], t, side="right") - 1, 0, mag_raw.shape[0] - 1)
    mag_accuracy = mag_raw[latest, 5].astype(int)
    if calibration is None:
        recording = eqx.tree_at(
            lambda r: r.calibration,
            recording,
            recording.calibration & jnp.asarray(mag_accuracy >= calibration_min_accuracy),
        )
    ahrs = np.asarray(records["AHRS"]).reshape(-1, 5)
    if ahrs.shape[0] >= 2:
        info["ahrs"] = stream_info("ahrs", ahrs[:, 0])
    latlon = posi[:, 2:4]
    reference = IpinReference(
        landmark_t_s=posi[:, 0],
        landmarks_en_m=_landmarks_en(latlon) if posi.shape[0] else np.zeros((0, 2)),
        landmarks_latlon_deg=latlon,
        floor=posi[:, 4].astype(int),
        building=posi[:, 5].astype(int),
        ahrs_t_s=ahrs[:, 0],
        ahrs_heading_rad=np.asarray(wrap_angle(-np.radians(ahrs[:, 4]))),
        ahrs_pitch_rad=np.radians(ahrs[:, 2]),
        ahrs_roll_rad=np.radians(ahrs[:, 3]),
        mag_accuracy=mag_accuracy,
        phone=phone,
        streams=info,
        dropped_lines=dropped_lines(text),
    )
    return recording, reference
