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
}
"""Physically sensible ranges of each fittable parameter, by its path in `PdrParams` (override or add
others with ``bounds=``)."""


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


def fit_pdr_params(
    recordings: Recording,
    targets: Mapping[str, jax.Array],
    names: Sequence[str] = ("length.tau",),
    *,
    params: PdrParams | None = None,
    bounds: Mapping[str, tuple[float, float]] | None = None,
    scheme: str = "online",
    max_steps: int = 50,
    rtol: float = 1e-6,
    atol: float = 1e-6,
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

    Raises:
        ValueError: unknown names, a start outside its bounds, missing or mis-shaped targets.
    """
    params = preset_params(recordings) if params is None else params
    names = list(names)
    bounds = {**DEFAULT_BOUNDS, **(bounds or {})}
    unknown = [n for n in names if n not in bounds]
    if not names or unknown:
        raise ValueError(f"fit_pdr_params: names must be among {sorted(DEFAULT_BOUNDS)}, got {names}")
    num = int(np.shape(recordings.acc)[0]) if np.ndim(recordings.acc) == 3 else -1
    if num < 1:
        raise ValueError("fit_pdr_params: recordings must be a batch (R, T, 3); stack single recordings")
    if "distance_m" not in targets:
        raise ValueError(
            "fit_pdr_params: targets need 'distance_m' (R,), the walked distance of each recording"
        )
    distance = jnp.asarray(targets["distance_m"], recordings.acc.dtype)
    if distance.shape != (num,) or not bool(jnp.all(distance > 0)):
        raise ValueError(
            f"fit_pdr_params: targets['distance_m'] must be ({num},) positive, got {distance.shape}"
        )
    end = targets.get("end_m")
    if end is not None:
        end = jnp.asarray(end, recordings.acc.dtype)
        if end.shape != (num, 2):
            raise ValueError(f"fit_pdr_params: targets['end_m'] must be ({num}, 2), got {end.shape}")
    dtype = recordings.acc.dtype
    lo = jnp.asarray([bounds[n][0] for n in names], dtype)
    hi = jnp.asarray([bounds[n][1] for n in names], dtype)
    start = jnp.asarray([float(get_path(params, n)) for n in names], dtype)
    if bool(jnp.any((start <= lo) | (start >= hi))):
        raise ValueError(
            f"fit_pdr_params: starting values {dict(zip(names, start.tolist(), strict=True))} must lie strictly "
            f"inside the bounds {[bounds[n] for n in names]}"
        )

    def to_params(z):
        return lo + (hi - lo) * jax.nn.sigmoid(z)

    # The recordings travel as the solver's args, not in a closure: closed-over arrays would be
    # compiled in as constants, and XLA then spends minutes constant-folding a real recording.
    def residuals(z, data):
        batch, fits, distance_m, end_m = data
        p = _set_params(params, names, to_params(z))
        results = jax.vmap(lambda r, f: run_smooth(r, p, scheme=scheme, fit=f))(batch, fits)
        parts = [(results.distance_m - distance_m) / distance_m]
        if end_m is not None:
            parts.append(((results.positions_m[:, -1] - end_m) / distance_m[:, None]).ravel())
        return jnp.concatenate(parts)

    # The calibration fits do not depend on the parameters: fitted once, outside the differentiated
    # residual (differentiating through the inner Levenberg–Marquardt would only cost compile time).
    fits = _calibration_fits(recordings, params.calibration)
    data = (recordings, fits, distance, end)
    fraction = (start - lo) / (hi - lo)
    z0 = jnp.log(fraction) - jnp.log1p(-fraction)
    solver = optx.LevenbergMarquardt(rtol=rtol, atol=atol)
    solution = optx.least_squares(residuals, solver, z0, data, max_steps=max_steps, throw=False)
    z = solution.value
    values = to_params(z)
    residuals_jit = eqx.filter_jit(residuals)  # one compile for both evaluations below
    r = residuals_jit(z, data)
    jacobian_z = eqx.filter_jit(jax.jacfwd(residuals))(z, data)
    # dp/dz of the bounded map; J_p = J_z / (dp/dz) column by column.
    slope = (hi - lo) * jax.nn.sigmoid(z) * (1 - jax.nn.sigmoid(z))
    jacobian = jacobian_z / jnp.where(slope > 0, slope, jnp.inf)[None, :]
    dof = r.size - len(names)
    sigma2 = jnp.sum(r**2) / dof if dof > 0 else jnp.nan
    curvature = jacobian.T @ jacobian
    covariance = sigma2 * jnp.linalg.pinv(curvature)
    std = jnp.sqrt(jnp.clip(jnp.diagonal(covariance), 0.0))
    near = (values - lo < 1e-3 * (hi - lo)) | (hi - values < 1e-3 * (hi - lo))
    return ParameterFit(
        values={n: float(v) for n, v in zip(names, values, strict=True)},
        std={n: float(s) for n, s in zip(names, std, strict=True)},
        params=_set_params(params, names, values),
        residual_rms=float(jnp.sqrt(jnp.mean(r**2))),
        initial_residual_rms=float(jnp.sqrt(jnp.mean(residuals_jit(z0, data) ** 2))),
        num_steps=int(solution.stats["num_steps"]),
        converged=bool(solution.result == optx.RESULTS.successful),
        at_bound=tuple(n for n, flag in zip(names, np.asarray(near), strict=True) if flag),
    )


def _exact_residuals(
    recordings: Recording,
    targets: Mapping[str, jax.Array],
    params: PdrParams,
    scheme: str,
):
    """The fit's residuals, evaluated with the exact pipeline (`run`), vmapped over the recordings."""
    distance = jnp.asarray(targets["distance_m"], recordings.acc.dtype)
    results = jax.vmap(lambda r: run(r, params, scheme=scheme))(recordings)
    parts = [(jnp.sum(results.lengths_m, axis=-1) - distance) / distance]
    if targets.get("end_m") is not None:
        end = jnp.asarray(targets["end_m"], recordings.acc.dtype)
        last = jnp.maximum(results.steps.num_steps - 1, 0)
        final = jnp.take_along_axis(results.positions_m, last[:, None, None], axis=1)[:, 0]
        parts.append(((final - end) / distance[:, None]).ravel())
    return jnp.concatenate(parts)


@eqx.filter_jit
def _exact_rms(recordings: Recording, goals: dict, params: PdrParams, scheme: str):
    # Jitted once at module level with the recordings as arguments: a per-call wrapper or a closure
    # over them would recompile on every call (and fold the recordings in as constants).
    return jnp.sqrt(jnp.mean(_exact_residuals(recordings, goals, params, scheme) ** 2))


def _goals(targets: Mapping[str, jax.Array]) -> dict:
    return {k: jnp.asarray(v) for k, v in targets.items() if v is not None}


def held_out_rms(
    recordings: Recording,
    targets: Mapping[str, jax.Array],
    params: PdrParams,
    scheme: str = "online",
) -> float:
    """RMS of the fit's residuals on (other) recordings with the exact pipeline: the held-out score."""
    return float(_exact_rms(recordings, _goals(targets), params, scheme))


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
    bounds = {**DEFAULT_BOUNDS, **(bounds or {})}
    unknown = [n for n in names if n not in bounds]
    if unknown or num_samples < 1:
        raise ValueError(
            f"random_search: names must be among {sorted(bounds)} and num_samples ≥ 1, got {list(names)}, {num_samples}"
        )
    dtype = recordings.acc.dtype
    lo = jnp.asarray([bounds[n][0] for n in names], dtype)
    hi = jnp.asarray([bounds[n][1] for n in names], dtype)
    draws = lo[None, :] + (hi - lo)[None, :] * jax.random.uniform(key, (num_samples, len(names)), dtype)
    goals = _goals(targets)
    scores = np.array(
        [float(_exact_rms(recordings, goals, _set_params(params, names, v), scheme)) for v in draws]
    )
    best = int(np.nanargmin(scores))
    return _set_params(params, names, draws[best]), float(scores[best])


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
    """
    num = int(recordings.acc.shape[0])
    if not 2 <= folds <= num:
        raise ValueError(
            f"cross_validate: folds must lie in [2, {num}] (the number of recordings), got {folds}"
        )
    index = np.arange(num)
    rows = []
    for fold in range(folds):
        test, train = index[index % folds == fold], index[index % folds != fold]
        take = lambda tree, rows_: jax.tree.map(lambda x: x[rows_], tree)  # noqa: E731
        train_targets = {k: v[train] for k, v in _goals(targets).items()}
        test_targets = {k: v[test] for k, v in _goals(targets).items()}
        train_recordings, test_recordings = take(recordings, train), take(recordings, test)
        fit = fit_pdr_params(
            train_recordings,
            train_targets,
            names,
            params=params,
            scheme=scheme,
            max_steps=max_steps,
        )
        budget = random_samples or max(1, fit.num_steps * (1 + len(names)))
        searched, searched_rms = random_search(
            train_recordings,
            train_targets,
            names,
            key=jax.random.fold_in(key, fold),
            num_samples=budget,
            params=params,
            scheme=scheme,
        )
        for method, fitted, train_rms, evaluations in [
            # Both training scores with the exact pipeline, like the held-out ones (fit.residual_rms
            # is the relaxed pipeline's, which can differ from the exact one by a factor of two).
            (
                "gradient",
                fit.params,
                held_out_rms(train_recordings, train_targets, fit.params, scheme),
                fit.num_steps * (1 + len(names)),
            ),
            ("random", searched, searched_rms, budget),
        ]:
            rows.append(
                {
                    "fold": fold,
                    "method": method,
                    "train_rms": train_rms,
                    "held_out_rms": held_out_rms(test_recordings, test_targets, fitted, scheme),
                    "evaluations": evaluations,
                    **{n: float(get_path(fitted, n)) for n in names},
                }
            )
    return rows
