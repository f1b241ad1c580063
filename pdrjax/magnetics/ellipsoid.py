"""Initial magnetometer calibration by ellipsoid fitting (paper §1, Eq. 10).

In a fixed place the true field has a constant magnitude ``F``, so error-free readings lie on a sphere and
readings distorted by ``B̂ = D B + b`` (Eq. 9) lie on the ellipsoid ``|A (B̂ − b)| = F`` with ``A = D⁻¹``.

Gauge. Samples of the magnitude alone cannot tell ``D`` from ``D Qᵀ`` for a rotation ``Q`` (a rotated
sphere is the same sphere), nor ``A`` from ``s A`` with ``F`` scaled by ``s``. pdrjax fixes both:

- ``A`` is **symmetric positive definite** (the polar factor of ``D⁻¹``: ``A = (D Dᵀ)^(-1/2)``), so a
  correction never adds a rotation;
- with ``reference_field=F`` given, ``|A (B̂ − b)| = F``; without it, ``det A = 1`` (the correction keeps
  the sensor's mean gain) and the fitted ``field`` is the magnitude of the corrected samples.

Method. The samples are centred and scaled to unit RMS radius (so that the solver sees parameters of order
one in float32 as in float64); a closed-form algebraic quadric fit (linear least squares of
``xᵀ M x + 2 vᵀ x = 1``) gives the start, falling back to the unit sphere when that quadric is not an
ellipsoid; optimistix's Levenberg–Marquardt then minimises the radial residual in corrected space,
``r_i = |S (u_i − c)| − 1`` (the distance of the corrected sample from the sphere, a first-order
approximation of the orthogonal distance to the ellipsoid). Standard errors come from the Gauss–Newton
curvature ``σ̂² (JᵀJ)⁻¹`` with ``σ̂² = Σ r² / (n − 9)``, propagated to the gauge above.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from pdrjax._platform import is_traced, stack_last
from pdrjax.filters.linalg import pack_symmetric3, unpack_symmetric3
from pdrjax.magnetics.sphere import fit_sphere_core
from pdrjax.params import number, require

__all__ = ["EllipsoidFit", "FitResult", "SpherePrior", "fit_ellipsoid"]

NUM_PARAMETERS = 9
"""An ellipsoid has 9 parameters: the centre (3) and a symmetric shape matrix (6)."""

_COVERAGE_CELLS = 96


class FitResult(eqx.Enumeration):
    """Outcome of `fit_ellipsoid`, one per fit (an array under ``jax.vmap``)."""

    successful = "the fit converged"
    nonfinite_input = (
        "the valid samples contain NaN or inf; exclude them with mask=jnp.all(jnp.isfinite(samples), axis=-1)"
    )
    too_few_samples = (
        f"fewer than {NUM_PARAMETERS} valid samples: an ellipsoid has {NUM_PARAMETERS} parameters; "
        "record the sensor in more orientations"
    )
    invalid_reference_field = "reference_field must be a finite, positive field strength in µT"
    degenerate_geometry = (
        "the samples are collinear or nearly planar (what a magnetometer sees while only turning about one "
        "axis, e.g. walking), so the ellipsoid is not determined; rotate the sensor through more orientations "
        "(or lower min_thickness if a thin but real spread is intended)"
    )
    not_converged = (
        "Levenberg-Marquardt did not converge within max_steps; raise max_steps or look for outliers"
    )
    ill_conditioned = (
        "the Gauss-Newton curvature is singular to working precision: these samples do not determine "
        "all nine parameters"
    )


_FIT_RESULT_NAMES = list(FitResult._name_to_item)


class SpherePrior(eqx.Module):
    """A Gaussian prior toward a scaled sphere of plausible size: `fit_ellipsoid` then returns the MAP fit.

    A calibration waved by hand covers the sphere of directions only partly and sees a field that changes
    near the body. A free ellipsoid can then buy a slightly smaller misfit with a shape and size far from
    any real sensor (fields of hundreds of µT on phone recordings). The prior adds seven residual rows to
    the least-squares problem: the relative deviation of the shape from a sphere, ``(S / s̄ − I)`` with
    ``s̄ = tr(S) / 3`` (six entries, off-diagonals × √2), over ``shape_std``, and the error of the log of
    the ellipsoid's geometric-mean radius ``R`` (raw units, µT) against the log of the prior field, over
    ``field_log_std``. Both are multiplied by the samples' relative radial noise (estimated from a sphere
    fit of the same samples, an upper bound), so that they weigh against the samples as a prior with these
    standard deviations does. Where the samples determine the ellipsoid (good coverage, thousands of
    samples) the prior moves it by a small fraction of its standard errors; where they do not, it holds
    the shape near a sphere and the size near the field instead of letting them run away.

    Attributes:
        shape_std: prior standard deviation of each entry of ``S / s̄ − I`` (soft iron and scale-factor
            differences relative to the mean gain; phones are within a few per cent), dimensionless.
        field_log_std: prior standard deviation of ``log R`` (0.25: about ±25 %).
        field_uT: prior field strength, µT; NaN (default) takes ``reference_field`` when given, else the
            radius of the sphere fit of the same samples (`pdrjax.magnetics.fit_sphere`).
    """

    shape_std: Float[Array, ""] = number(0.1)
    field_log_std: Float[Array, ""] = number(0.25)
    field_uT: Float[Array, ""] = number(float("nan"))

    def __check_init__(self):
        require(self, "shape_std", lambda v: np.isfinite(v) & (v > 0), "finite and positive")
        require(self, "field_log_std", lambda v: np.isfinite(v) & (v > 0), "finite and positive")
        require(self, "field_uT", lambda v: np.isnan(v) | (np.isfinite(v) & (v > 0)), "NaN or a positive µT")


class EllipsoidFit(eqx.Module):
    """Result of `fit_ellipsoid`: the calibration ``B' = A (B̂ − b)`` (paper Eq. 10) and its quality.

    Under ``jax.vmap`` every field gains a leading batch axis. When ``result`` reports bad input
    (``nonfinite_input``, ``too_few_samples``, ``invalid_reference_field``, ``degenerate_geometry``) the
    solution and uncertainty fields are NaN; for ``not_converged`` and ``ill_conditioned`` they hold the
    last iterate, for inspection. Check `ok` before use.

    Attributes:
        A: correction matrix, ``(3, 3)``, symmetric positive definite (``= D⁻¹`` in the gauge of the module
            docstring), dimensionless.
        b: offset (hard iron plus sensor bias), ``(3,)``, µT.
        field: field strength of the corrected samples, ``()``, µT (the given ``reference_field`` if any).
        rms_uT: RMS of ``|A (B̂ − b)| − field`` over the valid samples, ``()``, µT.
        b_std: standard errors of ``b``, ``(3,)``, µT.
        A_std: standard errors of the entries of ``A``, ``(3, 3)``, symmetric.
        field_std: standard error of ``field``, ``()``, µT (0 with a reference field).
        covariance: covariance of ``(b_x, b_y, b_z, A_xx, A_yy, A_zz, A_xy, A_xz, A_yz, field)``,
            ``(10, 10)``; rank 9 by construction (the gauge ties ``field`` to ``A``).
        num_samples: number of valid samples used, ``()`` int.
        eigenvalue_ratio: largest over smallest eigenvalue of ``A`` (1 = no soft iron or scale error).
        thickness: smallest over largest principal standard deviation of the raw samples (0 = planar).
        coverage: fraction of 96 nearly equal-area sphere cells (an equiangular cubed sphere) holding at
            least one corrected sample direction.
        num_steps: Levenberg–Marquardt iterations taken.
        result: a `FitResult`.
    """

    # solution
    A: Float[Array, "3 3"]
    b: Float[Array, "3"]
    field: Float[Array, ""]
    # uncertainty
    rms_uT: Float[Array, ""]
    b_std: Float[Array, "3"]
    A_std: Float[Array, "3 3"]
    field_std: Float[Array, ""]
    covariance: Float[Array, "10 10"]
    # diagnostics
    num_samples: Int[Array, ""]
    eigenvalue_ratio: Float[Array, ""]
    thickness: Float[Array, ""]
    coverage: Float[Array, ""]
    num_steps: Int[Array, ""]
    result: FitResult

    @property
    def ok(self) -> Bool[Array, ""]:
        """True where the fit succeeded."""
        return self.result == FitResult.successful

    @property
    def result_name(self) -> str:
        """The `FitResult` member's name (``"successful"``, ``"not_converged"``, …) of a single fit."""
        return _FIT_RESULT_NAMES[int(np.asarray(self.result._value))]

    def correct(self, samples: Float[ArrayLike, "... 3"]) -> Float[Array, "... 3"]:
        """Apply the calibration ``B' = A (B̂ − b)`` (paper Eq. 10).

        Args:
            samples: raw readings ``B̂``, ``(..., 3)``, µT.

        Returns:
            Corrected field, same shape, µT.
        """
        samples = jnp.asarray(samples)
        leading = (None,) * (samples.ndim - 1)
        return jnp.einsum("ij,...j->...i", self.A, samples - self.b[leading])


# --------------------------------------------------------------------------------------------------------
# pieces of the fit


def _safe_sqrt(squared: Array) -> Array:
    """``sqrt`` of a squared norm with a finite gradient at zero (the "double where")."""
    nonzero = squared > 0
    return jnp.where(nonzero, jnp.sqrt(jnp.where(nonzero, squared, 1.0)), 0.0)


def _safe_norm(x: Array) -> Array:
    """Euclidean norm over the last axis with a finite gradient at zero."""
    return _safe_sqrt(jnp.sum(x * x, axis=-1))


def _symmetric_times(entries, vector):
    """``S v`` for S given by its entries (xx, yy, zz, xy, xz, yz) and v by three component arrays:
    written out on components, so that XLA fuses it into the surrounding elementwise loop (a 3x3
    product as a broadcast and a reduction over the small axis costs separate passes on CPU)."""
    xx, yy, zz, xy, xz, yz = (entries[i] for i in range(6))
    v0, v1, v2 = vector
    return (xx * v0 + xy * v1 + xz * v2, xy * v0 + yy * v1 + yz * v2, xz * v0 + yz * v1 + zz * v2)


def _radial_parts(params: Array, u: Array):
    """Components of ``d = u − c`` and ``z = S d``, ``|z|`` and a division-safe ``|z|``, ``(T,)`` each."""
    d = tuple(u[:, i] - params[i] for i in range(3))
    z = _symmetric_times(params[3:], d)
    norm = _safe_sqrt(z[0] * z[0] + z[1] * z[1] + z[2] * z[2])
    return d, z, norm, jnp.where(norm > 0, norm, 1.0)


def _radial_columns(params: Array, u: Array, weights: Array):
    """The nine columns ``(T,)`` of the weighted radial residual's analytic Jacobian with respect to
    (c, S entries), and ``|z|``.

    With ``z = S d``, ``d = u − c`` and S symmetric: ``∂|z|/∂c = −S z / |z|``,
    ``∂|z|/∂S_jj = z_j d_j / |z|`` and ``∂|z|/∂S_jk = (z_j d_k + z_k d_j) / |z|`` for j ≠ k.
    """
    d, z, norm, safe = _radial_parts(params, u)
    scale = jnp.where(norm > 0, weights / safe, 0.0)
    sz = _symmetric_times(params[3:], z)
    columns = [-sz[i] * scale for i in range(3)]
    columns += [z[i] * d[i] * scale for i in range(3)]
    columns += [(z[j] * d[k] + z[k] * d[j]) * scale for j, k in ((0, 1), (0, 2), (1, 2))]
    return columns, norm


def _radial_jacobian(params: Array, u: Array, weights: Array) -> Array:
    """Analytic Jacobian ``(T, 9)`` of the weighted radial residual (`_radial_columns`)."""
    columns, _ = _radial_columns(params, u, weights)
    return stack_last(*columns)


@jax.custom_jvp
def _weighted_radial(params: Array, u: Array, weights: Array) -> Array:
    _, _, norm, _ = _radial_parts(params, u)
    return weights * (norm - 1.0)


@_weighted_radial.defjvp
def _weighted_radial_jvp(primals, tangents):
    # Through the analytic Jacobian's columns, so that the solver's 9 tangents per iteration cost one
    # elementwise pass instead of forward-mode through the norm; u̇ enters like −ċ.
    params, u, weights = primals
    params_dot, u_dot, weights_dot = tangents
    columns, norm = _radial_columns(params, u, weights)
    out_dot = sum(columns[i] * params_dot[i] for i in range(9))
    out_dot = out_dot - sum(columns[i] * u_dot[:, i] for i in range(3))
    residual = weights * (norm - 1.0)
    return residual, out_dot + weights_dot * (norm - 1.0)


def _radial_residuals(params: Array, args: tuple[Array, Array]) -> Array:
    """Weighted ``|S (u − c)| − 1`` for normalised samples ``u``; params = (c (3), S entries (6))."""
    u, weights = args
    return _weighted_radial(params, u, weights)


def _determinant(shape_entries: Array) -> Array:
    """det of the symmetric 3x3 matrix packed as (xx, yy, zz, xy, xz, yz), written out (elementwise
    under vmap, where a batched LU of 3x3 matrices is slow on CPU)."""
    a, b, c, d, e, f = (shape_entries[i] for i in range(6))
    return a * b * c + 2 * d * e * f - a * f * f - b * e * e - c * d * d


def _prior_rows(params: Array, log_scale: Array, log_field: Array, shape_weight: Array, size_weight: Array):
    """The seven residual rows of a `SpherePrior` (see its docstring), already weighted."""
    entries = params[3:]
    trace = entries[0] + entries[1] + entries[2]
    mean_gain = jnp.where(jnp.abs(trace) > 0, trace / 3.0, 1.0)
    deviation = entries / mean_gain - pack_symmetric3(jnp.eye(3, dtype=params.dtype))
    deviation = deviation * jnp.asarray(
        [1.0, 1.0, 1.0, math.sqrt(2.0), math.sqrt(2.0), math.sqrt(2.0)], params.dtype
    )
    tiny = jnp.finfo(params.dtype).tiny
    log_radius = log_scale - jnp.log(jnp.maximum(jnp.abs(_determinant(entries)), tiny)) / 3.0
    return jnp.concatenate([shape_weight * deviation, (size_weight * (log_radius - log_field))[None]])


def _map_residuals(params: Array, args: tuple[Array, Array, tuple[Array, ...]]) -> Array:
    """The radial residuals followed by the prior's rows."""
    u, weights, prior_args = args
    return jnp.concatenate([_weighted_radial(params, u, weights), _prior_rows(params, *prior_args)])


def _algebraic_start(u: Array, weights: Array) -> Array:
    """Closed-form quadric fit ``uᵀ M u + 2 vᵀ u = 1`` -> start parameters (centre, S) with ``S² ∝ M``.

    Falls back to the unit sphere at the origin (the normalised samples' RMS sphere) when the quadric is
    not an ellipsoid, so the result is always finite.
    """
    x, y, z = u[:, 0], u[:, 1], u[:, 2]
    design = stack_last(x * x, y * y, z * z, 2 * x * y, 2 * x * z, 2 * y * z, 2 * x, 2 * y, 2 * z)
    gram = (design * weights[:, None]).T @ design
    eps = jnp.finfo(u.dtype).eps
    # A relative jitter keeps degenerate (planar) sample sets finite; those are flagged elsewhere.
    ridge = eps * jnp.trace(gram) * jnp.eye(NUM_PARAMETERS, dtype=u.dtype)
    theta = jnp.linalg.solve(gram + ridge, design.T @ weights)
    quadric, linear = unpack_symmetric3(theta[:6]), theta[6:]
    centre = -jnp.linalg.solve(quadric + eps * jnp.eye(3, dtype=u.dtype), linear)
    level = 1.0 + centre @ quadric @ centre
    eigenvalues, eigenvectors = jnp.linalg.eigh(quadric / level)
    is_ellipsoid = (
        jnp.all(eigenvalues > 0) & jnp.all(jnp.isfinite(eigenvalues)) & jnp.all(jnp.isfinite(centre))
    )
    root = jnp.sqrt(jnp.where(is_ellipsoid, eigenvalues, 1.0))
    shape = (eigenvectors * root[None, :]) @ eigenvectors.T
    start = jnp.concatenate([centre, pack_symmetric3(shape)])
    sphere = jnp.concatenate([jnp.zeros(3, u.dtype), pack_symmetric3(jnp.eye(3, dtype=u.dtype))])
    return jnp.where(is_ellipsoid, start, sphere)


def _positive_definite_gauge(params: Array) -> Array:
    """Replace S by the SPD ``(S²)^½``: the residual depends on ``S²`` only, so nothing else changes."""
    eigenvalues, eigenvectors = jnp.linalg.eigh(unpack_symmetric3(params[3:]))
    spd = (eigenvectors * jnp.abs(eigenvalues)[None, :]) @ eigenvectors.T
    return jnp.concatenate([params[:3], pack_symmetric3(spd)])


def _physical(params: Array, mean: Array, scale: Array, reference_field: Array, has_reference: bool) -> Array:
    """Normalised params -> (b (3), A entries (6), field) in µT, in the documented gauge.

    ``u = (m − mean) / scale`` and ``|S (u − c)| = 1`` give ``|(S / scale)(m − (mean + scale c))| = 1``.
    """
    b = mean + scale * params[:3]
    unit_A = unpack_symmetric3(params[3:]) / scale
    if has_reference:
        field = reference_field
    else:
        field = jnp.cbrt(_determinant(params[3:]) / scale**3) ** -1  # makes det(A) = 1
    return jnp.concatenate([b, pack_symmetric3(unit_A * field), field[None]])


def _coverage(directions: Array, valid: Array) -> Array:
    """Fraction of the 96 cells of an equiangular cubed sphere that hold at least one valid direction.

    A direction falls on the cube face of its largest component; the two other components, divided by
    it, map through ``(4/π) atan`` to face coordinates in [−1, 1], split 4 × 4 (cells of nearly equal
    area, within a factor 1.3): the splits at ±½ are ``atan(r) = ±π/8``, so the cell is found by
    comparing ``r`` with ``tan(π/8)``, without an arctangent. The cells seen are OR-ed into three 32-bit
    words and counted, which stays elementwise under vmap (a sort of the cells costs ten times more).
    """
    x, y, z = directions[:, 0], directions[:, 1], directions[:, 2]
    ax, ay, az = jnp.abs(x), jnp.abs(y), jnp.abs(z)
    is_x = (ax >= ay) & (ax >= az)  # ties go to the first axis, like argmax
    is_y = ~is_x & (ay >= az)
    axis = jnp.where(is_x, 0, jnp.where(is_y, 1, 2)).astype(jnp.int32)
    major = jnp.where(is_x, x, jnp.where(is_y, y, z))
    scale = jnp.abs(jnp.where(major == 0, 1.0, major))
    split = math.tan(math.pi / 8) * scale

    def quarter(other):
        return (
            (other >= -split).astype(jnp.int32)
            + (other >= 0).astype(jnp.int32)
            + (other >= split).astype(jnp.int32)
        )

    face = 2 * axis + (major < 0).astype(jnp.int32)
    cell = face * 16 + quarter(jnp.where(is_x, y, x)) * 4 + quarter(jnp.where(is_x | is_y, z, y))
    count = jnp.zeros((), jnp.int32)
    for word in range(_COVERAGE_CELLS // 32):
        offset = (cell - 32 * word).astype(jnp.uint32)
        inside = valid & (cell >= 32 * word) & (cell < 32 * (word + 1))
        bits = jnp.where(inside, jnp.left_shift(jnp.uint32(1), offset), jnp.uint32(0))
        seen = jax.lax.reduce(bits, jnp.uint32(0), jax.lax.bitwise_or, (0,))
        count = count + jax.lax.population_count(seen).astype(jnp.int32)
    return count.astype(directions.dtype) / _COVERAGE_CELLS


def _variance_inflation(residuals: Array, valid: Array) -> Array:
    """``(1 + ρ) / (1 − ρ)``, ρ the lag-one autocorrelation of the residuals in sample order (over pairs
    of valid neighbours), clipped to [0, 1): the factor by which AR(1)-correlated residuals overstate
    the information in their count. A field that drifts while the phone is waved (near the body, on a
    phone whose output is already filtered) makes ρ ≈ 0.99; white sensor noise makes it ≈ 0. At most the
    number of samples (never fewer than one effective sample)."""
    dtype = residuals.dtype
    weights = valid.astype(dtype)
    count = jnp.maximum(jnp.sum(weights), 1.0)
    centred = (residuals - jnp.sum(residuals * weights) / count) * weights
    pairs = weights[1:] * weights[:-1]
    covariance = jnp.sum(centred[1:] * centred[:-1] * pairs) / jnp.maximum(jnp.sum(pairs), 1.0)
    variance = jnp.sum(centred * centred) / count
    rho = jnp.clip(covariance / jnp.where(variance > 0, variance, 1.0), 0.0, 1.0 - 1.0 / count)
    return jnp.minimum((1.0 + rho) / (1.0 - rho), count)


def _prior_arguments(
    prior: SpherePrior,
    samples: Array,
    valid: Array,
    mean: Array,
    scale: Array,
    reference_field: Array,
    has_reference: bool,
    inflation: Array,
) -> tuple[tuple[Array, ...], Array, Array]:
    """The prior's row arguments (log scale, log field, row weights), the relative radial noise they
    are weighted for (a sphere fit's RMS residual over its radius, ≥ the ellipsoid's), and the start:
    that sphere, in normalised space. The rows are weighted for ``inflation`` (`_variance_inflation`):
    n samples whose residuals are correlated weigh as n / inflation independent ones."""
    dtype = samples.dtype
    sphere = fit_sphere_core(samples, valid)
    usable = sphere.ok & (sphere.rms_uT > 0)
    noise = jnp.where(usable, sphere.rms_uT / jnp.where(usable, sphere.radius_uT, 1.0), 0.05)
    noise = jnp.maximum(noise, jnp.sqrt(jnp.finfo(dtype).eps))
    # An explicit prior field wins; NaN falls back to the reference field, else to the sphere's radius.
    fallback = reference_field if has_reference else jnp.where(sphere.ok, sphere.radius_uT, scale)
    given = prior.field_uT.astype(dtype)
    field = jnp.where(jnp.isnan(given), fallback, given)
    field = jnp.where(jnp.isfinite(field) & (field > 0), field, scale)
    shape_weight = noise * jnp.sqrt(inflation) / prior.shape_std.astype(dtype)
    size_weight = noise * jnp.sqrt(inflation) / prior.field_log_std.astype(dtype)
    centre = jnp.where(sphere.ok, (sphere.center_uT - mean) / scale, jnp.zeros(3, dtype))
    radius = jnp.where(sphere.ok, sphere.radius_uT, scale) / scale
    start = jnp.concatenate([centre, pack_symmetric3(jnp.eye(3, dtype=dtype)) / radius])
    return (jnp.log(scale), jnp.log(field), shape_weight, size_weight), noise, start


class _LevenbergMarquardt(optx.LevenbergMarquardt):
    """optimistix's Levenberg–Marquardt that also stops when it is stalled at round-off: a step was just
    rejected and the next proposal moves the parameters by less than the tolerance.

    The Cauchy test that ends the plain solver is only checked on accepted steps. In float32, once the
    iterate is at the optimum to round-off, the loss over thousands of residuals cannot decrease any
    further, so every step is rejected and the damping grows until a step too small to change the loss
    is accepted: 5 to 11 idle iterations on some calibrations, and a vmapped batch runs as many as its
    slowest member. A proposal below the tolerance is what the Cauchy test would accept as converged.
    """

    def terminate(self, fn, y, args, options, state, tags):
        terminate, result = super().terminate(fn, y, args, options, state, tags)
        rejections = getattr(state, "num_steps_since_acceptance", None)
        proposal = getattr(state, "y_eval", None)
        if rejections is None or proposal is None:  # another optimistix's state: the plain test only
            return terminate, result
        step = self.norm(proposal - y)
        stalled = (rejections > 0) & (step < self.atol + self.rtol * self.norm(y))
        return terminate | stalled, result


def _fit_core(
    samples: Array,
    mask: Array,
    reference_field: Array,
    prior: SpherePrior | None,
    *,
    has_reference: bool,
    max_steps: int,
    rtol: float,
    atol: float,
    min_thickness: float,
) -> EllipsoidFit:
    dtype = samples.dtype
    eps = jnp.finfo(dtype).eps
    finite = jnp.all(jnp.isfinite(samples), axis=-1)
    any_nonfinite = jnp.any(mask & ~finite)
    valid = mask & finite
    weights = valid.astype(dtype)
    num_samples = jnp.sum(valid.astype(jnp.int32))
    count = jnp.maximum(jnp.sum(weights), 1.0)

    # Normalise: centre on the mean, unit RMS radius.
    clean = jnp.where(valid[:, None], samples, 0.0)
    mean = jnp.sum(clean, axis=0) / count
    centred = jnp.where(valid[:, None], clean - mean[None, :], 0.0)
    principal_variances = jnp.linalg.eigvalsh(centred.T @ centred / count)  # ascending
    total_variance = jnp.sum(principal_variances)
    scale = jnp.where(total_variance > 0, jnp.sqrt(jnp.where(total_variance > 0, total_variance, 1.0)), 1.0)
    largest = jnp.where(principal_variances[2] > 0, principal_variances[2], 1.0)
    thickness = jnp.sqrt(jnp.clip(principal_variances[0], 0.0) / largest)
    u = centred / scale

    # Refine the algebraic start by Levenberg-Marquardt on the radial residual (and the prior's rows).
    # The damped step solved by its normal equations (JᵀJ + λI, 9×9, Cholesky) rather than a QR of the
    # (T + 9)×9 augmented Jacobian: the residuals are centred and scaled, so squaring the condition
    # number costs nothing measurable, and the batched QR of tall operators was most of the fit's time.
    # Below float64 the loss cannot decrease at the optimum and the plain solver idles there (see
    # _LevenbergMarquardt); in float64 it has not been seen to, and the extra test costs compile time.
    solver_type = _LevenbergMarquardt if jnp.finfo(dtype).bits < 64 else optx.LevenbergMarquardt
    solver = solver_type(rtol=rtol, atol=atol, linear_solver=lx.Normal(lx.Cholesky()))
    start = _algebraic_start(u, weights)
    if prior is None:
        args = (u, weights)
        solution = optx.least_squares(
            _radial_residuals, solver, start, args, max_steps=max_steps, throw=False
        )
    else:
        inflation = _variance_inflation(_radial_residuals(start, (u, weights)), valid)
        prior_args, noise, start = _prior_arguments(
            prior, samples, valid, mean, scale, reference_field, has_reference, inflation
        )
        args = (u, weights, prior_args)
        solution = optx.least_squares(_map_residuals, solver, start, args, max_steps=max_steps, throw=False)
    params = _positive_definite_gauge(solution.value)

    # Gauss-Newton covariance in normalised space, propagated to the physical gauge. With a prior it is the
    # posterior's: the prior's rows were weighted for the estimated noise, rescaled here to the fitted one.
    residuals = _radial_residuals(params, (u, weights))
    sigma2 = jnp.sum(residuals**2) / jnp.maximum(count - NUM_PARAMETERS, 1.0)
    jacobian = _radial_jacobian(params, u, weights)
    curvature = jacobian.T @ jacobian
    if prior is not None:
        # Correlated residuals carry less information than their count says: the data's share of the
        # posterior precision is divided by the same inflation that weighted the prior.
        prior_jacobian = jax.jacfwd(_prior_rows)(params, *prior_args)
        curvature = curvature + (sigma2 / noise**2) * prior_jacobian.T @ prior_jacobian
        sigma2 = sigma2 * inflation
    curvature_eigenvalues = jnp.linalg.eigvalsh(curvature)
    ill_conditioned = curvature_eigenvalues[0] <= 10 * eps * curvature_eigenvalues[-1]
    ridge = eps * jnp.trace(curvature) * jnp.eye(NUM_PARAMETERS, dtype=dtype)
    covariance_params = sigma2 * jnp.linalg.inv(curvature + ridge)
    to_physical = jax.jacfwd(_physical)(params, mean, scale, reference_field, has_reference)
    covariance = to_physical @ covariance_params @ to_physical.T
    physical = _physical(params, mean, scale, reference_field, has_reference)
    b, A, field = physical[:3], unpack_symmetric3(physical[3:9]), physical[9]
    std = jnp.sqrt(jnp.clip(jnp.diagonal(covariance), 0.0))
    A_eigenvalues = jnp.linalg.eigvalsh(A)

    corrected = jnp.where(valid[:, None], samples - b[None, :], 0.0) @ A
    directions = corrected / jnp.maximum(_safe_norm(corrected), eps)[:, None]

    # Result code: later assignments take precedence.
    ref_invalid = jnp.asarray(has_reference) & ~(jnp.isfinite(reference_field) & (reference_field > 0))
    too_few = num_samples < NUM_PARAMETERS
    degenerate = thickness < min_thickness
    bad_input = any_nonfinite | too_few | degenerate | ref_invalid
    result = FitResult.where(ill_conditioned, FitResult.ill_conditioned, FitResult.successful)
    result = FitResult.where(solution.result != optx.RESULTS.successful, FitResult.not_converged, result)
    result = FitResult.where(degenerate, FitResult.degenerate_geometry, result)
    result = FitResult.where(ref_invalid, FitResult.invalid_reference_field, result)
    result = FitResult.where(too_few, FitResult.too_few_samples, result)
    result = FitResult.where(any_nonfinite, FitResult.nonfinite_input, result)

    def unless_bad(x):
        return jnp.where(bad_input, jnp.full_like(x, jnp.nan), x)

    return EllipsoidFit(
        A=unless_bad(A),
        b=unless_bad(b),
        field=unless_bad(field),
        rms_uT=unless_bad(field * jnp.sqrt(jnp.sum(residuals**2) / count)),
        b_std=unless_bad(std[:3]),
        A_std=unless_bad(unpack_symmetric3(std[3:9])),
        field_std=unless_bad(std[9]),
        covariance=unless_bad(covariance),
        num_samples=num_samples,
        eigenvalue_ratio=unless_bad(A_eigenvalues[2] / A_eigenvalues[0]),
        thickness=thickness,
        coverage=unless_bad(_coverage(directions, valid)),
        num_steps=jnp.asarray(solution.stats["num_steps"], jnp.int32),
        result=result,
    )


_fit_jit = eqx.filter_jit(_fit_core)


def _check_concrete(samples: np.ndarray, mask: np.ndarray, reference_field) -> None:
    """Value checks on concrete input: raise what would otherwise become a result code."""
    bad_rows = np.flatnonzero(mask & ~np.all(np.isfinite(samples), axis=-1))
    if bad_rows.size:
        raise ValueError(
            f"fit_ellipsoid: {bad_rows.size} valid sample(s) contain NaN or inf (first at row {bad_rows[0]}); "
            "exclude them with mask=jnp.all(jnp.isfinite(samples), axis=-1)"
        )
    num_valid = int(mask.sum())
    if num_valid < NUM_PARAMETERS:
        raise ValueError(
            f"fit_ellipsoid: {num_valid} valid sample(s), at least {NUM_PARAMETERS} are needed "
            f"(an ellipsoid has {NUM_PARAMETERS} parameters); record the sensor in more orientations"
        )
    if reference_field is not None:
        ref = np.asarray(reference_field)
        if ref.shape != () or not np.isfinite(ref) or ref <= 0:
            raise ValueError(
                f"fit_ellipsoid: reference_field must be a finite positive scalar in µT, got {reference_field!r}"
            )


def fit_ellipsoid(
    samples: Float[ArrayLike, "T 3"],
    *,
    mask: Bool[ArrayLike, " T"] | None = None,
    reference_field: Float[ArrayLike, ""] | None = None,
    max_steps: int = 100,
    rtol: float | None = None,
    atol: float | None = None,
    min_thickness: float = 0.05,
    prior: SpherePrior | None = None,
    throw: bool = True,
) -> EllipsoidFit:
    """Fit the magnetometer error model to readings taken in many orientations (initial calibration).

    Algebraic start, then optimistix Levenberg–Marquardt on the radial residual (see the module docstring
    for the method and the gauge: ``A`` symmetric positive definite; ``det A = 1`` or
    ``|A (B̂ − b)| = reference_field``). Jit-compiled; ``jax.vmap(fit_ellipsoid)`` over a batch of sessions
    compiles once and never raises: each member's ``result`` says what went wrong.

    Args:
        samples: raw magnetometer readings ``B̂``, ``(T, 3)``, µT, body frame.
        mask: ``(T,)`` bool, True for samples to use (default: all).
        reference_field: known field strength in µT (e.g. from IGRF/WMM) fixing the scale of ``A``;
            default None fits it.
        max_steps: Levenberg–Marquardt iteration limit (static).
        rtol, atol: solver tolerances on the normalised parameters (order 1); default
            ``max(1e-6, sqrt(eps))`` of the samples' dtype (1e-6 in float64, 3.5e-4 in float32).
        min_thickness: samples whose smallest principal standard deviation is below this fraction of the
            largest are ``degenerate_geometry`` (0.05: a ±3° band around a great circle).
        prior: a `SpherePrior` for a maximum a posteriori fit held near a scaled sphere of plausible size
            (for calibrations waved by hand, with partial coverage); default None, the plain least-squares
            fit of the paper.
        throw: on concrete (non-traced) input, raise if the fit fails: ``ValueError`` for bad input
            (wrong shape, NaN/inf, fewer than 9 samples, degenerate geometry, bad reference field),
            ``RuntimeError`` for a solver failure. Traced calls (under jit/vmap) never raise.

    Returns:
        An `EllipsoidFit`; ``fit.correct(samples)`` applies the calibration (paper Eq. 10).

    Raises:
        ValueError: wrong shape (always), and the bad-input cases above on concrete input.
        TypeError: non-real samples.
    """
    samples = jnp.asarray(samples)
    if samples.ndim != 2 or samples.shape[-1] != 3:
        raise ValueError(
            f"fit_ellipsoid: samples must have shape (T, 3) (one reading per row, µT), got {samples.shape}; "
            "for a batch of sessions use jax.vmap(fit_ellipsoid)"
        )
    if jnp.issubdtype(samples.dtype, jnp.complexfloating) or samples.dtype == bool:
        raise TypeError(f"fit_ellipsoid: samples must be real numbers, got dtype {samples.dtype}")
    if not jnp.issubdtype(samples.dtype, jnp.floating):
        samples = samples.astype(jnp.zeros(()).dtype)
    num_rows = samples.shape[0]
    mask = jnp.ones(num_rows, bool) if mask is None else jnp.asarray(mask)
    if mask.shape != (num_rows,):
        raise ValueError(
            f"fit_ellipsoid: mask must have shape ({num_rows},) like samples' rows, got {mask.shape}"
        )
    mask = mask.astype(bool)
    has_reference = reference_field is not None
    reference = jnp.asarray(1.0 if reference_field is None else reference_field, samples.dtype)
    if reference.shape != ():
        raise ValueError(f"fit_ellipsoid: reference_field must be a scalar, got shape {reference.shape}")
    # 1e-6 on parameters of order one is ~5e-5 µT on a 50 µT field, far below any standard error; a
    # tighter default only lets round-off keep a few sessions iterating (and a vmapped batch with them).
    default_tol = max(1e-6, float(np.sqrt(np.finfo(samples.dtype).eps)))
    output_dtype = samples.dtype
    if jax.config.read("jax_enable_x64") and samples.dtype != jnp.float64:
        # optimistix's Levenberg-Marquardt mixes a float64 step size into a lower-precision problem when
        # x64 is on (a dtype mismatch inside lineax); fit in float64 and hand back the caller's dtype.
        samples, reference = samples.astype(jnp.float64), reference.astype(jnp.float64)
    concrete = not is_traced(samples, mask, reference_field)
    if concrete and throw:
        _check_concrete(np.asarray(samples), np.asarray(mask), reference_field)
    if prior is not None and not isinstance(prior, SpherePrior):
        raise TypeError(f"fit_ellipsoid: prior must be a SpherePrior or None, got {type(prior).__name__}")
    fit = _fit_jit(
        samples,
        mask,
        reference,
        prior,
        has_reference=has_reference,
        max_steps=max_steps,
        rtol=default_tol if rtol is None else rtol,
        atol=default_tol if atol is None else atol,
        min_thickness=min_thickness,
    )
    if output_dtype != samples.dtype:
        fit = jax.tree.map(
            lambda x: x.astype(output_dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x, fit
        )
    if concrete and throw and not bool(fit.ok):
        message = f"fit_ellipsoid: {FitResult[fit.result]}"
        if fit.result == FitResult.degenerate_geometry:
            raise ValueError(
                f"{message} (thickness {float(fit.thickness):.3g} < min_thickness {min_thickness})"
            )
        raise RuntimeError(f"{message} ({int(fit.num_steps)} steps)")
    return fit
