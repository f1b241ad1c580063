"""Hard-iron-only magnetometer calibration: a least-squares sphere through the readings.

Readings of a sensor turned through many orientations in a constant field ``F`` lie on a sphere of radius
``F`` around the hard-iron offset ``c`` when there is no soft iron or scale error: ``|m − c|² = r²``.
Expanded, ``|m|² = 2 mᵀ c + (r² − |c|²)`` is linear in ``(c, r² − |c|²)``, so one linear least-squares
solve fits it (the "algebraic" sphere fit, Kåsa's method). The samples are centred on their mean first, so
the normal equations stay well conditioned for offsets of hundreds of µT (as on phones) in float32 too.

Compared with `pdrjax.magnetics.fit_ellipsoid`, the sphere has 4 parameters instead of 9, needs no
iterations, and corrects the offset only (``B' = B̂ − c``, no matrix).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from pdrjax._platform import is_traced

__all__ = ["SphereFit", "fit_sphere"]

MIN_SAMPLES = 4
"""A sphere has 4 parameters (centre and radius)."""


class SphereFit(eqx.Module):
    """Result of `fit_sphere`: the hard-iron correction ``B' = B̂ − center_uT``.

    Under ``jax.vmap`` every field gains a leading batch axis. Check `ok` before use: it is False when
    there were fewer than 4 valid samples, a valid sample was not finite, or the samples do not determine
    a sphere (all on one plane, e.g. a sensor turned about one axis only); the fields are NaN then.

    Attributes:
        center_uT: ``(3,)`` sphere centre (hard-iron offset plus sensor bias), µT.
        radius_uT: ``()`` sphere radius (the field strength seen by the sensor), µT.
        rms_uT: ``()`` RMS of ``|B̂ − c| − r`` over the valid samples, µT.
        num_samples: ``()`` number of valid samples used.
        ok: ``()`` bool, True when the fit is determined.
    """

    center_uT: Float[Array, "3"]
    radius_uT: Float[Array, ""]
    rms_uT: Float[Array, ""]
    num_samples: Int[Array, ""]
    ok: Bool[Array, ""]

    def correct(self, samples: Float[ArrayLike, "... 3"]) -> Float[Array, "... 3"]:
        """Remove the offset: ``B' = B̂ − center_uT``.

        Args:
            samples: raw readings ``B̂``, ``(..., 3)``, µT.

        Returns:
            Corrected field, same shape, µT.
        """
        samples = jnp.asarray(samples)
        return samples - jnp.reshape(self.center_uT, (1,) * (samples.ndim - 1) + (3,))


@jax.jit
def fit_sphere_core(samples: Array, mask: Array) -> SphereFit:
    """`fit_sphere` without its checks (for other fits that start from or lean on a sphere)."""
    dtype = samples.dtype
    finite = jnp.all(jnp.isfinite(samples), axis=-1)
    any_nonfinite = jnp.any(mask & ~finite)
    valid = mask & finite
    weights = valid.astype(dtype)
    num_samples = jnp.sum(valid.astype(jnp.int32))
    count = jnp.maximum(jnp.sum(weights), 1.0)
    clean = jnp.where(valid[:, None], samples, 0.0)
    mean = jnp.sum(clean, axis=0) / count
    u = jnp.where(valid[:, None], clean - mean[None, :], 0.0)
    # |u|² = 2 uᵀ c' + k with c' = c − mean and k = r² − |c'|²: linear in (c', k).
    design = jnp.concatenate([2.0 * u, jnp.ones_like(u[:, :1])], axis=1) * weights[:, None]
    target = jnp.sum(u * u, axis=1) * weights
    normal = design.T @ design
    eigenvalues = jnp.linalg.eigvalsh(normal)
    # Coplanar samples leave the normal matrix singular (a circle lies on many spheres).
    determined = eigenvalues[0] > 1e3 * jnp.finfo(dtype).eps * eigenvalues[-1]
    safe = jnp.where(determined, normal, jnp.eye(4, dtype=dtype))
    theta = jnp.linalg.solve(safe, design.T @ target)
    offset, k = theta[:3], theta[3]
    radius2 = k + offset @ offset
    ok = determined & (num_samples >= MIN_SAMPLES) & ~any_nonfinite & (radius2 > 0)
    radius = jnp.sqrt(jnp.where(radius2 > 0, radius2, 1.0))
    residual = jnp.linalg.norm(u - offset[None, :], axis=1) - radius
    rms = jnp.sqrt(jnp.sum(weights * residual**2) / count)

    def unless_bad(x):
        return jnp.where(ok, x, jnp.full_like(x, jnp.nan))

    return SphereFit(
        center_uT=unless_bad(mean + offset),
        radius_uT=unless_bad(radius),
        rms_uT=unless_bad(rms),
        num_samples=num_samples,
        ok=ok,
    )


def fit_sphere(samples: Float[ArrayLike, "N 3"], mask: Bool[ArrayLike, " N"] | None = None) -> SphereFit:
    """Fit the sphere ``|m − c| = r`` to magnetometer readings by linear least squares (hard iron only).

    Jit-compiled and vmap-able; under a trace nothing is raised and ``ok`` reports a failed fit.

    Args:
        samples: raw readings ``(N, 3)``, µT, taken in many orientations.
        mask: ``(N,)`` bool, True for the samples to use (default: all).

    Returns:
        A `SphereFit`; ``fit.correct(samples)`` subtracts the centre.

    Raises:
        ValueError: samples not ``(N, 3)`` or a mask not ``(N,)`` (always); on concrete input also fewer
            than 4 valid samples, non-finite valid samples, or samples that do not determine a sphere.
    """
    samples = jnp.asarray(samples)
    if samples.ndim != 2 or samples.shape[-1] != 3:
        raise ValueError(
            f"fit_sphere: samples must have shape (N, 3) (one reading per row, µT), got {samples.shape}; "
            "for a batch of sessions use jax.vmap(fit_sphere)"
        )
    if not jnp.issubdtype(samples.dtype, jnp.floating):
        samples = samples.astype(jnp.zeros(()).dtype)
    mask = jnp.ones(samples.shape[0], bool) if mask is None else jnp.asarray(mask)
    if mask.shape != (samples.shape[0],):
        raise ValueError(
            f"fit_sphere: mask must have shape ({samples.shape[0]},) like samples' rows, got {mask.shape}"
        )
    mask = mask.astype(bool)
    concrete = not is_traced(samples, mask)
    if concrete:
        values, keep = np.asarray(samples), np.asarray(mask)
        num_valid = int(keep.sum())
        if num_valid < MIN_SAMPLES:
            raise ValueError(
                f"fit_sphere: {num_valid} valid sample(s), at least {MIN_SAMPLES} are needed (a sphere has "
                f"{MIN_SAMPLES} parameters)"
            )
        bad_rows = np.flatnonzero(keep & ~np.all(np.isfinite(values), axis=-1))
        if bad_rows.size:
            raise ValueError(
                f"fit_sphere: {bad_rows.size} valid sample(s) contain NaN or inf (first at row {bad_rows[0]}); "
                "exclude them with mask=jnp.all(jnp.isfinite(samples), axis=-1)"
            )
    fit = fit_sphere_core(samples, mask)
    if concrete and not bool(fit.ok):
        raise ValueError(
            "fit_sphere: the samples do not determine a sphere (they lie on one plane, e.g. the sensor "
            "turned about one axis only); record the sensor in more orientations"
        )
    return fit
