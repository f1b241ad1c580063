"""Summaries of a Monte Carlo table: per-scheme statistics, the paper's ordering, table 1 as markdown."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

__all__ = [
    "PAPER_CLOSED_LOOP_PERCENT",
    "bootstrap_ci",
    "frame_markdown",
    "ordering_fraction",
    "scheme_order",
    "summarize",
    "table_markdown",
]

# The paper's table 1: closed-loop error of the 350 m walk, % of the distance.
PAPER_CLOSED_LOOP_PERCENT = {"uncalibrated": 6.51, "initial": 3.14, "online": 0.34}
PAPER_ORDER = ("uncalibrated", "initial", "online")


def bootstrap_ci(
    values: np.ndarray, statistic=np.median, *, level: float = 0.95, resamples: int = 2000, seed: int = 0
) -> tuple[float, float]:
    """Percentile bootstrap confidence interval of ``statistic`` (deterministic for a seed)."""
    values = np.asarray(values, float)
    values = values[np.isfinite(values)]
    if values.size == 0:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    draws = rng.choice(values, size=(resamples, values.size), replace=True)
    stats = statistic(draws, axis=1)
    tail = 100 * (1 - level) / 2
    low, high = np.percentile(stats, [tail, 100 - tail])
    return float(low), float(high)


def _parameter_columns(table: pd.DataFrame) -> list[str]:
    """The parameters that tell the points apart (those a grid swept): every parameter column
    (``pdr.``, ``sim.``, ``magnetics.``) whose value differs between points; for named points (an
    ablation) their ``point_name`` instead."""
    if "point_name" in table.columns:
        return ["point_name"]
    groups = ("pdr", "sim", "magnetics")
    candidates = [c for c in table.columns if c.split(".", 1)[0] in groups]
    per_point = table.groupby("point")[candidates].first() if candidates else None
    return [c for c in candidates if per_point[c].nunique(dropna=False) > 1]


def _cell(value) -> str:
    return f"{value:g}" if isinstance(value, int | float | np.number) else str(value)


def ordering_fraction(
    table: pd.DataFrame, order: Sequence[str] = PAPER_ORDER, metric: str = "closed_loop_percent"
) -> pd.Series:
    """Per parameter point, the fraction of walks in which ``metric`` strictly decreases along ``order``."""
    missing = [s for s in order if s not in set(table["scheme"])]
    if missing:
        raise ValueError(f"ordering_fraction: the table has no rows for scheme(s) {missing}")
    wide = table.pivot_table(index=["point", "walk"], columns="scheme", values=metric)
    holds = np.ones(len(wide), bool)
    for better, worse in zip(order[1:], order[:-1], strict=True):
        holds &= (wide[worse] > wide[better]).to_numpy()
    return pd.Series(holds, index=wide.index).groupby(level="point").mean().rename("ordering_fraction")


def summarize(table: pd.DataFrame, metric: str = "closed_loop_percent", seed: int = 0) -> pd.DataFrame:
    """Median, IQR, mean and a 95 % bootstrap CI of the median of ``metric`` per point and scheme.

    Columns: the point's parameter values, ``scheme``, ``n``, ``median``, ``q1``, ``q3``, ``iqr``,
    ``mean``, ``ci_low``, ``ci_high``, ``paper`` (table 1's value for the closed-loop error), and
    ``ordering_fraction`` (of the point) when the three paper schemes are present.
    """
    if metric not in table.columns:
        raise ValueError(f"summarize: no column {metric!r} in the table")
    parameters = _parameter_columns(table)
    rows = []
    for (point, scheme), group in table.groupby(["point", "scheme"], sort=True):
        values = group[metric].to_numpy(float)
        q1, median, q3 = np.nanpercentile(values, [25, 50, 75])
        low, high = bootstrap_ci(values, seed=seed)
        row = {"point": point, **{p: group[p].iloc[0] for p in parameters}, "scheme": scheme}
        row.update(
            n=int(np.isfinite(values).sum()),
            median=median,
            q1=q1,
            q3=q3,
            iqr=q3 - q1,
            mean=float(np.nanmean(values)),
            ci_low=low,
            ci_high=high,
            paper=PAPER_CLOSED_LOOP_PERCENT.get(scheme, np.nan)
            if metric == "closed_loop_percent"
            else np.nan,
        )
        rows.append(row)
    summary = pd.DataFrame(rows)
    if set(PAPER_ORDER) <= set(table["scheme"]):
        summary = summary.merge(ordering_fraction(table, metric=metric).reset_index(), on="point")
    rank = {s: i for i, s in enumerate(scheme_order(sorted(set(summary["scheme"]))))}
    summary["_order"] = summary["scheme"].map(rank)
    return summary.sort_values(["point", "_order"]).drop(columns="_order").reset_index(drop=True)


def scheme_order(schemes: Sequence[str]) -> list[str]:
    """The distinct ``schemes`` in the paper's order (uncalibrated, initial, online), then the others as
    they come: how tables and figures list them."""
    present = list(dict.fromkeys(schemes))
    return [s for s in PAPER_ORDER if s in present] + [s for s in present if s not in PAPER_ORDER]


def table_markdown(summary: pd.DataFrame, metric_label: str = "closed-loop error, %") -> str:
    """Table 1 as markdown: one line per point and scheme, beside the paper's value."""
    parameters = _parameter_columns(summary)
    header = [
        *parameters,
        "scheme",
        "n",
        f"median ({metric_label})",
        "IQR",
        "mean",
        "95 % CI of median",
        "paper",
    ]
    if "ordering_fraction" in summary:
        header.append("ordering holds")
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for _, row in summary.iterrows():
        cells = [_cell(row[p]) for p in parameters]
        cells += [
            row["scheme"],
            str(row["n"]),
            f"{row['median']:.2f}",
            f"{row['q1']:.2f}–{row['q3']:.2f}",
            f"{row['mean']:.2f}",
            f"{row['ci_low']:.2f}–{row['ci_high']:.2f}",
            "" if np.isnan(row["paper"]) else f"{row['paper']:.2f}",
        ]
        if "ordering_fraction" in summary:
            cells.append(f"{100 * row['ordering_fraction']:.0f} %")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def frame_markdown(frame: pd.DataFrame, digits: int = 2) -> str:
    """Any table as markdown, numbers rounded to ``digits`` (no extra dependency)."""

    def cell(value) -> str:
        if isinstance(value, float | np.floating):
            return "" if np.isnan(value) else f"{value:.{digits}f}"
        return str(value)

    lines = ["| " + " | ".join(map(str, frame.columns)) + " |", "|" + "---|" * len(frame.columns)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in frame.itertuples(index=False)]
    return "\n".join(lines) + "\n"
