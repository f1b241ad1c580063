"""Waist-mounted walker kinematics along a route, and the IMU signals that follow from them.

The walk is driven by the gait phase ``φ = f τ`` (f steps per second; a step ends at every integer φ).
The distance along the route grows at ``ds/dτ = f ℓ(φ) (1 + a_surge cos 2πφ) g``, where ``ℓ(φ)`` blends
the per-step lengths smoothly (smoothstep between consecutive steps, so speed stays continuous) and
``g ∈ [0, 1]`` is the walking intensity, ramping up over the first ``ramp_s`` and down over the last
step length of the route, so the walker starts smoothly and stops at the end of the route in finite
time. On top of the route point the pelvis
bounces vertically at step frequency, sways laterally at stride frequency (φ/2), and oscillates in yaw,
pitch and roll; all oscillations scale with ``g``.

Signals are the exact discrete derivatives of the sampled truth (documented integration scheme):
``ω_k = rotvec(q_k* ⊗ q_{k+1}) / dt`` (so `pdrjax.geometry.quat_propagate` maps ``q_k`` to ``q_{k+1}``
exactly) and ``a_k = (p_{k+1} − 2 p_k + p_{k−1}) / dt²`` with specific force ``f_k = R_kᵀ (a_k − g)``
(so leapfrog integration reproduces the positions). At 100 Hz they differ from the continuous-time
derivatives by O(dt²) of the motion, far below sensor noise.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from pdrjax import geometry
from pdrjax.sim.routes import Route

__all__ = ["GRAVITY_MPS2", "Gait", "imu_signals", "smoothstep", "walk_trajectory"]

GRAVITY_MPS2 = 9.80665


class Gait(eqx.Module):
    """Gait of a waist-mounted walker (all fields traced arrays).

    Defaults: 0.7 m steps at 1.8 steps/s (1.26 m/s), typical of adult walking (e.g. Bohannon 1997,
    comfortable gait speed 1.3–1.5 m/s); a 2.5 cm vertical pelvis excursion and 2 cm lateral sway
    (Perry & Burnfield, *Gait Analysis*, 2010: centre-of-mass excursions of a few cm); pelvis rotations of
    a few degrees.

    Attributes:
        step_length_m: mean step length, m.
        step_length_cv: per-step length variability (coefficient of variation).
        cadence_hz: mean steps per second.
        cadence_cv: variability of the cadence between walks (coefficient of variation).
        surge: relative forward-speed oscillation at step frequency.
        bounce_m: vertical pelvis oscillation amplitude, m (step frequency).
        sway_m: lateral oscillation amplitude, m (stride frequency).
        yaw_rad, pitch_rad, roll_rad: pelvis rotation amplitudes, rad (yaw and roll at stride frequency,
            pitch at step frequency).
        ramp_s: start-up time, s.
    """

    step_length_m: Float[ArrayLike, ""] = 0.7
    step_length_cv: Float[ArrayLike, ""] = 0.05
    cadence_hz: Float[ArrayLike, ""] = 1.8
    cadence_cv: Float[ArrayLike, ""] = 0.05
    surge: Float[ArrayLike, ""] = 0.1
    bounce_m: Float[ArrayLike, ""] = 0.025
    sway_m: Float[ArrayLike, ""] = 0.02
    yaw_rad: Float[ArrayLike, ""] = 0.05
    pitch_rad: Float[ArrayLike, ""] = 0.03
    roll_rad: Float[ArrayLike, ""] = 0.04
    ramp_s: Float[ArrayLike, ""] = 1.0


def smoothstep(x: Array) -> Array:
    """``3x² − 2x³`` on [0, 1], clamped outside: a ramp with zero slope at both ends."""
    x = jnp.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def walk_trajectory(
    route: Route, gait: Gait, step_lengths_m: Float[Array, " max_steps"], num_samples: int, dt: float
) -> tuple[Array, Array, Array, Array]:
    """Pelvis trajectory of a walk sampled at ``dt`` from τ = 0.

    Returns:
        ``(position, attitude, arc, phase_and_intensity)``: ENU position ``(T, 3)`` m, pelvis attitude
        ``(T, 4)``, distance along the route ``(T,)`` m, and ``(T, 2)`` columns gait phase φ and walking
        intensity g.
    """
    dtype = step_lengths_m.dtype
    tau = jnp.arange(num_samples, dtype=dtype) * dt
    phase = jnp.asarray(gait.cadence_hz, dtype) * tau
    whole = jnp.floor(phase)
    index = whole.astype(jnp.int32)
    blend = smoothstep(phase - whole)
    last = step_lengths_m.shape[0] - 1
    length_now = step_lengths_m[jnp.clip(index, 0, last)]
    length_next = step_lengths_m[jnp.clip(index + 1, 0, last)]
    step_length = length_now * (1.0 - blend) + length_next * blend
    rate = (
        jnp.asarray(gait.cadence_hz, dtype) * step_length * (1.0 + gait.surge * jnp.cos(2 * jnp.pi * phase))
    )
    ramp_up = smoothstep(tau / gait.ramp_s)
    total = route.length_m

    def advance(s, inputs):
        rate_k, up_k = inputs
        # Slow down over the last step length. The fourth root makes the speed fall like √(remaining
        # distance), so the walker arrives in finite time with a bounded deceleration and then stands
        # exactly at the end (intensity 0), instead of creeping towards it forever.
        remaining = smoothstep((total - s) / gait.step_length_m)
        intensity = up_k * jnp.sqrt(jnp.sqrt(remaining))
        return jnp.minimum(s + dt * rate_k * intensity, total), (s, intensity)

    _, (arc, intensity) = jax.lax.scan(advance, jnp.zeros((), dtype), (rate, ramp_up))
    horizontal, route_heading = route.at(arc)
    stride = jnp.pi * phase  # half the step frequency
    right = jnp.stack([jnp.cos(route_heading), -jnp.sin(route_heading)], axis=-1)
    sway = (gait.sway_m * intensity * jnp.sin(stride))[:, None] * right
    # The pelvis is lowest at foot contact (integer phase, double support), so the vertical acceleration
    # and the acceleration magnitude peak there, as they do at heel strike in real gait.
    bounce = -gait.bounce_m * intensity * jnp.cos(2 * jnp.pi * phase)
    position = jnp.concatenate([horizontal + sway, bounce[:, None]], axis=-1)
    attitude = geometry.quat_from_euler(
        gait.roll_rad * intensity * jnp.cos(stride),
        gait.pitch_rad * intensity * jnp.sin(2 * jnp.pi * phase),
        route_heading + gait.yaw_rad * intensity * jnp.sin(stride),
    )
    return position, attitude, arc, jnp.stack([phase, intensity], axis=-1)


def imu_signals(
    position_m: Float[Array, "T 3"], attitude: Float[Array, "T 4"], dt: float
) -> tuple[Float[Array, "T 3"], Float[Array, "T 3"], Float[Array, "T 3"]]:
    """Clean specific force, angular rate (body frame) and velocity (nav) from a sampled trajectory.

    Exact discrete derivatives (see the module docstring); the first and last samples, which lack a
    neighbour, get zero acceleration / rate (sessions start and end at rest).
    """
    dtype = position_m.dtype
    zeros = jnp.zeros((1, 3), dtype)
    accel = jnp.concatenate([zeros, (position_m[2:] - 2 * position_m[1:-1] + position_m[:-2]) / dt**2, zeros])
    gravity = jnp.array([[0.0, 0.0, -GRAVITY_MPS2]], dtype)
    specific_force = geometry.quat_rotate(geometry.quat_conjugate(attitude), accel - gravity)
    relative = geometry.quat_multiply(geometry.quat_conjugate(attitude[:-1]), attitude[1:])
    rate = jnp.concatenate([geometry.quat_to_rotvec(relative) / dt, zeros])
    velocity = jnp.concatenate([zeros, (position_m[2:] - position_m[:-2]) / (2 * dt), zeros])
    return specific_force, rate, velocity
