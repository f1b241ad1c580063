"""Heading fusion of gyro and magnetometer per step (paper Eq. 33), with wrap-aware angle differences."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float

from pdrjax.geometry import angle_diff, wrap_angle

__all__ = ["fuse_heading"]


def fuse_heading(
    gyro_heading: Float[Array, " S"],
    mag_heading: Float[Array, " S"],
    mask: Bool[Array, " S"],
    initial_heading: Float[ArrayLike, ""],
    initial_gyro_heading: Float[ArrayLike, ""],
    initial_mag_heading: Float[ArrayLike, ""],
    *,
    alpha: Float[ArrayLike, ""],
    beta: Float[ArrayLike, ""],
    lam: Float[ArrayLike, ""],
) -> tuple[Float[Array, " S"], Bool[Array, " S"]]:
    """Fuse per-step gyro and magnetic headings as the paper's Eq. 33 writes it.

    With ``Δψ_g`` the gyro heading change since the previous step and ``ψ_g,k = ψ_{k−1} + Δψ_g``:

    - ``ψ_k = α ψ_g,k + β ψ_m,k`` if ``|ψ_m,k − ψ_m,k−1| ≤ |Δψ_g|`` and ``|ψ_m,k − ψ_{k−1}| < λ``;
    - ``ψ_k = ψ_{k−1} + Δψ_g`` otherwise. The paper leaves "first test passes, second fails" unstated;
      it falls back to the gyro here too (a magnetic heading far from the current one is not trusted).

    Differences are wrap-aware (`pdrjax.geometry.angle_diff`); the weighted sum is taken on the circle,
    ``ψ_g,k + β/(α+β)·(ψ_m,k − ψ_g,k)`` wrapped, which equals the written form when α + β = 1.
    The gate compares magnitudes (the written ``≤ Δψ_g`` fails for every left turn otherwise).

    Args:
        gyro_heading, mag_heading: ``(S,)`` headings at the steps, rad.
        mask: ``(S,)`` real steps.
        initial_heading: the fused heading at the start of the walk, rad.
        initial_gyro_heading, initial_mag_heading: the gyro and magnetic headings there, rad.
        alpha, beta: the weights α, β; lam: the threshold λ, rad.

    Returns:
        ``(heading (S,), fused (S,))``: the heading after each step and whether Eq. 33's first case
        applied.
    """
    dtype = gyro_heading.dtype
    # The first step's changes are measured from the start of the walk.
    start_gyro = jnp.reshape(jnp.asarray(initial_gyro_heading, dtype), (1,))
    start_mag = jnp.reshape(jnp.asarray(initial_mag_heading, dtype), (1,))
    previous_gyro = jnp.concatenate([start_gyro, gyro_heading[:-1]])
    previous_mag = jnp.concatenate([start_mag, mag_heading[:-1]])
    delta_gyro = angle_diff(gyro_heading, previous_gyro)
    delta_mag = angle_diff(mag_heading, previous_mag)
    weight = jnp.asarray(beta, dtype) / (jnp.asarray(alpha, dtype) + jnp.asarray(beta, dtype))

    def step(heading, inputs):
        d_gyro, d_mag, psi_m, valid = inputs
        predicted = heading + d_gyro
        consistent = (jnp.abs(d_mag) <= jnp.abs(d_gyro)) & (jnp.abs(angle_diff(psi_m, heading)) < lam)
        fused = wrap_angle(predicted + weight * angle_diff(psi_m, predicted))
        new = jnp.where(consistent, fused, wrap_angle(predicted))
        new = jnp.where(valid, new, heading)
        return new, (new, consistent & valid)

    _, (heading, fused) = jax.lax.scan(
        step, jnp.asarray(initial_heading, dtype), (delta_gyro, delta_mag, mag_heading, mask)
    )
    return heading, fused
