import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest
import scipy.signal

from pdrjax.pdr import butter2_lowpass, detect_steps, filtfilt
from pdrjax.sim import Scenario, rectangle, simulate


def test_butterworth_and_filtfilt_match_scipy():
    b, a = butter2_lowpass(3.0, 100.0)
    b_ref, a_ref = scipy.signal.butter(2, 3.0 / 50.0)
    np.testing.assert_allclose(b, b_ref, atol=1e-15)
    np.testing.assert_allclose(a, a_ref, atol=1e-15)
    x = np.random.default_rng(0).normal(size=700) + 9.8
    np.testing.assert_allclose(
        filtfilt(b, a, jnp.asarray(x)), scipy.signal.filtfilt(b_ref, a_ref, x), atol=1e-11
    )


def gait_signal(num, fs, cadence_hz, amplitude=2.0, noise=0.0, seed=0):
    """|a| of a level walker: gravity plus a vertical oscillation at the step frequency (peaks at steps)."""
    t = np.arange(num) / fs
    vertical = 9.81 + amplitude * np.cos(2 * np.pi * cadence_hz * t)
    rng = np.random.default_rng(seed)
    acc = np.stack([0.3 * np.sin(np.pi * cadence_hz * t), np.zeros(num), vertical], axis=1)
    return acc + noise * rng.normal(size=acc.shape), t


def test_synthetic_gait_gives_the_right_step_count_and_times():
    fs, cadence = 100.0, 1.8
    acc, t = gait_signal(2000, fs, cadence, noise=0.05)
    steps = detect_steps(acc, fs=fs, delay_s=0.0)
    # Peaks at t = k / cadence; the first (t = 0) and last are at the edges and have no neighbour.
    expected = np.arange(1, int(t[-1] * cadence) + 1) / cadence
    detected = np.asarray(steps.times)[np.asarray(steps.mask)]
    assert len(detected) == len(expected)
    np.testing.assert_allclose(detected, expected, atol=1.5 / fs)  # zero-phase filter: on the sample grid


def test_minimum_interval_merges_double_peaks():
    fs = 100.0
    acc, _ = gait_signal(1000, fs, 4.0, amplitude=1.0)  # peaks every 0.25 s
    fast = detect_steps(acc, fs=fs, min_interval_s=0.1, cutoff_hz=8.0)
    slow = detect_steps(acc, fs=fs, min_interval_s=0.35, cutoff_hz=8.0)
    assert int(fast.num_steps) > 1.8 * int(slow.num_steps)
    gaps = np.diff(np.asarray(slow.times)[np.asarray(slow.mask)])
    assert gaps.min() > 0.35


def test_absolute_threshold_is_the_papers_rule():
    acc, _ = gait_signal(1500, 100.0, 1.8, amplitude=1.0)
    assert int(detect_steps(acc, fs=100.0, threshold_mode="absolute", threshold_mps2=11.5).num_steps) == 0
    assert int(detect_steps(acc, fs=100.0, threshold_mode="absolute", threshold_mps2=10.3).num_steps) > 20


def test_steps_of_a_simulated_walk_match_the_truth():
    scenario = Scenario(
        route=rectangle(30.0, 20.0, corner_radius_m=1.5), calibration_s=10.0, still_s=5.0, walk_s=90.0
    )
    recording, truth = simulate(scenario, key=jr.PRNGKey(0))
    steps = detect_steps(recording.acc, fs=recording.fs, mask=recording.walk, delay_s=0.0)
    detected = np.asarray(steps.times)[np.asarray(steps.mask)]
    true_times = np.asarray(truth.step_index)[np.asarray(truth.step_mask)] / float(recording.fs)
    matched = sum(np.min(np.abs(true_times - d)) <= 0.1 for d in detected)
    precision, recall = matched / len(detected), matched / len(true_times)
    # The ramps at start and stop make the first and last steps faint: allow two misses, no extras.
    assert precision == 1.0 and recall >= 1.0 - 2.0 / len(true_times)


def test_vmap_matches_loop_and_thresholds_are_traced():
    acc = jnp.stack(
        [jnp.asarray(gait_signal(1200, 100.0, c, noise=0.05, seed=i)[0]) for i, c in enumerate([1.6, 2.0])]
    )
    batched = jax.vmap(lambda x, th: detect_steps(x, fs=100.0, threshold_mps2=th))(acc, jnp.array([0.2, 0.3]))
    for i, th in enumerate([0.2, 0.3]):
        single = detect_steps(acc[i], fs=100.0, threshold_mps2=th)
        np.testing.assert_array_equal(batched.index[i], single.index)
        np.testing.assert_array_equal(batched.mask[i], single.mask)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(acc=np.ones((100, 2))), "shape"),
        (dict(acc=np.ones((5, 3))), "at least 10"),
        (dict(fs=0.0), "fs must be positive"),
        (dict(cutoff_hz=60.0), "cutoff_hz"),
        (dict(min_interval_s=-1.0), "min_interval_s"),
        (dict(threshold_mode="fancy"), "threshold_mode"),
        (dict(mask=np.ones(3, bool)), "mask"),
    ],
)
def test_bad_input_raises(kwargs, message):
    arguments = dict(acc=np.ones((100, 3)), fs=100.0) | kwargs
    with pytest.raises(ValueError, match=message):
        detect_steps(arguments.pop("acc"), **arguments)
