"""Merge the results of a multirun (or of any tree of task folders) into one table and its summary.

From the command line: ``python -m pdrjax.study.collect multirun/NAME`` writes ``collected.csv`` (every
row, with a ``job`` column) and ``collected_summary.csv`` (`summarize` per job and point) into that
folder.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pandas as pd

from pdrjax.study.figures import points_figure, save_figure
from pdrjax.study.files import atomic_write, damaged_files
from pdrjax.study.summary import PAPER_CLOSED_LOOP_PERCENT, summarize

__all__ = ["collect", "collect_summary", "main"]


def collect(directory: str | Path) -> pd.DataFrame:
    """Concatenate every finished ``results.csv`` under ``directory``, with a ``job`` column (the job's
    directory relative to ``directory``). Unfinished jobs (chunks only, no ``results.csv``) are left out.

    Every ``results.csv`` and every Monte Carlo chunk under ``directory`` must prove whole (its checksum
    sidecar, `pdrjax.study.files`): a table merged from a truncated or corrupted file would be silently
    short.

    Raises:
        FileNotFoundError: ``directory`` does not exist or holds no finished results.
        ValueError: a results table or chunk is damaged or has no sidecar (each named, with the reason).
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise FileNotFoundError(f"collect: {directory} is not a directory")
    damaged = damaged_files(directory)
    if damaged:
        listed = "; ".join(f"{path.relative_to(directory)}: {why}" for path, why in sorted(damaged.items()))
        raise ValueError(
            f"collect: {len(damaged)} damaged file(s) under {directory}: {listed}. Rerun each job's command "
            "(it recomputes only what is damaged), then collect again"
        )
    frames = []
    for path in sorted(directory.rglob("results.csv")):
        frame = pd.read_csv(path)
        job = pd.Series(str(path.parent.relative_to(directory)), index=frame.index, name="job")
        frames.append(pd.concat([job, frame], axis=1))  # not insert: a wide table warns of fragmentation
    if not frames:
        raise FileNotFoundError(f"collect: no finished results.csv under {directory}")
    return pd.concat(frames, ignore_index=True)


def collect_summary(table: pd.DataFrame) -> pd.DataFrame:
    """`summarize` of each job of a collected Monte Carlo table, the job's parameters beside it (every
    ``pdr.``/``sim.``/``magnetics.`` column that differs between the jobs)."""
    parameters = [
        c
        for c in table.columns
        if c.split(".", 1)[0] in ("pdr", "sim", "magnetics")
        and table.groupby("job")[c].nunique().max() <= 1
        and table[c].nunique(dropna=False) > 1
    ]
    frames = []
    for job, rows in table.groupby("job", sort=True):
        summary = summarize(rows)
        for name in reversed(parameters):
            if name not in summary:
                summary.insert(0, name, rows[name].iloc[0])
        summary.insert(0, "job", job)
        frames.append(summary)
    return pd.concat(frames, ignore_index=True)


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        raise SystemExit("usage: python -m pdrjax.study.collect MULTIRUN_DIR")
    directory = Path(argv[0])
    table = collect(directory)
    summary = collect_summary(table)
    for frame, name in ((table, "collected.csv"), (summary, "collected_summary.csv")):
        atomic_write(directory / name, lambda tmp, frame=frame: frame.to_csv(tmp, index=False))
    print(f"{len(table)} rows from {table['job'].nunique()} jobs -> {directory / 'collected.csv'}")
    print(f"summary per job and point -> {directory / 'collected_summary.csv'}")
    if summary["point"].nunique() == 1 and "closed_loop_percent" in table:
        labelled = summary.assign(job=summary["job"].map(_short_job_names(summary["job"])))
        figure = points_figure(labelled, "job", paper=PAPER_CLOSED_LOOP_PERCENT)
        print(f"medians per job -> {save_figure(figure, directory / 'collected.png')}")


def _short_job_names(jobs: pd.Series) -> dict[str, str]:
    """Job folder names without the overrides every job shares (``reading=x,study.num_walks=100`` → ``x``
    when only the reading differs)."""
    parts = {job: job.split(",") for job in dict.fromkeys(jobs)}
    shared = set.intersection(*(set(p) for p in parts.values())) if parts else set()
    names = {}
    for job, items in parts.items():
        kept = [item for item in items if item not in shared] or items
        names[job] = ",".join(item.split("=", 1)[1] if len(kept) == 1 else item for item in kept)
    return names


if __name__ == "__main__":
    main()
