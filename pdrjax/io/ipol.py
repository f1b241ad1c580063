"""Loader for the IPOL lower-back gait recordings (Voisard et al., IPOL 2023, article 497).

Each trial is a text file ``S-T_lb.txt`` (line 1 ``Acquisition frequency: 100 Hz``, a header line, then
tab-separated ``PacketCounter Acc_X Acc_Y Acc_Z Gyr_X Gyr_Y Gyr_Z Mag_X Mag_Y Mag_Z``: m/s², rad/s and
Xsens normalised magnetometer units) from an Xsens MTw at L5, and ``S-T.json`` with the hand-checked
gait events: ``TrialBoundaries``, ``UTurnBoundaries`` and ``LeftFootEvents`` / ``RightFootEvents`` as
[heel strike, toe off] pairs, all in samples of the packet counter.

Most files drop packets (61 of the 76 trials; gaps up to 12 samples, and one of 65 samples in trial
7-3) and a few repeat one. The loader
puts every trial on the uniform clock of the packet counter, ``t = counter / fs``, so that the labels
and the signals share it: repeated packets are dropped and missing ones linearly interpolated (marked
in `IpolReference.interpolated`, still ``valid``: a 0.1 s linear fill is harmless to the 3 Hz step
signal, and masking them would drop real peaks). A packet with a non-finite reading is filled the same
way; a gap or run of them longer than ``max_gap_s`` is refused (`pdrjax.io.streams.check_stream`), as
is a trial shorter than `pdrjax.io.streams.MIN_DURATION_S`.

**Unreadable lines** (`pdrjax.io._text`): a line that is not text (binary garbage) and the last line
when it is cut short are dropped with a warning, listed in `IpolReference.dropped_lines` and filled like
dropped packets; any other line that is not 10 numbers is an error naming it.

The body frame is the Xsens sensor frame as mounted (x roughly up, tilted; the mounting is not in the
data), not rotated into pdrjax's RFU frame: step detection uses only magnitudes, and the pipeline's
initial alignment takes the tilt from the still phase. ``still`` is the standing before the trial start,
``walk`` the labelled trial; there is no calibration phase.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from pdrjax.io._text import TextLines, dropped_lines, parse_table
from pdrjax.io.streams import check_duration, check_stream
from pdrjax.types import Recording

__all__ = ["IpolReference", "load_ipol"]

_COLUMNS = 10
_LAYOUT = "PacketCounter, Acc_X Acc_Y Acc_Z (m/s²), Gyr_X Gyr_Y Gyr_Z (rad/s), Mag_X Mag_Y Mag_Z"
_LABELS = ("TrialBoundaries", "UTurnBoundaries", "LeftFootEvents", "RightFootEvents")


@dataclass(frozen=True)
class IpolReference:
    """The hand-labelled events of one IPOL trial, in seconds on the recording's clock.

    Attributes:
        subject, trial: identifiers from the file name.
        heel_strikes_s: ``(N,)`` sorted heel strikes of both feet.
        left_s, right_s: ``(n, 2)`` [heel strike, toe off] of each foot.
        trial_s: ``(start, end)`` of the labelled walking bout (only it is scored).
        uturn_s: ``(start, end)`` of the U-turn.
        interpolated: ``(T,)`` True where a dropped packet was filled in.
        dropped_lines: ``{file name: line numbers}`` (1-based) of the lines dropped as unreadable (binary
            garbage, the last line cut short); empty when none was.
    """

    subject: int
    trial: int
    heel_strikes_s: np.ndarray
    left_s: np.ndarray
    right_s: np.ndarray
    trial_s: tuple[float, float]
    uturn_s: tuple[float, float]
    interpolated: np.ndarray
    dropped_lines: dict[str, tuple[int, ...]] = field(default_factory=dict)


def _events(value) -> np.ndarray:
    # The files store the event lists either as JSON arrays or as strings holding one.
    events = np.asarray(json.loads(value) if isinstance(value, str) else value, float)
    return events.reshape(-1, 2)


def _boundaries(value) -> tuple[float, float]:
    start, end = (float(x) for x in value)
    return start, end


def _read_labels(meta_path: Path, txt_name: str, fs: float) -> dict:
    """The labels of ``meta_path`` in seconds (keys: left, right, trial, uturn, subject, trial_id)."""
    where = f"load_ipol: {meta_path.name} (the labels of {txt_name})"
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise ValueError(f"{where}: not UTF-8 text; expected a JSON object") from None
    except json.JSONDecodeError as exc:
        raise ValueError(
            f"{where}, line {exc.lineno}, column {exc.colno}: not valid JSON ({exc.msg}); expected an object "
            f"with {', '.join(_LABELS)}"
        ) from None
    missing = [key for key in _LABELS if key not in meta] if isinstance(meta, dict) else list(_LABELS)
    if missing:
        raise ValueError(
            f"{where}: no {', '.join(missing)}; an IPOL label file is a JSON object with {', '.join(_LABELS)} "
            "(in samples of the packet counter)"
        )
    labels = {}
    for name, key, parse, expected in (
        ("left", "LeftFootEvents", _events, "[heel strike, toe off] pairs"),
        ("right", "RightFootEvents", _events, "[heel strike, toe off] pairs"),
        ("trial", "TrialBoundaries", _boundaries, "[start, end]"),
        ("uturn", "UTurnBoundaries", _boundaries, "[start, end]"),
        ("subject", "Subject", int, "an integer"),
        ("trial_id", "Trial", int, "an integer"),
    ):
        value = meta.get(key, -1)
        try:  # json.JSONDecodeError (a string that is not a JSON list) is a ValueError
            labels[name] = parse(value)
        except (TypeError, ValueError):
            raise ValueError(f"{where}: {key} is {str(value)[:60]!r}, expected {expected}") from None
    for name in ("left", "right"):
        labels[name] = labels[name] / fs
    labels["trial"] = tuple(x / fs for x in labels["trial"])
    labels["uturn"] = tuple(x / fs for x in labels["uturn"])
    return labels


def load_ipol(
    path: str | Path, *, mag_unit_uT: float = 1.0, max_gap_s: float = 1.0
) -> tuple[Recording, IpolReference]:
    """Load one IPOL trial (``…/S-T_lb.txt``; its ``S-T.json`` must sit beside it).

    Args:
        path: the ``_lb.txt`` file.
        mag_unit_uT: µT per Xsens normalised magnetometer unit (1 = the field magnitude where the
            sensor was calibrated). The default 1.0 leaves the readings in normalised units; pass the
            local field strength to get µT.
        max_gap_s: the longest run of dropped packets or non-finite readings filled in, s (default 1 s:
            the data set's longest gap is 0.65 s, in trial 7-3).

    Returns:
        ``(Recording, IpolReference)``.

    Raises:
        FileNotFoundError: the text file or its JSON is missing.
        ValueError: an empty file, a malformed header, a line that is not 10 numbers, a packet counter
            that goes backwards, a gap or run of non-finite readings longer than ``max_gap_s``, a trial
            shorter than `pdrjax.io.streams.MIN_DURATION_S`, or a label file that is not JSON or lacks a
            key, each with the file and, where it has one, the line.

    Warns:
        UserWarning: lines dropped as unreadable (see the module docstring), with their count and the
            first one; they are listed in `IpolReference.dropped_lines`.
    """
    path = Path(path)
    if not path.name.endswith("_lb.txt"):
        raise ValueError(f"load_ipol: expected an IPOL '<subject>-<trial>_lb.txt' file, got {path.name!r}")
    meta_path = path.with_name(path.name[: -len("_lb.txt")] + ".json")
    if not path.exists():
        raise FileNotFoundError(f"load_ipol: {path} does not exist")
    if not meta_path.exists():
        raise FileNotFoundError(f"load_ipol: the labels {meta_path.name} are missing beside {path}")
    where = f"load_ipol: {path}"
    text = TextLines(path, where)
    if not text.last:
        raise ValueError(f"{where}: the file is empty")
    first = text.line(1)
    try:
        fs = float(first.split(":")[1].split()[0])
    except (IndexError, ValueError):
        fs = float("nan")
    if not (np.isfinite(fs) and fs > 0):
        raise ValueError(
            f"{where}: line 1 should read 'Acquisition frequency: 100 Hz', got {first.strip()!r}"
        )
    raw, lines = parse_table(text, _COLUMNS, _LAYOUT, start=3, exact=True, separated="tab-separated")
    if raw.shape[0] == 0:
        raise ValueError(f"{where}: no readings after the two header lines (expected lines of {_LAYOUT})")
    text.warn()
    counter = raw[:, 0]
    if not np.isfinite(counter).all():
        row = int(np.flatnonzero(~np.isfinite(counter))[0])
        raise ValueError(f"{where}: the packet counter is {counter[row]} on line {lines[row]}")
    step = np.diff(counter)
    if (step < 0).any():
        row = int(np.flatnonzero(step < 0)[0])
        raise ValueError(f"{where}: the packet counter goes backwards at line {lines[row + 1]}")
    keep = np.concatenate([[True], step > 0])  # drop repeated packets
    counter, signals = counter[keep], raw[keep, 1:]
    # Readings that are not finite are missing packets too; check_stream refuses a run too long to fill.
    check_stream(counter / fs, signals, "sensor", where, max_gap_s=max_gap_s)
    finite = np.isfinite(signals).all(axis=1)
    counter, signals = counter[finite], signals[finite]
    grid = np.arange(counter[0], counter[-1] + 1)
    check_duration((grid[-1] - grid[0]) / fs, where, what=f"the recording ({grid.size} samples) lasts")
    filled = np.stack([np.interp(grid, counter, signals[:, i]) for i in range(signals.shape[1])], axis=1)
    interpolated = ~np.isin(grid, counter)

    labels = _read_labels(meta_path, path.name, fs)
    left, right, trial, uturn = labels["left"], labels["right"], labels["trial"], labels["uturn"]
    t = grid / fs
    walk = (t >= trial[0]) & (t <= trial[1])
    still = t < trial[0]
    recording = Recording(
        t=jnp.asarray(t),
        acc=jnp.asarray(filled[:, 0:3]),
        gyr=jnp.asarray(filled[:, 3:6]),
        mag=jnp.asarray(filled[:, 6:9] * mag_unit_uT),
        fs=jnp.asarray(fs),
        calibration=jnp.zeros(t.shape, bool),
        still=jnp.asarray(still),
        walk=jnp.asarray(walk),
        valid=jnp.ones(t.shape, bool),
    )
    reference = IpolReference(
        subject=labels["subject"],
        trial=labels["trial_id"],
        heel_strikes_s=np.sort(np.concatenate([left[:, 0], right[:, 0]])),
        left_s=left,
        right_s=right,
        trial_s=trial,
        uturn_s=uturn,
        interpolated=interpolated,
        dropped_lines=dropped_lines(text),
    )
    return recording, reference
