"""A generic loader for delimited text files (CSV, TSV, …) with one column per sensor axis.

The file is read with pandas. ``columns`` maps pdrjax's names to the file's columns, by header name or,
for a file without a header row, by 0-based position:

- ``acc_x``, ``acc_y``, ``acc_z``, ``gyr_x``, ``gyr_y``, ``gyr_z``, ``mag_x``, ``mag_y``, ``mag_z``: the
  nine axes, all required;
- ``t``: the time column shared by all streams, or per stream ``t_acc``, ``t_gyr``, ``t_mag`` (each
  stream uses its own time column when given, else ``t``).

``units`` names the unit of ``acc``, ``gyr`` and ``mag`` (`pdrjax.io.streams.UNITS` lists the accepted
names, e.g. ``"g"``, ``"deg/s"``, ``"nT"``); ``time_unit`` the time column's (``"s"``, ``"ms"``, ``"us"``,
``"ns"``).

**Multi-rate files.** Where the streams run at different rates, either each row holds one reading
of one stream with the others' cells empty (or NaN), or the slower streams' cells are empty on the rows
between their readings:

- with per-stream time columns, a stream's rows are those where its time cell is filled;
- with one shared ``t``, a stream's empty cells are isolated non-finite readings, dropped and bridged
  by `pdrjax.io.streams.check_stream` as long as no run is longer than ``max_gap_s``.

**Unreadable lines** (`pdrjax.io._text`). A line that is not text (binary garbage) and the last line
when it is cut short (fewer fields than the header: a file copied while being written) are dropped with
a warning and listed in `CsvReference.dropped_lines`; the gaps they leave are bridged up to
``max_gap_s``. Any other line with fewer fields than the header is an error naming it (pandas would pad
it with empty cells). The file may be gzip, bz2, xz or zip-compressed.

**Clock.** The recording keeps the file's time origin, on a uniform clock at ``fs`` (default the
fastest stream's median rate, rounded) by linear interpolation (`pdrjax.io.streams.build_recording`).

**Frame.** The columns are taken as they are: the body frame is the sensor's. Map (and negate, by
preprocessing the file) axes so that x is right, y forward and z up if the pipeline's heading is to
mean the walker's.

**Phases.** Detected by `pdrjax.io.streams.detect_phases` unless given as masks or ``(start, end)``
spans in seconds on the file's clock.

A preset fills ``columns``, ``units``, ``delimiter`` and ``time_unit`` for a known export:
``preset="xio_fusion"`` reads the x-io Fusion example files (``Time (s)``, ``Gyroscope X (deg/s)``, …,
``Accelerometer X (g)``, …, ``Magnetometer X (uT)``, …; sensor frame, z up when lying flat); explicit
arguments override a preset's entries.
"""

from __future__ import annotations

import csv as _csv
import io
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from pdrjax.io._text import TextLines, dropped_lines
from pdrjax.io.streams import UNITS, Span, build_recording, to_si
from pdrjax.types import Recording

__all__ = ["PRESETS", "XIO_FUSION_COLUMNS", "XIO_FUSION_UNITS", "CsvReference", "load_csv"]

_STREAMS = ("acc", "gyr", "mag")
_AXES = tuple(f"{s}_{a}" for s in _STREAMS for a in "xyz")
_TIMES = ("t", "t_acc", "t_gyr", "t_mag")

XIO_FUSION_COLUMNS: dict[str, str] = {
    "t": "Time (s)",
    **{f"gyr_{a}": f"Gyroscope {a.upper()} (deg/s)" for a in "xyz"},
    **{f"acc_{a}": f"Accelerometer {a.upper()} (g)" for a in "xyz"},
    **{f"mag_{a}": f"Magnetometer {a.upper()} (uT)" for a in "xyz"},
}
XIO_FUSION_UNITS: dict[str, str] = {"acc": "g", "gyr": "deg/s", "mag": "uT"}

# name -> (columns, units, delimiter, time_unit)
PRESETS: dict[str, tuple[dict[str, str], dict[str, str], str, str]] = {
    "xio_fusion": (XIO_FUSION_COLUMNS, XIO_FUSION_UNITS, ",", "s"),
}


@dataclass(frozen=True)
class CsvReference:
    """What the loader read from the file besides the recording.

    Attributes:
        columns: pdrjax name -> the file's column (header name or position) that was used.
        units: ``acc``/``gyr``/``mag`` -> the unit converted from.
        rates_hz: per stream, the median rate of its readings, Hz.
        extra: the file's other columns, as read (pandas; one row per data row kept), for reference
            signals the file carries.
        dropped_lines: ``{file name: line numbers}`` (1-based) of the lines dropped as unreadable (binary
            garbage, the last line cut short); empty when none was.
    """

    columns: dict[str, str | int]
    units: dict[str, str]
    rates_hz: dict[str, float]
    extra: pd.DataFrame
    dropped_lines: dict[str, tuple[int, ...]] = field(default_factory=dict)


def _guess_delimiter(line: str) -> str | None:
    counts = {d: line.count(d) for d in (",", ";", "\t", "|")}
    best = max(counts, key=counts.get)
    if counts[best]:
        return best
    return " " if len(line.split()) > 1 else None


def _splitter(delimiter: str):
    """A line's fields as pandas splits them: ``r"\\s+"`` on runs of whitespace, a longer delimiter as a
    regular expression, one character literally (quoted fields kept whole)."""
    if delimiter == r"\s+":
        return str.split
    if len(delimiter) > 1:
        return re.compile(delimiter).split

    def split(line: str) -> list[str]:
        return next(_csv.reader([line], delimiter=delimiter)) if '"' in line else line.split(delimiter)

    return split


def _read(
    path: Path, source: str, delimiter: str, header: bool, comment: str | None, needed: int
) -> tuple[pd.DataFrame, TextLines, np.ndarray | None]:
    """The file as pandas reads it, its lines, and the line number of each DataFrame row (None where they
    cannot be matched one to one)."""
    text = TextLines(path, source)
    split = _splitter(delimiter)
    rows = []  # (number, the line without its comment) of the lines pandas reads
    for number, line in text.data():
        content = line.split(comment, 1)[0] if comment else line
        if content.strip():
            rows.append((number, content))
    if not rows:
        raise ValueError(f"{source}: the file is empty")
    first_number, first = rows[0]
    if header and text.not_utf8(first_number):
        raise ValueError(
            f"{source}, line {first_number}: the header is not UTF-8 text ({first.strip()[:80]!r}); save the "
            "file as UTF-8"
        )
    # pandas pads a row with too few fields with NaN, so that a broken row would pass for empty cells:
    # only the last line may be short (cut while the file was written; dropped), any other is an error.
    width = len(split(first))
    kept = []
    for number, content in rows[1:] if header else rows:
        if text.drop_if_garbled(number):
            continue
        fields = split(content)
        if len(fields) < width and not text.cut_short(number, fields, width, numeric=False):
            raise ValueError(
                f"{source}, line {number}: {len(fields)} field(s) where the {'header' if header else 'first line'} "
                f"has {width}; expected {width} {delimiter!r}-separated fields on every line, got "
                f"{content.strip()[:80]!r} (a broken line, or the wrong delimiter?)"
            )
        if number not in text.dropped:
            kept.append(number)
    try:
        # The dropped lines are left empty, which pandas skips: its line numbers stay the file's.
        frame = pd.read_csv(
            io.StringIO(text.joined()), sep=delimiter, header=0 if header else None, comment=comment
        )
    except pd.errors.EmptyDataError:
        raise ValueError(f"{source}: the file is empty") from None
    except pd.errors.ParserError as exc:
        detail = str(exc).split("C error: ")[-1].strip()
        raise ValueError(
            f"{source}: the rows have different numbers of fields ({detail}) with delimiter {delimiter!r}; "
            "is the delimiter right, or is a line broken?"
        ) from None
    if frame.shape[1] == 1 and needed > 1:
        guess = _guess_delimiter(first.strip())
        hint = (
            f"; it looks {guess!r}-separated: pass delimiter={guess!r}"
            if guess and guess != delimiter
            else ""
        )
        raise ValueError(
            f"{source}: with delimiter {delimiter!r} the file parses into one column (its first line reads "
            f"{first.strip()[:80]!r}){hint}"
        )
    if frame.shape[0] == 0:
        raise ValueError(
            f"{source}: the file holds no data rows, only its header (line {first_number})"
            if header
            else f"{source}: the file holds no data rows"
        )
    if header:
        frame.columns = [str(c).strip() for c in frame.columns]
    return frame, text, np.asarray(kept) if len(kept) == frame.shape[0] else None


def _resolve(
    frame: pd.DataFrame, columns: Mapping[str, str | int], header: bool, source: str
) -> dict[str, str | int]:
    """pdrjax name -> the DataFrame's column label."""
    resolved = {}
    for name, column in columns.items():
        if isinstance(column, (bool, np.bool_)) or not isinstance(column, (str, int, np.integer)):
            raise TypeError(
                f"{source}: columns[{name!r}] must be a header name (str) or a 0-based position (int), got {column!r}"
            )
        if isinstance(column, str):
            if not header:
                raise ValueError(
                    f"{source}: columns[{name!r}] = {column!r} names a header column but header=False; give "
                    "positions (int) for a file without a header row"
                )
            if column.strip() not in frame.columns:
                raise ValueError(
                    f"{source}: column {column!r} ({name}) is not in the header; the file has the columns "
                    f"{list(frame.columns)}"
                )
            resolved[name] = column.strip()
        else:
            if not 0 <= int(column) < frame.shape[1]:
                raise ValueError(
                    f"{source}: columns[{name!r}] = {column} is not a column position; the file has "
                    f"{frame.shape[1]} columns (0 to {frame.shape[1] - 1})"
                )
            resolved[name] = frame.columns[int(column)]
    return resolved


def _numeric(
    frame: pd.DataFrame, label, name: str, header: bool, source: str, lines: np.ndarray | None
) -> np.ndarray:
    column = frame[label]
    if pd.api.types.is_numeric_dtype(column.dtype):
        return column.to_numpy(float)
    values = pd.to_numeric(column, errors="coerce")
    bad = values.isna() & column.notna() & (column.astype(str).str.strip() != "")
    if bad.any():
        row = int(np.flatnonzero(bad.to_numpy())[0])
        where = f"data row {row + 1}" + (" (after the header)" if header else "")
        line = "" if lines is None else f", line {lines[row]}"
        raise ValueError(
            f"{source}{line}: column {label!r} ({name}), {where}: {column.iloc[row]!r} is not a number"
        )
    return values.to_numpy(float)


def load_csv(
    path: str | Path,
    *,
    columns: Mapping[str, str | int] | None = None,
    units: Mapping[str, str] | None = None,
    preset: str | None = None,
    delimiter: str | None = None,
    time_unit: str | None = None,
    comment: str | None = None,
    header: bool | None = None,
    fs: float | None = None,
    max_gap_s: float = 0.25,
    calibration: Span | None = None,
    still: Span | None = None,
    walk: Span | None = None,
    phase_options: dict | None = None,
    pdr_preset: str = "paper",
) -> tuple[Recording, CsvReference]:
    """Load a delimited text file of accelerometer, gyroscope and magnetometer columns.

    Args:
        path: the file.
        columns: pdrjax name -> header name (str) or 0-based position (int); see the module docstring.
        units: unit names for ``acc``, ``gyr`` and ``mag`` (keys of `pdrjax.io.streams.UNITS`).
        preset: a name in `PRESETS` (``"xio_fusion"``) filling ``columns``, ``units``, ``delimiter`` and
            ``time_unit``; entries given explicitly override it.
        delimiter: the field separator (default ``","``; ``r"\\s+"`` for runs of whitespace).
        time_unit: the time columns' unit (default ``"s"``).
        comment: lines starting with this character are skipped.
        header: whether the first line names the columns; default: yes when any column is named.
        fs: the common rate, Hz; default the fastest stream's median rate, rounded.
        max_gap_s: the longest gap, or run of empty/NaN cells, a stream may have.
        calibration, still, walk: the phases as masks or ``(start, end)`` spans in seconds on the
            file's clock; default detected (`pdrjax.io.streams.detect_phases`, tuned by ``phase_options``).
        pdr_preset: the pipeline the recording gets by default (``Recording.pdr_preset``: ``"paper"``
            for a body-worn sensor, ``"phone"`` for a hand-held phone).

    Returns:
        ``(Recording, CsvReference)``.

    Raises:
        FileNotFoundError: no such file.
        TypeError: a column given as neither name nor position.
        ValueError: an unknown preset, name or unit; an empty file or one with only its header; a column
            missing from the file (the header is listed); the wrong delimiter; a line with fewer fields
            than the header (but the last, see below) or more; a non-numeric cell (with its line);
            timestamps not strictly increasing; a gap or run of NaN readings; a recording shorter than
            `pdrjax.io.streams.MIN_DURATION_S`.

    Warns:
        UserWarning: lines dropped as unreadable (see the module docstring), with their count and the
            first one; they are listed in `CsvReference.dropped_lines`.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"load_csv: {path} does not exist")
    source = f"load_csv: {path.name}"
    if preset is not None:
        if preset not in PRESETS:
            raise ValueError(f"{source}: unknown preset {preset!r}; the presets are {sorted(PRESETS)}")
        preset_columns, preset_units, preset_delimiter, preset_time = PRESETS[preset]
        columns = {**preset_columns, **(columns or {})}
        units = {**preset_units, **(units or {})}
        delimiter = preset_delimiter if delimiter is None else delimiter
        time_unit = preset_time if time_unit is None else time_unit
    delimiter = "," if delimiter is None else delimiter
    time_unit = "s" if time_unit is None else time_unit
    if not columns:
        raise ValueError(
            f"{source}: give columns={{'t': ..., 'acc_x': ..., …, 'mag_z': ...}} (header names or positions) "
            f"or a preset ({sorted(PRESETS)})"
        )
    unknown = sorted(set(columns) - set(_AXES) - set(_TIMES))
    if unknown:
        raise ValueError(
            f"{source}: unknown column name(s) {unknown}; pdrjax's names are {[*_TIMES, *_AXES]}"
        )
    missing = [name for name in _AXES if name not in columns]
    if missing:
        raise ValueError(f"{source}: columns has no {', '.join(missing)}; all nine axes are needed")
    untimed = [s for s in _STREAMS if f"t_{s}" not in columns and "t" not in columns]
    if untimed:
        raise ValueError(
            f"{source}: no time column for {', '.join(untimed)}: give columns['t'] (shared) or "
            f"{', '.join(repr(f't_{s}') for s in untimed)}"
        )
    units = dict(units or {})
    if sorted(units) != sorted(_STREAMS):
        raise ValueError(
            f"{source}: units must name exactly the units of 'acc', 'gyr' and 'mag', got {sorted(units)}; "
            f"accepted: {', '.join(f'{q}: {sorted(UNITS[q])}' for q in _STREAMS)}"
        )
    for quantity in _STREAMS:
        to_si(0.0, quantity, units[quantity], source)  # an unknown unit fails here, before reading
    time_scale = float(to_si(1.0, "time", time_unit, source))
    if header is None:
        header = any(isinstance(c, str) for c in columns.values())

    frame, text, lines = _read(path, source, delimiter, header, comment, needed=len(set(columns.values())))
    text.warn()
    labels = _resolve(frame, columns, header, source)
    cells = {name: _numeric(frame, label, name, header, source, lines) for name, label in labels.items()}

    streams, rates = {}, {}
    for s in _STREAMS:
        t = cells.get(f"t_{s}", cells.get("t")) * time_scale
        values = np.stack([cells[f"{s}_{a}"] for a in "xyz"], axis=1)
        if f"t_{s}" in cells:  # rows of other streams leave this stream's time empty
            rows = ~np.isnan(t)
            t, values = t[rows], values[rows]
        streams[s] = (t, to_si(values, s, units[s], source))
    recording = build_recording(
        streams,
        source,
        fs=fs,
        max_gap_s=max_gap_s,
        calibration=calibration,
        still=still,
        walk=walk,
        phase_options=phase_options,
        pdr_preset=pdr_preset,
    )
    for s, (t, values) in streams.items():
        finite = np.isfinite(values).all(axis=1)
        rates[s] = float(1.0 / np.median(np.diff(t[finite])))
    used = set(labels.values())
    reference = CsvReference(
        columns=dict(labels),
        units=units,
        rates_hz=rates,
        extra=frame[[c for c in frame.columns if c not in used]].copy(),
        dropped_lines=dropped_lines(text),
    )
    return recording, reference
