"""Fit continuous `PdrParams` to recordings with references, by least squares on the relaxed pipeline.

`fit_pdr_params` minimises, over the chosen parameters, the stacked residuals of every recording:

- ``"distance"``: ``(d̂ − d) / d`` with ``d`` the walked distance (identifies τ and, weakly, p);
- ``"end"``: ``(ê − e) / d`` with ``e`` the true end point (``(0, 0)`` for a closed loop), which the
  heading parameters (α, β, λ, the UKF noises, the tilt gain) act on.

The pipeline is `pdrjax.pdr.run_smooth`, vmapped over the recordings; the solver is optimistix's
Levenberg–Marquardt on a bounded parametrisation ``p = lo + (hi − lo) σ(z)``, so every value stays
inside its bounds. Standard errors come from the Gauss–Newton curvature at the solution,
``σ² (JᵀJ)⁻¹`` with ``σ²`` the residual variance, mapped to the parameters' own units.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array

from pdrjax.magnetics import EllipsoidFit
from pdrjax.params import get_path, set_paths
from pdrjax.pdr import Calibration, PdrParams, fit_calibration, preset_params, run, run_smooth
from pdrjax.types import Recording

__all__ = [
    "DEFAULT_BOUNDS",
    "ParameterFit",
    "cross_validate",
    "fit_pdr_params",
    "held_out_rms",
    "random_search",
]

DEFAULT_BOUNDS: dict[str, tuple[float, float]] = {
    "length.tau": (0.05, 1.5),
    "length.exponent": (0.1, 1.0),
    "fusion.alpha": (0.0, 1.0),
    "fusion.beta": (0.0, 1.0),
    "fusion.lam": (0.01, 1.5),
    "steps.threshold_mps2": (0.0, 2.0),
    "steps.min_interval_s": (0.15, 0.8),
    "bias_filter.process_std_uT": (1e-3, 1.0),
    "bias_filter.measurement_std_uT": (0.05, 5.0),
    "alignment.tilt_gain": (0.0, 1.0),
    "alignment.bias_gain": (0.0, 0.05),
}
"""Physically sensible ranges of each fittable parameter, by its path in `PdrParams` (override or add
others with ``bounds=``)."""


TOLERANCE = 1e-6
"""Levenberg–Marquardt's default rtol and atol (`fit_pdr_params`, and the folds of `cross_validate`)."""


@dataclass(frozen=True)
class ParameterFit:
    """Result of `fit_pdr_params`.

    Attributes:
        values, std: the fitted values and their standard errors, by name.
        params: the `PdrParams` with the fitted values set.
        residual_rms: RMS of the residuals at the solution (relative to the distance walked).
        initial_residual_rms: the same at the starting values.
        num_steps: Levenberg–Marquardt iterations.
        converged: whether the solver reported success.
        at_bound: names whose value ended within 0.1 % of the range of a bound (their standard error
            is then not meaningful).
    """

    values: dict[str, float]
    std: dict[str, float]
    params: PdrParams
    residual_rms: float
    initial_residual_rms: float
    num_steps: int
    converged: bool
    at_bound: tuple[str, ...]


def _set_params(params: PdrParams, names: Sequence[str], values) -> PdrParams:
    return set_paths(params, {n: values[i] for i, n in enumerate(names)})


@eqx.filter_jit
def _calibration_fits(recordings: Recording, calibration: Calibration) -> EllipsoidFit:
    """Each recording's calibration fit (module level, so repeated fits of one batch shape compile once)."""
    return jax.vmap(lambda recording: fit_calibration(recording, calibration=calibration))(recordings)


class _Batch(eqx.Module):
    """Recordings, their calibration fits and targets, with a weight per recording: 0 marks a padding
    row (a copy of a real one), so that every fold of a cross-validation has the shape of the whole set
    and reuses one compiled residual, Jacobian and exact score."""

    recordings: Recording
    fits: EllipsoidFit
    distance_m: Array
    end_m: Array | None
    weight: Array

    def take(self, rows: np.ndarray, size: int) -> _Batch:
        """Rows ``rows`` padded to ``size`` with weight-0 copies of the first."""
        index = np.concatenate([rows, np.full(size - len(rows), rows[0])])
        weight = (np.arange(size) < len(rows)).astype(np.asarray(self.weight).dtype)
        picked = jax.tree.map(lambda x: x[index], (self.recordings, self.fits, self.distance_m, self.end_m))
        return _Batch(*picked, weight=jnp.asarray(weight) * self.weight[index])

    def num_residuals(self) -> Array:
        """How many residuals the real (weight-1) recordings contribute."""
        return jnp.sum(self.weight) * (1 if self.end_m is None else 3)

    def residuals(self, distance_m: Array, end_m: Array) -> Array:
        """The stacked, weighted residuals of the module docstring for estimates ``(R,)``, ``(R, 2)``."""
        parts = [self.weight * (distance_m - self.distance_m) / self.distance_m]
        if self.end_m is not None:
            parts.append((self.weight[:, None] * (end_m - self.end_m) / self.distance_m[:, None]).ravel())
        return jnp.concatenate(parts)


def _batch(
    recordings: Recording, targets: Mapping[str, jax.Array], calibration: Calibration, caller: str
) -> _Batch:
    """Check the targets, fit the calibrations once and weigh every recording 1."""
    num = int(np.shape(recordings.acc)[0]) if np.ndim(recordings.acc) == 3 else -1
    if num < 1:
        raise ValueError(f"{caller}: recordings must be a batch (R, T, 3); stack single recordings")
    if "distance_m" not in targets:
        raise ValueError(f"{caller}: targets need 'distance_m' (R,), the walked distance of each recording")
    dtype = recordings.acc.dtype
    distance = jnp.asarray(targets["distance_m"], dtype)
    if distance.shape != (num,) or not bool(jnp.all(distance > 0)):
        raise ValueError(f"{caller}: targets['distance_m'] must be ({num},) positive, got {distance.shape}")
    end = targets.get("end_m")
    if end is not None:
        end = jnp.asarray(end, dtype)
        if end.shape != (num, 2):
            raise ValueError(f"{caller}: targets['end_m'] must be ({num}, 2), got {end.shape}")
    # The calibration fits do not depend on the fitted parameters: fitted once, outside the
    # differentiated residual (differentiating through the inner Levenberg–Marquardt would only cost
    # compile time), and reused by the exact scores.
    fits = _calibration_fits(recordings, calibration)
    return _Batch(recordings, fits, distance, end, jnp.ones(num, dtype))


class _Problem(eqx.Module):
    """The relaxed residuals as a function of the unbounded coordinates ``z`` (``p = lo + (hi − lo) σ(z)``).

    Module-level and with only static fields, so that equal problems are equal to ``jit``: every call,
    fold and refit of one batch shape reuses one compiled solver, residual and Jacobian. Everything that
    varies (the start, the bounds, the recordings and targets) travels as the solver's ``args``; closed-over
    arrays would also be compiled in as constants, and XLA then spends minutes folding a real recording.
    """

    names: tuple[str, ...] = eqx.field(static=True)
    scheme: str = eqx.field(static=True)

    def __call__(self, z, args):
        params, lo, hi, batch = args
        p = _set_params(params, self.names, lo + (hi - lo) * jax.nn.sigmoid(z))
        results = jax.vmap(lambda r, f: run_smooth(r, p, scheme=self.scheme, fit=f))(
            batch.recordings, batch.fits
        )
        return batch.residuals(results.distance_m, results.positions_m[:, -1])


@eqx.filter_jit
def _problem_residuals(problem: _Problem, z, args):
    return problem(z, args)


@eqx.filter_jit
def _problem_jacobian(problem: _Problem, z, args):
    return jax.jacfwd(problem)(z, args)


def _bounds(names, bounds, dtype, caller):
    """``(bounds by name, lo, hi)`` for ``names``, `DEFAULT_BOUNDS` overridden by ``bounds``; a ValueError
    from ``caller`` for an unknown name."""
    bounds = {**DEFAULT_BOUNDS, **(bounds or {})}
    unknown = [n for n in names if n not in bounds]
    if not names or unknown:
        raise ValueError(f"{caller}: names must be among {sorted(bounds)}, got {list(names)}")
    lo = jnp.asarray([bounds[n][0] for n in names], dtype)
    hi = jnp.asarray([bounds[n][1] for n in names], dtype)
    return bounds, lo, hi


def _fit(
    batch: _Batch, names, params: PdrParams, limits, scheme: str, max_steps: int, rtol: float, atol: float
) -> ParameterFit:
    """`fit_pdr_params` on a checked batch; ``limits`` from `_bounds`."""
    dtype = batch.recordings.acc.dtype
    bounds, lo, hi = limits
    start = jnp.asarray([float(get_path(params, n)) for n in names], dtype)
    if bool(jnp.any((start <= lo) | (start >= hi))):
        raise ValueError(
            f"fit_pdr_params: starting values {dict(zip(names, start.tolist(), strict=True))} must lie strictly "
            f"inside the bounds {[bounds[n] for n in names]}"
        )
    problem = _Problem(tuple(names), scheme)
    args = (_strong(params, dtype), lo, hi, batch)
    fraction = (start - lo) / (hi - lo)
    z0 = jnp.log(fraction) - jnp.log1p(-fraction)
    solver = optx.LevenbergMarquardt(rtol=rtol, atol=atol)
    solution = optx.least_squares(problem, solver, z0, args, max_steps=max_steps, throw=False)
    z = solution.value
    values = lo + (hi - lo) * jax.nn.sigmoid(z)
    r = _problem_residuals(problem, z, args)
    jacobian_z = _problem_jacobian(problem, z, args)
    # dp/dz of the bounded map; J_p = J_z / (dp/dz) column by column.
    slope = (hi - lo) * jax.nn.sigmoid(z) * (1 - jax.nn.sigmoid(z))
    jacobian = jacobian_z / jnp.where(slope > 0, slope, jnp.inf)[None, :]
    count = float(batch.num_residuals())  # padding rows have weight 0: residual and Jacobian rows 0
    dof = count - len(names)
    sigma2 = jnp.sum(r**2) / dof if dof > 0 else jnp.nan
    curvature = jacobian.T @ jacobian
    covariance = sigma2 * jnp.linalg.pinv(curvature)
    std = jnp.sqrt(jnp.clip(jnp.diagonal(covariance), 0.0))
    near = (values - lo < 1e-3 * (hi - lo)) | (hi - values < 1e-3 * (hi - lo))
    initial = _problem_residuals(problem, z0, args)
    return ParameterFit(
        values={n: float(v) for n, v in zip(names, values, strict=True)},
        std={n: float(s) for n, s in zip(names, std, strict=True)},
        params=_set_params(params, names, values),
        residual_rms=float(jnp.sqrt(jnp.sum(r**2) / count)),
        initial_residual_rms=float(jnp.sqrt(jnp.sum(initial**2) / count)),
        num_steps=int(solution.stats["num_steps"]),
        converged=bool(solution.result == optx.RESULTS.successful),
        at_bound=tuple(n for n, flag in zip(names, np.asarray(near), strict=True) if flag),
    )


def fit_pdr_params(
    recordings: Recording,
    targets: Mapping[str, jax.Array],
    names: Sequence[str] = ("length.tau",),
    *,
    params: PdrParams | None = None,
    bounds: Mapping[str, tuple[float, float]] | None = None,
    scheme: str = "online",
    max_steps: int = 50,
    rtol: float = TOLERANCE,
    atol: float = TOLERANCE,
) -> ParameterFit:
    """Fit ``names`` of `PdrParams` to a batch of recordings (leading axis: recordings).

    Args:
        recordings: a `Recording` batch ``(R, T, …)`` (e.g. from ``jax.vmap(simulate)`` or stacked loads).
        targets: ``{"distance_m": (R,)}`` walked distances (required: they also scale the end residuals)
            and optionally ``"end_m": (R, 2)`` true end points (zeros for closed loops).
        names: which parameters to fit, by their paths in `PdrParams` (``"length.tau"``, ``"fusion.alpha"``).
        params: starting values, the fixed ones and the strategies (default: the recordings' preset,
            `preset_params`; its relaxation widths shape the relaxed pipeline).
        bounds: ``{name: (lo, hi)}`` overriding `DEFAULT_BOUNDS`.
        scheme: passed to `run_smooth`.
        max_steps, rtol, atol: Levenberg–Marquardt settings.

    Calls with the same names, scheme, solver settings and batch shape reuse one compiled solver,
    residual and Jacobian, whatever the values (start, bounds, recordings, targets).

    Raises:
        ValueError: unknown names, a start outside its bounds, missing or mis-shaped targets.
    """
    params = preset_params(recordings) if params is None else params
    names = list(names)
    limits = _bounds(names, bounds, recordings.acc.dtype, "fit_pdr_params")  # before the calibration fits
    batch = _batch(recordings, targets, params.calibration, "fit_pdr_params")
    return _fit(batch, names, params, limits, scheme, max_steps, rtol, atol)


def _strong(params: PdrParams, dtype) -> PdrParams:
    """Floating leaves as ``dtype`` arrays, not weakly typed: a weak type (a value given as a Python
    float) is part of ``jit``'s cache key, and the fitted values are strongly typed."""
    return jax.tree.map(lambda x: jnp.asarray(x, dtype) if eqx.is_inexact_array(x) else x, params)


def _exact_rms(batch: _Batch, params: PdrParams, scheme: str):
    return _exact_rms_jit(batch, _strong(params, batch.recordings.acc.dtype), scheme)


@eqx.filter_jit
def _exact_rms_jit(batch: _Batch, params: PdrParams, scheme: str):
    # Jitted once at module level with the recordings as arguments: a per-call wrapper or a closure
    # over them would recompile on every call (and fold the recordings in as constants). The
    # calibration fits come with the batch: the exact pipeline does not refit them.
    results = jax.vmap(lambda r, f: run(r, params, scheme=scheme, fit=f))(batch.recordings, batch.fits)
    last = jnp.maximum(results.steps.num_steps - 1, 0)
    final = jnp.take_along_axis(results.positions_m, last[:, None, None], axis=1)[:, 0]
    r = batch.residuals(jnp.sum(results.lengths_m, axis=-1), final)
    return jnp.sqrt(jnp.sum(r**2) / batch.num_residuals())


def _goals(targets: Mapping[str, jax.Array]) -> dict:
    return {k: jnp.asarray(v) for k, v in targets.items() if v is not None}


def held_out_rms(
    recordings: Recording,
    targets: Mapping[str, jax.Array],
    params: PdrParams,
    scheme: str = "online",
) -> float:
    """RMS of the fit's residuals on (other) recordings with the exact pipeline: the held-out score."""
    return float(
        _exact_rms(_batch(recordings, _goals(targets), params.calibration, "held_out_rms"), params, scheme)
    )


def _random_search(batch: _Batch, names, key, num_samples: int, params: PdrParams, limits, scheme: str):
    """`random_search` on a checked batch; ``limits`` from `_bounds`."""
    if num_samples < 1:
        raise ValueError(f"random_search: num_samples must be ≥ 1, got {num_samples}")
    _, lo, hi = limits
    draws = lo[None, :] + (hi - lo)[None, :] * jax.random.uniform(key, (num_samples, len(names)), lo.dtype)
    # One compiled exact score for every candidate: only the values change.
    scores = np.array([float(_exact_rms(batch, _set_params(params, names, v), scheme)) for v in draws])
    best = int(np.nanargmin(scores))
    return _set_params(params, names, draws[best]), float(scores[best])


def random_search(
    recordings: Recording,
    targets: Mapping[str, jax.Array],
    names: Sequence[str],
    *,
    key: jax.Array,
    num_samples: int,
    params: PdrParams | None = None,
    bounds: Mapping[str, tuple[float, float]] | None = None,
    scheme: str = "online",
) -> tuple[PdrParams, float]:
    """The baseline: ``num_samples`` uniform draws inside the bounds, scored with the exact pipeline;
    returns the best `PdrParams` and its training RMS (``num_samples`` pipeline evaluations)."""
    params = preset_params(recordings) if params is None else params
    names = list(names)
    limits = _bounds(names, bounds, recordings.acc.dtype, "random_search")
    batch = _batch(recordings, _goals(targets), params.calibration, "random_search")
    return _random_search(batch, names, key, num_samples, params, limits, scheme)


def cross_validate(
    recordings: Recording,
    targets: Mapping[str, jax.Array],
    names: Sequence[str],
    *,
    folds: int,
    key: jax.Array,
    random_samples: int | None = None,
    params: PdrParams | None = None,
    scheme: str = "online",
    max_steps: int = 50,
) -> list[dict]:
    """K-fold comparison of `fit_pdr_params` with `random_search` on held-out recordings.

    Recording i is in fold ``i mod folds`` (order the recordings to choose the folds, e.g. one
    fold per route). ``max_steps`` goes to the gradient fit. Random search gets the budget the gradient fit used
    (its iterations × (1 + number of parameters), the forward passes of a Jacobian step) unless
    ``random_samples`` is given. Returns one dict per fold and method: ``fold``, ``method``,
    ``train_rms``, ``held_out_rms`` (both with the exact pipeline), ``evaluations``, the fitted values.

    The calibrations are fitted once; every training and held-out set is padded to the size of the
    whole batch with rows of weight 0, so that all folds (and a later `fit_pdr_params` of the whole
    batch) share one compiled fit and one compiled exact score.
    """
    params = preset_params(recordings) if params is None else params
    names = list(names)
    num = int(recordings.acc.shape[0])
    if not 2 <= folds <= num:
        raise ValueError(
            f"cross_validate: folds must lie in [2, {num}] (the number of recordings), got {folds}"
        )
    limits = _bounds(names, None, recordings.acc.dtype, "cross_validate")
    whole = _batch(recordings, _goals(targets), params.calibration, "cross_validate")
    index = np.arange(num)
    rows = []
    for fold in range(folds):
        test, train = index[index % folds == fold], index[index % folds != fold]
        train_batch, test_batch = whole.take(train, num), whole.take(test, num)
        fit = _fit(train_batch, names, params, limits, scheme, max_steps, TOLERANCE, TOLERANCE)
        budget = random_samples or max(1, fit.num_steps * (1 + len(names)))
        searched, searched_rms = _random_search(
            train_batch, names, jax.random.fold_in(key, fold), budget, params, limits, scheme
        )
        for method, fitted, train_rms, evaluations in [
            # Both training scores with the exact pipeline, like the held-out ones (fit.residual_rms
            # is the relaxed pipeline's, which can differ from the exact one by a factor of two).
            (
                "gradient",
                fit.params,
                float(_exact_rms(train_batch, fit.params, scheme)),
                fit.num_steps * (1 + len(names)),
            ),
            ("random", searched, searched_rms, budget),
        ]:
            rows.append(
                {
                    "fold": fold,
                    "method": method,
                    "train_rms": train_rms,
                    "held_out_rms": float(_exact_rms(test_batch, fitted, scheme)),
                    "evaluations": evaluations,
                    **{n: float(get_path(fitted, n)) for n in names},
                }
            )
    return rows
