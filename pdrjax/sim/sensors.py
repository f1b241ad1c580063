"""Inertial and magnetic sensor error models with consumer-MEMS presets."""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp
import jax.random as jr
from jaxtyping import Array, ArrayLike, Float

__all__ = ["BMI160", "IDEAL", "MPU9250", "SensorSpec", "apply_sensor_errors"]

_G = 9.80665
_DEG = math.pi / 180.0


class SensorSpec(eqx.Module):
    """Per-axis error levels of an IMU + magnetometer (all 1-σ, independent per axis).

    Attributes:
        acc_noise_density: accelerometer white noise, m/s²/√Hz (per-sample σ = density · √fs).
        acc_bias_std: turn-on bias, m/s².
        acc_bias_walk: bias instability as a random walk, m/s²/√s.
        acc_scale_std: scale-factor error (dimensionless).
        gyro_noise_density: gyroscope white noise, rad/s/√Hz.
        gyro_bias_std: turn-on bias, rad/s.
        gyro_bias_walk: bias random walk, rad/s/√s.
        gyro_scale_std: scale-factor error.
        mag_noise_std: magnetometer white noise per sample, µT.
    """

    acc_noise_density: Float[ArrayLike, ""] = 0.0
    acc_bias_std: Float[ArrayLike, ""] = 0.0
    acc_bias_walk: Float[ArrayLike, ""] = 0.0
    acc_scale_std: Float[ArrayLike, ""] = 0.0
    gyro_noise_density: Float[ArrayLike, ""] = 0.0
    gyro_bias_std: Float[ArrayLike, ""] = 0.0
    gyro_bias_walk: Float[ArrayLike, ""] = 0.0
    gyro_scale_std: Float[ArrayLike, ""] = 0.0
    mag_noise_std: Float[ArrayLike, ""] = 0.0

    def measure(self, sensor: str, signal: Float[Array, "T 3"], *, key: Array, fs) -> Float[Array, "T 3"]:
        """The ``"acc"`` or ``"gyro"`` measurement of a clean signal (see `apply_sensor_errors`)."""
        measured, _ = apply_sensor_errors(
            signal,
            key=key,
            fs=fs,
            noise_density=getattr(self, f"{sensor}_noise_density"),
            bias_std=getattr(self, f"{sensor}_bias_std"),
            bias_walk=getattr(self, f"{sensor}_bias_walk"),
            scale_std=getattr(self, f"{sensor}_scale_std"),
        )
        return measured


IDEAL = SensorSpec()
"""Perfect sensors (for consistency tests)."""

MPU9250 = SensorSpec(
    acc_noise_density=300e-6 * _G,
    acc_bias_std=60e-3 * _G / 3,
    acc_bias_walk=1e-4,
    acc_scale_std=0.03 / 3,
    gyro_noise_density=0.01 * _DEG,
    gyro_bias_std=5.0 * _DEG / 3,
    gyro_bias_walk=1e-5,
    gyro_scale_std=0.03 / 3,
    mag_noise_std=0.6,
)
"""InvenSense MPU-9250 (datasheet PS-MPU-9250A-01 rev. 1.1): accelerometer noise 300 µg/√Hz, zero-g
offset ±60 mg, sensitivity tolerance ±3 %; gyroscope noise 0.01 °/s/√Hz, zero-rate offset ±5 °/s,
sensitivity tolerance ±3 %; AK8963 magnetometer resolution 0.6 µT/LSB (14-bit), used as its noise σ.
Tolerances are read as 3 σ. The bias random walks are not datasheet values (the datasheet gives none):
1e-4 (m/s²)/√s for the accelerometer and 1e-5 (rad/s)/√s for the gyro, the order of the Allan-variance
values used for consumer and industrial MEMS IMUs in visual-inertial benchmarks (e.g. 1.9e-5 rad/s/√s for
the ADIS16448 of EuRoC in its Kalibr configuration)."""

BMI160 = SensorSpec(
    acc_noise_density=180e-6 * _G,
    acc_bias_std=40e-3 * _G / 3,
    acc_bias_walk=1e-4,
    acc_scale_std=0.01 / 3,
    gyro_noise_density=0.007 * _DEG,
    gyro_bias_std=3.0 * _DEG / 3,
    gyro_bias_walk=5e-5,
    gyro_scale_std=0.01 / 3,
    mag_noise_std=0.3,
)
"""Bosch BMI160 (datasheet BST-BMI160-DS000): accelerometer noise 180 µg/√Hz, zero-g offset ±40 mg;
gyroscope noise 0.007 °/s/√Hz, zero-rate offset ±3 °/s; sensitivity tolerances taken as ±1 %. The BMI160
has no magnetometer; 0.3 µT is a typical companion (BMM150-class) noise and, like the bias random walks,
an assumption rather than a datasheet value. Tolerances are read as 3 σ."""


def apply_sensor_errors(
    signal: Float[Array, "T 3"],
    *,
    key: Array,
    fs: Float[ArrayLike, ""],
    noise_density: Float[ArrayLike, ""],
    bias_std: Float[ArrayLike, ""],
    bias_walk: Float[ArrayLike, ""],
    scale_std: Float[ArrayLike, ""],
) -> tuple[Float[Array, "T 3"], Float[Array, "T 3"]]:
    """``(1 + s) ⊙ signal + b₀ + b_rw(t) + n(t)`` per axis; returns the measurement and the bias path.

    White noise has per-sample σ = ``noise_density · √fs``; the random walk adds ``bias_walk / √fs`` per
    sample.
    """
    k_scale, k_bias, k_walk, k_noise = jr.split(key, 4)
    shape, dtype = signal.shape, signal.dtype
    fs = jnp.asarray(fs, dtype)
    scale = 1.0 + jnp.asarray(scale_std, dtype) * jr.normal(k_scale, (1, 3), dtype)
    walk = jnp.cumsum(jr.normal(k_walk, shape, dtype), axis=0) * (
        jnp.asarray(bias_walk, dtype) / jnp.sqrt(fs)
    )
    bias = jnp.asarray(bias_std, dtype) * jr.normal(k_bias, (1, 3), dtype) + walk
    noise = jnp.asarray(noise_density, dtype) * jnp.sqrt(fs) * jr.normal(k_noise, shape, dtype)
    return scale * signal + bias + noise, bias


SENSOR_PRESETS: dict[str, SensorSpec] = {"MPU9250": MPU9250, "BMI160": BMI160, "IDEAL": IDEAL}
"""The presets by name (configuration: ``sim.sensors.preset``); a new preset is one entry here."""
