"""Reading the loaders' text files line by line, with one policy for the lines that cannot be read.

Every text loader (`load_ipin`, `load_ipol`, `load_tyrex`, `load_csv`) reads its files through `TextLines`,
which keeps each line's 1-based number for messages and applies the same rules:

- a line holding control characters (binary garbage from a storage or transfer fault), or a data line
  whose bytes are not UTF-8, is dropped; a file without a single text line is refused;
- the file's last line cut short (fewer fields than expected, or its final number cut off in a file that
  does not end with a newline: a file truncated, or copied while being written) is dropped;
- any other malformed line is an error naming the file, the line and what was expected.

Dropped lines are announced by `TextLines.warn` (one warning per file: how many, the first one, why) and
listed in the loader's reference (``dropped_lines``). Nothing is made up in their place: their readings are
missing, so the streams' own checks (`pdrjax.io.streams.check_stream`, ``max_gap_s``) refuse a loss too
long to bridge. gzip, bz2, xz and single-file zip data are decompressed (recognised by their first bytes);
a stream that ends early or is corrupt is refused, never read in part.
"""

from __future__ import annotations

import bz2
import gzip
import io
import lzma
import re
import warnings
import zipfile
import zlib
from collections import Counter
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

__all__ = ["CUT_SHORT", "NOT_TEXT", "TextLines", "dropped_lines", "first_bad", "parse_table"]

NOT_TEXT = "not text (binary garbage)"
CUT_SHORT = "cut short (the last line of a truncated file)"

# Text never holds C0 control characters other than tab, nor DEL; a carriage return is allowed only as
# the end of a CRLF line (stripped before this test). Non-UTF-8 bytes alone are not enough: a header or
# comment in Latin-1 is text, so only data lines are dropped for them (`TextLines.drop_if_garbled`).
_CONTROL = re.compile(r"[\x00-\x08\x0b-\x1f\x7f]")
# Compressed data, by its first bytes (bz2's include the block magic, so that no text line starting
# with "BZh" is taken for it).
_COMPRESSED = (
    (b"\x1f\x8b", "gzip", gzip.open),
    (b"BZh", "bz2", bz2.open),
    (b"\xfd7zXZ\x00", "xz", lzma.open),
)
# What a cut or corrupt compressed stream raises (gzip.BadGzipFile is an OSError); zipfile adds its own,
# and NotImplementedError / RuntimeError for an unsupported method or an encrypted member.
_DECOMPRESSION_ERRORS = (EOFError, OSError, zlib.error, lzma.LZMAError)
_ZIP_ERRORS = (*_DECOMPRESSION_ERRORS, zipfile.BadZipFile, NotImplementedError, RuntimeError)


def _decompress(data: bytes, where: str) -> bytes:
    """``data`` decompressed when it is gzip, bz2, xz or single-file zip data, else as it is."""
    if data.startswith(b"PK\x03\x04"):
        try:
            with zipfile.ZipFile(io.BytesIO(data)) as archive:
                names = archive.namelist()
                if len(names) != 1:
                    raise ValueError(f"{where}: the zip archive holds {len(names)} files, expected one")
                return archive.read(names[0])
        except _ZIP_ERRORS as exc:
            raise ValueError(f"{where}: the zip archive is truncated or corrupt ({exc})") from None
    found = [
        (kind, opener)
        for magic, kind, opener in _COMPRESSED
        if data.startswith(magic) and (kind != "bz2" or data[4:10] in (b"1AY&SY", b"\x17rE8P\x90"))
    ]
    if not found:
        return data
    kind, opener = found[0]
    try:
        with opener(io.BytesIO(data)) as f:
            return f.read()
    except _DECOMPRESSION_ERRORS as exc:
        # Read again line by line, only to say how far the data goes.
        complete = 0
        try:
            with opener(io.BytesIO(data)) as f:
                for line in f:
                    complete += line.endswith(b"\n")
        except _DECOMPRESSION_ERRORS:
            pass
        cause = (
            "stops before its end marker: the file is truncated"
            if isinstance(exc, EOFError)
            else "is corrupt"
        )
        raise ValueError(
            f"{where}: the {kind} data {cause} (after line {complete}; {exc}); download or compress the file "
            "again (pdrjax does not load part of a recording)"
        ) from None


class TextLines:
    """The lines of one text file, numbered from 1, and the lines dropped from it (see the module docstring).

    Args:
        path: the file (plain, or gzip/bz2/xz/zip-compressed).
        where: the start of every message about it (``"load_tyrex: walk: gyroscope.txt"``).

    Raises:
        ValueError: a folder, a truncated or corrupt compressed file, a UTF-16 file, or one with no text
            line.
    """

    def __init__(self, path: Path, where: str):
        self.name = path.name
        self.where = where
        if path.is_dir():
            raise ValueError(f"{where}: is a folder, expected a file")
        data = _decompress(path.read_bytes(), where)
        if data.startswith((b"\xff\xfe", b"\xfe\xff")):
            raise ValueError(f"{where}: the file is UTF-16 text; save it as UTF-8")
        if b"\n" not in data and b"\r" in data:  # classic Mac line ends
            data = data.replace(b"\r", b"\n")
        self.newline_at_end = data.endswith(b"\n")
        raw = data.split(b"\n")
        if self.newline_at_end:
            raw.pop()
        self.count = len(raw)
        self.dropped: dict[int, str] = {}
        self._text: dict[int, str] = {}
        self._garbled: set[int] = set()
        for number, line in enumerate(raw, start=1):
            line = line.removesuffix(b"\r")
            try:
                text = line.decode("utf-8")
            except UnicodeDecodeError:
                text = line.decode("utf-8", errors="replace")
                self._garbled.add(number)
            if _CONTROL.search(text):
                self.dropped[number] = NOT_TEXT
            else:
                self._text[number] = text.removeprefix("\ufeff") if number == 1 else text
        filled = [number for number, text in self._text.items() if text.strip()]
        if not filled and self.dropped:
            raise ValueError(
                f"{where}: not a text file (none of its {self.count} lines is text; is it the right file?)"
            )
        self.last = filled[-1] if filled else 0  # the last line that holds anything; 0: an empty file

    def line(self, number: int) -> str:
        """The text of line ``number`` ("" when the file has no such text line)."""
        return self._text.get(number, "")

    def data(self, start: int = 1) -> Iterator[tuple[int, str]]:
        """``(number, text)`` of the lines from ``start`` on that are text, not blank and not dropped."""
        for number, text in self._text.items():
            if number >= start and text.strip() and number not in self.dropped:
                yield number, text

    def not_utf8(self, number: int) -> bool:
        """Whether line ``number`` held bytes that are not UTF-8 (shown as U+FFFD in its text)."""
        return number in self._garbled

    def drop_if_garbled(self, number: int) -> bool:
        """For a data line: drop it, and say so, when its bytes are not UTF-8 text."""
        if number in self._garbled:
            self.dropped[number] = NOT_TEXT
            return True
        return False

    def cut_short(self, number: int, fields: Sequence[str], needed: int, *, numeric: bool = True) -> bool:
        """Whether line ``number``, with ``fields`` where ``needed`` are expected, is the file's last line cut
        short; if so it is dropped. Cut means: fewer fields than needed, or (``numeric``) its final field
        not a number in a file that does not end with a newline; every field before the final one must be
        a number (``numeric``), else the line is garbage, not a cut."""
        if number != self.last:
            return False
        bad = first_bad(fields) if numeric else None
        if bad is not None and bad != len(fields) - 1:
            return False
        if len(fields) < needed or (bad is not None and not self.newline_at_end):
            self.dropped[number] = CUT_SHORT
            return True
        return False

    @property
    def dropped_lines(self) -> tuple[int, ...]:
        """The numbers of the dropped lines, in order."""
        return tuple(sorted(self.dropped))

    def joined(self) -> str:
        """The whole text with every dropped line left empty, so that line numbers stay the file's."""
        return "".join(
            ("" if number in self.dropped else self._text.get(number, "")) + "\n"
            for number in range(1, self.count + 1)
        )

    def warn(self, listed: bool = True, stacklevel: int = 3) -> None:
        """One warning for the dropped lines, if any: how many, the first, why; raised at the loader's
        caller (``stacklevel`` counts this method and the loader). ``listed``: the loader's reference lists
        them (``dropped_lines``)."""
        if not self.dropped:
            return
        lines = self.dropped_lines
        if len(lines) == 1:
            what = f"1 unreadable line (line {lines[0]}): {self.dropped[lines[0]]}"
        else:
            reasons = Counter(self.dropped.values())
            why = "; ".join(f"{n} line{'s' if n > 1 else ''} {reason}" for reason, n in reasons.items())
            what = f"{len(lines)} unreadable lines (the first at line {lines[0]}): {why}"
        warnings.warn(
            f"{self.where}: dropped {what}"
            + ("; the reference's dropped_lines lists them" if listed else ""),
            UserWarning,
            stacklevel=stacklevel,
        )


def dropped_lines(*texts: TextLines | None) -> dict[str, tuple[int, ...]]:
    """``{file name: dropped line numbers}`` of the files that lost lines, for a reference's ``dropped_lines``."""
    return {text.name: text.dropped_lines for text in texts if text is not None and text.dropped}


def first_bad(fields: Sequence[str]) -> int | None:
    """The index of the first of ``fields`` that is not a number, None when all are."""
    for i, field in enumerate(fields):
        try:
            float(field)
        except ValueError:
            return i
    return None


def _lenient(field: str) -> float:
    try:
        return float(field)
    except ValueError:
        return float("nan")


def parse_table(
    text: TextLines,
    columns: int,
    layout: str,
    *,
    start: int = 1,
    exact: bool = False,
    separated: str = "space-separated",
) -> tuple[np.ndarray, np.ndarray]:
    """The whitespace-separated numeric table of ``text``'s data lines from line ``start`` on.

    The table is as wide as its first data line (exactly ``columns`` when ``exact``, at least ``columns``
    otherwise); the first ``columns`` fields of every line must be numbers (``nan``/``inf`` included), any
    further ones are kept, NaN where not a number.

    Returns:
        ``(rows (N, W), line numbers (N,))``.

    Raises:
        ValueError: a line with another number of fields or a field that is not a number, with the line,
        the column and ``layout`` (except the dropped lines: see `TextLines`).
    """
    rows: list[list[float]] = []
    numbers: list[int] = []
    width = None
    for number, line in text.data(start):
        if text.drop_if_garbled(number):
            continue
        fields = line.split()
        if width is None:
            if len(fields) < columns or (exact and len(fields) != columns):
                if text.cut_short(number, fields, columns):
                    continue
                raise ValueError(
                    f"{text.where} has {len(fields)} column(s), expected {columns} {separated} columns: "
                    f"{layout}; line {number} reads {line.strip()[:80]!r} (wrong delimiter or truncated lines?)"
                )
            width = len(fields)
        elif len(fields) != width:
            if len(fields) < width and text.cut_short(number, fields, width):
                continue
            raise ValueError(
                f"{text.where}, line {number}: the lines have different numbers of values (Expected {width} "
                f"fields in line {number}, saw {len(fields)}); expected {columns} {separated} columns: {layout}"
            )
        try:
            values = [float(x) for x in fields[:columns]]
        except ValueError:
            if text.cut_short(number, fields, width):
                continue
            bad = first_bad(fields[:columns])
            raise ValueError(
                f"{text.where}, line {number}, column {bad + 1}: {fields[bad]!r} is not a number; expected "
                f"{columns} {separated} columns: {layout}"
            ) from None
        rows.append(values + [_lenient(x) for x in fields[columns:]])
        numbers.append(number)
    return np.asarray(rows, float).reshape(len(rows), width or columns), np.asarray(numbers, int)
