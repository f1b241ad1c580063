"""Sigma-point schemes of the unscented transform.

Every scheme places points ``χ_i = x̄ + L ξ_i`` around the mean, with ``L`` a square root of the
covariance (``P = L Lᵀ``) and fixed unit offsets ``ξ_i``, and gives mean weights ``Wᵐ`` and covariance
weights ``Wᶜ``:

- `JulierSigmaPoints` — the paper's scheme (Eq. 13; Julier & Uhlmann 1997): ``2n + 1`` points,
  ``ξ = 0, ±√(n + κ) e_i``, ``Wᵐ₀ = Wᶜ₀ = κ / (n + κ)``, ``Wᵢ = 1 / (2 (n + κ))``.
- `MerweSigmaPoints` — the scaled scheme (van der Merwe 2004): ``λ = α² (n + κ) − n``,
  ``ξ = 0, ±√(n + λ) e_i``, ``Wᵐ₀ = λ / (n + λ)``, ``Wᶜ₀ = Wᵐ₀ + 1 − α² + β``, ``Wᵢ = 1 / (2 (n + λ))``.
  With α = 1, β = 0 it is Julier's scheme.
- `CubatureSigmaPoints` — the third-degree spherical-radial cubature rule (Arasaratnam & Haykin 2009):
  ``2n`` points ``ξ = ±√n e_i`` with equal weights ``1 / (2n)``.

Parameters (κ, α, β) may be traced arrays; the number of points depends only on the state dimension.
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

__all__ = [
    "DEFAULT_SCHEME",
    "CubatureSigmaPoints",
    "JulierSigmaPoints",
    "MerweSigmaPoints",
    "SigmaPointScheme",
    "sigma_points",
]


def _symmetric_offsets(n: int, spread: Array, dtype) -> Array:
    """``(2n + 1, n)`` unit offsets ``0, +spread e_i, −spread e_i``."""
    eye = jnp.eye(n, dtype=dtype)
    return jnp.concatenate([jnp.zeros((1, n), dtype), spread * eye, -spread * eye])


def _symmetric_weights(n: int, lam: Array, extra_centre_covariance: Array, dtype) -> tuple[Array, Array]:
    """Weights of the 2n+1 symmetric set with ``n + λ`` spread (shared by Julier and Merwe)."""
    w_centre = lam / (n + lam)
    w_rest = jnp.full((2 * n,), 1.0, dtype) / (2.0 * (n + lam))
    wm = jnp.concatenate([jnp.reshape(w_centre, (1,)).astype(dtype), w_rest])
    wc = jnp.concatenate([jnp.reshape(w_centre + extra_centre_covariance, (1,)).astype(dtype), w_rest])
    return wm, wc


class SigmaPointScheme(eqx.Module):
    """A sigma-point scheme: unit offsets ``ξ`` and weights ``Wᵐ, Wᶜ`` for an n-dimensional state."""

    @abc.abstractmethod
    def offsets(self, n: int, dtype) -> Float[Array, "N n"]:
        """Unit offsets ``ξ_i`` (rows), so that ``χ_i = x̄ + L ξ_i``."""

    @abc.abstractmethod
    def weights(self, n: int, dtype) -> tuple[Float[Array, " N"], Float[Array, " N"]]:
        """Mean and covariance weights ``(Wᵐ, Wᶜ)``."""


class JulierSigmaPoints(SigmaPointScheme):
    """The paper's ``(n + κ)`` scheme (Eq. 13). κ = 3 − n is Julier's choice for Gaussians."""

    kappa: Float[ArrayLike, ""] = 0.0

    def offsets(self, n, dtype):
        return _symmetric_offsets(n, jnp.sqrt(jnp.asarray(n + self.kappa, dtype)), dtype)

    def weights(self, n, dtype):
        kappa = jnp.asarray(self.kappa, dtype)
        return _symmetric_weights(n, kappa, jnp.zeros((), dtype), dtype)


class MerweSigmaPoints(SigmaPointScheme):
    """Van der Merwe's scaled scheme with parameters α (spread), β (prior knowledge; 2 for Gaussians), κ."""

    alpha: Float[ArrayLike, ""] = 1.0
    beta: Float[ArrayLike, ""] = 2.0
    kappa: Float[ArrayLike, ""] = 0.0

    def _lambda(self, n, dtype):
        return jnp.asarray(self.alpha, dtype) ** 2 * (n + jnp.asarray(self.kappa, dtype)) - n

    def offsets(self, n, dtype):
        return _symmetric_offsets(n, jnp.sqrt(n + self._lambda(n, dtype)), dtype)

    def weights(self, n, dtype):
        alpha, beta = jnp.asarray(self.alpha, dtype), jnp.asarray(self.beta, dtype)
        return _symmetric_weights(n, self._lambda(n, dtype), 1.0 - alpha**2 + beta, dtype)


class CubatureSigmaPoints(SigmaPointScheme):
    """The spherical-radial cubature rule: ``2n`` equally weighted points at ``±√n``."""

    def offsets(self, n, dtype):
        return _symmetric_offsets(n, jnp.sqrt(jnp.asarray(n, dtype)), dtype)[1:]

    def weights(self, n, dtype):
        w = jnp.full((2 * n,), 1.0 / (2 * n), dtype)
        return w, w


DEFAULT_SCHEME = JulierSigmaPoints(kappa=0.0)
"""The paper's scheme with Julier's κ = 3 − n for the 3-state bias filter (the centre point has weight 0)."""


def sigma_points(
    scheme: SigmaPointScheme, mean: Float[Array, " n"], sqrt_cov: Float[Array, "n n"]
) -> Float[Array, "N n"]:
    """The sigma points ``χ_i = x̄ + L ξ_i`` as rows, ``(N, n)``."""
    n = mean.shape[-1]
    return mean[None, :] + scheme.offsets(n, mean.dtype) @ sqrt_cov.T
