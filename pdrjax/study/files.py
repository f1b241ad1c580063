"""Files a study can trust: atomic writes, and checksummed files that prove they are whole.

`atomic_write` writes a temporary file beside the target, then renames it, so a reader (or a resumed
run) never sees a half-written file *from pdrjax*. That does not protect against what happens to a file
afterwards: a machine that dies while the file system flushes, a full disk, a copy interrupted between
machines. So every result file a run reads back (Monte Carlo chunks, ``study.json``, ``results.csv``, the
side tables, ``fit.json``) is written with `write_checked`: the data first, then a sidecar
``<name>.check.json`` holding its size, SHA-256 and row count (and the configuration hash where one
applies). The sidecar is written only after the data is in place, so a file without one is a write that
did not finish. `damage` says why a file cannot be trusted (or None); the readers recompute what is
damaged and say so (`log_damage`, a ``logging`` warning of the ``pdrjax.study`` logger).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from collections.abc import Callable, Mapping
from pathlib import Path

__all__ = [
    "CHECK_SUFFIX",
    "atomic_write",
    "check_path",
    "damage",
    "damaged_files",
    "log_damage",
    "read_check",
    "write_checked",
]

CHECK_SUFFIX = ".check.json"
"""The sidecar of ``results.csv`` is ``results.csv.check.json``."""

logger = logging.getLogger("pdrjax.study")


def atomic_write(path: str | Path, write: Callable[[Path], object]) -> Path:
    """Call ``write(temporary)`` and rename the temporary file onto ``path`` (same directory, same suffix)."""
    path = Path(path)
    temporary = path.with_name(f".{path.stem}.{os.getpid()}.tmp{path.suffix}")
    try:
        write(temporary)
        os.replace(temporary, path)
    finally:
        temporary.unlink(missing_ok=True)
    return path


def check_path(path: str | Path) -> Path:
    """The sidecar that proves ``path`` whole."""
    path = Path(path)
    return path.with_name(path.name + CHECK_SUFFIX)


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as file:
        for block in iter(lambda: file.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def write_checked(
    path: str | Path,
    write: Callable[[Path], object],
    *,
    rows: int | None = None,
    extra: Mapping[str, object] | None = None,
) -> Path:
    """`atomic_write` ``path``, then its sidecar (size, SHA-256, ``rows``, the ``extra`` entries)."""
    path = atomic_write(path, write)
    record = {"bytes": path.stat().st_size, "sha256": _sha256(path), "rows": rows, **dict(extra or {})}
    atomic_write(check_path(path), lambda tmp: tmp.write_text(json.dumps(record, indent=1, default=str)))
    return path


def read_check(path: str | Path) -> dict | None:
    """The sidecar record of ``path`` (``bytes``, ``sha256``, ``rows``, extras), or None when it is missing
    or unreadable."""
    try:
        record = json.loads(check_path(path).read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    return record if isinstance(record, dict) else None


def damage(
    path: str | Path, *, rows: int | None = None, extra: Mapping[str, object] | None = None
) -> str | None:
    """Why ``path`` cannot be trusted as `write_checked` wrote it, or None when it can.

    Args:
        path: the data file.
        rows: the row count it must hold (None: any).
        extra: sidecar entries that must hold these values (e.g. ``{"config_hash": ...}``).
    """
    path = Path(path)
    check = check_path(path)
    if not path.exists():
        return "the file is missing" + (
            f" (its checksum file {check.name} is there)" if check.exists() else ""
        )
    if not check.exists():
        return f"it has no checksum file {check.name} (the write did not finish, or an older pdrjax wrote it)"
    record = read_check(path)
    try:
        expected_bytes, expected_sha = int(record["bytes"]), str(record["sha256"])
    except (KeyError, TypeError, ValueError):
        return f"its checksum file {check.name} is damaged"
    size = path.stat().st_size
    if size != expected_bytes:
        return f"it has {size} bytes where {expected_bytes} were written"
    if _sha256(path) != expected_sha:
        return "its contents changed since they were written (SHA-256 mismatch)"
    if rows is not None and record.get("rows") != rows:
        return f"it holds {record.get('rows')} rows where {rows} are expected"
    for name, value in (extra or {}).items():
        if record.get(name) != value:
            return f"its {name} is {record.get(name)!r}, expected {value!r}"
    return None


def damaged_files(
    directory: str | Path, *, required: tuple[str, ...] = ("results.csv", "chunks/walks-*.csv")
) -> dict[Path, str]:
    """The files under ``directory`` (recursively) that are not whole, ``{data path: reason}``: every file
    with a sidecar, a sidecar whose file is gone, and every file matching a ``required`` pattern (a task's
    results table, a Monte Carlo chunk), which must have one."""
    directory = Path(directory)
    found: dict[Path, str] = {}
    paths = {
        check.with_name(check.name[: -len(CHECK_SUFFIX)]) for check in directory.rglob("*" + CHECK_SUFFIX)
    }
    for pattern in required:
        paths.update(directory.rglob(pattern))
    for path in sorted(paths):
        reason = damage(path)
        if reason is not None:
            found[path] = reason
    return found


def log_damage(path: Path, reason: str, action: str) -> None:
    """Say, on the ``pdrjax.study`` logger, that ``path`` was not trusted, why, and what is done instead."""
    logger.warning("%s is damaged: %s; %s", path, reason, action)
