"""What every loader shares: checking timestamped streams, putting them on one clock, units, phases.

A real recording arrives as separate streams (accelerometer, gyroscope, magnetometer), each with its own
timestamps and often its own rate. `build_recording` turns them into the one uniform-clock `Recording`
the simulator also produces:

1. `check_stream` refuses what cannot be repaired with a message naming the stream and the place:
   timestamps that go backwards or repeat, non-finite timestamps, a gap or NaN run longer than
   ``max_gap_s``, a stream of fewer than 10 samples; and `check_duration` a recording shorter than
   `MIN_DURATION_S`, the one minimum every loader applies (here: the streams' overlap);
2. the common clock runs at ``fs`` (default: the fastest stream's median rate, rounded) over the span all
   streams cover; each stream is linearly interpolated onto it (isolated NaN readings are dropped first
   and so filled from their neighbours);
3. the phases are found by `detect_phases` (rotation energy for the calibration, stillness for the rest
   before the walk, step-like acceleration for the walk) unless given, as boolean masks or as
   ``(start, end)`` spans in seconds on the recording's clock.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from pdrjax.types import Recording

__all__ = [
    "MIN_DURATION_S",
    "UNITS",
    "Phases",
    "Span",
    "StreamInfo",
    "build_recording",
    "check_duration",
    "check_stream",
    "detect_phases",
    "resample",
    "runs",
    "stream_info",
    "to_si",
]

# The shortest recording a loader accepts, s: the pipeline needs a still phase to align on and some motion
# after it, and a file shorter than this is almost always a truncated one. Every loader refuses less
# through `check_duration` (`build_recording` on its streams' overlap).
MIN_DURATION_S = 5.0

# A phase given by the user: a boolean mask on the clock, one (start, end) span in seconds, or several.
Span = np.ndarray | tuple[float, float] | list[tuple[float, float]]

# Factor to pdrjax's units (m/s², rad/s, µT, s) per accepted unit name, per quantity.
UNITS: dict[str, dict[str, float]] = {
    "acc": {"m/s^2": 1.0, "m/s2": 1.0, "g": 9.80665, "mg": 9.80665e-3},
    "gyr": {"rad/s": 1.0, "deg/s": np.pi / 180.0, "dps": np.pi / 180.0},
    "mag": {"uT": 1.0, "µT": 1.0, "nT": 1e-3, "mT": 1e3, "G": 100.0, "gauss": 100.0, "mG": 0.1},
    "time": {"s": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6, "ns": 1e-9},
}


def to_si(values, quantity: str, unit: str, source: str = "") -> np.ndarray:
    """``values`` in ``unit`` converted to pdrjax's unit for ``quantity`` (acc, gyr, mag or time)."""
    table = UNITS.get(quantity)
    if table is None:
        raise ValueError(f"{source}: unknown quantity {quantity!r}; expected one of {sorted(UNITS)}")
    if unit not in table:
        raise ValueError(f"{source}: unknown {quantity} unit {unit!r}; expected one of {sorted(table)}")
    return np.asarray(values, float) * table[unit]


@dataclass(frozen=True)
class StreamInfo:
    """How one stream of a file was sampled (`stream_info`): what to check first when an estimate that
    integrates it departs from a reference.

    Attributes:
        name: the stream (``acc``, ``gyr``, ``mag``, ``ahrs``).
        samples: its number of readings.
        rate_hz: its native rate, the reciprocal of the median interval.
        max_gap_s: its longest interval between readings.
        clock_offset_s: median of (logging clock − sensor clock), 0 where the file has one clock.
        clock_jitter_s: spread (standard deviation) of that difference: how far the logging clock's
            timestamps wander around the sensor's.
    """

    name: str
    samples: int
    rate_hz: float
    max_gap_s: float
    clock_offset_s: float = 0.0
    clock_jitter_s: float = 0.0


def stream_info(name: str, t: np.ndarray, logged_t: np.ndarray | None = None) -> StreamInfo:
    """`StreamInfo` of a stream with sensor timestamps ``t`` (s) and, where the file has them, the
    logging clock's timestamps ``logged_t`` of the same readings."""
    t = np.asarray(t, float)
    dt = np.diff(t)
    offset = np.zeros(1) if logged_t is None else np.asarray(logged_t, float) - t
    return StreamInfo(
        name=name,
        samples=int(t.shape[0]),
        rate_hz=float(1.0 / np.median(dt)) if dt.size else float("nan"),
        max_gap_s=float(dt.max()) if dt.size else float("nan"),
        clock_offset_s=float(np.median(offset)),
        clock_jitter_s=float(np.std(offset)),
    )


def check_stream(
    t: np.ndarray, values: np.ndarray, name: str, source: str, *, max_gap_s: float, min_samples: int = 10
) -> tuple[np.ndarray, np.ndarray]:
    """Validate one stream; returns ``(t, values)`` with isolated non-finite readings dropped.

    Raises:
        ValueError: too few samples, non-finite timestamps, timestamps not strictly increasing (the
            first offending sample is named), or a gap / run of non-finite readings longer than
            ``max_gap_s``.
    """
    t = np.asarray(t, float)
    if t.shape[0] < min_samples:
        raise ValueError(
            f"{source}: the {name} stream has {t.shape[0]} samples; at least {min_samples} are needed "
            "(is the file truncated or the stream missing?)"
        )
    values = np.asarray(values, float).reshape(t.shape[0], -1)  # after the count: no reshape of nothing
    if not np.isfinite(t).all():
        i = int(np.flatnonzero(~np.isfinite(t))[0])
        raise ValueError(f"{source}: the {name} stream has a non-finite timestamp at sample {i}")
    dt = np.diff(t)
    if (dt <= 0).any():
        i = int(np.flatnonzero(dt <= 0)[0])
        kind = "repeats" if dt[i] == 0 else "goes backwards"
        raise ValueError(
            f"{source}: the {name} timestamp {kind} at sample {i + 1} ({t[i]:.6f} s then {t[i + 1]:.6f} s); "
            "timestamps must be strictly increasing (sort the file, or drop duplicated readings)"
        )
    finite = np.isfinite(values).all(axis=1)
    if not finite.any():
        raise ValueError(f"{source}: the {name} stream has no finite reading")
    t_ok = t[finite]
    gaps = np.diff(np.concatenate([[t[0]], t_ok, [t[-1]]]))
    if (gaps > max_gap_s).any():
        i = int(np.argmax(gaps))
        start = t[0] if i == 0 else t_ok[i - 1]
        cause = "non-finite readings" if (~finite).any() else "no samples"
        raise ValueError(
            f"{source}: the {name} stream has {cause} for {gaps[i]:.3f} s from {start:.3f} s, longer than "
            f"max_gap_s={max_gap_s}; cut the recording around it or raise max_gap_s"
        )
    return t_ok, values[finite]


def check_duration(
    span_s: float, source: str, *, what: str = "the recording lasts", min_duration_s: float = MIN_DURATION_S
) -> None:
    """Refuse a recording whose ``span_s`` (its last minus its first time, s) is below ``min_duration_s``.

    Raises:
        ValueError: ``"{source}: {what} {span_s} s, shorter than min_duration_s=… (is the file truncated?)"``.
    """
    if not span_s >= min_duration_s:
        raise ValueError(
            f"{source}: {what} {max(span_s, 0.0):.2f} s, shorter than min_duration_s={min_duration_s} "
            "(is the file truncated?)"
        )


def resample(t: np.ndarray, values: np.ndarray, grid: np.ndarray, outside: float | None = None) -> np.ndarray:
    """Linear interpolation of ``values`` ``(N, C)`` at the times ``grid``; outside ``t``'s span the end
    values are held, or ``outside`` (e.g. NaN) is returned when given."""
    return np.stack(
        [np.interp(grid, t, values[:, c], left=outside, right=outside) for c in range(values.shape[1])],
        axis=1,
    )


@dataclass(frozen=True)
class Phases:
    """Boolean masks ``(T,)`` of the three phases on the recording's clock."""

    calibration: np.ndarray
    still: np.ndarray
    walk: np.ndarray


def _moving_mean(x: np.ndarray, width: int) -> np.ndarray:
    width = max(int(width), 1)
    kernel = np.ones(width) / width
    padded = np.pad(x, (width // 2, width - 1 - width // 2), mode="edge")
    return np.convolve(padded, kernel, mode="valid")


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """The ``[start, end)`` sample ranges of the True runs of a boolean mask, in order."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], np.asarray(mask).astype(np.int8), [0]])))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def _close_gaps(mask: np.ndarray, width: int) -> np.ndarray:
    """Fill False runs shorter than ``width`` samples that lie between True samples."""
    out = mask.copy()
    for start, end in runs(~mask):
        if 0 < start and end < mask.shape[0] and end - start < width:
            out[start:end] = True
    return out


def detect_phases(
    acc: np.ndarray,
    gyr: np.ndarray,
    fs: float,
    *,
    window_s: float = 1.0,
    rotation_rad_s: float = 1.0,
    still_rad_s: float = 0.3,
    still_acc_std_mps2: float = 0.5,
    walk_acc_std_mps2: float = 0.6,
    min_phase_s: float = 2.0,
    walk: np.ndarray | None = None,
) -> Phases:
    """Find the calibration, still and walk phases from the motion itself (NumPy; concrete data).

    Over a sliding window of ``window_s``:

    - **calibration**: the mean rotation rate exceeds ``rotation_rad_s`` (the sensor is being turned
      through orientations; walking turns a handheld phone at a few tenths of a rad/s);
    - **still**: the mean rate is below ``still_rad_s`` and the specific force's standard deviation
      below ``still_acc_std_mps2`` (a phone held in the hand trembles at 0.05–0.25 rad/s, 0.1–0.4 m/s²);
    - **walk**: the specific force's standard deviation exceeds ``walk_acc_std_mps2`` outside the
      calibration, from the first such stretch of at least ``min_phase_s`` to the last sample that
      shows it (a pause inside the walk stays in it, so the track is one).

    Only still samples before the walk are kept as ``still`` (the pipeline aligns there), and runs
    shorter than ``min_phase_s`` are ignored. A ``walk`` mask, when known, replaces the detected one.
    """
    width = round(window_s * fs)
    rate = _moving_mean(np.linalg.norm(gyr, axis=1), width)
    norm = np.linalg.norm(acc, axis=1)
    mean = _moving_mean(norm, width)
    std = np.sqrt(np.maximum(_moving_mean(norm**2, width) - mean**2, 0.0))
    min_len = round(min_phase_s * fs)

    calibration = _drop_short(_close_gaps(rate > rotation_rad_s, width), min_len)
    if walk is None:
        moving = _drop_short((std > walk_acc_std_mps2) & ~_close_gaps(calibration, 2 * width), min_len)
        walk = np.zeros_like(moving)
        if moving.any():
            idx = np.flatnonzero(moving)
            walk[idx[0] : idx[-1] + 1] = True
    first_walk = int(np.argmax(walk)) if walk.any() else walk.shape[0]
    still = (rate < still_rad_s) & (std < still_acc_std_mps2) & ~calibration
    still = _drop_short(still, min_len) & (np.arange(walk.shape[0]) < first_walk)
    return Phases(calibration=calibration, still=still, walk=walk)


def _drop_short(mask: np.ndarray, min_len: int) -> np.ndarray:
    """Keep only True runs of at least ``min_len`` samples."""
    out = np.zeros_like(mask)
    for start, end in runs(mask):
        if end - start >= min_len:
            out[start:end] = True
    return out


def _span_mask(span: Span, t: np.ndarray, name: str, source: str) -> np.ndarray:
    if isinstance(span, np.ndarray) and span.dtype == bool:
        if span.shape != t.shape:
            raise ValueError(f"{source}: the {name} mask has shape {span.shape}, the clock {t.shape}")
        return span
    spans = [span] if isinstance(span, tuple) else list(span)
    mask = np.zeros(t.shape, bool)
    for item in spans:
        try:
            start, end = (float(x) for x in item)
        except (TypeError, ValueError):
            raise ValueError(
                f"{source}: {name} must be a boolean mask or (start, end) spans in seconds, got {item!r}"
            ) from None
        if not start < end:
            raise ValueError(
                f"{source}: the {name} span ({start}, {end}) is empty; give (start, end), start < end"
            )
        mask |= (t >= start) & (t <= end)
    return mask


def build_recording(
    streams: dict[str, tuple[np.ndarray, np.ndarray]],
    source: str,
    *,
    fs: float | None = None,
    max_gap_s: float = 0.25,
    min_duration_s: float = MIN_DURATION_S,
    calibration: Span | None = None,
    still: Span | None = None,
    walk: Span | None = None,
    phase_options: dict | None = None,
    pdr_preset: str = "paper",
) -> Recording:
    """One uniform-clock `Recording` from the ``acc``, ``gyr`` and ``mag`` streams ``{name: (t, values)}``.

    Args:
        streams: per stream, timestamps ``(N,)`` in s on a clock common to all streams, and values
            ``(N, 3)`` in pdrjax's units and body frame.
        source: the file name, for messages.
        fs: the output rate, Hz; default the fastest stream's median rate, rounded to 1 Hz.
        max_gap_s: the longest gap (or run of NaN readings) a stream may have.
        min_duration_s: the shortest overlap of the streams accepted, s (default `MIN_DURATION_S`).
        calibration, still, walk: each phase as a mask or ``(start, end)`` span(s) in seconds on the
            output clock; `detect_phases` finds the ones not given (``phase_options`` are its keywords).
        pdr_preset: ``Recording.pdr_preset``, the pipeline the recording gets by default (``"phone"`` for
            hand-held phones).

    The output clock starts at the latest stream start; ``t`` keeps the streams' time origin.
    """
    missing = [name for name in ("acc", "gyr", "mag") if name not in streams]
    if missing:
        raise ValueError(f"{source}: no {', '.join(missing)} readings in the file; pdrjax needs all three")
    checked = {
        name: check_stream(*streams[name], name, source, max_gap_s=max_gap_s)
        for name in ("acc", "gyr", "mag")
    }
    for name, (_, values) in checked.items():
        if values.shape[1] != 3:
            raise ValueError(f"{source}: the {name} stream has {values.shape[1]} axes, expected 3")
    if fs is None:
        fs = float(round(max(1.0 / np.median(np.diff(t)) for t, _ in checked.values())))
    if not fs > 0:
        raise ValueError(f"{source}: fs must be positive, got {fs}")
    start = max(t[0] for t, _ in checked.values())
    end = min(t[-1] for t, _ in checked.values())
    check_duration(end - start, source, what="the streams overlap for", min_duration_s=min_duration_s)
    # The tolerance keeps the last sample when (end − start)·fs is an integer up to rounding.
    grid = start + np.arange(int(np.floor((end - start) * fs + 1e-9)) + 1) / fs
    acc, gyr, mag = (resample(*checked[name], grid) for name in ("acc", "gyr", "mag"))

    given = {
        name: _span_mask(span, grid, name, source)
        for name, span in (("calibration", calibration), ("still", still), ("walk", walk))
        if span is not None
    }
    masks = dict(given)
    if len(given) < 3:
        detected = detect_phases(acc, gyr, fs, walk=given.get("walk"), **(phase_options or {}))
        for name in ("calibration", "still", "walk"):
            masks.setdefault(name, getattr(detected, name))
    return Recording(
        t=jnp.asarray(grid),
        acc=jnp.asarray(acc),
        gyr=jnp.asarray(gyr),
        mag=jnp.asarray(mag),
        fs=jnp.asarray(fs),
        calibration=jnp.asarray(masks["calibration"]),
        still=jnp.asarray(masks["still"]),
        walk=jnp.asarray(masks["walk"]),
        valid=jnp.ones(grid.shape, bool),
        pdr_preset=pdr_preset,
    )
