import dataclasses
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest
from _motion import short_session

from pdrjax import geometry
from pdrjax.magnetics import ErrorRanges, SpherePrior
from pdrjax.pdr import (
    Alignment,
    Calibration,
    Eq33,
    GyroBiasSource,
    Kim,
    PdrParams,
    Power,
    Robust,
    StepDetection,
    StillPhaseMean,
    StillPhaseVectors,
    closed_loop_error_percent,
    dead_reckon,
    detect_steps,
    fit_calibration,
    fuse_at_steps,
    gyro_attitude,
    magnetic_heading,
    phone_params,
    preset_params,
    run,
    tilt_from_gravity,
)
from pdrjax.pdr import heading as heading_module
from pdrjax.sim import IDEAL, Scenario, simulate
from pdrjax.sim.environment import CHONGQING_DECLINATION_RAD, earth_field
from pdrjax.types import stack_recordings

G = 9.80665


def random_tilts(num=200, seed=0):
    rng = np.random.default_rng(seed)
    return (
        jnp.asarray(rng.uniform(-1.2, 1.2, num)),
        jnp.asarray(rng.uniform(-1.2, 1.2, num)),
        jnp.asarray(rng.uniform(-np.pi, np.pi, num)),
    )


def test_tilt_from_gravity_recovers_roll_and_pitch():
    roll, pitch, heading = random_tilts()
    q = geometry.quat_from_euler(roll, pitch, heading)
    f_body = geometry.quat_rotate(
        geometry.quat_conjugate(q), jnp.broadcast_to(jnp.array([0.0, 0.0, G]), (200, 3))
    )
    r, p = tilt_from_gravity(f_body)
    np.testing.assert_allclose(r, roll, atol=1e-12)
    np.testing.assert_allclose(p, pitch, atol=1e-12)


def test_tilt_compensation_recovers_heading_for_random_roll_and_pitch():
    roll, pitch, heading = random_tilts(seed=1)
    q = geometry.quat_from_euler(roll, pitch, heading)
    field_nav = earth_field(50.2, 0.81, CHONGQING_DECLINATION_RAD)
    field_body = geometry.quat_rotate(geometry.quat_conjugate(q), jnp.broadcast_to(field_nav, (200, 3)))
    psi = magnetic_heading(field_body, roll, pitch, CHONGQING_DECLINATION_RAD)
    np.testing.assert_allclose(geometry.angle_diff(psi, heading), 0.0, atol=1e-12)


def test_gyro_attitude_holds_until_start_then_integrates_a_constant_rate_exactly():
    omega = jnp.array([0.0, 0.0, 0.3])
    gyr = jnp.broadcast_to(omega, (101, 3))
    start = geometry.quat_from_euler(0.0, 0.0, 0.2)
    attitude = gyro_attitude(start, gyr, 0.01, jnp.zeros(3), start_index=50)
    np.testing.assert_allclose(attitude[:51], jnp.broadcast_to(start, (51, 4)), atol=0)
    # 50 steps of 0.01 s at 0.3 rad/s about up: heading decreases by 0.15 rad.
    np.testing.assert_allclose(geometry.heading_from_quat(attitude[100]), 0.2 - 0.15, atol=1e-12)


def test_tilt_correction_pulls_roll_and_pitch_to_gravity():
    roll, pitch, heading = 0.2, -0.1, 1.0
    truth = geometry.quat_from_euler(roll, pitch, heading)
    f_body = geometry.quat_rotate(geometry.quat_conjugate(truth), jnp.array([0.0, 0.0, G]))
    num = 3001  # 30 s at 100 Hz
    acc = jnp.broadcast_to(f_body, (num, 3))
    wrong_start = geometry.quat_from_euler(0.0, 0.0, heading)
    # No gyro error: a wrong initial tilt converges; the heading moves only at second order (r·p/2).
    still = gyro_attitude(wrong_start, jnp.zeros((num, 3)), 0.01, jnp.zeros(3), acc=acc, tilt_gain=0.5)
    r, p, h = geometry.quat_to_euler(still[-1])
    np.testing.assert_allclose([r, p], [roll, pitch], atol=1e-6)
    assert abs(float(h) - heading) < 0.015
    # A gyro x bias left uncorrected tilts the plain propagation; the correction bounds the tilt error
    # at about bias / gain = 0.02 rad. (The bias's vertical component still turns the heading: gravity
    # cannot see it.)
    gyr = jnp.broadcast_to(jnp.array([0.01, 0.0, 0.0]), (num, 3))
    plain = gyro_attitude(wrong_start, gyr, 0.01, jnp.zeros(3))
    corrected = gyro_attitude(wrong_start, gyr, 0.01, jnp.zeros(3), acc=acc, tilt_gain=0.5)
    _, p_plain, _ = geometry.quat_to_euler(plain[-1])
    r_corr, p_corr, _ = geometry.quat_to_euler(corrected[-1])
    assert abs(float(p_plain) - pitch) > 0.2  # 0.3 rad of drift plus the initial error
    assert abs(float(r_corr) - roll) < 0.005 and abs(float(p_corr) - pitch) < 0.03
    # A zero gain is exactly the plain propagation.
    zero_gain = gyro_attitude(wrong_start, gyr, 0.01, jnp.zeros(3), acc=acc, tilt_gain=0.0)
    np.testing.assert_allclose(zero_gain, plain, atol=1e-15)


def test_tilt_correction_integral_learns_the_bias_across_the_vertical():
    """Mahony's integral term (``bias_gain``): the standing tilt error of the proportional correction
    (about bias / gain) goes, the learned bias converges to the gyro's across the vertical, and the part
    along the vertical, which gravity cannot see, is left to turn the heading as before."""
    roll, pitch, heading = 0.3, -0.2, 1.0
    truth = geometry.quat_from_euler(roll, pitch, heading)
    up_body = geometry.quat_rotate(geometry.quat_conjugate(truth), jnp.array([0.0, 0.0, 1.0]))
    num = 12001  # 120 s at 100 Hz, held still
    acc = jnp.broadcast_to(G * up_body, (num, 3))
    bias = jnp.array([0.006, -0.004, 0.002])  # rad/s: 0.34, −0.23, 0.11 °/s
    gyr = jnp.broadcast_to(bias, (num, 3))

    def tilt_error(attitude):
        estimated_up = geometry.quat_rotate(geometry.quat_conjugate(attitude), jnp.array([0.0, 0.0, 1.0]))
        return jnp.arccos(jnp.clip(estimated_up @ up_body, -1.0, 1.0))

    kwargs = dict(acc=acc, tilt_gain=0.1)
    proportional = gyro_attitude(truth, gyr, 0.01, jnp.zeros(3), **kwargs)
    integral = gyro_attitude(truth, gyr, 0.01, jnp.zeros(3), **kwargs, bias_gain=0.01)
    across = bias - (bias @ up_body) * up_body
    standing = float(jnp.linalg.norm(across)) / 0.1
    np.testing.assert_allclose(float(tilt_error(proportional[-1])), standing, rtol=0.02)
    assert float(tilt_error(integral[-1])) < 0.01 * standing
    # The heading turns at the bias's vertical component either way (gravity does not see it).
    drift = -float(bias @ up_body) * 120.0
    for attitude in (proportional, integral):
        turned = geometry.wrap_angle(geometry.heading_from_quat(attitude[-1]) - heading)
        np.testing.assert_allclose(float(turned), drift, atol=0.1 * abs(drift))
    # A zero integral gain is the proportional correction exactly; negative gains are named.
    zero = gyro_attitude(truth, gyr, 0.01, jnp.zeros(3), **kwargs, bias_gain=0.0)
    np.testing.assert_array_equal(zero, proportional)
    with pytest.raises(ValueError, match="bias_gain must be ≥ 0"):
        Alignment(bias_gain=-0.01)
    # Differentiable in the gain; held as constants only when both gains are zero.
    grad = jax.grad(
        lambda k: jnp.sum(
            tilt_error(
                gyro_attitude(
                    truth, gyr[:2000], 0.01, jnp.zeros(3), acc=acc[:2000], tilt_gain=0.1, bias_gain=k
                )
            )
        )
    )(0.01)
    assert np.isfinite(float(grad)) and float(grad) < 0.0
    assert Alignment(tilt_gain=0.0, bias_gain=0.0).with_constant_zero_gain().bias_gain == 0.0
    assert isinstance(Alignment(tilt_gain=0.0, bias_gain=0.0).with_constant_zero_gain().bias_gain, float)
    kept = Alignment(tilt_gain=0.0, bias_gain=0.01)
    assert kept.with_constant_zero_gain() is kept


def test_attitude_without_tilt_correction_is_the_loop_computed_as_a_prefix_product():
    """The parallel prefix product (no tilt correction) against the loop of the definition: the same
    attitude to round-off, the initial attitude held up to and including the start index."""
    rng = np.random.default_rng(5)
    num, start = 2001, 137
    gyr = jnp.asarray(rng.normal(0.0, 0.6, (num, 3)))
    acc = jnp.asarray(rng.normal(0.0, 1.0, (num, 3)) + np.array([0.0, 0.0, G]))
    initial = geometry.quat_from_euler(0.1, -0.2, 2.5)
    bias = jnp.array([0.01, -0.02, 0.005])
    looped = heading_module._looped_attitude(
        initial, gyr, 0.01, bias, jnp.asarray(start), acc, jnp.asarray(0.0)
    )
    prefix = gyro_attitude(initial, gyr, 0.01, bias, start)
    np.testing.assert_allclose(prefix, looped, atol=1e-12)
    np.testing.assert_array_equal(prefix[: start + 1], jnp.broadcast_to(initial, (start + 1, 4)))
    # A traced gain runs the loop, zero included (only a gain known before tracing can skip it).
    traced = jax.jit(lambda k: gyro_attitude(initial, gyr, 0.01, bias, start, acc=acc, tilt_gain=k))
    np.testing.assert_allclose(traced(0.0), looped, atol=1e-14)
    corrected = heading_module._looped_attitude(
        initial, gyr, 0.01, bias, jnp.asarray(start), acc, jnp.asarray(0.3)
    )
    np.testing.assert_allclose(traced(0.3), corrected, atol=1e-12)
    assert float(jnp.max(jnp.abs(corrected - looped))) > 1e-3  # the correction does act
    # One sample: nothing to propagate.
    np.testing.assert_array_equal(gyro_attitude(initial, gyr[:1], 0.01, bias), initial[None, :])


def test_attitude_derivative_in_the_tilt_gain_at_zero_follows_the_loop():
    """The derivative in the gain at zero is the loop's (the correction's first-order effect): a gain
    being differentiated is traced, so the prefix product, whose derivative in the gain is zero, is not
    taken."""
    rng = np.random.default_rng(6)
    num = 400
    gyr = jnp.asarray(rng.normal(0.0, 0.3, (num, 3)))
    acc = jnp.asarray(rng.normal(0.0, 1.0, (num, 3)) + np.array([0.0, 0.0, G]))
    initial = geometry.quat_from_euler(0.2, 0.1, 0.0)

    def roll_sum(attitude):
        return jnp.sum(geometry.quat_to_euler(attitude)[0])

    def via_public(k):
        return roll_sum(gyro_attitude(initial, gyr, 0.01, jnp.zeros(3), acc=acc, tilt_gain=k))

    def via_loop(k):
        return roll_sum(
            heading_module._looped_attitude(initial, gyr, 0.01, jnp.zeros(3), jnp.asarray(0), acc, k)
        )

    expected = jax.grad(via_loop)(0.0)
    assert abs(float(expected)) > 1.0
    np.testing.assert_allclose(jax.grad(via_public)(0.0), expected, rtol=1e-10)
    np.testing.assert_allclose(jax.jit(jax.grad(via_public))(0.0), expected, rtol=1e-10)


@jax.jit
def _propagated(initial, omega, dt):
    """The attitude at each sample of rates ``omega`` (T, 3) from ``initial``: sample k before its rate."""

    def step(q, w):
        return geometry.quat_propagate(q, w, dt), q

    return jax.lax.scan(step, initial, omega)[1]


def _turning_hand(bias, seconds=30.0, fs=50.0, seed=0):
    """A phone held in a hand that slowly turns (rates of 0.02–0.05 rad/s about every axis), with a
    gyro ``bias`` and white noise on all three sensors: (gyr, acc, field) in the body frame."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * fs)) / fs
    omega = np.stack(
        [0.05 * np.sin(0.3 * t), 0.03 * np.cos(0.2 * t + 1.0), 0.02 + 0.02 * np.sin(0.1 * t)], -1
    )
    truth = geometry.quat_from_euler(0.3, -0.4, 1.0)
    to_body = geometry.quat_conjugate(_propagated(truth, jnp.asarray(omega), 1.0 / fs))
    acc = geometry.quat_rotate(to_body, jnp.array([0.0, 0.0, G])) + 0.05 * rng.standard_normal((t.size, 3))
    field = geometry.quat_rotate(to_body, jnp.array([0.0, 20.0, -40.0])) + 0.5 * rng.standard_normal(
        (t.size, 3)
    )
    gyr = jnp.asarray(omega + bias + 0.005 * rng.standard_normal((t.size, 3)))
    return gyr, acc, field, fs


class _FieldReadingBias(GyroBiasSource):
    """A user's source that reads the field and does not declare ``uses_field``."""

    name: ClassVar[str] = "field_reading"

    def estimate(self, gyr, still, *, acc, field_body, fs):
        return 1e-4 * jnp.mean(field_body, axis=0)


@pytest.mark.parametrize(
    "gyro_bias",
    [StillPhaseMean(), StillPhaseVectors(), _FieldReadingBias()],
    ids=["still", "still_vectors", "undeclared"],
)
def test_align_each_equals_align_for_every_field(gyro_bias):
    """Fields that differ in heading (the schemes' calibrations) share one propagation when the gyro bias
    does not read the field; either way each result is `align`'s for that field."""
    gyr, acc, field, fs = _turning_hand(np.deg2rad(np.array([0.3, -0.2, 0.1])))
    turn = jnp.broadcast_to(geometry.quat_from_euler(0.0, 0.0, 0.7), (field.shape[0], 4))
    turned = geometry.quat_rotate(turn, field)  # another heading
    offset = field + jnp.array([[3.0, -2.0, 1.0]])  # a residual hard iron: another heading and bias input
    still = jnp.arange(gyr.shape[0]) < 500
    alignment = Alignment(gyro_bias=gyro_bias, tilt_gain=0.05, declination_rad=0.1)
    each = alignment.align_each(acc, gyr, (field, turned, offset), fs, still, 500)
    for body_field, (attitude, heading0) in zip((field, turned, offset), each, strict=True):
        alone, alone_heading0 = alignment.align(acc, gyr, body_field, fs, still, 500)
        np.testing.assert_allclose(heading0, alone_heading0, atol=1e-12)
        # q and −q are one rotation: compare the rotation matrices.
        np.testing.assert_allclose(
            geometry.quat_to_matrix(attitude), geometry.quat_to_matrix(alone), atol=1e-9
        )
    assert not np.allclose(each[0][0], each[1][0])  # the headings differ, so do the attitudes
    assert alignment.align_each(acc, gyr, (), fs, still, 500) == ()


def test_still_phase_vectors_separate_the_bias_from_a_turning_hand():
    bias = np.deg2rad(np.array([-0.4, -0.3, 0.15]))  # what the IPIN development phones show
    gyr, acc, field, fs = _turning_hand(bias)
    still = jnp.ones(gyr.shape[0], bool)
    kwargs = {"acc": acc, "field_body": field, "fs": fs}
    estimate = StillPhaseVectors().estimate(gyr, still, **kwargs)
    # The turn is 1–3°/s; the bias comes out to 0.02°/s on every axis, the mean rate is off by the turn.
    np.testing.assert_allclose(np.rad2deg(estimate), np.rad2deg(bias), atol=0.02)
    mean_error = np.abs(np.rad2deg(StillPhaseMean().estimate(gyr, still, **kwargs) - bias))
    assert mean_error.max() > 1.0
    # Without a still phase, or with one shorter than a window, the bias is zero (as trusted).
    for short in (jnp.zeros_like(still), jnp.arange(still.shape[0]) < int(4 * fs)):
        np.testing.assert_array_equal(StillPhaseVectors().estimate(gyr, short, **kwargs), jnp.zeros(3))
    # The window length may be traced (one compiled program for any value); 2 s windows agree too.
    two_seconds = jax.jit(lambda w: StillPhaseVectors(window_s=w).estimate(gyr, still, **kwargs))(2.0)
    np.testing.assert_allclose(np.rad2deg(two_seconds), np.rad2deg(bias), atol=0.02)
    with pytest.raises(ValueError, match=r"StillPhaseVectors: window_s must be positive"):
        StillPhaseVectors(window_s=0.0)


def fuse_heading(gyro, mag, mask, heading0, gyro0, mag0, **parameters):
    """Eq. 33 over three steps (the exact decisions)."""
    return fuse_at_steps(Eq33(**parameters), None, gyro, mag, jnp.arange(3), mask, heading0, gyro0, mag0)


def test_fusion_cases_and_wrapping():
    kwargs = dict(alpha=0.8, beta=0.2, lam=0.35)
    mask = jnp.ones(3, bool)
    # Magnetic and gyro headings agree and change alike: fused, and equal to both.
    gyro = jnp.array([0.1, 0.2, 0.3])
    heading, fused = fuse_heading(gyro, gyro, mask, 0.0, 0.0, 0.0, **kwargs)
    np.testing.assert_allclose(heading, gyro, atol=1e-12)
    assert bool(jnp.all(fused))
    # A magnetic jump larger than the gyro change: the gyro propagates (Eq. 33, second case).
    heading, fused = fuse_heading(gyro, jnp.array([0.1, 1.5, 0.3]), mask, 0.0, 0.0, 0.0, **kwargs)
    assert not bool(fused[1])
    np.testing.assert_allclose(heading[1], 0.2, atol=1e-12)
    # Across the ±π seam: headings near π and −π are 0.02 rad apart, not 2π.
    near_pi = jnp.array([np.pi - 0.01, -np.pi + 0.01, -np.pi + 0.03])
    heading, fused = fuse_heading(near_pi, near_pi, mask, np.pi - 0.03, np.pi - 0.03, np.pi - 0.03, **kwargs)
    np.testing.assert_allclose(geometry.angle_diff(heading, near_pi), 0.0, atol=1e-12)
    assert bool(jnp.all(fused))


def test_the_as_written_gate_refuses_every_left_turn():
    """Eq. 33's first test by magnitude (ours) fuses a left turn the magnetometer agrees with; as printed,
    with the signed gyro change, it cannot (|Δψ_m| ≤ Δψ_g < 0 never holds)."""
    kwargs = dict(alpha=0.8, beta=0.2, lam=0.35)
    mask = jnp.ones(3, bool)
    left = jnp.array([-0.1, -0.2, -0.3])  # heading decreasing: a left (counter-clockwise) turn
    _, fused = fuse_heading(left, left + 0.01, mask, 0.0, 0.0, 0.0, **kwargs)
    assert bool(jnp.all(fused))
    _, fused = fuse_heading(left, left + 0.01, mask, 0.0, 0.0, 0.0, gate="as_written", **kwargs)
    assert not bool(jnp.any(fused))
    right = -left
    _, fused = fuse_heading(right, right + 0.01, mask, 0.0, 0.0, 0.0, gate="as_written", **kwargs)
    assert bool(jnp.all(fused[1:]))  # the first step's magnetic change is 0.11 > 0.1: refused either way
    with pytest.raises(ValueError, match=r"Eq33: gate must be one of \['magnitude', 'as_written'\]"):
        Eq33(gate="signed")


def test_step_length_is_tau_times_root_of_the_swing():
    fs, cadence, amplitude = 100.0, 2.0, 1.5
    t = np.arange(1000) / fs
    acc = np.stack([np.zeros(1000), np.zeros(1000), G + amplitude * np.cos(2 * np.pi * cadence * t)], axis=1)
    steps = detect_steps(acc, fs=fs, cutoff_hz=8.0)
    lengths = np.asarray(Power(tau=0.5)(steps))[np.asarray(steps.mask)]
    # Full swing 2A within every step after the first (the 8 Hz filter passes 2 Hz with < 0.1 % loss).
    np.testing.assert_allclose(lengths[1:], 0.5 * np.sqrt(2 * amplitude), rtol=2e-3)
    weinberg = np.asarray(Power(tau=0.5, exponent=0.25)(steps))[np.asarray(steps.mask)]
    np.testing.assert_allclose(weinberg[1:], 0.5 * (2 * amplitude) ** 0.25, rtol=2e-3)


def test_dead_reckoning_of_a_square_closes():
    lengths = jnp.ones(8)
    heading = jnp.repeat(jnp.array([0.0, np.pi / 2, np.pi, -np.pi / 2]), 2)
    mask = jnp.ones(8, bool)
    positions = dead_reckon(lengths, heading, mask, jnp.zeros(2))
    np.testing.assert_allclose(positions[1], [0.0, 2.0], atol=1e-12)  # north first (Eq. 34: N += S cos ψ)
    np.testing.assert_allclose(positions[3], [2.0, 2.0], atol=1e-12)  # then east
    np.testing.assert_allclose(
        closed_loop_error_percent(positions, lengths, mask, jnp.zeros(2)), 0.0, atol=1e-12
    )


def test_a_walk_with_perfect_sensors_closes():
    # Perfect inertial sensors and a magnetometer with hard iron only: a soft-iron D leaves a rotation
    # A·D between calibrated and body axes that no magnitude-only calibration can see (about a degree
    # here, 0.7 % closed-loop error on this lap), so it is switched off for this known-answer test.
    no_soft_iron = ErrorRanges(
        scale_factor=0.0, non_orthogonality_rad=0.0, soft_iron_diagonal=0.0, soft_iron_coupling=0.0
    )
    scenario = Scenario(
        sensors=IDEAL, error_ranges=no_soft_iron, disturbance_scale=0.0, drift_std_uT=0.0, walk_offset_uT=0.0
    )
    recording, _ = simulate(scenario, key=jr.PRNGKey(3))
    for scheme in ["gyro_only", "online"]:
        result = run(recording, scheme=scheme)
        # Perfect sensors: the only errors are the step-length model and the end of the lap (the last
        # step after the final detection), well under 1 % of 350 m.
        assert float(result.closed_loop_percent) < 0.5, (scheme, float(result.closed_loop_percent))


def test_three_schemes_rank_as_the_papers_on_a_simulated_walk():
    recording, _ = simulate(key=jr.PRNGKey(0))
    errors = {
        s: float(run(recording, scheme=s).closed_loop_percent) for s in ["uncalibrated", "initial", "online"]
    }
    assert errors["uncalibrated"] > errors["initial"] > errors["online"], errors


def test_run_vmaps_over_walks():
    # Two walks of the shared session shape, simulated one at a time (the simulator's own vmap is tested
    # in tests/sim), so that the singles below reuse the programs the other tests compiled.
    walks = [simulate(short_session(), key=key)[0] for key in jr.split(jr.PRNGKey(4), 2)]
    batched = jax.jit(jax.vmap(lambda r: run(r, scheme="online").closed_loop_percent))(
        stack_recordings(walks)
    )
    for i, walk in enumerate(walks):
        single = run(walk, scheme="online").closed_loop_percent
        np.testing.assert_allclose(batched[i], single, rtol=1e-9)


def test_the_calibration_stage_chooses_the_fit_the_schemes_use():
    recording, _ = simulate(short_session(), key=jr.PRNGKey(5))
    calibration = Calibration(prior=SpherePrior(shape_std=0.01))  # narrow: visibly rounder than the plain fit
    result = run(recording, PdrParams(calibration=calibration), scheme="initial")
    expected = fit_calibration(recording, calibration=calibration)
    np.testing.assert_allclose(result.fit.A, expected.A, rtol=1e-10)
    assert float(result.fit.eigenvalue_ratio) < float(fit_calibration(recording).eigenvalue_ratio)
    with pytest.raises(TypeError, match="Calibration: prior must be a SpherePrior or None"):
        Calibration(prior="sphere")


def test_a_recording_gets_its_presets_pipeline_by_default():
    recording, _ = simulate(short_session(), key=jr.PRNGKey(5))
    assert recording.pdr_preset == "paper" and eqx.tree_equal(preset_params(recording), PdrParams())
    phone = dataclasses.replace(recording, pdr_preset="phone")  # what load_ipin / load_tyrex set
    params = preset_params(phone)
    assert isinstance(params.fusion, Robust) and isinstance(params.alignment.gyro_bias, StillPhaseVectors)
    default, given = run(phone, scheme="initial"), run(phone, phone_params(), scheme="initial")
    np.testing.assert_array_equal(default.positions_m, given.positions_m)
    assert float(default.closed_loop_percent) != float(run(recording, scheme="initial").closed_loop_percent)
    # fit_calibration follows the preset too: the phone's sphere prior, the paper's plain fit.
    np.testing.assert_array_equal(fit_calibration(phone).A, default.fit.A)
    np.testing.assert_array_equal(
        fit_calibration(recording).A, fit_calibration(recording, calibration=Calibration()).A
    )
    with pytest.raises(
        ValueError, match=r"Recording.pdr_preset must be one of \['paper', 'phone'\], got 'car'"
    ):
        run(dataclasses.replace(recording, pdr_preset="car"))
    with pytest.raises(ValueError, match="different presets"):
        stack_recordings([recording, phone])


def test_unknown_scheme_raises():
    recording, _ = simulate(short_session(), key=jr.PRNGKey(5))
    with pytest.raises(ValueError, match="scheme must be one of"):
        run(recording, scheme="magic")


def test_recordings_the_pipeline_cannot_use_raise_clear_errors():
    recording, _ = simulate(short_session(), key=jr.PRNGKey(6))
    no_still = eqx.tree_at(lambda r: r.still, recording, jnp.zeros_like(recording.still))
    with pytest.raises(ValueError, match="no still phase"):
        run(no_still)
    no_calibration = eqx.tree_at(lambda r: r.calibration, recording, jnp.zeros_like(recording.calibration))
    with pytest.raises(ValueError, match="too short to fit"):
        run(no_calibration, scheme="initial")
    assert float(run(no_calibration, scheme="gyro_only").closed_loop_percent) >= 0.0
    no_walk = eqx.tree_at(lambda r: r.walk, recording, jnp.zeros_like(recording.walk))
    with pytest.raises(ValueError, match="no walk phase"):
        run(no_walk)
    with pytest.raises(ValueError, match="no steps were detected"):
        run(recording, PdrParams(steps=StepDetection(threshold_mps2=50.0)))


def test_new_parameter_values_do_not_recompile(monkeypatch):
    """Every continuous PDR parameter is traced: a second run with other values reuses the traces."""
    from pdrjax.magnetics import online as online_module
    from pdrjax.pdr import steps as steps_module

    monkeypatch.setattr(
        steps_module,
        "_detect_jit",
        eqx.filter_jit(eqx.debug.assert_max_traces(steps_module._detect, max_traces=1)),
    )
    monkeypatch.setattr(
        online_module,
        "_track_jit",
        eqx.filter_jit(eqx.debug.assert_max_traces(online_module._track, max_traces=1)),
    )
    recording, _ = simulate(short_session(), key=jr.PRNGKey(7))
    run(recording, scheme="online")
    run(recording, OTHER_VALUES, scheme="online")


OTHER_VALUES = PdrParams(
    steps=StepDetection(threshold_mps2=0.3),
    length=Power(tau=0.3),
    fusion=Eq33(alpha=0.6, beta=0.4, lam=0.2),
)


def test_the_jitted_pipeline_traces_once_for_any_parameter_values():
    """Numbers in the parameter tree are arrays: a new value is traced, not compiled in (a Python
    float would be static under ``eqx.filter_jit`` and compile once per value)."""
    recording, _ = simulate(short_session(), key=jr.PRNGKey(7))
    closed_loop = eqx.filter_jit(
        eqx.debug.assert_max_traces(
            lambda r, p: run(r, p, scheme="initial").closed_loop_percent, max_traces=1
        )
    )
    first, second = closed_loop(recording, PdrParams()), closed_loop(recording, OTHER_VALUES)
    assert np.isfinite([first, second]).all() and float(first) != float(second)
    # Another strategy is another structure, hence (only then) another trace.
    with pytest.raises(RuntimeError, match="traced"):
        closed_loop(recording, PdrParams(length=Kim()))


def test_stage_modules_check_their_values_and_name_the_field():
    with pytest.raises(ValueError, match=r"Eq33: alpha must be ≥ 0"):
        Eq33(alpha=-1.0)
    with pytest.raises(ValueError, match="alpha and beta must not both be 0"):
        Eq33(alpha=0.0, beta=0.0)
    with pytest.raises(ValueError, match=r"Power: tau must be positive"):
        Power(tau=0.0)
    with pytest.raises(ValueError, match=r"StepDetection: min_interval_s"):
        StepDetection(min_interval_s=-0.1)
    with pytest.raises(TypeError, match="length must be a StepLength"):
        PdrParams(length=0.7)
    # Traced values are not checked (they pass through jit, vmap and grad).
    assert float(jax.jit(lambda a: Eq33(alpha=a).alpha)(-1.0)) == -1.0


def test_calibration_samples_keeps_all_or_an_even_subsample():
    from pdrjax.pdr import calibration_samples

    mag = jnp.arange(30.0).reshape(10, 3)
    mask = jnp.array([0, 1, 1, 0, 1, 0, 0, 1, 1, 1], bool)  # rows 1, 2, 4, 7, 8, 9
    samples, used = calibration_samples(mag, mask, 8)
    np.testing.assert_array_equal(samples[:6, 0], [3.0, 6.0, 12.0, 21.0, 24.0, 27.0])
    np.testing.assert_array_equal(used, [True] * 6 + [False] * 2)
    samples, used = calibration_samples(mag, mask, 3)  # ranks 0, 2, 4 of the six
    np.testing.assert_array_equal(samples[:, 0], [3.0, 12.0, 24.0])
    assert bool(used.all())


def test_run_schemes_shares_the_fit_and_equals_run():
    from pdrjax.pdr import run_schemes

    recording, _ = simulate(short_session(), key=jr.PRNGKey(9))
    together = run_schemes(recording, schemes=("initial", "online"))
    for scheme, result in together.items():
        alone = run(recording, scheme=scheme)
        np.testing.assert_allclose(result.positions_m, alone.positions_m, atol=1e-12)
        # the step lengths are computed once for all schemes, and are run's
        np.testing.assert_array_equal(result.lengths_m, alone.lengths_m)
    np.testing.assert_array_equal(together["initial"].lengths_m, together["online"].lengths_m)
    with pytest.raises(ValueError, match="schemes must be among"):
        run_schemes(recording, schemes=("magic",))
