"""Magnetic environment: the Earth's field, localised dipole disturbances, a drifting residual bias."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import jax.random as jr
from jaxtyping import Array, ArrayLike, Float

__all__ = [
    "CHONGQING_DECLINATION_RAD",
    "CHONGQING_INCLINATION_RAD",
    "CHONGQING_INTENSITY_UT",
    "dipole_field",
    "earth_field",
    "gauss_markov",
]

# IGRF-13 at the paper's site (CQUPT, Chongqing: 29.53° N, 106.61° E, 0.3 km, 2021-06-01), computed once
# with ppigrf 2.1.0 (`ppigrf.igrf(106.61, 29.53, 0.3, datetime(2021, 6, 1))`): E −1.669, N 34.599,
# U −36.339 µT, so F = 50.20 µT, inclination 46.37°, declination −2.76°.
CHONGQING_INTENSITY_UT = 50.20
CHONGQING_INCLINATION_RAD = math.radians(46.37)
CHONGQING_DECLINATION_RAD = math.radians(-2.76)

_MU0_OVER_4PI_UT = 0.1  # μ0/4π = 1e-7 T·m/A = 0.1 µT·m³/(A·m²)


def earth_field(
    intensity_uT: Float[ArrayLike, ""],
    inclination_rad: Float[ArrayLike, ""],
    declination_rad: Float[ArrayLike, ""],
) -> Float[Array, "3"]:
    """The Earth's field in ENU from intensity F, inclination I (down positive) and declination D (east
    positive): ``F (cos I sin D, cos I cos D, −sin I)`` µT."""
    intensity, inclination, declination = map(jnp.asarray, (intensity_uT, inclination_rad, declination_rad))
    horizontal = intensity * jnp.cos(inclination)
    return jnp.stack(
        [
            horizontal * jnp.sin(declination),
            horizontal * jnp.cos(declination),
            -intensity * jnp.sin(inclination),
        ]
    )


def dipole_field(
    position_m: Float[ArrayLike, "N 3"], source_m: Float[Array, "J 3"], moment_Am2: Float[Array, "J 3"]
) -> Float[Array, "N 3"]:
    """Field of point magnetic dipoles (e.g. steel structures beside a track), ENU, µT.

    ``B = μ0/4π · (3 (m·r̂) r̂ − m) / r³`` summed over the sources; it changes both the direction and the
    magnitude of the total field, and falls off as 1/r³ (a 400 A·m² source gives ~3 µT at 3 m).

    Args:
        position_m: where to evaluate, ``(N, 3)`` m.
        source_m: source positions ``(J, 3)`` m.
        moment_Am2: dipole moments ``(J, 3)`` A·m².
    """
    # On components, one source at a time (J is small and static): XLA fuses the whole sum into one
    # elementwise pass, where (N, J, 3) arrays reduced over their two short axes cost several passes each
    # (measured 8x slower on a 2-core CPU).
    position = jnp.asarray(position_m)
    here = [position[:, i] for i in range(3)]
    total = [jnp.zeros_like(here[0]) for _ in range(3)]
    for j in range(source_m.shape[0]):
        r = [here[i] - source_m[j, i] for i in range(3)]
        distance = jnp.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
        unit = [r[i] / distance for i in range(3)]
        moment = [moment_Am2[j, i] for i in range(3)]
        along = moment[0] * unit[0] + moment[1] * unit[1] + moment[2] * unit[2]
        cube = distance**3
        for i in range(3):
            total[i] = total[i] + _MU0_OVER_4PI_UT * (3.0 * along * unit[i] - moment[i]) / cube
    return jnp.stack(total, axis=-1)


def gauss_markov(
    *,
    key: Array,
    num_samples: int,
    dt: Float[ArrayLike, ""],
    std: Float[ArrayLike, ""],
    tau_s: Float[ArrayLike, ""],
) -> Float[Array, "T 3"]:
    """A 3-axis first-order Gauss–Markov process started at 0, ``(T, 3)``.

    ``x_{k+1} = φ x_k + σ sqrt(1 − φ²) ε_k`` with ``φ = exp(−dt/τ)``: stationary standard deviation σ,
    correlation time τ. For ``τ ≫`` the record length it is a random walk with step ``σ sqrt(2 dt/τ)``.
    """
    phi = jnp.exp(-jnp.asarray(dt) / jnp.asarray(tau_s))
    innovation_std = jnp.asarray(std) * jnp.sqrt(1.0 - phi**2)
    noise = jr.normal(key, (num_samples, 3), jnp.result_type(float))

    def step(x, e):
        x = phi * x + innovation_std * e
        return x, x

    _, path = jax.lax.scan(step, jnp.zeros(3, noise.dtype), noise)
    return jnp.concatenate([jnp.zeros((1, 3), noise.dtype), path[:-1]])
