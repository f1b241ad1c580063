"""Figures of a study (matplotlib), returned rather than written, so that they work in a notebook.

Each figure function draws on a new :class:`matplotlib.figure.Figure` (or into the axes given as ``ax=``)
and returns that figure: in a notebook, ``fig = trajectories_figure(results, truth)`` shows it; to write it
to a file, ``save_figure(fig, "out.png")``. Nothing here sets a matplotlib backend or touches pyplot's
state: a figure made with ``Figure(...)`` needs no backend to be drawn or saved, and it is never added to
pyplot's list of figures (so it needs no closing).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from pdrjax.study.files import atomic_write
from pdrjax.study.summary import scheme_order

__all__ = [
    "calibration_figure",
    "error_distribution_figure",
    "points_figure",
    "save_figure",
    "sweep_figure",
    "trajectories_figure",
]

_METRIC_LABELS = {"closed_loop_percent": "closed-loop error (%)", "final_error_m": "end-point error (m)"}

_COLORS = {
    "uncalibrated": "tab:red",
    "initial": "tab:orange",
    "online": "tab:green",
    "gyro_only": "tab:blue",
    "mag_only": "tab:purple",
}


def save_figure(fig: Figure, path: str | Path) -> Path:
    """Write ``fig`` to ``path`` atomically (dpi 120, tight bounding box), creating the parent folders.

    The figure is left open: a ``Figure`` made without pyplot needs no closing, and a pyplot figure
    belongs to its caller.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=120, bbox_inches="tight"))


def _legend_outside(ax: Axes, **options) -> None:
    """The legend to the right of the axes, so that it covers no data."""
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, **options)


def _figure_and_axes(ax: Axes | None, figsize: tuple[float, float]) -> tuple[Figure, Axes]:
    """The figure and axes to draw on: the given axes and their figure, or a new figure with one axes."""
    if ax is not None:
        return ax.figure, ax
    fig = Figure(figsize=figsize)
    return fig, fig.subplots()


def calibration_figure(
    recording, fit, *, title: str | None = None, ax: Sequence[Axes] | None = None
) -> Figure:
    """The calibration-phase magnetometer samples before and after the ellipsoid correction (paper fig. 2),
    and the distribution of the field strength |B| before and after, beside the fitted |B|.

    With a hard iron of a few µT the raw and corrected clouds of the projections overlap; the |B| panel
    shows what the correction does then (the spread of |B| shrinks to the noise). Four panels (x–y, x–z,
    y–z, |B|): ``ax`` is ``None`` (a new figure), or a sequence of three axes (the projections only) or
    four. ``title`` (e.g. the walk and seed) goes before the fitted field in the title.
    """
    mask = np.asarray(recording.calibration & recording.valid)
    raw = np.asarray(recording.mag)[mask]
    corrected = np.asarray(fit.correct(recording.mag))[mask]
    if ax is None:
        fig = Figure(figsize=(16, 4.6), layout="constrained")
        axes = list(fig.subplots(1, 4))
        own = True
    else:
        axes = list(ax)
        if len(axes) not in (3, 4):
            raise ValueError(f"calibration_figure: ax must be three or four axes, got {len(axes)}")
        fig = axes[0].figure
        own = False
    for panel, (i, j) in zip(axes[:3], [(0, 1), (0, 2), (1, 2)], strict=True):
        panel.plot(raw[:, i], raw[:, j], ".", ms=1.5, color=_COLORS["uncalibrated"], label="raw")
        panel.plot(corrected[:, i], corrected[:, j], ".", ms=1.5, color=_COLORS["online"], label="calibrated")
        panel.set_xlabel(f"m_{'xyz'[i]} (µT)")
        panel.set_ylabel(f"m_{'xyz'[j]} (µT)")
        panel.set_aspect("equal", adjustable="datalim")
        panel.grid(alpha=0.3)
    axes[0].legend(markerscale=6, loc="upper left", bbox_to_anchor=(0.0, -0.18), ncols=2, frameon=False)
    field = float(fit.field)
    if len(axes) == 4:
        magnitude_raw, magnitude = np.linalg.norm(raw, axis=1), np.linalg.norm(corrected, axis=1)
        bins = np.linspace(
            min(magnitude_raw.min(), magnitude.min()), max(magnitude_raw.max(), magnitude.max()), 40
        )
        for values, scheme, label in (
            (magnitude_raw, "uncalibrated", "raw"),
            (magnitude, "online", "calibrated"),
        ):
            spread = np.std(values)
            axes[3].hist(
                values, bins=bins, color=_COLORS[scheme], alpha=0.6, label=f"{label} (σ {spread:.2f} µT)"
            )
        axes[3].axvline(field, color="black", lw=1, label=f"fitted |B| {field:.1f} µT")
        axes[3].set_xlabel("|B| (µT)")
        axes[3].set_ylabel("samples")
        axes[3].grid(alpha=0.3)
        axes[3].legend(loc="upper left", bbox_to_anchor=(0.0, -0.18), frameon=False)
    text = "Calibration phase: raw vs corrected" + (f", {title}" if title else "")
    text += f" (|B| fitted {field:.1f} µT)"
    if own:
        fig.suptitle(text)
    else:
        axes[1].set_title(text)  # not our figure: the middle panel's title, not a suptitle
    return fig


def trajectories_figure(
    results: Mapping[str, object],
    truth,
    *,
    title: str | None = None,
    percentiles: Mapping[str, float] | None = None,
    ax: Axes | None = None,
) -> Figure:
    """Dead-reckoned tracks of each scheme beside the true track (paper fig. 4), end points marked.

    ``title`` names the walk (e.g. ``"walk 0, seed 0"``); ``percentiles`` (per scheme, 0–100) say where
    this walk's closed-loop error lies among all walks of its study, so a reader can tell whether the walk
    shown is typical. The legend sits outside the axes (it never covers a track)."""
    fig, ax = _figure_and_axes(ax, (7.5, 6))
    position = np.asarray(truth.position_m)
    walking = np.asarray(truth.step_index)[np.asarray(truth.step_mask)]
    span = slice(walking[0], walking[-1] + 1) if walking.size else slice(None)
    ax.plot(position[span, 0], position[span, 1], color="black", lw=2, label="truth")
    ax.plot(*position[span][-1, :2], "ks", ms=6, mfc="none", label="true end")
    for scheme, result in results.items():
        mask = np.asarray(result.steps.mask)
        track = np.concatenate([np.zeros((1, 2)), np.asarray(result.positions_m)[mask]])
        label = f"{scheme} ({float(result.closed_loop_percent):.2f} %"
        if percentiles and scheme in percentiles:
            label += f", percentile {percentiles[scheme]:.0f}"
        color = _COLORS.get(scheme)
        line = ax.plot(track[:, 0], track[:, 1], color=color, lw=1.2, label=label + ")")[0]
        ax.plot(*track[-1], "o", ms=5, color=line.get_color())
    ax.plot(0, 0, "k*", ms=10, label="start")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    if title:
        ax.set_title(title)
    legend_title = "scheme (closed-loop error" + (", its percentile over the walks)" if percentiles else ")")
    _legend_outside(ax, title=legend_title, fontsize=8)
    return fig


def error_distribution_figure(
    table: pd.DataFrame,
    *,
    metric: str = "closed_loop_percent",
    paper: Mapping[str, float] | None = None,
    ax: Axes | None = None,
) -> Figure:
    """Distribution of ``metric`` per scheme over the walks (first parameter point), with the paper's
    values; schemes in the paper's order (uncalibrated, initial, online), then the others."""
    first = table[table["point"] == table["point"].min()]
    schemes = scheme_order(first["scheme"])
    data = [first.loc[first["scheme"] == s, metric].to_numpy(float) for s in schemes]
    fig, ax = _figure_and_axes(ax, (6, 4))
    ax.boxplot(data, showfliers=True)
    ax.set_xticks(range(1, len(schemes) + 1), schemes)
    for k, scheme in enumerate(schemes, start=1):
        ax.plot(
            np.full(data[k - 1].size, k) + np.linspace(-0.15, 0.15, data[k - 1].size),
            data[k - 1],
            ".",
            ms=3,
            alpha=0.4,
            color=_COLORS.get(scheme),
        )
        if paper and scheme in paper:
            ax.plot(
                k, paper[scheme], "kD", ms=6, label="paper" if not ax.get_legend_handles_labels()[0] else None
            )
    ax.set_yscale("log")
    ax.set_ylabel(_METRIC_LABELS.get(metric, metric.replace("_", " ")))
    ax.set_title(f"{len(set(first['walk']))} walks")
    ax.grid(alpha=0.3, which="both")
    if paper:
        _legend_outside(ax)
    return fig


def points_figure(
    summary: pd.DataFrame,
    label: str = "point_name",
    *,
    paper: Mapping[str, float] | None = None,
    metric_label: str = _METRIC_LABELS["closed_loop_percent"],
    ax: Axes | None = None,
) -> Figure:
    """Median and 95 % bootstrap CI of the median of each scheme, one row per named point (an ablation,
    a ledger of readings: ``label`` is the summary's column that names them, e.g. ``point_name`` or a
    collected multirun's ``job``), the paper's values as dashed lines. Rows in the summary's order."""
    if label not in summary:
        raise ValueError(f"points_figure: the summary has no column {label!r}")
    labels = list(dict.fromkeys(summary[label]))
    schemes = scheme_order(summary["scheme"])
    fig, ax = _figure_and_axes(ax, (7.5, 0.45 * len(labels) + 1.5))
    offsets = np.linspace(-0.25, 0.25, len(schemes)) if len(schemes) > 1 else np.zeros(1)
    for offset, scheme in zip(offsets, schemes, strict=True):
        rows = summary[summary["scheme"] == scheme].set_index(label).reindex(labels)
        y = np.arange(len(labels)) + offset
        error = [rows["median"] - rows["ci_low"], rows["ci_high"] - rows["median"]]
        ax.errorbar(rows["median"], y, xerr=error, fmt="o", ms=4, color=_COLORS.get(scheme), label=scheme)
        if paper and scheme in paper:
            ax.axvline(paper[scheme], color=_COLORS.get(scheme), ls="--", lw=1, label=f"paper, {scheme}")
    ax.set_yticks(np.arange(len(labels)), labels)
    ax.invert_yaxis()  # the first point on top
    ax.set_xscale("log")
    ax.set_xlabel(metric_label)
    ax.grid(alpha=0.3, which="both", axis="x")
    _legend_outside(ax, fontsize=8)
    return fig


def sweep_figure(
    summary: pd.DataFrame,
    parameter: str,
    *,
    metric_label: str = _METRIC_LABELS["closed_loop_percent"],
    ax: Axes | None = None,
) -> Figure:
    """Median (line) and 95 % bootstrap CI of the median (band) of each scheme against a swept parameter."""
    if parameter not in summary:
        raise ValueError(f"sweep_figure: the summary has no column {parameter!r}")
    fig, ax = _figure_and_axes(ax, (6, 4))
    for scheme, group in summary.groupby("scheme", sort=False):
        # Other swept parameters are averaged over (one line per scheme).
        g = group.groupby(parameter)[["median", "ci_low", "ci_high"]].mean().sort_index()
        x = g.index.to_numpy(float)
        ax.plot(x, g["median"], "o-", color=_COLORS.get(scheme), label=scheme)
        ax.fill_between(x, g["ci_low"], g["ci_high"], color=_COLORS.get(scheme), alpha=0.2)
    ax.set_xlabel(parameter)
    ax.set_ylabel(metric_label)
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    return fig
