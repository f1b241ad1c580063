"""A simulated session: calibration in the air, a still phase, then a walk (the paper's setting by default).

`simulate(scenario, key=...)` returns the `Recording` a real loader would produce and its `Truth`.
Shape-determining settings (sample rate, phase durations, number of samples and steps) are static
fields; every other setting is a traced array, so a sweep over it never recompiles, and
``jax.vmap(lambda k: simulate(scenario, key=k))`` over keys gives independent walks with one compile.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from pdrjax import geometry
from pdrjax._platform import is_traced
from pdrjax.magnetics import ErrorRanges, sample_errors
from pdrjax.sim.environment import (
    CHONGQING_DECLINATION_RAD,
    CHONGQING_INCLINATION_RAD,
    CHONGQING_INTENSITY_UT,
    dipole_field,
    earth_field,
    gauss_markov,
)
from pdrjax.sim.routes import Route, stadium
from pdrjax.sim.sensors import MPU9250, SensorSpec
from pdrjax.sim.walker import Gait, imu_signals, smoothstep, walk_trajectory
from pdrjax.types import Recording, Truth

__all__ = ["MIMU_ERROR_RANGES", "Scenario", "field_disturbance", "simulate"]


def _default_sources() -> tuple[Array, Array]:
    """Four steel-like dipoles 3 m outside the paper's track (~3 µT at closest approach)."""
    track = stadium(350.0)
    radius = 1.0 / float(track.curvatures[1])
    straight = float(track.lengths_m[0])
    positions = jnp.array(
        [
            [-3.0, straight * 0.5, 0.5],
            [2 * radius + 3.0, straight * 0.3, 0.5],
            [radius, straight + radius + 3.0, 0.5],
            [radius, -radius - 3.0, 0.5],
        ]
    )
    moments = jnp.array([[0.0, 400.0, 0.0], [0.0, -300.0, 200.0], [300.0, 0.0, 0.0], [-200.0, 200.0, 0.0]])
    return positions, moments


MIMU_ERROR_RANGES = ErrorRanges(
    non_orthogonality_rad=0.005, soft_iron_coupling=0.01, hard_iron_min_uT=6.0, hard_iron_max_uT=15.0
)
"""Magnetometer error ranges of the paper's setting: a bare MIMU module on the waist, not a phone.

- Hard iron 6–15 µT (log-uniform): a bare module with its cable, battery pack or belt clip nearby
  carries µT to tens of µT; a phone's hundreds of µT (`ErrorRanges` default up to 500 µT) would make
  the uncalibrated heading nearly constant. This range is the least constrained choice: the paper's
  uncalibrated error being about twice its calibrated one points to a hard iron of the order of the
  environment's residual offsets, and 3–10 µT made the uncalibrated scheme beat the calibrated one in
  14 % of walks (6–15 µT: 6 %).
- Non-orthogonality 0.005 rad and soft-iron coupling ±1 %: the part of D that a magnitude (ellipsoid)
  fit cannot see is its rotation. Liu et al. 2014 (Sensors 14, 8485) estimate that rotation and
  report the heading error going from ±0.8° to ±0.3° when it is removed, i.e. a rotation of a few
  tenths of a degree; entries drawn independently at ±3 % / 1° make it up to ~1.7°.
- Scale factor and soft-iron diagonal ±5 % and sensor bias ±2 µT as in `ErrorRanges`.
"""


class Scenario(eqx.Module):
    """Everything a simulated session depends on; the default is the paper's setting.

    Static (they fix array shapes or the program): ``fs``, ``calibration_s``, ``transition_s``,
    ``still_s``, ``walk_s``, ``max_steps``, ``calibration_orientations``. Traced: everything else.

    Attributes:
        route: the walking route (default: one 350 m lap of an athletics-track shape).
        gait: walker kinematics (`Gait`).
        sensors: IMU and magnetometer error levels (`SensorSpec`, default `MPU9250`).
        mount_rpy_rad: mounting misalignment of the sensor on the pelvis, (roll, pitch, heading), rad.
        pose_changes: ``(K, 2)`` rows ``(time into the walk s, turn rad)``: at each time the sensor turns
            about its own z axis by that angle (its heading changes by it, clockwise) over
            ``pose_change_s``, while the walker goes on (a phone turned in the hand); default none.
        pose_change_s: how long each pose change takes, s.
        calibration_tilt_rad: amplitude of the roll and pitch oscillations while the unit is rotated in the
            air (heading turns freely): π covers the whole sphere of field directions, small values only
            a band around the horizontal circle (0: turning about the vertical only).
        calibration_orientations: 0 (default) tumbles as above; K > 0 instead holds the unit in K random
            orientations in turn (a sparse calibration).
        field_intensity_uT, field_inclination_rad, field_declination_rad: the Earth's field (default:
            Chongqing, IGRF-13, see `pdrjax.sim.environment`).
        error_ranges: ranges of the random hard/soft-iron errors (`pdrjax.magnetics.ErrorRanges`;
            default `MIMU_ERROR_RANGES`, a bare waist-worn module as in the paper).
        walk_offset_uT: σ of the jump of the residual bias when the walk starts (the environment changes
            between the calibration place and the walk), µT.
        drift_std_uT, drift_tau_s: stationary σ (µT) and correlation time (s) of the Gauss–Markov
            residual-bias drift during the walk.
        source_m, moment_Am2: dipole disturbances ``(J, 3)`` (positions ENU m, moments A·m²);
            ``disturbance_scale`` multiplies all moments (0 switches them off).
    """

    route: Route = eqx.field(default_factory=lambda: stadium(350.0))
    gait: Gait = eqx.field(default_factory=Gait)
    sensors: SensorSpec = MPU9250
    mount_rpy_rad: Float[ArrayLike, "3"] = eqx.field(default_factory=lambda: jnp.array([0.02, -0.03, 0.05]))
    pose_changes: Float[ArrayLike, "K 2"] = eqx.field(default_factory=lambda: jnp.zeros((0, 2)))
    pose_change_s: Float[ArrayLike, ""] = 1.0
    calibration_tilt_rad: Float[ArrayLike, ""] = math.pi
    field_intensity_uT: Float[ArrayLike, ""] = CHONGQING_INTENSITY_UT
    field_inclination_rad: Float[ArrayLike, ""] = CHONGQING_INCLINATION_RAD
    field_declination_rad: Float[ArrayLike, ""] = CHONGQING_DECLINATION_RAD
    error_ranges: ErrorRanges = eqx.field(default_factory=lambda: MIMU_ERROR_RANGES)
    walk_offset_uT: Float[ArrayLike, ""] = 2.0
    drift_std_uT: Float[ArrayLike, ""] = 2.0
    drift_tau_s: Float[ArrayLike, ""] = 60.0
    source_m: Float[ArrayLike, "J 3"] = eqx.field(default_factory=lambda: _default_sources()[0])
    moment_Am2: Float[ArrayLike, "J 3"] = eqx.field(default_factory=lambda: _default_sources()[1])
    disturbance_scale: Float[ArrayLike, ""] = 1.0
    # static
    fs: float = eqx.field(default=100.0, static=True)
    calibration_s: float = eqx.field(default=30.0, static=True)
    transition_s: float = eqx.field(default=2.0, static=True)
    still_s: float = eqx.field(default=10.0, static=True)
    walk_s: float = eqx.field(default=340.0, static=True)  # the 350 m lap takes ~280 s; room for slow walkers
    max_steps: int = eqx.field(default=640, static=True)
    calibration_orientations: int = eqx.field(default=0, static=True)

    def __check_init__(self):
        if self.fs < 20.0:
            raise ValueError(
                f"Scenario: fs={self.fs} Hz is too low for the gait (steps at ~2 Hz); use >= 20 Hz"
            )
        for name in ("calibration_s", "transition_s", "still_s", "walk_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"Scenario: {name} must be non-negative, got {getattr(self, name)}")
        if self.calibration_orientations < 0:
            raise ValueError("Scenario: calibration_orientations must be >= 0")
        if self.walk_s <= 0 or self.max_steps < 1:
            raise ValueError("Scenario: walk_s and max_steps must be positive")

    @property
    def num_samples(self) -> int:
        return sum(self._phase_samples())

    def _phase_samples(self) -> tuple[int, int, int, int]:
        return tuple(
            round(d * self.fs) for d in (self.calibration_s, self.transition_s, self.still_s, self.walk_s)
        )


def _check_values(scenario: Scenario) -> None:
    """Value checks on concrete scenarios (skipped for traced fields)."""
    checks = {
        "gait.cadence_hz": scenario.gait.cadence_hz,
        "gait.step_length_m": scenario.gait.step_length_m,
        "gait.ramp_s": scenario.gait.ramp_s,
        "drift_tau_s": scenario.drift_tau_s,
        "field_intensity_uT": scenario.field_intensity_uT,
    }
    for name, value in checks.items():
        if is_traced(value):
            continue
        if not float(value) > 0:
            raise ValueError(f"simulate: {name} must be positive, got {float(value)}")
    for name in ("step_length_cv", "surge", "bounce_m", "sway_m"):
        value = getattr(scenario.gait, name)
        if not is_traced(value) and float(value) < 0:
            raise ValueError(f"simulate: gait.{name} must be non-negative, got {float(value)}")
    for name in ("walk_offset_uT", "drift_std_uT"):
        value = getattr(scenario, name)
        if not is_traced(value) and float(value) < 0:
            raise ValueError(f"simulate: {name} must be non-negative, got {float(value)}")
    changes = scenario.pose_changes
    if not is_traced(changes):  # numpy, not jnp: under jit even a constant's jnp result is traced
        shape = np.shape(changes)
        if not (len(shape) == 2 and shape[1] == 2) and not (len(shape) == 1 and shape[0] == 0):
            raise ValueError(
                f"simulate: pose_changes must have shape (K, 2), rows (time into the walk s, turn rad), got {shape}"
            )
        if not np.all(np.isfinite(np.asarray(changes))):
            raise ValueError("simulate: pose_changes must be finite")
    if not is_traced(scenario.pose_change_s) and not float(scenario.pose_change_s) > 0:
        raise ValueError(f"simulate: pose_change_s must be positive, got {float(scenario.pose_change_s)}")
    length = scenario.route.length_m
    if not is_traced(length, scenario.gait.step_length_m):
        if float(length) < float(scenario.gait.step_length_m):
            raise ValueError(
                f"simulate: the route ({float(length):.2f} m) is shorter than one step "
                f"({float(scenario.gait.step_length_m):.2f} m)"
            )
    if not is_traced(scenario.gait.cadence_hz) and float(scenario.gait.cadence_hz) > scenario.fs / 4:
        raise ValueError(
            f"simulate: fs={scenario.fs} Hz is too low for a cadence of {float(scenario.gait.cadence_hz)} steps/s; "
            "use at least 4 samples per step"
        )


def _calibration_attitude(scenario: Scenario, key: Array, num_samples: int, dt: float, dtype) -> Array:
    """Attitude while the unit is rotated in the air, ``(num_samples, 4)``.

    Tumbling (default): roll and pitch oscillate with amplitude ``calibration_tilt_rad`` while the heading
    turns, at incommensurate rates so that the pattern never repeats and the field sweeps the sphere.
    With ``calibration_orientations = K > 0``: the unit is held in K random orientations in turn, each for
    the first half of its slot, and turned smoothly to the next in the second half.
    """
    t = jnp.arange(num_samples, dtype=dtype) * dt
    k_phase, k_orientations = jr.split(key)
    if scenario.calibration_orientations == 0:
        phases = jr.uniform(k_phase, (3,), dtype, 0.0, 2 * jnp.pi)
        tilt = jnp.asarray(scenario.calibration_tilt_rad, dtype)
        return geometry.quat_from_euler(
            tilt * jnp.sin(1.7 * t + phases[0]), tilt * jnp.sin(1.3 * t + phases[1]), 1.1 * t + phases[2]
        )
    count = scenario.calibration_orientations
    poses = geometry.random_quaternion(key=k_orientations, shape=(count,)).astype(dtype)
    slot = jnp.arange(num_samples) * count // max(num_samples, 1)
    local = (jnp.arange(num_samples, dtype=dtype) * count / max(num_samples, 1)) - slot.astype(dtype)
    following = jnp.minimum(slot + 1, count - 1)
    return geometry.quat_slerp(poses[slot], poses[following], smoothstep(2.0 * local - 1.0))


def _with_pose_changes(scenario: Scenario, attitude: Array, dt: float) -> Array:
    """The walk's sensor attitude turned about the sensor's z axis by ``scenario.pose_changes``."""
    changes = jnp.reshape(jnp.asarray(scenario.pose_changes, attitude.dtype), (-1, 2))
    if changes.shape[0] == 0:  # static: the default walk is left exactly as it was
        return attitude
    t = jnp.arange(attitude.shape[0], dtype=attitude.dtype) * dt
    duration = jnp.asarray(scenario.pose_change_s, attitude.dtype)
    progress = smoothstep((t[:, None] - changes[None, :, 0]) / duration)
    turn = jnp.sum(progress * changes[None, :, 1], axis=-1)
    zero = jnp.zeros_like(turn)
    return geometry.quat_multiply(attitude, geometry.quat_from_euler(zero, zero, turn))


def _simulate(scenario: Scenario, key: Array) -> tuple[Recording, Truth]:
    dtype = jnp.zeros(()).dtype
    dt = 1.0 / scenario.fs
    n_cal, n_trans, n_still, n_walk = scenario._phase_samples()
    num_samples = scenario.num_samples
    walk_start = n_cal + n_trans + n_still
    keys = jr.split(key, 8)

    # --- attitude and position over the whole session
    cal_attitude = _calibration_attitude(scenario, keys[0], n_cal, dt, dtype)
    # Cadence varies between walks; step lengths vary from step to step.
    k_steps, k_cadence = jr.split(keys[1])
    cadence = scenario.gait.cadence_hz * (1.0 + scenario.gait.cadence_cv * jr.normal(k_cadence, (), dtype))
    gait = eqx.tree_at(lambda g: g.cadence_hz, scenario.gait, cadence)
    step_lengths = scenario.gait.step_length_m * (
        1.0 + scenario.gait.step_length_cv * jr.normal(k_steps, (scenario.max_steps + 1,), dtype)
    )
    walk_position, walk_pelvis, arc, phase_intensity = walk_trajectory(
        scenario.route, gait, step_lengths, n_walk, dt
    )
    start = jnp.concatenate([scenario.route.start_m.astype(dtype), jnp.zeros(1, dtype)])
    mount = geometry.quat_from_euler(*jnp.unstack(jnp.asarray(scenario.mount_rpy_rad, dtype)))
    walk_attitude = geometry.quat_multiply(walk_pelvis, jnp.broadcast_to(mount, walk_pelvis.shape))
    walk_attitude = _with_pose_changes(scenario, walk_attitude, dt)
    rest_attitude = walk_attitude[0]
    u = (jnp.arange(n_trans, dtype=dtype) + 1.0) / max(n_trans, 1)
    trans_attitude = geometry.quat_slerp(cal_attitude[-1], rest_attitude, smoothstep(u))
    attitude = jnp.concatenate(
        [cal_attitude, trans_attitude, jnp.broadcast_to(rest_attitude, (n_still, 4)), walk_attitude]
    )
    position = jnp.concatenate([jnp.broadcast_to(start, (walk_start, 3)), walk_position])
    specific_force, rate, velocity = imu_signals(position, attitude, dt)

    # --- magnetic field: Earth + dipoles, then the sensor's errors and the drifting residual bias
    earth = earth_field(
        scenario.field_intensity_uT, scenario.field_inclination_rad, scenario.field_declination_rad
    )
    moments = jnp.asarray(scenario.disturbance_scale, dtype) * jnp.asarray(scenario.moment_Am2, dtype)
    field_nav = earth[None, :].astype(dtype) + dipole_field(
        position, jnp.asarray(scenario.source_m, dtype), moments
    )
    field_body = geometry.quat_rotate(geometry.quat_conjugate(attitude), field_nav)
    errors = sample_errors(key=keys[2], ranges=scenario.error_ranges, dtype=dtype)
    offset = scenario.walk_offset_uT * jr.normal(keys[3], (1, 3), dtype)
    drift = gauss_markov(
        key=keys[4], num_samples=n_walk, dt=dt, std=scenario.drift_std_uT, tau_s=scenario.drift_tau_s
    )
    residual = jnp.concatenate([jnp.zeros((walk_start, 3), dtype), offset + drift.astype(dtype)])
    mag_noise = scenario.sensors.mag_noise_std * jr.normal(keys[5], (num_samples, 3), dtype)
    mag = errors.distort(field_body) + residual + mag_noise

    # --- inertial sensor errors
    acc = scenario.sensors.measure("acc", specific_force, key=keys[6], fs=scenario.fs)
    gyr = scenario.sensors.measure("gyro", rate, key=keys[7], fs=scenario.fs)

    # --- phases and steps
    index = jnp.arange(num_samples)
    walking = phase_intensity[:, 1] > 0
    # A sample whose successor moves already has a non-zero second difference: it belongs to the walk.
    # So does the first sample after the stop (its predecessor moved).
    walking = (
        walking
        | jnp.concatenate([walking[1:], jnp.zeros(1, bool)])
        | jnp.concatenate([jnp.zeros(1, bool), walking[:-1]])
    )
    moving = jnp.concatenate([jnp.zeros(walk_start, bool), walking])
    calibration = index < n_cal + n_trans
    still = ~calibration & ~moving
    phase = jnp.concatenate([jnp.zeros(walk_start, dtype), phase_intensity[:, 0]])
    crossed = jnp.floor(phase[1:]) > jnp.floor(phase[:-1])
    event = jnp.concatenate([jnp.zeros(1, bool), crossed]) & moving
    (step_index,) = jnp.nonzero(event, size=scenario.max_steps, fill_value=0)
    step_mask = jnp.arange(scenario.max_steps) < jnp.sum(event.astype(jnp.int32))
    arc_full = jnp.concatenate([jnp.zeros(walk_start, dtype), arc])
    arc_at_steps = jnp.where(step_mask, arc_full[step_index], 0.0)
    previous = jnp.concatenate([jnp.zeros(1, dtype), arc_at_steps[:-1]])
    step_length = jnp.where(step_mask, arc_at_steps - previous, 0.0)

    recording = Recording(
        t=index.astype(dtype) * dt,
        acc=acc,
        gyr=gyr,
        mag=mag,
        fs=jnp.asarray(scenario.fs, dtype),
        calibration=calibration,
        still=still,
        walk=moving,
        valid=jnp.ones(num_samples, bool),
    )
    truth = Truth(
        position_m=position,
        velocity_mps=velocity,
        attitude=attitude,
        heading_rad=geometry.heading_from_quat(attitude),
        step_index=step_index.astype(jnp.int32),
        step_length_m=step_length,
        step_mask=step_mask,
        distance_m=arc[-1],
        field_body_uT=field_body,
        field_nav_uT=field_nav,
        mag_errors=errors,
        residual_bias_uT=residual,
    )
    return recording, truth


_simulate_jit = eqx.filter_jit(_simulate)


def simulate(scenario: Scenario | None = None, *, key: Array) -> tuple[Recording, Truth]:
    """Simulate one session (calibration, still, walk) of the scenario.

    Args:
        scenario: the `Scenario` (default: the paper's setting).
        key: PRNG key; everything random (errors, noise, step lengths, drift) derives from it.

    Returns:
        ``(Recording, Truth)``.

    Raises:
        ValueError: an impossible scenario (non-positive rates or lengths, a route shorter than a step,
            a sample rate too low for the gait).
    """
    scenario = Scenario() if scenario is None else scenario
    _check_values(scenario)
    # Every Python number in the scenario becomes an array, so that it is traced (never a recompile).
    scenario = jax.tree.map(
        lambda x: jnp.asarray(x, jnp.result_type(float)) if isinstance(x, int | float) else x, scenario
    )
    return _simulate_jit(scenario, key)


def field_disturbance(scenario: Scenario, truth: Truth) -> tuple[Float[Array, " T"], Float[Array, " T"]]:
    """Ground truth of the magnetic disturbances of a simulated session, per sample.

    Returns ``(turned_rad, strength_change_uT)``: by how much the dipoles turn the horizontal field away
    from the Earth's (|angle|, rad; what a magnetic heading suffers) and change its strength (|ΔB|, µT).
    Score a detector against e.g. ``turned_rad > radians(3)`` or ``strength_change_uT > 5``.
    """
    earth = earth_field(
        scenario.field_intensity_uT, scenario.field_inclination_rad, scenario.field_declination_rad
    ).astype(truth.field_nav_uT.dtype)
    nav = truth.field_nav_uT
    turned = geometry.angle_diff(jnp.arctan2(nav[:, 0], nav[:, 1]), jnp.arctan2(earth[0], earth[1]))
    strength = jnp.abs(jnp.linalg.norm(nav, axis=-1) - jnp.linalg.norm(earth))
    return jnp.abs(turned), strength
