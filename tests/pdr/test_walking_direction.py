"""The walking direction of a phone that changes pose (`pdrjax.pdr.WalkingDirection`)."""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _motion import short_session

from pdrjax import geometry
from pdrjax.pdr import PdrParams, WalkingDirection, run, run_smooth, step_axes
from pdrjax.pdr.pipeline import _detect, _prepare
from pdrjax.pdr.walking_direction import straight_steps, walking_steps
from pdrjax.sim import simulate

ON = PdrParams(walking_direction=WalkingDirection(enabled=True))
CONTINUOUS = PdrParams(walking_direction=WalkingDirection(enabled=True, mode="continuous"))
TRAILING = PdrParams(walking_direction=WalkingDirection(enabled=True, mode="trailing"))


def _session(changes=(), seed=0, change_s=None):
    scenario = short_session()
    if changes:
        scenario = eqx.tree_at(lambda s: s.pose_changes, scenario, jnp.asarray(changes, jnp.float32))
    if change_s is not None:
        scenario = eqx.tree_at(lambda s: s.pose_change_s, scenario, change_s)
    return simulate(scenario, key=jax.random.PRNGKey(seed))


def _walk_times(recording, result):
    """The real steps' times since the walk started, s."""
    mask = np.asarray(result.steps.mask)
    return np.asarray(result.steps.times)[mask] - float(recording.t[np.argmax(np.asarray(recording.walk))])


def _correction(result):
    """The real steps' walking-direction correction, rad."""
    return np.asarray(result.pose_correction_rad)[np.asarray(result.steps.mask)]


def _axes(recording, params=ON):
    prepared = _prepare(recording, params, ("gyro_only",), 4096)["gyro_only"]
    steps = _detect(recording, params, 1024)
    return step_axes(
        recording.acc, prepared.attitude, steps.index, steps.mask, recording.fs, prepared.walk
    ), steps


def _end_error_m(recording, truth, result):
    """Distance between the dead-reckoned and the true end point (both from the walk's start)."""
    walk = np.asarray(recording.walk)
    first, last = np.argmax(walk), len(walk) - 1 - np.argmax(walk[::-1])
    true_end = np.asarray(truth.position_m[last, :2] - truth.position_m[first, :2])
    end = np.asarray(result.positions_m[int(result.steps.num_steps) - 1])
    return float(np.linalg.norm(end - true_end))


def test_the_steps_acceleration_axis_points_along_the_walk():
    recording, truth = _session()
    axes, steps = _axes(recording)
    mask = np.asarray(steps.mask)
    # The true walking direction at each step, from the walked positions either side of it.
    index = np.asarray(steps.index)[mask]
    ahead = np.asarray(truth.position_m)[np.minimum(index + 50, len(recording.t) - 1), :2]
    behind = np.asarray(truth.position_m)[index - 50, :2]
    walking = np.arctan2(ahead[:, 0] - behind[:, 0], ahead[:, 1] - behind[:, 1])
    error = np.asarray(geometry.angle_diff(np.asarray(axes.forward_rad)[mask], walking))
    # Forward, not backward: the phase of the vertical acceleration resolves the axis's 180° ambiguity.
    assert np.mean(np.abs(error) < math.radians(20)) > 0.9
    assert np.all(np.asarray(axes.anisotropy)[mask] >= 0) and np.all(np.asarray(axes.anisotropy)[~mask] == 0)
    # Against the device heading: the mounting's 0.05 rad yaw and the pelvis's own oscillation.
    assert abs(float(np.median(np.asarray(axes.misalignment_rad)[mask]))) < math.radians(8)


def test_a_walk_in_one_pose_is_left_exactly_as_it_was():
    recording, _ = _session()
    on, off = run(recording, ON, "initial"), run(recording, PdrParams(), "initial")
    assert np.all(np.asarray(on.pose_correction_rad) == 0)
    np.testing.assert_array_equal(np.asarray(on.positions_m), np.asarray(off.positions_m))
    np.testing.assert_array_equal(np.asarray(on.heading_rad), np.asarray(off.heading_rad))


@pytest.mark.parametrize("turn", [math.pi / 2, -math.pi / 2, math.pi])
def test_a_phone_turned_in_the_hand_keeps_the_walking_direction(turn):
    recording, truth = _session([[30.0, turn]])
    on, off = run(recording, ON, "initial"), run(recording, PdrParams(), "initial")
    correction, times = _correction(on), _walk_times(recording, on)
    # Zero before the change, −turn (within 10°) from a few steps after it to the end.
    assert np.all(correction[times < 25.0] == 0)
    after = np.asarray(geometry.angle_diff(correction[times > 36.0], -turn))
    assert np.all(np.abs(after) < math.radians(10))
    assert len(np.unique(correction)) == 2  # one change, detected once
    # Without the correction the rest of the walk goes off at the turned angle.
    assert _end_error_m(recording, truth, on) < 0.25 * _end_error_m(recording, truth, off)


def test_two_pose_changes_and_the_relaxed_pipeline_agree_with_the_exact_one():
    recording, _ = _session([[15.0, -math.pi / 2], [40.0, math.pi / 2]])
    exact = run(recording, ON, "initial")
    correction = _correction(exact)
    changes = np.flatnonzero(np.diff(correction))
    assert len(changes) == 2  # turned, then turned back
    between, after = correction[changes[0] + 1], correction[changes[1] + 1]
    assert abs(between - math.pi / 2) < math.radians(10) and abs(after) < math.radians(10)
    smooth = run_smooth(recording, ON.hardened(), "initial")
    np.testing.assert_allclose(
        np.asarray(smooth.positions_m[-1]),
        np.asarray(exact.positions_m[int(exact.steps.num_steps) - 1]),
        atol=1e-3,
    )
    # The correction is piecewise constant: it adds nothing to a gradient, and nothing non-finite.
    grad = jax.grad(
        lambda tau: (
            run_smooth(recording, eqx.tree_at(lambda p: p.length.tau, ON, tau), "initial").closed_loop_percent
        )
    )(jnp.asarray(0.48, recording.acc.dtype))
    assert np.isfinite(float(grad))


def test_a_turn_smaller_than_the_threshold_is_not_a_pose_change():
    recording, _ = _session([[30.0, math.radians(40)]])
    assert np.all(np.asarray(run(recording, ON, "initial").pose_correction_rad) == 0)


@pytest.mark.parametrize("params", [ON, CONTINUOUS, TRAILING], ids=["pose_changes", "continuous", "trailing"])
def test_it_runs_under_vmap_over_walks(params):
    sessions = [_session([[30.0, math.pi / 2]], seed=s)[0] for s in (0, 1)]
    batch = jax.tree.map(lambda *x: jnp.stack(x), *sessions)
    batched = jax.vmap(lambda r: run(r, params, "gyro_only").pose_correction_rad)(batch)
    for row, recording in zip(np.asarray(batched), sessions, strict=True):
        np.testing.assert_allclose(
            row, np.asarray(run(recording, params, "gyro_only").pose_correction_rad), atol=1e-5
        )


def test_continuous_mode_follows_a_slow_turn_in_the_hand_that_pose_changes_miss():
    # 35° over 15 s: below the 60° pose-change threshold, and never a jump.
    recording, truth = _session([[20.0, math.radians(35)]], change_s=15.0)
    pose, continuous = run(recording, ON, "initial"), run(recording, CONTINUOUS, "initial")
    off = run(recording, PdrParams(), "initial")
    assert np.all(np.asarray(pose.pose_correction_rad) == 0)
    correction, times = _correction(continuous), _walk_times(recording, continuous)
    # About 0 before the hand turns, about −35° once it has: within 10° at every step (the step axis's
    # noise), within 6° on average (the pose_changes mode leaves all 35°).
    assert np.all(np.abs(correction[times < 15.0]) < math.radians(10))
    after = correction[times > 40.0] + math.radians(35)
    assert np.all(np.abs(after) < math.radians(10)) and abs(np.mean(after)) < math.radians(6)
    assert _end_error_m(recording, truth, continuous) < 0.5 * _end_error_m(recording, truth, off)


def test_continuous_mode_also_corrects_a_pose_change_and_agrees_with_the_relaxed_pipeline():
    recording, truth = _session([[30.0, math.pi / 2]])
    exact = run(recording, CONTINUOUS, "initial")
    correction = _correction(exact)
    after = np.asarray(geometry.angle_diff(correction[_walk_times(recording, exact) > 36.0], -math.pi / 2))
    assert np.all(np.abs(after) < math.radians(10))
    assert _end_error_m(recording, truth, exact) < 0.25 * _end_error_m(
        recording, truth, run(recording, PdrParams(), "initial")
    )
    smooth = run_smooth(recording, CONTINUOUS.hardened(), "initial")
    np.testing.assert_allclose(
        np.asarray(smooth.positions_m[-1]),
        np.asarray(exact.positions_m[int(exact.steps.num_steps) - 1]),
        atol=1e-3,
    )


def test_continuous_mode_on_a_walk_in_one_pose_adds_only_the_step_axis_noise():
    # Not exact, unlike the pose_changes mode: the averaged step axis wanders by a few degrees (on this
    # walk it moves the end point by 2.3 m of the 10.5 m the initial scheme is off anyway).
    recording, _ = _session()
    correction = np.asarray(run(recording, CONTINUOUS, "initial").pose_correction_rad)
    assert np.all(np.abs(correction) < math.radians(10)) and np.any(correction != 0)


def test_trailing_mode_follows_the_slow_turn_from_earlier_steps_only():
    recording, _ = _session([[20.0, math.radians(35)]], change_s=15.0)  # the hand turns 20 → 35 s
    exact = run(recording, TRAILING, "gyro_only")
    correction, times = _correction(exact), _walk_times(recording, exact)
    assert np.all(np.abs(correction[times < 15.0]) < math.radians(10))
    after = correction[times > 40.0] + math.radians(35)
    assert np.all(np.abs(after) < math.radians(10)) and abs(np.mean(after)) < math.radians(6)
    # Real time: spoil the accelerometer from 30 s on; every correction up to 29.2 s stays to the bit
    # (the latency is the step axis's window after the step, half_window_s + lag_s = 0.72 s). The
    # centred average of the continuous mode looks four steps ahead and moves.
    walk_start = float(recording.t[np.argmax(np.asarray(recording.walk))])
    spoilt = recording.t[:, None] > walk_start + 30.0
    noise = 3.0 * jax.random.normal(jax.random.PRNGKey(5), recording.acc.shape, recording.acc.dtype)
    damaged = eqx.tree_at(lambda r: r.acc, recording, jnp.where(spoilt, recording.acc + noise, recording.acc))
    for params, moves in ((TRAILING, False), (CONTINUOUS, True)):
        before, after_damage = run(recording, params, "gyro_only"), run(damaged, params, "gyro_only")
        early = _walk_times(recording, before) < 29.2
        np.testing.assert_array_equal(
            _walk_times(damaged, after_damage)[: early.sum()], _walk_times(recording, before)[early]
        )
        changed = np.abs(_correction(after_damage)[: early.sum()] - _correction(before)[early]).max()
        assert (changed > math.radians(0.5)) if moves else changed == 0.0


def test_isolated_steps_do_not_count_as_walking():
    # At 50 Hz, a step every 0.5 s, a pause of 8 s with one lone step, walking again; then padding. The
    # steps either side of the pause have only one close neighbour: out too.
    index = jnp.asarray([0, 25, 50, 75, 275, 475, 500, 525, 550, 0, 0])
    mask = jnp.asarray([True] * 9 + [False] * 2)
    walking = np.asarray(walking_steps(index, mask, 50.0 * 1.0))
    np.testing.assert_array_equal(walking, [1, 1, 1, 0, 0, 0, 1, 1, 1, 0, 0])
    assert not np.asarray(walking_steps(jnp.asarray([10, 0]), jnp.asarray([True, False]), 50.0)).any()
    # Causally a step needs a previous one close enough: the first step of each run is out, the last in.
    causal = np.asarray(walking_steps(index, mask, 50.0, look_ahead=False))
    np.testing.assert_array_equal(causal, [0, 1, 1, 1, 0, 0, 1, 1, 1, 0, 0])


def test_steps_next_to_a_turn_do_not_count_as_straight():
    # The last two are padding: whatever their turn, they neither count nor exclude the last real step.
    turn = jnp.radians(jnp.asarray([40.0, 0.0, 0.0, 0.0, -50.0, 0.0, 0.0, 29.0, 90.0, 0.0]))
    mask = jnp.asarray([True] * 8 + [False] * 2)
    straight = np.asarray(straight_steps(turn, mask, math.radians(30.0)))
    np.testing.assert_array_equal(straight[:8], [0, 0, 1, 0, 0, 0, 1, 1])
    # Causally the next step's turn is not known yet: only the step after a turn is out.
    causal = np.asarray(straight_steps(turn, mask, math.radians(30.0), look_ahead=False))
    np.testing.assert_array_equal(causal[:8], [0, 0, 1, 1, 0, 0, 1, 1])


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("window_steps", 0, "window_steps must be an integer ≥ 1"),
        ("persist_steps", 2.5, "persist_steps must be an integer ≥ 1"),
        ("threshold_rad", 4.0, r"threshold_rad must be in \(0, π\) rad"),
        ("max_turn_rad", -1.0, "max_turn_rad must be positive"),
        ("half_window_s", 0.0, "half_window_s must be positive"),
        ("lag_s", -0.1, "lag_s must be positive"),
        ("max_step_gap_s", 0.0, "max_step_gap_s must be positive"),
        ("mode", "smooth", r"mode must be one of \('pose_changes', 'continuous', 'trailing'\), got 'smooth'"),
    ],
)
def test_bad_settings_are_named(field, value, message):
    with pytest.raises(ValueError, match=message):
        WalkingDirection(**{field: value})
    with pytest.raises(TypeError, match="enabled must be a bool"):
        WalkingDirection(enabled=1)


def test_the_simulator_checks_pose_changes():
    scenario = eqx.tree_at(lambda s: s.pose_changes, short_session(), jnp.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"pose_changes must have shape \(K, 2\)"):
        simulate(scenario, key=jax.random.PRNGKey(0))
    scenario = eqx.tree_at(lambda s: s.pose_change_s, short_session(), 0.0)
    with pytest.raises(ValueError, match="pose_change_s must be positive"):
        simulate(scenario, key=jax.random.PRNGKey(0))


def test_a_scenario_with_pose_changes_simulates_under_jit_and_vmap():
    scenario = eqx.tree_at(lambda s: s.pose_changes, short_session(), jnp.asarray([[30.0, math.pi / 2]]))
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    batch, _ = jax.jit(jax.vmap(lambda key: simulate(scenario, key=key)))(keys)
    single, _ = simulate(scenario, key=keys[1])
    np.testing.assert_allclose(np.asarray(batch.gyr[1]), np.asarray(single.gyr), atol=1e-5)
