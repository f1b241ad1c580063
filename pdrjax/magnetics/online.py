"""Online calibration: tracking the slowly varying residual magnetometer bias with a UKF (paper Eq. 11–24).

After the initial (ellipsoid) calibration the corrected field ``M = B'`` still carries a residual bias
``w`` that changes as the environment does. The paper models it as a random walk observed through the
known field strength ``F``:

    w_k = w_{k−1} + ρ_k,                ρ_k ~ N(0, σ_ρ² I)          (Eq. 11–12)
    y_k = |M_k − w_k|² + v_k = F²,      v_k ~ N(0, R)               ("squared", the paper's form)

and corrects ``B'' = B' − ŵ_k`` (Eq. 24). The unsquared form ``y_k = |M_k − w_k| = F`` (``"magnitude"``)
is offered too: its noise is the magnetometer's own, ``R = σ_m²``, instead of ``R ≈ (2 F σ_m)²``, so one
noise level serves every field strength. (The squared form's measurement has mean ``F² + 3 σ_m²``; the
``3 σ_m²`` shift is below 0.1 % of ``F²`` for σ_m < 1 µT and, as in the paper, is not modelled.)

Observability. Only the field magnitude is measured: one scalar per sample for a 3-vector. A bias
component becomes observable through the variation of the measurement direction ``(M − w)/|M − w|`` over
time. A waist-mounted walker mostly turns about the vertical, so the horizontal field direction sweeps
around while the vertical component of the field stays nearly constant in the body frame. The horizontal
components of ``w`` are then seen through a rotating direction, whereas ``w_z`` is seen only through the
constant offset ``2 B_z w_z`` of the squared magnitude: it is estimated, but any error in the reference
field strength (or a residual scale error of the initial calibration) is absorbed by ``w_z`` alone, and
while walking straight (no yaw change) only the component along the field is observed at all.
`tests/magnetics/test_online.py` measures the posterior standard deviations on a yaw-only motion.

Consistency. With the noise model right and a prior σ₀ = 1 µT, the NEES of ŵ over a Monte Carlo of
drifting biases stays inside its χ² bounds (`tests/magnetics/test_online.py`). With a wide prior (σ₀ = 5 µT, the
default) the filter is overconfident while it converges: the error across the field direction, e_⊥,
adds ``|e_⊥|²`` (≈ 50 µT², as large as the noise ``2 F σ_m``) to every squared-magnitude measurement of
the same walk, a persistent error the filter takes for independent noise. Measured over 200 tumbling
walks (σ_m = 0.5 µT, σ_ρ = 0.02 µT/sample): mean NEES 11 at sample 10, 22 at sample 50, 4.5 at 200 and
≈ 3 (consistent) from sample 400 on; the unsquared residual behaves the same. The estimate itself
converges; only its covariance is too small during the first seconds.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from pdrjax._platform import carried_scan, is_traced
from pdrjax.filters import DEFAULT_SCHEME, AdditiveNoiseModel, FilterResult, SigmaPointScheme, ukf_filter
from pdrjax.filters.linalg import PACKED_COLS, PACKED_ROWS, unpack_symmetric3
from pdrjax.params import number, require

__all__ = [
    "DEFAULT_GATE_PROBABILITY",
    "DEFAULT_INITIAL_STD_UT",
    "DEFAULT_MEASUREMENT_STD_UT",
    "DEFAULT_PROCESS_STD_UT",
    "BiasTrack",
    "ResidualBiasFilter",
    "residual_bias_model",
    "track_residual_bias",
]

Residual = Literal["squared", "magnitude"]
Implementation = Literal["closed_form", "generic"]

DEFAULT_MEASUREMENT_STD_UT = 0.7
"""Magnetometer noise σ_m plus modelling error: the ellipsoid-fit residual RMS of the vendored Nexus 5
calibration recordings (0.67–0.70 µT, `tests/magnetics/test_ellipsoid.py` data) and the simulated
MPU-9250's 0.6 µT."""
DEFAULT_PROCESS_STD_UT = 0.04
"""Random-walk step σ_ρ per sample. The simulator's default environment drifts as a Gauss–Markov
process of stationary σ = 2 µT and correlation time 60 s, i.e. by ``σ √(2Δt/τ)`` ≈ 0.037 µT per 100 Hz
sample. On 50 simulated walks (seed 1000), 0.01 / 0.03 / 0.04 / 0.1 µT gave online closed-loop medians
of 0.84 / 0.76 / 0.69 / 1.35 %. For a drift rate ``r`` in µT/√s at ``fs`` Hz use ``r / sqrt(fs)``."""
DEFAULT_INITIAL_STD_UT = 5.0
"""Prior σ of each bias component: a residual of a few µT after the initial calibration."""
DEFAULT_GATE_PROBABILITY = 0.999
"""χ²(1) probability of the innovation gate where the filter is held under disturbances (3.3σ)."""


def _squared_distance(bias, field):
    """``|field − bias|²`` from the three components of each (``(3,)`` vectors or sequences of three
    arrays of any shape): written as a sum of three products, so that the closed-form path, which
    passes components, stays elementwise (a stack and a reduction per sigma point split its loop body
    into dozens of separate kernels)."""
    (b0, b1, b2), (f0, f1, f2) = bias, field
    return (f0 - b0) ** 2 + (f1 - b1) ** 2 + (f2 - b2) ** 2


def _distance(bias, field):
    return jnp.sqrt(_squared_distance(bias, field))


def _squared_magnitude(bias: Array, field: Array) -> Array:
    return jnp.reshape(_squared_distance(bias, field), (1,))


def _magnitude(bias: Array, field: Array) -> Array:
    return jnp.reshape(_distance(bias, field), (1,))


_COMPONENTWISE = {_squared_magnitude: _squared_distance, _magnitude: _distance}
"""The measurement functions of `residual_bias_model` on components, for the closed-form path."""


def residual_bias_model(
    *,
    residual: Residual = "squared",
    reference_field: Float[ArrayLike, ""],
    process_std_uT: Float[ArrayLike, ""] = DEFAULT_PROCESS_STD_UT,
    measurement_std_uT: Float[ArrayLike, ""] = DEFAULT_MEASUREMENT_STD_UT,
    dtype=None,
) -> tuple[AdditiveNoiseModel, Array]:
    """The paper's residual-bias state-space model (Eq. 11–12) and its constant observation.

    The one definition of the model; the generic filter (`track_residual_bias`) and any specialised
    implementation use it.

    Args:
        residual: ``"squared"`` (``|M − w|²`` against ``F²``, the paper) or ``"magnitude"``
            (``|M − w|`` against ``F``).
        reference_field: field strength ``F``, µT.
        process_std_uT: random-walk step σ_ρ per sample, µT.
        measurement_std_uT: magnetometer noise σ_m, µT; the squared form's ``R = (2 F σ_m)² + 6 σ_m⁴``
            (the variance of ``|B + e|²`` for ``e ~ N(0, σ_m² I)``).
        dtype: float dtype.

    Returns:
        ``(model, observation)``: the `AdditiveNoiseModel` whose transition is the identity and whose
        measurement takes the corrected field sample ``M`` (µT, ``(3,)``) as its input, and the
        observation ``y`` (``(1,)``) every sample is compared with.
    """
    dtype = jnp.zeros(()).dtype if dtype is None else dtype
    field = jnp.asarray(reference_field, dtype)
    sigma_q = jnp.asarray(process_std_uT, dtype)
    sigma_m = jnp.asarray(measurement_std_uT, dtype)
    if residual == "squared":
        measurement, observation = _squared_magnitude, field**2
        variance = (2.0 * field * sigma_m) ** 2 + 6.0 * sigma_m**4
    elif residual == "magnitude":
        measurement, observation, variance = _magnitude, field, sigma_m**2
    else:
        raise ValueError(f"residual must be 'squared' or 'magnitude', got {residual!r}")
    model = AdditiveNoiseModel(
        transition=_identity,
        measurement=measurement,
        process_cov=sigma_q**2 * jnp.eye(3, dtype=dtype),
        measurement_cov=jnp.reshape(variance, (1, 1)),
    )
    return model, jnp.reshape(observation, (1,))


def _identity(bias: Array, field: Array) -> Array:
    del field
    return bias


class BiasTrack(eqx.Module):
    """Output of `track_residual_bias`, time first.

    Attributes:
        bias_uT: filtered residual bias ``ŵ_k``, ``(T, 3)``, µT.
        bias_cov: its covariance, ``(T, 3, 3)``, µT².
        corrected_uT: ``B'' = B' − ŵ_k`` (Eq. 24), ``(T, 3)``, µT.
        nis: normalised innovation squared per sample, ``(T,)`` (χ²(1) when the model is right).
        used: ``(T,)`` True where the sample updated the bias.
        gated: ``(T,)`` True where the innovation gate rejected the sample.
        repaired: ``(T,)`` True where a covariance needed a numerical repair.
        num_gated: number of gated samples, ``()``.
        log_likelihood: total log-likelihood of the used samples, ``()``.
    """

    bias_uT: Float[Array, "T 3"]
    bias_cov: Float[Array, "T 3 3"]
    corrected_uT: Float[Array, "T 3"]
    nis: Float[Array, " T"]
    used: Bool[Array, " T"]
    gated: Bool[Array, " T"]
    repaired: Bool[Array, " T"]
    num_gated: Int[Array, ""]
    log_likelihood: Float[Array, ""]

    @property
    def bias_std_uT(self) -> Float[Array, "T 3"]:
        """Posterior standard deviation of each bias component, µT."""
        return jnp.sqrt(jnp.diagonal(self.bias_cov, axis1=-2, axis2=-1))


# ---------------------------------------------------------------------------------------------------------
# closed-form path: the same filter written out for the 3-state, scalar-measurement case


def _cholesky3(p00, p11, p22, p01, p02, p12):
    """Closed-form lower Cholesky factor of a 3x3 covariance given by its scalar entries.

    Returns ``(l00, l10, l11, l20, l21, l22, repaired)``. A pivot at or below ``3 ε max(diag)`` is clamped
    to that floor and flagged (the generic path clips eigenvalues instead; both flag the step).
    """
    floor = 3 * jnp.finfo(p00.dtype).eps * jnp.maximum(jnp.maximum(p00, p11), p22)

    def pivot(d):
        ok = d > floor
        return jnp.sqrt(jnp.where(ok, d, floor)), ok

    l00, ok0 = pivot(p00)
    l10, l20 = p01 / l00, p02 / l00
    l11, ok1 = pivot(p11 - l10 * l10)
    l21 = (p12 - l20 * l10) / l11
    l22, ok2 = pivot(p22 - l20 * l20 - l21 * l21)
    return l00, l10, l11, l20, l21, l22, ~(ok0 & ok1 & ok2)


def _compile_time_floats(compute: Callable[[], Any]) -> Any:
    """``compute()``'s arrays as (nested lists of) Python floats when they are known at trace time, else
    the arrays themselves.

    Sigma-point offsets and weights usually are (the scheme's parameters are static): the closed-form filter
    then leaves out the terms they make exactly zero (XLA may not fold ``0 · x``, which is NaN for x = inf).
    """
    with jax.ensure_compile_time_eval():
        values = compute()
        try:
            return jax.tree.map(lambda v: np.asarray(v).tolist(), values)
        except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
            return values


def _weighted_sum(weights, terms) -> Array | None:
    """``Σ_j w_j t_j`` without the terms that are structurally zero: ``t_j is None`` or a Python ``w_j == 0``.

    Returns None when every term is zero.
    """
    total = None
    for weight, term in zip(weights, terms, strict=True):
        if term is None or (isinstance(weight, float) and weight == 0.0):
            continue
        scaled = term if isinstance(weight, float) and weight == 1.0 else weight * term
        total = scaled if total is None else total + scaled
    return total


def _closed_form_filter(
    model: AdditiveNoiseModel,
    observation: Array,
    initial_mean: Array,
    initial_cov: Array,
    samples: Array,
    mask: Array,
    gate: Array | None,
    scheme: SigmaPointScheme,
    redraw: bool,
) -> FilterResult:
    """`ukf_filter` for the residual-bias model, written out on scalar components.

    The transition is the identity, so the prediction is exactly ``P⁻ = P + Q``; the update passes the
    scheme's sigma points through the model's own measurement function. The state is carried as nine
    scalars (3 mean, 6 covariance entries) and the samples as three component series, so that under
    ``jax.vmap`` every quantity is a contiguous batch vector and each step is a handful of elementwise
    operations that XLA vectorises: no 3x3 matrix products, no strided access. Results equal
    `ukf_filter`'s to round-off (`tests/magnetics/test_online.py`). ``samples`` are finite: `_track`
    replaces the non-finite rows and takes them out of ``mask``.

    Two choices are for the compiler: the loop is a `carried_scan` (its kernels vectorise), and offsets
    and weights known at trace time drop the terms they make zero (the centre point of Julier's κ = 0,
    the zeros of ``ξ_i``).
    """
    dtype = samples.dtype
    measurement = _COMPONENTWISE[model.measurement]
    offsets, (wm, wc) = _compile_time_floats(lambda: (scheme.offsets(3, dtype), scheme.weights(3, dtype)))
    num_points = len(offsets)
    q = model.process_cov[0, 0]  # the model's Q is σ² I
    r = model.measurement_cov[0, 0]
    y = observation[0]
    log_2pi = jnp.log(jnp.asarray(2 * jnp.pi, dtype))

    def step(carry, per_step):
        w0, w1, w2, p00, p11, p22, p01, p02, p12 = carry
        m0, m1, m2, observed = per_step
        prior = (p00 + q, p11 + q, p22 + q, p01, p02, p12)
        # Redrawn points come from the prior; reused ones from the previous posterior (f is the identity).
        l00, l10, l11, l20, l21, l22, repaired = _cholesky3(
            *(prior if redraw else (p00, p11, p22, p01, p02, p12))
        )
        factor_rows = ((l00,), (l10, l11), (l20, l21, l22))
        deviations, heights = [], []
        for j in range(num_points):
            # d = L ξ_j row by row; an entry every term of which is zero stays None (structurally zero).
            d = tuple(_weighted_sum(offsets[j][: i + 1], factor_rows[i]) for i in range(3))
            deviations.append(d)
            point = tuple(wi if di is None else wi + di for wi, di in zip((w0, w1, w2), d, strict=True))
            heights.append(measurement(point, (m0, m1, m2)))
        predicted = _weighted_sum(wm, heights)
        dy = [heights[j] - predicted for j in range(num_points)]
        innovation_var = _weighted_sum(wc, [dy[j] * dy[j] for j in range(num_points)]) + r
        k0, k1, k2 = (
            _weighted_sum(wc, [None if d[i] is None else dy[j] * d[i] for j, d in enumerate(deviations)])
            / innovation_var
            for i in range(3)
        )
        innovation = jnp.where(observed, y, predicted) - predicted
        nis = innovation * innovation / innovation_var
        gated = observed & (False if gate is None else nis > gate)
        used = observed & ~gated
        step_gain = jnp.where(used, innovation, 0.0)
        shrink = jnp.where(used, innovation_var, 0.0)
        posterior = (
            w0 + k0 * step_gain,
            w1 + k1 * step_gain,
            w2 + k2 * step_gain,
            prior[0] - shrink * k0 * k0,
            prior[1] - shrink * k1 * k1,
            prior[2] - shrink * k2 * k2,
            prior[3] - shrink * k0 * k1,
            prior[4] - shrink * k0 * k2,
            prior[5] - shrink * k1 * k2,
        )
        log_likelihood = jnp.where(used, -0.5 * (nis + jnp.log(innovation_var) + log_2pi), 0.0)
        repaired = repaired | ~(innovation_var > 0)
        outputs = (posterior, prior, innovation, innovation_var, nis, log_likelihood, used, gated, repaired)
        return posterior, outputs

    initial = (*initial_mean, *(initial_cov[i, j] for i, j in zip(PACKED_ROWS, PACKED_COLS, strict=True)))
    per_step = (samples[:, 0], samples[:, 1], samples[:, 2], mask)
    _, (posterior, prior, innovation, innovation_var, nis, log_likelihood, used, gated, repaired) = (
        carried_scan(step, initial, per_step)
    )
    means = jnp.stack(posterior[:3], axis=-1)
    return FilterResult(
        means=means,
        covs=unpack_symmetric3(jnp.stack(posterior[3:], axis=-1)),
        predicted_means=jnp.concatenate([initial_mean[None, :], means[:-1]]),
        predicted_covs=unpack_symmetric3(jnp.stack(prior, axis=-1)),
        innovations=innovation[:, None],
        innovation_covs=innovation_var[:, None, None],
        nis=nis,
        log_likelihood=jnp.sum(log_likelihood),
        used=used,
        gated=gated,
        repaired=repaired,
    )


def _track(
    corrected_mag: Array,
    mask: Array,
    reference_field: Array,
    process_std_uT: Array,
    measurement_std_uT: Array,
    initial_std_uT: Array,
    initial_bias_uT: Array,
    gate: Array | None,
    *,
    residual: Residual,
    scheme: SigmaPointScheme,
    redraw: bool,
    implementation: Implementation,
) -> BiasTrack:
    dtype = corrected_mag.dtype
    model, observation = residual_bias_model(
        residual=residual,
        reference_field=reference_field,
        process_std_uT=process_std_uT,
        measurement_std_uT=measurement_std_uT,
        dtype=dtype,
    )
    num_steps = corrected_mag.shape[0]
    observations = jnp.broadcast_to(observation[None, :], (num_steps, 1))
    finite = jnp.all(jnp.isfinite(corrected_mag), axis=-1)
    # A non-finite sample is skipped, and replaced so that it cannot reach the sigma points.
    safe_mag = jnp.where(finite[:, None], corrected_mag, 0.0)
    initial_cov = initial_std_uT**2 * jnp.eye(3, dtype=dtype)
    if implementation == "closed_form":
        result = _closed_form_filter(
            model, observation, initial_bias_uT, initial_cov, safe_mag, mask & finite, gate, scheme, redraw
        )
    else:
        result = ukf_filter(
            model,
            initial_bias_uT,
            initial_cov,
            observations,
            safe_mag,
            mask=mask & finite,
            scheme=scheme,
            redraw=redraw,
            gate=gate,
        )
    return BiasTrack(
        bias_uT=result.means,
        bias_cov=result.covs,
        corrected_uT=corrected_mag - result.means,
        nis=result.nis,
        used=result.used,
        gated=result.gated,
        repaired=result.repaired,
        num_gated=jnp.sum(result.gated.astype(jnp.int32)),
        log_likelihood=result.log_likelihood,
    )


_track_jit = eqx.filter_jit(_track)


def track_residual_bias(
    corrected_mag: Float[ArrayLike, "T 3"],
    *,
    reference_field: Float[ArrayLike, ""],
    process_std_uT: Float[ArrayLike, ""] = DEFAULT_PROCESS_STD_UT,
    measurement_std_uT: Float[ArrayLike, ""] = DEFAULT_MEASUREMENT_STD_UT,
    initial_std_uT: Float[ArrayLike, ""] = DEFAULT_INITIAL_STD_UT,
    initial_bias_uT: Float[ArrayLike, "3"] | None = None,
    mask: Bool[ArrayLike, " T"] | None = None,
    residual: Residual = "squared",
    gate_probability: float | None = None,
    scheme: SigmaPointScheme = DEFAULT_SCHEME,
    redraw: bool = True,
    implementation: Implementation = "closed_form",
) -> BiasTrack:
    """Track the residual bias of an initially calibrated magnetometer (paper Eq. 11–24).

    Jit-compiled; every noise level is a traced array, so a sweep over them never recompiles. For a batch
    of walks use ``jax.vmap(lambda m: track_residual_bias(m, reference_field=F))``.

    Args:
        corrected_mag: initially calibrated field ``B' = A (B̂ − b)`` (Eq. 10), ``(T, 3)``, µT; non-finite
            rows are skipped.
        reference_field: the field strength ``F`` in µT (the ellipsoid fit's ``field`` or IGRF/WMM).
        process_std_uT: random-walk step σ per sample, µT (`DEFAULT_PROCESS_STD_UT`); for a drift rate
            ``r`` in µT/√s at ``fs`` Hz use ``r / sqrt(fs)``.
        measurement_std_uT: magnetometer noise σ_m, µT (`DEFAULT_MEASUREMENT_STD_UT`).
        initial_std_uT: prior σ of each component, µT (`DEFAULT_INITIAL_STD_UT`).
        initial_bias_uT: prior mean, ``(3,)`` µT (default 0).
        mask: ``(T,)`` False where a sample must not update the bias (e.g. a detected disturbance).
        residual: ``"squared"`` (the paper's Eq. 12) or ``"magnitude"`` (better scaled).
        gate_probability: if given (e.g. 0.999), samples whose NIS exceeds the χ²(1) quantile of this
            probability are skipped as transient disturbances and counted in ``num_gated``.
        scheme: sigma-point scheme (default: the paper's `JulierSigmaPoints` with κ = 0, i.e. κ = 3 − n).
        redraw: redraw sigma points for the update (default) or reuse the propagated ones (paper Eq. 17).
        implementation: ``"closed_form"`` (default: the filter written out elementwise for this 3-state
            model, fast under vmap) or ``"generic"`` (`pdrjax.filters.ukf_filter`); both use the model
            of `residual_bias_model` and agree to round-off.

    Returns:
        A `BiasTrack`.

    Raises:
        ValueError: wrong shapes, an unknown ``residual``, ``gate_probability`` outside (0, 1); on
            concrete input also a non-positive or non-finite ``reference_field`` or noise level.
    """
    corrected_mag = jnp.asarray(corrected_mag)
    if corrected_mag.ndim != 2 or corrected_mag.shape[-1] != 3:
        raise ValueError(
            f"track_residual_bias: corrected_mag must have shape (T, 3) (µT), got {corrected_mag.shape}; "
            "for a batch of walks use jax.vmap"
        )
    if not jnp.issubdtype(corrected_mag.dtype, jnp.floating):
        corrected_mag = corrected_mag.astype(jnp.zeros(()).dtype)
    dtype = corrected_mag.dtype
    num_steps = corrected_mag.shape[0]
    if implementation not in ("closed_form", "generic"):
        raise ValueError(
            f"track_residual_bias: implementation must be 'closed_form' or 'generic', got {implementation!r}"
        )
    if residual not in ("squared", "magnitude"):
        raise ValueError(f"track_residual_bias: residual must be 'squared' or 'magnitude', got {residual!r}")
    mask = jnp.ones(num_steps, bool) if mask is None else jnp.asarray(mask)
    if mask.shape != (num_steps,):
        raise ValueError(f"track_residual_bias: mask must have shape ({num_steps},), got {mask.shape}")
    initial_bias = jnp.zeros(3, dtype) if initial_bias_uT is None else jnp.asarray(initial_bias_uT, dtype)
    if initial_bias.shape != (3,):
        raise ValueError(
            f"track_residual_bias: initial_bias_uT must have shape (3,), got {initial_bias.shape}"
        )
    scalars = {
        "reference_field": reference_field,
        "process_std_uT": process_std_uT,
        "measurement_std_uT": measurement_std_uT,
        "initial_std_uT": initial_std_uT,
    }
    for name, value in scalars.items():
        if jnp.shape(value) != ():
            raise ValueError(f"track_residual_bias: {name} must be a scalar, got shape {jnp.shape(value)}")
        if not is_traced(value):
            v = float(np.asarray(value))
            if not np.isfinite(v) or v < 0 or (v == 0 and name in ("reference_field", "measurement_std_uT")):
                raise ValueError(f"track_residual_bias: {name} must be finite and positive, got {v}")
    gate = None
    if gate_probability is not None:
        if not 0.0 < gate_probability < 1.0:
            raise ValueError(
                f"track_residual_bias: gate_probability must lie in (0, 1), got {gate_probability}"
            )
        # χ²(1) quantile: the square of the standard normal quantile of (1 + p) / 2.
        gate = jnp.asarray(jax.scipy.special.ndtri((1.0 + gate_probability) / 2.0) ** 2, dtype)
    return _track_jit(
        corrected_mag,
        mask.astype(bool),
        *(jnp.asarray(v, dtype) for v in scalars.values()),
        initial_bias,
        gate,
        residual=residual,
        scheme=scheme,
        redraw=redraw,
        implementation=implementation,
    )


class ResidualBiasFilter(eqx.Module):
    """The residual-bias UKF's settings as a pipeline stage: one home of their defaults (this module's
    ``DEFAULT_*`` constants, which `track_residual_bias` reads too).

    Attributes:
        process_std_uT: random-walk step σ_ρ per sample, µT (`DEFAULT_PROCESS_STD_UT`).
        measurement_std_uT: magnetometer noise σ_m, µT (`DEFAULT_MEASUREMENT_STD_UT`).
        initial_std_uT: prior σ of each component, µT (`DEFAULT_INITIAL_STD_UT`).
        gate_probability: χ²(1) probability of the innovation gate used where the filter is *held*
            under magnetic disturbances (`pdrjax.pdr.Robust`); the paper's online scheme (Eq. 33)
            learns from every walking sample (static).
        redraw: the measurement update's sigma points redrawn from the predicted mean and covariance
            (default), or the propagated ones reused, as the paper's Eq. 17 may be read (static; the
            two agree for this random-walk model up to the process noise added between them).
        noise_rate_hz: the sample rate σ_ρ and σ_m are quoted at (static). None (default, the paper's
            reading): per sample at whatever rate the recording has. Given, a recording at ``fs`` runs
            with ``σ_ρ √(rate / fs)`` and ``σ_m √(fs / rate)``: the same random walk per second, and the
            same information per second of field, because an indoor field's errors are correlated over
            many samples and a recording resampled faster does not measure more. Without it the filter
            learns twice as fast at 100 Hz as at 50 Hz from the same walk (`track` needs ``fs`` then).
    """

    process_std_uT: Float[Array, ""] = number(DEFAULT_PROCESS_STD_UT)
    measurement_std_uT: Float[Array, ""] = number(DEFAULT_MEASUREMENT_STD_UT)
    initial_std_uT: Float[Array, ""] = number(DEFAULT_INITIAL_STD_UT)
    gate_probability: float = eqx.field(default=DEFAULT_GATE_PROBABILITY, static=True)
    redraw: bool = eqx.field(default=True, static=True)
    noise_rate_hz: float | None = eqx.field(default=None, static=True)

    def __check_init__(self):
        require(self, "process_std_uT", lambda v: v > 0, "positive (µT per sample)")
        require(self, "measurement_std_uT", lambda v: v > 0, "positive (µT)")
        require(self, "initial_std_uT", lambda v: v > 0, "positive (µT)")
        if not 0.0 < self.gate_probability < 1.0:
            raise ValueError(
                f"ResidualBiasFilter: gate_probability must lie in (0, 1), got {self.gate_probability}"
            )
        if self.noise_rate_hz is not None and not (
            isinstance(self.noise_rate_hz, int | float)
            and np.isfinite(self.noise_rate_hz)
            and self.noise_rate_hz > 0
        ):
            raise ValueError(
                "ResidualBiasFilter: noise_rate_hz must be a positive rate in Hz (the rate the noise "
                f"levels are quoted at) or None (per sample), got {self.noise_rate_hz!r}"
            )

    def noise_at(self, fs: Float[ArrayLike, ""] | None) -> tuple[Array, Array]:
        """``(σ_ρ, σ_m)`` per sample of a recording at ``fs`` Hz (see ``noise_rate_hz``)."""
        if self.noise_rate_hz is None:
            return self.process_std_uT, self.measurement_std_uT
        if fs is None:
            raise ValueError(
                f"ResidualBiasFilter(noise_rate_hz={self.noise_rate_hz}): track needs the recording's "
                "sample rate fs to scale the noise levels to it"
            )
        ratio = jnp.asarray(fs, jnp.result_type(self.process_std_uT)) / self.noise_rate_hz
        return self.process_std_uT / jnp.sqrt(ratio), self.measurement_std_uT * jnp.sqrt(ratio)

    def track(
        self,
        corrected_mag: Float[ArrayLike, "T 3"],
        *,
        reference_field_uT: Float[ArrayLike, ""],
        mask: Bool[ArrayLike, " T"] | None = None,
        gated: bool = False,
        fs: Float[ArrayLike, ""] | None = None,
    ) -> BiasTrack:
        """`track_residual_bias` with these settings (and the innovation gate if ``gated``); ``fs``, the
        recording's rate, is needed with ``noise_rate_hz``."""
        process_std, measurement_std = self.noise_at(fs)
        return track_residual_bias(
            corrected_mag,
            reference_field=reference_field_uT,
            process_std_uT=process_std,
            measurement_std_uT=measurement_std,
            initial_std_uT=self.initial_std_uT,
            mask=mask,
            gate_probability=self.gate_probability if gated else None,
            redraw=self.redraw,
        )
