"""The study figures: returned (no path), drawn into given axes, saved atomically, no backend set."""

import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from pdrjax.study.figures import (
    calibration_figure,
    error_distribution_figure,
    points_figure,
    save_figure,
    sweep_figure,
    trajectories_figure,
)

SCHEMES = ["uncalibrated", "online", "gyro_only"]


def _recording_and_fit():
    rng = np.random.default_rng(0)
    n = 60
    mag = rng.normal(size=(n, 3)) * 40.0 + 5.0
    calibration = np.arange(n) < 40
    valid = np.ones(n, bool)
    valid[3] = False
    recording = SimpleNamespace(mag=mag, calibration=calibration, valid=valid)
    fit = SimpleNamespace(correct=lambda m: (np.asarray(m) - 5.0) / 40.0 * 45.0, field=np.float64(45.0))
    return recording, fit


def _results_and_truth():
    t = np.linspace(0.0, 2 * np.pi, 50)
    truth = SimpleNamespace(
        position_m=np.stack([np.cos(t) - 1.0, np.sin(t), np.zeros_like(t)], axis=1) * 10.0,
        step_index=np.array([2, 10, 20, 30, 40, 0]),
        step_mask=np.array([True, True, True, True, True, False]),
    )
    results = {}
    for k, scheme in enumerate(SCHEMES):
        steps = 8
        positions = np.cumsum(np.full((steps, 2), 0.7 + 0.1 * k), axis=0)
        mask = np.arange(steps) < 6
        results[scheme] = SimpleNamespace(
            steps=SimpleNamespace(mask=mask),
            positions_m=positions,
            closed_loop_percent=np.float64(1.5 + k),
        )
    return results, truth


def _table():
    rows = [
        {"point": point, "walk": walk, "scheme": scheme, "closed_loop_percent": 1.0 + walk + 2 * k + point}
        for point in (0, 1)
        for walk in range(4)
        for k, scheme in enumerate(SCHEMES)
    ]
    return pd.DataFrame(rows)


def _summary():
    rows = [
        {"scheme": scheme, "alpha": alpha, "median": m, "ci_low": 0.8 * m, "ci_high": 1.2 * m}
        for k, scheme in enumerate(SCHEMES)
        for alpha in (0.5, 0.7, 0.9)
        for m in [1.0 + k + alpha]
    ]
    return pd.DataFrame(rows)


def _drawn(ax):
    return bool(ax.lines or ax.collections or ax.patches)


def test_each_figure_is_returned_without_a_path():
    recording, fit = _recording_and_fit()
    results, truth = _results_and_truth()
    figures = [
        calibration_figure(recording, fit),
        trajectories_figure(results, truth),
        error_distribution_figure(_table(), paper={"online": 2.0, "uncalibrated": 5.0}),
        error_distribution_figure(_table()),
        sweep_figure(_summary(), "alpha"),
    ]
    for fig in figures:
        assert isinstance(fig, Figure)
        assert fig.axes and all(_drawn(ax) for ax in fig.axes)
    assert len(figures[0].axes) == 4  # three projections and the |B| distribution
    assert figures[0].get_suptitle().startswith("Calibration phase")
    assert figures[2].axes[0].get_title() == "4 walks"


def test_figures_say_what_a_reader_needs():
    recording, fit = _recording_and_fit()
    results, truth = _results_and_truth()
    calibration = calibration_figure(recording, fit, title="walk 3, seed 0")
    assert "walk 3, seed 0" in calibration.get_suptitle()
    magnitude = calibration.axes[3]
    assert magnitude.get_xlabel() == "|B| (µT)"
    entries = {t.get_text().split(" (")[0] for t in magnitude.get_legend().get_texts()}
    assert entries == {"raw", "calibrated", "fitted |B| 45.0 µT"}
    # The trajectories name the walk, mark each end point and say how typical the walk is.
    tracks = trajectories_figure(results, truth, title="walk 3, seed 0", percentiles={"online": 12.0})
    ax = tracks.axes[0]
    assert ax.get_title() == "walk 3, seed 0"
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "online (2.50 %, percentile 12)" in labels and "true end" in labels and "start" in labels
    ends = [line for line in ax.lines if line.get_marker() == "o"]
    assert len(ends) == len(results)
    # The legend sits outside the axes, so it covers no track.
    FigureCanvasAgg(tracks).draw()
    assert ax.get_legend().get_window_extent().x0 >= ax.get_window_extent().x1
    # The error figure orders schemes as the paper does and labels its axis with the unit.
    table = _table().replace({"gyro_only": "initial"})
    errors = error_distribution_figure(table, paper={"online": 2.0})
    ax = errors.axes[0]
    assert [t.get_text() for t in ax.get_xticklabels()] == ["uncalibrated", "initial", "online"]
    assert ax.get_ylabel() == "closed-loop error (%)"


def test_figures_draw_into_given_axes():
    recording, fit = _recording_and_fit()
    results, truth = _results_and_truth()

    fig = Figure()
    axes = fig.subplots(2, 3)
    assert calibration_figure(recording, fit, ax=axes[0]) is fig
    assert all(_drawn(ax) for ax in axes[0]) and not any(_drawn(ax) for ax in axes[1])
    assert fig.get_suptitle() == ""  # not its figure: the title goes on an axes
    assert axes[0][1].get_title().startswith("Calibration phase")
    with pytest.raises(ValueError, match="three or four axes"):
        calibration_figure(recording, fit, ax=axes[1][:2])

    for draw in (
        lambda ax: trajectories_figure(results, truth, ax=ax),
        lambda ax: error_distribution_figure(_table(), paper={"uncalibrated": 5.0}, ax=ax),
        lambda ax: sweep_figure(_summary(), "alpha", ax=ax),
    ):
        fig = Figure()
        ax, other = fig.subplots(1, 2)
        assert draw(ax) is ax.figure
        assert _drawn(ax) and not _drawn(other)
        assert fig.get_suptitle() == ""


def test_sweep_figure_rejects_a_missing_parameter():
    with pytest.raises(ValueError, match="no column 'beta'"):
        sweep_figure(_summary(), "beta")


def test_save_figure_writes_a_png(tmp_path):
    results, truth = _results_and_truth()
    fig = trajectories_figure(results, truth)
    path = save_figure(fig, tmp_path / "sub" / "dir" / "tracks.png")
    assert path == tmp_path / "sub" / "dir" / "tracks.png"
    data = path.read_bytes()
    assert data.startswith(b"\x89PNG\r\n\x1a\n") and len(data) > 1000
    assert sorted(p.name for p in path.parent.iterdir()) == ["tracks.png"]  # no temporary left behind
    assert save_figure(fig, str(tmp_path / "again.png")).stat().st_size > 0  # still usable, str path


def test_import_sets_no_backend_and_no_pyplot():
    code = """
import sys
import matplotlib

def backend():
    rc = matplotlib.rcParams
    if hasattr(rc, "_get_backend_or_none"):
        return rc._get_backend_or_none()
    return dict.__getitem__(rc, "backend")

before = backend()
import pdrjax.study.figures
assert backend() == before, (before, backend())
assert "matplotlib.pyplot" not in sys.modules
"""
    subprocess.run([sys.executable, "-c", code], check=True, timeout=300)


def test_points_figure_draws_a_row_per_named_point_in_order():
    summary = pd.DataFrame(
        [
            {"point_name": name, "scheme": scheme, "median": m, "ci_low": 0.9 * m, "ci_high": 1.1 * m}
            for name, m in (("all_errors", 1.0), ("no_noise", 0.5), ("none", 0.2))
            for scheme in ("online", "uncalibrated", "initial")
        ]
    )
    fig = points_figure(summary, paper={"online": 0.34})
    ax = fig.axes[0]
    assert [t.get_text() for t in ax.get_yticklabels()] == ["all_errors", "no_noise", "none"]
    labels = ax.get_legend_handles_labels()[1]
    assert [x for x in labels if not x.startswith("paper")] == ["uncalibrated", "initial", "online"]
    assert "paper, online" in labels
    assert ax.get_xlabel() == "closed-loop error (%)" and ax.get_xscale() == "log"
    with pytest.raises(ValueError, match="no column 'job'"):
        points_figure(summary, "job")
