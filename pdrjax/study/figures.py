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

__all__ = [
    "calibration_figure",
    "error_distribution_figure",
    "save_figure",
    "sweep_figure",
    "trajectories_figure",
]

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


def _figure_and_axes(ax: Axes | None, figsize: tuple[float, float]) -> tuple[Figure, Axes]:
    """The figure and axes to draw on: the given axes and their figure, or a new figure with one axes."""
    if ax is not None:
        return ax.figure, ax
    fig = Figure(figsize=figsize)
    return fig, fig.subplots()


def calibration_figure(recording, fit, *, ax: Sequence[Axes] | None = None) -> Figure:
    """The calibration-phase magnetometer samples before and after the ellipsoid correction (paper fig. 2).

    Three panels (x–y, x–z, y–z): ``ax`` is ``None`` (a new figure) or a sequence of three axes.
    """
    mask = np.asarray(recording.calibration & recording.valid)
    raw = np.asarray(recording.mag)[mask]
    corrected = np.asarray(fit.correct(recording.mag))[mask]
    if ax is None:
        fig = Figure(figsize=(12, 4))
        axes = list(fig.subplots(1, 3))
        own = True
    else:
        axes = list(ax)
        if len(axes) != 3:
            raise ValueError(f"calibration_figure: ax must be three axes, got {len(axes)}")
        fig = axes[0].figure
        own = False
    for panel, (i, j) in zip(axes, [(0, 1), (0, 2), (1, 2)], strict=True):
        panel.plot(raw[:, i], raw[:, j], ".", ms=1.5, color="tab:red", label="raw")
        panel.plot(corrected[:, i], corrected[:, j], ".", ms=1.5, color="tab:green", label="calibrated")
        panel.set_xlabel(f"m_{'xyz'[i]} (µT)")
        panel.set_ylabel(f"m_{'xyz'[j]} (µT)")
        panel.set_aspect("equal", adjustable="datalim")
        panel.grid(alpha=0.3)
    axes[0].legend(markerscale=6)
    field = float(fit.field)
    title = f"Calibration phase: raw vs corrected (|B| fitted {field:.1f} µT)"
    if own:
        fig.suptitle(title)
    else:
        axes[1].set_title(title)  # not our figure: the middle panel's title, not a suptitle
    return fig


def trajectories_figure(results: Mapping[str, object], truth, *, ax: Axes | None = None) -> Figure:
    """Dead-reckoned tracks of each scheme beside the true track (paper fig. 4)."""
    fig, ax = _figure_and_axes(ax, (6, 6))
    position = np.asarray(truth.position_m)
    walking = np.asarray(truth.step_index)[np.asarray(truth.step_mask)]
    span = slice(walking[0], walking[-1] + 1) if walking.size else slice(None)
    ax.plot(position[span, 0], position[span, 1], color="black", lw=2, label="truth")
    for scheme, result in results.items():
        mask = np.asarray(result.steps.mask)
        track = np.concatenate([np.zeros((1, 2)), np.asarray(result.positions_m)[mask]])
        label = f"{scheme} ({float(result.closed_loop_percent):.2f} %)"
        ax.plot(track[:, 0], track[:, 1], color=_COLORS.get(scheme), lw=1.2, label=label)
    ax.plot(0, 0, "k*", ms=10)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(title="scheme (closed-loop error)", fontsize=8)
    return fig


def error_distribution_figure(
    table: pd.DataFrame,
    *,
    metric: str = "closed_loop_percent",
    paper: Mapping[str, float] | None = None,
    ax: Axes | None = None,
) -> Figure:
    """Distribution of ``metric`` per scheme over the walks (first parameter point), with the paper's values."""
    first = table[table["point"] == table["point"].min()]
    schemes = list(dict.fromkeys(first["scheme"]))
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
            ax.plot(k, paper[scheme], "kD", ms=6, label="paper" if k == 1 else None)
    ax.set_yscale("log")
    ax.set_ylabel(metric.replace("_", " "))
    ax.set_title(f"{len(set(first['walk']))} walks")
    ax.grid(alpha=0.3, which="both")
    if paper:
        ax.legend()
    return fig


def sweep_figure(
    summary: pd.DataFrame,
    parameter: str,
    *,
    metric_label: str = "closed-loop error (%)",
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
