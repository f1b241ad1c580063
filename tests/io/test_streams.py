"""pdrjax.io.streams on synthetic arrays: units, stream checks, the common clock, phase detection and spans."""

import numpy as np
import pytest

from pdrjax.io.streams import (
    MIN_DURATION_S,
    UNITS,
    build_recording,
    check_duration,
    check_stream,
    detect_phases,
    to_si,
)

FS = 100.0
SRC = "test: synthetic.txt"


def _session(seed: int = 0):
    """Rotate (0–10 s, ~2 rad/s), rest (10–20 s), walk (20–40 s, 2 Hz steps), at 100 Hz."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(40 * FS)) / FS
    rotate, walking = t < 10, t >= 20
    gyr = rng.normal(0.0, 0.01, (t.size, 3))
    gyr[rotate] += [1.2, -1.0, 1.2]
    gyr[walking] += 0.15 * np.sin(2 * np.pi * 1.0 * t[walking])[:, None]
    acc = np.tile([0.0, 0.0, 9.81], (t.size, 1)) + rng.normal(0.0, 0.03, (t.size, 3))
    acc[walking, 2] += 2.0 * np.sin(2 * np.pi * 2.0 * t[walking])
    mag = np.tile([0.0, 20.0, -40.0], (t.size, 1)) + rng.normal(0.0, 0.3, (t.size, 3))
    return t, acc, gyr, mag


def _streams(t, acc, gyr, mag):
    return {"acc": (t, acc), "gyr": (t, gyr), "mag": (t, mag)}


def test_to_si_converts_and_names_the_accepted_units():
    np.testing.assert_allclose(to_si([1.0, 2.0], "acc", "g"), [9.80665, 19.6133])
    np.testing.assert_allclose(to_si(180.0, "gyr", "deg/s"), np.pi)
    np.testing.assert_allclose(to_si(50_000.0, "mag", "nT"), 50.0)
    np.testing.assert_allclose(to_si(1500.0, "time", "ms"), 1.5)
    assert all(to_si(1.0, q, unit) > 0 for q, table in UNITS.items() for unit in table)
    with pytest.raises(ValueError, match=r"src: unknown mag unit 'tesla'; expected one of \['G', 'gauss'"):
        to_si(1.0, "mag", "tesla", "src")
    with pytest.raises(
        ValueError, match=r"unknown quantity 'baro'; expected one of \['acc', 'gyr', 'mag', 'time'\]"
    ):
        to_si(1.0, "baro", "hPa", "src")


def test_check_stream_drops_isolated_nan_and_refuses_what_cannot_be_repaired():
    t = np.arange(100) / FS
    values = np.ones((100, 3))
    values[[10, 50]] = np.nan
    kept_t, kept = check_stream(t, values, "acc", SRC, max_gap_s=0.25)
    assert kept_t.size == 98 and np.isfinite(kept).all() and 0.1 not in kept_t
    with pytest.raises(
        ValueError, match=r"synthetic\.txt: the acc stream has 5 samples; at least 10.*truncated"
    ):
        check_stream(t[:5], values[:5], "acc", SRC, max_gap_s=0.25)
    bad_t = t.copy()
    bad_t[3] = np.nan
    with pytest.raises(ValueError, match="non-finite timestamp at sample 3"):
        check_stream(bad_t, values, "acc", SRC, max_gap_s=0.25)
    with pytest.raises(ValueError, match=r"timestamp repeats at sample 8 \(0\.070000 s then 0\.070000 s\)"):
        check_stream(np.insert(t, 7, t[7])[:100], values, "acc", SRC, max_gap_s=0.25)
    with pytest.raises(ValueError, match=r"timestamp goes backwards at sample 21.*strictly increasing"):
        check_stream(t[np.r_[0:20, 30, 20:30, 31:100]], values[:100], "acc", SRC, max_gap_s=0.25)
    run = np.ones((100, 3))
    run[20:60] = np.nan
    with pytest.raises(ValueError, match=r"non-finite readings for 0\.410 s from 0\.190 s.*max_gap_s=0\.25"):
        check_stream(t, run, "gyr", SRC, max_gap_s=0.25)
    gap_t = np.concatenate([t[:50], t[50:] + 1.0])
    with pytest.raises(ValueError, match=r"mag stream has no samples for 1\.010 s from 0\.490 s"):
        check_stream(gap_t, np.ones((100, 3)), "mag", SRC, max_gap_s=0.25)
    with pytest.raises(ValueError, match="no finite reading"):
        check_stream(t, np.full((100, 3), np.nan), "mag", SRC, max_gap_s=0.25)


def test_build_recording_puts_streams_on_the_fastest_clock_over_their_overlap():
    # Linear signals interpolate exactly; the magnetometer runs at a quarter of the rate and starts later.
    t_fast = 1.0 + np.arange(1000) / FS
    t_slow = 1.3 + np.arange(240) / 25.0
    line = lambda t: np.stack([t, 2 * t, -t], axis=1)  # noqa: E731
    recording = build_recording(
        {"acc": (t_fast, line(t_fast)), "gyr": (t_fast, 0.1 * line(t_fast)), "mag": (t_slow, line(t_slow))},
        SRC,
        calibration=[],
        still=[],
        walk=[],
    )
    t = np.asarray(recording.t)
    assert float(recording.fs) == 100.0 and t[0] == pytest.approx(1.3) and t[-1] <= t_slow[-1] + 1e-12
    np.testing.assert_allclose(np.diff(t), 0.01, atol=1e-12)
    for name, scale in (("acc", 1.0), ("gyr", 0.1), ("mag", 1.0)):
        np.testing.assert_allclose(np.asarray(getattr(recording, name)), scale * line(t), atol=1e-9)
    assert np.asarray(recording.valid).all() and not np.asarray(recording.walk).any()
    assert float(build_recording(_streams(*_session()), SRC, fs=50.0, walk=[]).fs) == 50.0


def test_build_recording_errors():
    t, acc, gyr, mag = _session()
    with pytest.raises(ValueError, match="no gyr, mag readings in the file; pdrjax needs all three"):
        build_recording({"acc": (t, acc)}, SRC)
    with pytest.raises(ValueError, match="the mag stream has 2 axes, expected 3"):
        build_recording({"acc": (t, acc), "gyr": (t, gyr), "mag": (t, mag[:, :2])}, SRC)
    with pytest.raises(ValueError, match="fs must be positive"):
        build_recording(_streams(t, acc, gyr, mag), SRC, fs=0.0)
    with pytest.raises(ValueError, match=r"overlap for 2\.99 s, shorter than min_duration_s=5\.0"):
        build_recording({"acc": (t, acc), "gyr": (t, gyr), "mag": (t[:300], mag[:300])}, SRC)
    with pytest.raises(ValueError, match=r"the still mask has shape \(3,\), the clock \(4000,\)"):
        build_recording(_streams(t, acc, gyr, mag), SRC, still=np.ones(3, bool))
    with pytest.raises(ValueError, match=r"the walk span \(30\.0, 20\.0\) is empty"):
        build_recording(_streams(t, acc, gyr, mag), SRC, walk=(30.0, 20.0))
    with pytest.raises(ValueError, match="calibration must be a boolean mask or \\(start, end\\) spans"):
        build_recording(_streams(t, acc, gyr, mag), SRC, calibration=["start"])


def test_detected_phases_on_a_rotate_rest_walk_session():
    t, acc, gyr, mag = _session()
    phases = detect_phases(acc, gyr, FS)
    for mask, (start, end) in (
        (phases.calibration, (0, 10)),
        (phases.still, (10, 20)),
        (phases.walk, (20, 40)),
    ):
        inside = (t >= start + 1.0) & (t < end - 1.0)  # a window's width of slack at each edge
        outside = (t < start - 1.0) | (t >= end + 1.0)
        assert mask[inside].all() and not mask[outside].any(), (start, end)
    # The same through build_recording, which detects what is not given.
    recording = build_recording(_streams(t, acc, gyr, mag), SRC)
    np.testing.assert_array_equal(np.asarray(recording.walk), phases.walk[: recording.t.shape[0]])


def test_given_phases_override_detection():
    t, acc, gyr, mag = _session()
    still = (t > 12.0) & (t < 14.0)
    recording = build_recording(
        _streams(t, acc, gyr, mag),
        SRC,
        walk=[(22.0, 25.0), (30.0, 31.0)],
        still=still,
        calibration=(1.0, 2.0),
    )
    grid = np.asarray(recording.t)
    np.testing.assert_array_equal(
        np.asarray(recording.walk), ((grid >= 22) & (grid <= 25)) | ((grid >= 30) & (grid <= 31))
    )
    np.testing.assert_array_equal(np.asarray(recording.still), still)
    np.testing.assert_array_equal(np.asarray(recording.calibration), (grid >= 1) & (grid <= 2))
    # A given walk also moves the detected still phase: only rest before the walk counts.
    early = build_recording(_streams(t, acc, gyr, mag), SRC, walk=(15.0, 40.0))
    early_t = np.asarray(early.t)[np.asarray(early.still)]
    assert early_t.size and early_t.max() < 15.0
    # Empty span lists are "no such phase".
    none = build_recording(_streams(t, acc, gyr, mag), SRC, calibration=[], still=[], walk=[])
    assert not any(np.asarray(getattr(none, p)).any() for p in ("calibration", "still", "walk"))


def test_one_minimum_duration_and_no_reshape_of_nothing():
    # An empty stream (a header-only file) is refused by its count, before any reshape of no values.
    with pytest.raises(
        ValueError, match=r"synthetic\.txt: the acc stream has 0 samples; at least 10 are needed"
    ):
        check_stream(np.zeros(0), np.zeros(0), "acc", SRC, max_gap_s=0.25)
    # The one minimum all loaders apply: build_recording's overlap and the loaders without one.
    assert MIN_DURATION_S == 5.0
    check_duration(MIN_DURATION_S, SRC)
    with pytest.raises(
        ValueError,
        match=r"^test: synthetic\.txt: the recording lasts 4\.99 s, shorter than min_duration_s=5\.0 \(is the file "
        r"truncated\?\)$",
    ):
        check_duration(4.99, SRC)
    with pytest.raises(
        ValueError, match=r"the streams overlap for 0\.00 s, shorter than min_duration_s=5\.0"
    ):
        check_duration(-1.0, SRC, what="the streams overlap for")
    with pytest.raises(ValueError, match="lasts nan s"):
        check_duration(float("nan"), SRC)
