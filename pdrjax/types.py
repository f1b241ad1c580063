"""Containers shared by the simulator, the loaders of real data and everything downstream.

Frames and units follow `pdrjax.geometry`: navigation frame ENU, body frame RFU, SI units, µT for the
magnetic field, time axis first.
"""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from pdrjax.magnetics import MagneticErrors

__all__ = ["Recording", "Truth", "stack_recordings"]


class Recording(eqx.Module):
    """One session of sensor data on one uniform clock; simulated and real recordings alike.

    Attributes:
        t: ``(T,)`` sample times, s.
        acc: ``(T, 3)`` specific force, body frame, m/s² (≈ +9.81 on z when level and still).
        gyr: ``(T, 3)`` angular rate, body frame, rad/s.
        mag: ``(T, 3)`` magnetic field as measured (uncalibrated), body frame, µT.
        fs: ``()`` sample rate, Hz.
        calibration: ``(T,)`` True during the calibration phase (sensor rotated through orientations).
        still: ``(T,)`` True while the sensor is at rest.
        walk: ``(T,)`` True while walking.
        valid: ``(T,)`` True for real samples, False for padding.
        pdr_preset: the `pdrjax.pdr.PRESETS` entry the pipeline uses when given no parameters: ``"paper"``
            (the paper's waist-mounted sensor; simulated walks and most loaders) or ``"phone"`` (a
            hand-held phone; `load_ipin` and `load_tyrex` set it). Static: recordings stacked for
            ``vmap`` must share it.
    """

    t: Float[Array, " T"]
    acc: Float[Array, "T 3"]
    gyr: Float[Array, "T 3"]
    mag: Float[Array, "T 3"]
    fs: Float[Array, ""]
    calibration: Bool[Array, " T"]
    still: Bool[Array, " T"]
    walk: Bool[Array, " T"]
    valid: Bool[Array, " T"]
    pdr_preset: str = eqx.field(static=True, default="paper")


def stack_recordings(recordings: Sequence[Recording]) -> Recording:
    """Batch recordings of different lengths (and rates) for ``jax.vmap``: each is padded at its end to
    the longest, with ``valid``, ``walk``, ``still`` and ``calibration`` False on the padding."""
    if not recordings:
        raise ValueError("stack_recordings: no recordings given")
    presets = sorted({r.pdr_preset for r in recordings})
    if len(presets) > 1:
        raise ValueError(
            f"stack_recordings: the recordings have different presets {presets}; a batch runs one pipeline, "
            "so stack recordings of one kind (or give them one: dataclasses.replace(recording, pdr_preset=...))"
        )
    length = max(int(r.t.shape[0]) for r in recordings)

    def pad(r: Recording) -> Recording:
        extra = length - int(r.t.shape[0])

        def grow(x):
            if x.ndim == 0:
                return x
            widths = [(0, extra)] + [(0, 0)] * (x.ndim - 1)
            # Masks are False on the padding; signals repeat their last sample (finite, inert).
            if x.dtype == bool:
                return jnp.pad(x, widths, constant_values=False)
            return jnp.pad(x, widths, mode="edge")

        return jax.tree.map(grow, r)

    return jax.tree.map(lambda *xs: jnp.stack(xs), *[pad(r) for r in recordings])


class Truth(eqx.Module):
    """Ground truth of a simulated session (what results are scored against).

    Attributes:
        position_m: ``(T, 3)`` ENU position of the sensor, m (start of the walk at the origin).
        velocity_mps: ``(T, 3)`` ENU velocity, m/s (central differences of the position).
        attitude: ``(T, 4)`` body-to-nav quaternion of the sensor.
        heading_rad: ``(T,)`` heading of the sensor's forward axis, rad from north, clockwise.
        step_index: ``(max_steps,)`` sample index of each step event (foot contact), int.
        step_length_m: ``(max_steps,)`` distance walked along the route during each step, m.
        step_mask: ``(max_steps,)`` True for real steps.
        distance_m: ``()`` distance walked along the route, m.
        field_body_uT: ``(T, 3)`` true magnetic field in the body frame (Earth + disturbances), µT.
        field_nav_uT: ``(T, 3)`` the same in the navigation frame, µT.
        mag_errors: the applied hard/soft-iron errors (paper Eq. 1–9).
        residual_bias_uT: ``(T, 3)`` the time-varying offset added to the raw reading on top of the
            error model, µT (sensor frame; after a calibration ``A`` it appears as ``A w``).
    """

    position_m: Float[Array, "T 3"]
    velocity_mps: Float[Array, "T 3"]
    attitude: Float[Array, "T 4"]
    heading_rad: Float[Array, " T"]
    step_index: Int[Array, " max_steps"]
    step_length_m: Float[Array, " max_steps"]
    step_mask: Bool[Array, " max_steps"]
    distance_m: Float[Array, ""]
    field_body_uT: Float[Array, "T 3"]
    field_nav_uT: Float[Array, "T 3"]
    mag_errors: MagneticErrors
    residual_bias_uT: Float[Array, "T 3"]
