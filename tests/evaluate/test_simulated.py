"""Scores of PDR results: event matching, step F1, trajectory and heading errors."""

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest
from _motion import short_session

from pdrjax.evaluate import (
    absolute_trajectory_error,
    heading_rmse,
    match_events,
    positions_at,
    score_walk,
    step_scores,
)
from pdrjax.pdr import run
from pdrjax.sim import simulate


def test_matching_is_one_to_one_within_the_tolerance():
    truth = np.array([1.0, 2.0, 3.0, 4.0])
    detected = np.array([1.1, 1.15, 2.3, 3.0, 5.0])
    det, tru = match_events(detected, truth, tolerance_s=0.25)
    # 1.1 takes 1.0; 1.15 finds it used and nothing else in range; 2.3 is 0.3 away; 3.0 exact.
    np.testing.assert_array_equal(det, [0, 3])
    np.testing.assert_array_equal(tru, [0, 2])
    scores = step_scores(detected, truth, tolerance_s=0.25)
    assert (scores.true_positives, scores.false_positives, scores.false_negatives) == (2, 3, 2)
    np.testing.assert_allclose(scores.precision, 2 / 5)
    np.testing.assert_allclose(scores.recall, 2 / 4)
    np.testing.assert_allclose(scores.f1, 2 * 0.4 * 0.5 / 0.9)


def test_scoring_window_drops_events_outside_it():
    truth = np.array([0.5, 1.0, 2.0, 9.0])
    detected = np.array([0.2, 1.0, 2.0, 3.1, 9.0])
    # Window [1, 3]: truth 1, 2; detections within 0.25 s of it: 1, 2, (3.1 inside the tolerance).
    scores = step_scores(detected, truth, tolerance_s=0.25, window_s=(1.0, 3.0))
    assert (scores.true_positives, scores.false_positives, scores.false_negatives) == (2, 1, 0)
    assert step_scores([], truth).f1 == 0.0


def test_ate_and_heading_rmse_known_answers():
    truth = jnp.zeros((4, 2))
    estimate = jnp.array([[3.0, 4.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    np.testing.assert_allclose(absolute_trajectory_error(estimate, truth), np.sqrt(25 / 4))
    np.testing.assert_allclose(
        absolute_trajectory_error(estimate, truth, mask=jnp.array([True, False, False, False])), 5.0
    )
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        absolute_trajectory_error(estimate, truth[:3])
    # Errors are wrapped: 179° vs −179° is 2° apart.
    error = heading_rmse(jnp.deg2rad(jnp.array([179.0, 10.0])), jnp.deg2rad(jnp.array([-179.0, 12.0])))
    np.testing.assert_allclose(error, np.deg2rad(2.0), rtol=1e-12)
    # Differentiable, for use as a fitting loss.
    assert np.isfinite(jax.grad(lambda e: absolute_trajectory_error(e, truth))(estimate + 0.1)).all()


def test_score_walk_on_a_simulated_walk():
    recording, truth = simulate(short_session(), key=jr.PRNGKey(8))
    metrics = score_walk(run(recording, scheme="gyro_only"), recording, truth)
    assert metrics.steps.f1 > 0.98
    assert abs(metrics.distance_error_percent) < 10.0
    assert 0.0 < metrics.step_length_mae_m < 0.1
    assert metrics.ate_m < 5.0 and metrics.final_error_m < 10.0
    assert metrics.heading_rmse_rad < 0.2
    # The closed-loop error on an open 60 s walk is ~100 %: it is the paper's metric for closed loops.
    assert metrics.closed_loop_percent > 50.0


def test_positions_at_landmark_times_interpolate_the_step_track():
    recording, truth = simulate(short_session(), key=jr.PRNGKey(8))
    result = run(recording, scheme="gyro_only")
    mask = np.asarray(result.steps.mask)
    times = np.asarray(result.steps.times)[mask]
    walk_start = float(np.flatnonzero(np.asarray(recording.walk))[0]) / float(recording.fs)
    at_steps = positions_at(result, times[[0, 5, -1]], walk_start)
    np.testing.assert_allclose(at_steps, np.asarray(result.positions_m)[mask][[0, 5, -1]], atol=1e-12)
    midway = positions_at(result, [0.5 * (times[4] + times[5])], walk_start)
    np.testing.assert_allclose(midway[0], np.asarray(result.positions_m)[4:6].mean(axis=0), atol=1e-9)
    np.testing.assert_allclose(positions_at(result, [walk_start - 1.0], walk_start), 0.0)
    # ATE against "landmarks": the true positions at those times.
    landmark_times = np.array([15.0, 30.0, 45.0]) + walk_start
    index = np.round(landmark_times * float(recording.fs)).astype(int)
    error = absolute_trajectory_error(
        positions_at(result, landmark_times, walk_start), np.asarray(truth.position_m)[index, :2]
    )
    assert float(error) < 5.0


def _reference_matching(detected, truth, tolerance_s):
    # The rule written out directly: detections in time order, each to the nearest unused truth in range.
    used = np.zeros(truth.size, bool)
    pairs = []
    for i in np.argsort(detected, kind="stable"):
        gap = np.abs(truth - detected[i])
        candidates = np.flatnonzero(~used & (gap <= tolerance_s))
        if candidates.size:
            j = candidates[np.argmin(gap[candidates])]
            used[j] = True
            pairs.append((i, j))
    return pairs


def test_vectorised_matching_equals_the_rule_on_step_like_events_and_ties():
    from pdrjax.evaluate import steps as steps_module

    rng = np.random.default_rng(1)
    fast_cases = 0
    for _ in range(200):
        # Steps 0.5 s apart, detections jittered, some missed, some extra: mostly without conflicts.
        truth = np.arange(rng.integers(0, 60)) * 0.5 + rng.uniform(0, 0.2)
        kept = truth[rng.uniform(size=truth.size) > 0.1]
        detected = np.concatenate([kept + rng.normal(0, 0.08, kept.size), rng.uniform(0, 30, 2)])
        sorted_truth = np.sort(truth, kind="stable")
        order = np.argsort(detected, kind="stable")
        fast_cases += steps_module._nearest_if_unshared(detected, order, sorted_truth, 0.25) is not None
        det, tru = match_events(detected, truth, tolerance_s=0.25)
        assert list(zip(det.tolist(), tru.tolist(), strict=True)) == [
            (int(i), int(j)) for i, j in _reference_matching(detected, truth, 0.25)
        ]
    assert 50 < fast_cases < 200  # both the vectorised path and the rule (where it declined) ran
    # Ties: a detection halfway between two events takes the earlier; equal event times the first.
    for detected, truth in (
        (np.array([1.5]), np.array([1.25, 1.75])),
        (np.array([1.0, 1.0]), np.array([1.0, 1.0, 2.0])),
        (np.array([2.0, 1.0]), np.array([1.0, 1.0, 2.0])),
    ):
        det, tru = match_events(detected, truth, tolerance_s=0.25)
        assert list(zip(det.tolist(), tru.tolist(), strict=True)) == [
            (int(i), int(j)) for i, j in _reference_matching(detected, truth, 0.25)
        ]


def test_fast_matching_equals_the_rule_on_random_events():
    rng = np.random.default_rng(0)
    for _ in range(200):
        truth = np.sort(rng.uniform(0, 20, rng.integers(0, 40)))
        detected = rng.uniform(0, 20, rng.integers(0, 40))
        det, tru = match_events(detected, truth, tolerance_s=0.25)
        assert list(zip(det.tolist(), tru.tolist(), strict=True)) == [
            (int(i), int(j)) for i, j in _reference_matching(detected, truth, 0.25)
        ]
