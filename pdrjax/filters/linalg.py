"""Covariance square roots that never turn a bad matrix into a silent NaN."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

__all__ = [
    "PACKED_COLS",
    "PACKED_ROWS",
    "pack_symmetric3",
    "safe_cholesky",
    "symmetrize",
    "unpack_symmetric3",
]


# Order of the 6 free entries of a symmetric 3x3 matrix (xx, yy, zz, xy, xz, yz), used for packed
# covariances and for the ellipsoid's shape parameters.
PACKED_ROWS = (0, 1, 2, 0, 0, 1)
PACKED_COLS = (0, 1, 2, 1, 2, 2)


def unpack_symmetric3(packed: Float[Array, "... 6"]) -> Float[Array, "... 3 3"]:
    """``(..., 6)`` entries (xx, yy, zz, xy, xz, yz) -> symmetric ``(..., 3, 3)``.

    Built by stacking (no scatter), which stays cheap under vmap and jacfwd.
    """
    xx, yy, zz, xy, xz, yz = jnp.unstack(packed, axis=-1)
    return jnp.stack(
        [jnp.stack([xx, xy, xz], -1), jnp.stack([xy, yy, yz], -1), jnp.stack([xz, yz, zz], -1)], -2
    )


def pack_symmetric3(matrix: Float[Array, "... 3 3"]) -> Float[Array, "... 6"]:
    """Symmetric ``(..., 3, 3)`` -> its ``(..., 6)`` free entries (inverse of `unpack_symmetric3`)."""
    return matrix[..., PACKED_ROWS, PACKED_COLS]


def symmetrize(matrix: Float[Array, "... n n"]) -> Float[Array, "... n n"]:
    """``(P + Pᵀ) / 2``: removes the asymmetry that round-off adds to covariance updates."""
    return 0.5 * (matrix + jnp.swapaxes(matrix, -1, -2))


def safe_cholesky(
    cov: Float[Array, "n n"], *, relative_floor: float | None = None
) -> tuple[Float[Array, "n n"], Bool[Array, ""]]:
    """Lower Cholesky factor of a covariance, repaired when it is not positive definite.

    The matrix is symmetrised; if its smallest eigenvalue is below ``relative_floor`` times its largest
    (default ``n·ε`` of the dtype, where a plain Cholesky starts to fail), the eigenvalues are clipped to
    that floor before factorising. The repair is straight-through for gradients (its derivative is taken
    as the identity), so a fallback step never produces NaN gradients; it is reported by the flag.

    Args:
        cov: ``(n, n)`` covariance.
        relative_floor: eigenvalue floor relative to the largest eigenvalue.

    Returns:
        ``(L, repaired)``: ``L`` lower triangular with ``L Lᵀ`` = the (repaired) covariance, and a bool
        that is True when the repair was needed. A non-finite covariance stays non-finite (and flagged).
    """
    n = cov.shape[-1]
    cov = symmetrize(cov)
    floor_fraction = n * jnp.finfo(cov.dtype).eps if relative_floor is None else relative_floor
    # The decision and the repair need no gradient; stop_gradient also keeps eigh's derivative (singular
    # for repeated eigenvalues, e.g. an isotropic covariance) out of the backward pass.
    frozen = jax.lax.stop_gradient(cov)
    eigenvalues, eigenvectors = jnp.linalg.eigh(frozen)
    scale = jnp.maximum(jnp.max(jnp.abs(eigenvalues)), jnp.finfo(cov.dtype).tiny)
    floor = floor_fraction * scale
    repaired = ~(eigenvalues[0] > floor) | ~jnp.all(jnp.isfinite(frozen))
    clipped = (eigenvectors * jnp.maximum(eigenvalues, floor)[None, :]) @ eigenvectors.T
    # (cov - frozen) is zero but carries the gradient straight through the repair.
    usable = jnp.where(repaired, symmetrize(clipped) + (cov - frozen), cov)
    return jnp.linalg.cholesky(usable), repaired
