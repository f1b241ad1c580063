"""Additive-noise unscented Kalman filter made of small pure pieces (paper Eq. 13–23).

State-space model, one step k (``u_k`` any per-step input pytree, e.g. the corrected field sample):

    x_k = f(x_{k−1}, u_k) + ρ_k,   ρ_k ~ N(0, Q)
    y_k = h(x_k, u_k) + v_k,       v_k ~ N(0, R)

`ukf_predict` is the time update (Eq. 14–16: sigma points through f, weighted mean, covariance + Q),
`ukf_update` the measurement update (Eq. 17–23: sigma points through h, ``P_y = … + R``, ``P_xy``,
``K = P_xy P_y⁻¹``, ``x̂ = x̂⁻ + K (y − ŷ⁻)``, ``P = P⁻ − K P_y Kᵀ``), and `ukf_filter` drives them with
``lax.scan``: every step predicts from the previous posterior, then updates with that step's measurement
(so ``initial_mean``/``initial_cov`` describe the state one step before the first sample).

Two choices of the measurement sigma points are offered: redrawn from the predicted mean and covariance
(``redraw=True``, the default, as filterpy does: the points reflect Q), or the propagated prediction points,
a literal reading of the paper's Eq. 17 (``redraw=False``). They coincide when f is the identity and Q = 0.

Numerical safety: covariances are symmetrised after every update, square roots come from
`safe_cholesky`, and a per-step flag reports every step where a repair was needed.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float

from pdrjax.filters.linalg import safe_cholesky, symmetrize
from pdrjax.filters.sigma_points import DEFAULT_SCHEME, SigmaPointScheme, sigma_points

__all__ = [
    "AdditiveNoiseModel",
    "FilterResult",
    "Prediction",
    "Update",
    "ukf_filter",
    "ukf_predict",
    "ukf_update",
]


class AdditiveNoiseModel(eqx.Module):
    """A nonlinear state-space model with additive Gaussian noise.

    Attributes:
        transition: ``f(x, u) -> x``, state ``(n,)``; ``u`` the step's input (None if no inputs).
        measurement: ``h(x, u) -> y``, measurement ``(m,)``.
        process_cov: ``Q``, ``(n, n)``.
        measurement_cov: ``R``, ``(m, m)``.
    """

    transition: Callable[[Array, Any], Array] = eqx.field(static=True)
    measurement: Callable[[Array, Any], Array] = eqx.field(static=True)
    process_cov: Float[Array, "n n"]
    measurement_cov: Float[Array, "m m"]


class Prediction(eqx.Module):
    """Output of `ukf_predict`: the prior ``N(mean, cov)`` and the propagated sigma points ``(N, n)``."""

    mean: Float[Array, " n"]
    cov: Float[Array, "n n"]
    points: Float[Array, "N n"]
    repaired: Bool[Array, ""]


class Update(eqx.Module):
    """Output of `ukf_update`.

    Attributes:
        mean, cov: the posterior (the prior itself where the measurement was masked or gated).
        innovation: ``y − ŷ⁻``, ``(m,)``.
        innovation_cov: ``P_y``, ``(m, m)``.
        nis: normalised innovation squared ``νᵀ P_y⁻¹ ν`` (χ²(m) when the model is right).
        log_likelihood: ``log N(y; ŷ⁻, P_y)``, 0 where the measurement was not used.
        used: True where the measurement updated the state.
        gated: True where the innovation gate rejected the measurement.
        repaired: True where a covariance needed `safe_cholesky`'s repair.
    """

    mean: Float[Array, " n"]
    cov: Float[Array, "n n"]
    innovation: Float[Array, " m"]
    innovation_cov: Float[Array, "m m"]
    nis: Float[Array, ""]
    log_likelihood: Float[Array, ""]
    used: Bool[Array, ""]
    gated: Bool[Array, ""]
    repaired: Bool[Array, ""]


def _weighted_moments(points: Array, wm: Array, wc: Array) -> tuple[Array, Array]:
    """Unscented mean and deviations ``(N, d)`` of transformed points; covariances are ``devᵀ diag(wc) dev``."""
    mean = wm @ points
    return mean, points - mean[None, :]


def ukf_predict(
    mean: Float[ArrayLike, " n"],
    cov: Float[ArrayLike, "n n"],
    model: AdditiveNoiseModel,
    inputs: Any = None,
    *,
    scheme: SigmaPointScheme = DEFAULT_SCHEME,
) -> Prediction:
    """Time update (paper Eq. 14–16): sigma points through ``f``, weighted mean, covariance plus Q."""
    mean, cov = jnp.asarray(mean), jnp.asarray(cov)
    n = mean.shape[-1]
    wm, wc = scheme.weights(n, mean.dtype)
    sqrt_cov, repaired = safe_cholesky(cov)
    points = jax.vmap(model.transition, in_axes=(0, None))(sigma_points(scheme, mean, sqrt_cov), inputs)
    predicted, deviation = _weighted_moments(points, wm, wc)
    predicted_cov = deviation.T @ (wc[:, None] * deviation) + model.process_cov
    return Prediction(predicted, symmetrize(predicted_cov), points, repaired)


def ukf_update(
    mean: Float[ArrayLike, " n"],
    cov: Float[ArrayLike, "n n"],
    observation: Float[ArrayLike, " m"],
    model: AdditiveNoiseModel,
    inputs: Any = None,
    *,
    scheme: SigmaPointScheme = DEFAULT_SCHEME,
    points: Float[Array, "N n"] | None = None,
    observed: Bool[ArrayLike, ""] = True,
    gate: Float[ArrayLike, ""] | None = None,
) -> Update:
    """Measurement update (paper Eq. 17–23).

    Args:
        mean, cov: the prior ``N(x̂⁻, P⁻)``.
        observation: the measurement ``y``, ``(m,)``.
        model: supplies ``h`` and ``R``.
        inputs: the step's input for ``h``.
        scheme: sigma-point scheme.
        points: sigma points to pass through ``h`` (e.g. `Prediction.points`); default: redraw them from
            the prior.
        observed: False to skip the update (missing or lower-rate measurement).
        gate: if given, skip the update when the NIS exceeds it (e.g. a χ²(m) quantile).

    Returns:
        An `Update`.
    """
    mean, cov, observation = jnp.asarray(mean), jnp.asarray(cov), jnp.asarray(observation)
    n, m = mean.shape[-1], observation.shape[-1]
    wm, wc = scheme.weights(n, mean.dtype)
    repaired = jnp.asarray(False)
    if points is None:
        sqrt_cov, repaired = safe_cholesky(cov)
        points = sigma_points(scheme, mean, sqrt_cov)
    predicted_y, y_deviation = _weighted_moments(
        jax.vmap(model.measurement, in_axes=(0, None))(points, inputs), wm, wc
    )
    x_deviation = points - mean[None, :]
    innovation_cov = symmetrize(y_deviation.T @ (wc[:, None] * y_deviation) + model.measurement_cov)
    cross_cov = x_deviation.T @ (wc[:, None] * y_deviation)
    sqrt_innovation_cov, innovation_repaired = safe_cholesky(innovation_cov)
    observed = jnp.asarray(observed, bool) & jnp.all(jnp.isfinite(observation))
    # A missing measurement (possibly NaN) is replaced before use so that neither values nor gradients
    # of the skipped branch can turn into NaN.
    innovation = jnp.where(observed, observation, predicted_y) - predicted_y

    def solve(rhs):  # P_y⁻¹ rhs through its Cholesky factor
        return jax.scipy.linalg.cho_solve((sqrt_innovation_cov, True), rhs)

    gain = solve(cross_cov.T).T
    whitened = jax.scipy.linalg.solve_triangular(sqrt_innovation_cov, innovation, lower=True)
    nis = whitened @ whitened
    log_det = 2.0 * jnp.sum(jnp.log(jnp.diagonal(sqrt_innovation_cov)))
    log_likelihood = -0.5 * (nis + log_det + m * math.log(2.0 * math.pi))

    gated = observed & (False if gate is None else nis > gate)
    used = observed & ~gated
    posterior_mean = mean + gain @ innovation
    posterior_cov = symmetrize(cov - gain @ innovation_cov @ gain.T)
    return Update(
        mean=jnp.where(used, posterior_mean, mean),
        cov=jnp.where(used, posterior_cov, cov),
        innovation=innovation,
        innovation_cov=innovation_cov,
        nis=nis,
        log_likelihood=jnp.where(used, log_likelihood, 0.0),
        used=used,
        gated=gated,
        repaired=repaired | innovation_repaired,
    )


class FilterResult(eqx.Module):
    """Output of `ukf_filter`, one row per step (time first).

    Attributes:
        means: filtered means ``(T, n)``.
        covs: filtered covariances ``(T, n, n)``.
        predicted_means, predicted_covs: the priors ``(T, n)``, ``(T, n, n)``.
        innovations: ``(T, m)``; innovation_covs ``(T, m, m)``.
        nis: ``(T,)`` normalised innovation squared.
        log_likelihood: ``()`` total log-likelihood of the used measurements (differentiable with
            respect to anything Q, R, f, h depend on).
        used, gated, repaired: ``(T,)`` bool flags (see `Update`).
    """

    means: Float[Array, "T n"]
    covs: Float[Array, "T n n"]
    predicted_means: Float[Array, "T n"]
    predicted_covs: Float[Array, "T n n"]
    innovations: Float[Array, "T m"]
    innovation_covs: Float[Array, "T m m"]
    nis: Float[Array, " T"]
    log_likelihood: Float[Array, ""]
    used: Bool[Array, " T"]
    gated: Bool[Array, " T"]
    repaired: Bool[Array, " T"]


def ukf_filter(
    model: AdditiveNoiseModel,
    initial_mean: Float[ArrayLike, " n"],
    initial_cov: Float[ArrayLike, "n n"],
    observations: Float[ArrayLike, "T m"],
    inputs: Any = None,
    *,
    mask: Bool[ArrayLike, " T"] | None = None,
    scheme: SigmaPointScheme = DEFAULT_SCHEME,
    redraw: bool = True,
    gate: Float[ArrayLike, ""] | None = None,
) -> FilterResult:
    """Run the UKF over a sequence with ``lax.scan`` (predict, then update, at every step).

    Args:
        model: the `AdditiveNoiseModel`.
        initial_mean, initial_cov: the state one step before the first observation.
        observations: ``(T, m)``; a NaN row counts as missing.
        inputs: a pytree whose leaves have a leading ``T`` axis (or None), passed to ``f`` and ``h``.
        mask: ``(T,)`` bool, False where there is no measurement (missing, or a lower rate).
        scheme: sigma-point scheme.
        redraw: redraw the sigma points for the update (True) or reuse the propagated ones (False).
        gate: optional NIS threshold above which a measurement is rejected (and counted in ``gated``).

    Returns:
        A `FilterResult`.
    """
    observations = jnp.asarray(observations)
    num_steps = observations.shape[0]
    mask = jnp.ones(num_steps, bool) if mask is None else jnp.asarray(mask, bool)
    initial_mean, initial_cov = jnp.asarray(initial_mean), jnp.asarray(initial_cov)

    def step(carry, per_step):
        mean, cov = carry
        observation, observed, step_inputs = per_step
        prior = ukf_predict(mean, cov, model, step_inputs, scheme=scheme)
        update = ukf_update(
            prior.mean,
            prior.cov,
            observation,
            model,
            step_inputs,
            scheme=scheme,
            points=None if redraw else prior.points,
            observed=observed,
            gate=gate,
        )
        outputs = (update, prior.mean, prior.cov, prior.repaired)
        return (update.mean, update.cov), outputs

    _, (updates, prior_means, prior_covs, prior_repaired) = jax.lax.scan(
        step, (initial_mean, initial_cov), (observations, mask, inputs)
    )
    return FilterResult(
        means=updates.mean,
        covs=updates.cov,
        predicted_means=prior_means,
        predicted_covs=prior_covs,
        innovations=updates.innovation,
        innovation_covs=updates.innovation_cov,
        nis=updates.nis,
        log_likelihood=jnp.sum(updates.log_likelihood),
        used=updates.used,
        gated=updates.gated,
        repaired=updates.repaired | prior_repaired,
    )
