"""Magnetometer error model (paper Eq. 1–10).

The measured field is ``B̂ = K1 K2 (K3 B + b2) + b1 + ε`` (Eq. 6) with

- ``b1`` (3,) µT   sensor bias (Eq. 1),
- ``K1`` diag(k)   scale factors (Eq. 2),
- ``K2`` (3, 3)    non-orthogonality of the sensing axes (Eq. 3),
- ``K3`` (3, 3)    soft iron (Eq. 4),
- ``b2`` (3,) µT   hard iron (Eq. 5),

which collapses to ``B̂ = D B + b`` with ``D = K1 K2 K3`` and ``b = K1 K2 b2 + b1`` (Eq. 7–9). ``B`` is the
error-free field in the body frame; calibration recovers ``B' = D⁻¹ (B̂ − b)`` (Eq. 10).

Vectors are rows: a field time series is ``(T, 3)`` (time first), any leading shape ``(..., 3)`` works.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import jax.random as jr
from jaxtyping import Array, ArrayLike, Float

__all__ = [
    "ErrorRanges",
    "MagneticErrors",
    "distort",
    "non_orthogonality_matrix",
    "sample_errors",
    "undistort",
]


def _apply_affine(matrix: Array, vectors: Array, offset: Array) -> Array:
    """``vectors @ matrix.T + offset`` for row vectors of any leading shape, with explicit broadcasting."""
    leading = (None,) * (vectors.ndim - 1)
    return jnp.einsum("ij,...j->...i", matrix, vectors) + offset[leading]


def distort(
    field_uT: Float[ArrayLike, "... 3"], D: Float[ArrayLike, "3 3"], b: Float[ArrayLike, "3"]
) -> Float[Array, "... 3"]:
    """Apply the error model ``B̂ = D B + b`` (paper Eq. 9, noise-free).

    Args:
        field_uT: error-free body-frame field ``B``, shape ``(..., 3)``, µT.
        D: combined distortion matrix ``K1 K2 K3``, ``(3, 3)``.
        b: combined offset ``K1 K2 b2 + b1``, ``(3,)``, µT.

    Returns:
        The distorted reading ``B̂``, same shape as ``field_uT``, µT.
    """
    return _apply_affine(jnp.asarray(D), jnp.asarray(field_uT), jnp.asarray(b))


def undistort(
    measured_uT: Float[ArrayLike, "... 3"], D: Float[ArrayLike, "3 3"], b: Float[ArrayLike, "3"]
) -> Float[Array, "... 3"]:
    """Invert the error model: ``B' = D⁻¹ (B̂ − b)`` (paper Eq. 10).

    Args:
        measured_uT: distorted readings ``B̂``, ``(..., 3)``, µT.
        D: distortion matrix, ``(3, 3)``, invertible.
        b: offset, ``(3,)``, µT.

    Returns:
        ``B'`` with the shape of ``measured_uT``, µT.
    """
    measured_uT, b = jnp.asarray(measured_uT), jnp.asarray(b)
    D_inv = jnp.linalg.inv(jnp.asarray(D))
    return _apply_affine(D_inv, measured_uT, -(D_inv @ b))


def non_orthogonality_matrix(
    angles_rad: Float[ArrayLike, "3"],
) -> Float[Array, "3 3"]:
    """The non-orthogonality matrix ``K2`` (paper Eq. 3) from three small angles.

    The rows are the unit sensing axes expressed in an orthogonal frame aligned with the sensor's x axis
    and with its y axis in the sensor's xy plane (the parametrisation of Renaudin, Afzal & Lachapelle,
    "Complete triaxis magnetometer calibration in the magnetic domain", J. Sensors 2010):

        x_s = (1, 0, 0)
        y_s = (sin ρ, cos ρ, 0)
        z_s = (sin φ cos λ, sin λ, cos φ cos λ)

    Args:
        angles_rad: ``(ρ, φ, λ)`` in rad; zero gives the identity.

    Returns:
        ``K2``, ``(3, 3)``, unit rows.
    """
    rho, phi, lam = jnp.unstack(jnp.asarray(angles_rad), axis=-1)
    zero, one = jnp.zeros_like(rho), jnp.ones_like(rho)
    rows = [
        jnp.stack([one, zero, zero]),
        jnp.stack([jnp.sin(rho), jnp.cos(rho), zero]),
        jnp.stack([jnp.sin(phi) * jnp.cos(lam), jnp.sin(lam), jnp.cos(phi) * jnp.cos(lam)]),
    ]
    return jnp.stack(rows)


class MagneticErrors(eqx.Module):
    """The five error terms of the paper's magnetometer model (Eq. 1–5).

    Attributes:
        sensor_bias_uT: ``b1``, ``(3,)``, µT.
        scale_factors: the diagonal of ``K1``, ``(3,)``, dimensionless (1 = nominal sensitivity).
        non_orthogonality: ``K2``, ``(3, 3)`` (see `non_orthogonality_matrix`).
        soft_iron: ``K3``, ``(3, 3)``, dimensionless (identity = no soft iron).
        hard_iron_uT: ``b2``, ``(3,)``, µT.
    """

    sensor_bias_uT: Float[Array, "3"]
    scale_factors: Float[Array, "3"]
    non_orthogonality: Float[Array, "3 3"]
    soft_iron: Float[Array, "3 3"]
    hard_iron_uT: Float[Array, "3"]

    @classmethod
    def identity(cls, dtype=None) -> MagneticErrors:
        """No error at all: ``D = I``, ``b = 0``."""
        eye, zeros = jnp.eye(3, dtype=dtype), jnp.zeros(3, dtype=dtype)
        return cls(zeros, jnp.ones(3, dtype=dtype), eye, eye, zeros)

    @property
    def D(self) -> Float[Array, "3 3"]:
        """Combined distortion matrix ``D = K1 K2 K3`` (paper Eq. 7)."""
        # Written with leading "..." so that a vmapped batch of errors gives a batch of matrices.
        return self.scale_factors[..., :, None] * (self.non_orthogonality @ self.soft_iron)

    @property
    def b(self) -> Float[Array, "3"]:
        """Combined offset ``b = K1 K2 b2 + b1`` in µT (paper Eq. 8)."""
        rotated = jnp.einsum("...ij,...j->...i", self.non_orthogonality, self.hard_iron_uT)
        return self.scale_factors * rotated + self.sensor_bias_uT

    def distort(self, field_uT: Float[ArrayLike, "... 3"]) -> Float[Array, "... 3"]:
        """``B̂ = K1 K2 (K3 B + b2) + b1`` (paper Eq. 6 without noise), shape ``(..., 3)``, µT."""
        return distort(field_uT, self.D, self.b)


class ErrorRanges(eqx.Module):
    """Ranges of `sample_errors`, chosen from what real consumer magnetometers show.

    Reference points: the FXOS8700 recording vendored in ``data/`` needs (Magneto) a correction with
    diagonal 0.99–1.05, off-diagonal coupling up to 0.022 and an offset of 56 µT; the Nexus 5 of the
    Tyrex data set carries a hard-iron offset of about (58, −74, 412) µT (|b| ≈ 420 µT) that moves by
    ~20 µT between days. The defaults below cover both: scale and soft-iron terms of a few percent and
    hard-iron magnitudes from a few µT (a bare breakout board) to several hundred µT (a phone).

    Attributes:
        scale_factor: half-width of the uniform range of each ``k`` around 1.
        non_orthogonality_rad: half-width of the uniform range of each angle of ``K2``, rad (1°).
        soft_iron_diagonal: half-width of the uniform range of ``K3``'s diagonal around 1.
        soft_iron_coupling: half-width of the uniform range of each off-diagonal entry of ``K3``.
        hard_iron_min_uT, hard_iron_max_uT: ``|b2|`` is log-uniform between these (µT); the direction
            is uniform on the sphere.
        sensor_bias_uT: half-width of the uniform range of each component of ``b1``, µT.
    """

    scale_factor: float = 0.05
    non_orthogonality_rad: float = 0.0175
    soft_iron_diagonal: float = 0.05
    soft_iron_coupling: float = 0.03
    hard_iron_min_uT: float = 2.0
    hard_iron_max_uT: float = 500.0
    sensor_bias_uT: float = 2.0


def sample_errors(*, key: Array, ranges: ErrorRanges | None = None, dtype=None) -> MagneticErrors:
    """Draw a random, realistic set of magnetometer errors.

    Every term is drawn independently and uniformly within `ErrorRanges` (defaults documented there);
    the hard-iron magnitude is log-uniform so that small and large offsets are both represented.
    ``jax.vmap`` over keys gives a batch.

    Args:
        key: PRNG key.
        ranges: the ranges; default `ErrorRanges()`.
        dtype: float dtype of the result (default: JAX's default float).

    Returns:
        A `MagneticErrors`.
    """
    ranges = ErrorRanges() if ranges is None else ranges
    dtype = jnp.zeros(()).dtype if dtype is None else dtype
    k_scale, k_orth, k_diag, k_coup, k_dir, k_mag, k_bias = jr.split(key, 7)

    def symmetric_uniform(k, shape, half_width):
        return jr.uniform(k, shape, dtype, minval=-1.0, maxval=1.0) * half_width

    scale_factors = 1.0 + symmetric_uniform(k_scale, (3,), ranges.scale_factor)
    K2 = non_orthogonality_matrix(symmetric_uniform(k_orth, (3,), ranges.non_orthogonality_rad))
    off_diagonal = symmetric_uniform(k_coup, (3, 3), ranges.soft_iron_coupling) * (
        1.0 - jnp.eye(3, dtype=dtype)
    )
    K3 = jnp.diag(1.0 + symmetric_uniform(k_diag, (3,), ranges.soft_iron_diagonal)) + off_diagonal
    direction = jr.normal(k_dir, (3,), dtype)
    direction = direction / jnp.linalg.norm(direction)
    log_min, log_max = jnp.log(ranges.hard_iron_min_uT), jnp.log(ranges.hard_iron_max_uT)
    magnitude = jnp.exp(jr.uniform(k_mag, (), dtype, minval=log_min, maxval=log_max))
    hard_iron = magnitude * direction
    sensor_bias = symmetric_uniform(k_bias, (3,), ranges.sensor_bias_uT)
    return MagneticErrors(sensor_bias, scale_factors, K2, K3, hard_iron)
