"""Baseline: the PDR pipeline of `numpy_pipeline.py`, vectorised over walks as a strong NumPy engineer writes it.

The same float64 equations as `numpy_pipeline.run_numpy` (and so as `pdrjax.pdr.run`, schemes
``uncalibrated``, ``initial``, ``online``; see that module's docstring for each one), on W walks at once:
arrays are ``(W, T, 3)`` and the only Python loops run over time, LM iterations, step candidates or step
index, never over walks. The constants, the NumPy helpers that already broadcast over leading axes
(`tilt_from_gravity`, `magnetic_heading`, `wrap_angle`, the Hamilton product `_quat_multiply` on tuples
of arrays, `_roll_pitch_heading` on flattened rows) and the parameter defaults (read from
`pdrjax.params.default_value` there) come from `numpy_pipeline`; what needs a walk axis is written here
once:

1. **ellipsoid fit**: the calibration samples of every walk in one fixed-size masked buffer
   ``(W, N, 3)`` (`calibration_buffer`: `numpy_pipeline.calibration_samples`' even subsampling by
   rank; unused rows carry weight 0), the algebraic quadric start from batched ``(W, 9, 9)`` normal
   equations, then one Levenberg–Marquardt loop over iterations with per-walk damping, acceptance,
   convergence flags and iteration counts (the damped ``(W', 9, 9)`` systems of the walks still
   iterating go to one `numpy.linalg.solve`; a walk that converged or gave up stops changing; the loop
   ends when no walk is left or at the iteration limit). Same stopping rule and fallback (a planar or
   non-converged fit, fewer than 9 or non-finite samples: the raw readings);
2. **online**: the residual-bias UKF as a loop over time on ``w`` ``(W, 3)``, ``P`` ``(W, 3, 3)``,
   batched `numpy.linalg.cholesky`, the update applied where a walk is observed;
3. **alignment**: masked means over the still phase of each walk;
4. **gyro attitude**: the increments ``exp(½ ω dt)`` vectorised over ``(W, T)`` and turned into their
   right-multiplication matrices (in blocks of time), then a loop over time of one batched ``4 × 4``
   product and the normalisation, on the attitudes of all schemes and walks at once ``(K, W, 4)``
   (the schemes only differ by the initial heading);
5. **steps**: `scipy.signal.filtfilt` along the time axis, the moving mean from cumulative sums, strict
   local maxima as array comparisons; the refractory rule ``t − t_last > T_th`` as a loop over the
   rank of the candidate peaks (in time order, per-walk state ``t_last`` and count ``(W,)``: the same
   steps as the per-sample loop, which only acts on candidates); step lengths from per-step minima
   (`numpy.minimum.reduceat`); padded to ``max_steps`` with a mask;
6. **fusion**: Eq. 33 as a loop over step index on ``(K, W)`` states, dead reckoning by ``cumsum``, the
   closed-loop error.

``run_numpy_batch(batch_to_numpy(recordings), scheme)`` takes the leaves of a vmapped pdrjax Recording
batch; `run_numpy_batch_schemes` runs several schemes sharing the calibration fit and the steps, as
`pdrjax.pdr.run_schemes` does. A walk without detected steps gets ``num_steps`` 0 and a NaN closed-loop
error (the per-walk baseline raises). ``python benchmarks/numpy_batched.py`` runs `check_batch`.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import scipy.signal

sys.path.insert(0, str(Path(__file__).resolve().parent))  # numpy_pipeline, when imported from elsewhere

from numpy_pipeline import (
    _PACKED_COLS,
    _PACKED_ROWS,
    ALPHA,
    BETA,
    BIAS_INITIAL_STD_UT,
    CUTOFF_HZ,
    EXPONENT,
    LAM,
    LM_MAX_ITER,
    LM_TOL,
    MIN_INTERVAL_S,
    MIN_THICKNESS,
    SCHEMES,
    TAU,
    THRESHOLD_MPS2,
    WINDOW_S,
    _quat_multiply,
    _roll_pitch_heading,
    _unpack_symmetric,
    magnetic_heading,
    tilt_from_gravity,
    ukf_constants,
    wrap_angle,
)

__all__ = [
    "batch_to_numpy",
    "calibration_buffer",
    "check_batch",
    "run_numpy_batch",
    "run_numpy_batch_schemes",
]

_EPS = np.finfo(np.float64).eps


def batch_to_numpy(recordings) -> dict:
    """A vmapped Recording batch (leaves with a leading walk axis) as a dict of float64 / bool arrays:
    `numpy_pipeline.recording_to_numpy`'s keys, stacked (``fs`` ``(W,)``)."""
    out = {name: np.asarray(getattr(recordings, name), np.float64) for name in ("t", "acc", "gyr", "mag")}
    out["fs"] = np.broadcast_to(np.asarray(recordings.fs, np.float64), out["acc"].shape[:1]).copy()
    for name in ("calibration", "still", "walk", "valid"):
        out[name] = np.asarray(getattr(recordings, name), bool)
    return out


def _masked_mean(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Mean of ``x`` ``(W, T, C)`` over the masked samples of each walk, zeros where none is."""
    count = mask.sum(axis=1)
    total = np.where(mask[..., None], x, 0.0).sum(axis=1)
    return np.where(count[:, None] > 0, total / np.maximum(count, 1)[:, None], 0.0)


# -------------------------------------------------------------------------------------- ellipsoid fit


def calibration_buffer(mag: np.ndarray, mask: np.ndarray, max_samples: int):
    """`numpy_pipeline.calibration_samples` for every walk: ``(W, N, 3)`` samples, ``(W, N)`` row mask.

    ``N = min(max_samples, most masked samples of a walk)``; walk w's first ``n_w`` rows are its masked
    samples, or ``max_samples`` of them evenly spaced by rank, in time order.
    """
    num_walks = mask.shape[0]
    count = mask.sum(axis=1)
    rows, cols = np.nonzero(mask)
    order = np.zeros((num_walks, max(int(count.max()), 1)), np.int64)  # order[w, r]: the r-th masked sample
    order[rows, (np.cumsum(mask, axis=1) - 1)[rows, cols]] = cols
    used_count = np.minimum(count, max_samples)
    j = np.arange(max(int(used_count.max()), 1))
    rank = np.where(count[:, None] > max_samples, (j * count[:, None]) // max_samples, j)
    used = j < used_count[:, None]
    index = np.take_along_axis(order, np.where(used, rank, 0), axis=1)
    return np.take_along_axis(mag, index[..., None], axis=1), used


def _algebraic_start(u: np.ndarray) -> np.ndarray:
    """`numpy_pipeline._algebraic_start` on ``(W, N, 3)`` (unused rows zero: they add nothing)."""
    x, y, z = u[..., 0], u[..., 1], u[..., 2]
    design = np.stack([x * x, y * y, z * z, 2 * x * y, 2 * x * z, 2 * y * z, 2 * x, 2 * y, 2 * z], axis=-1)
    gram = np.matmul(design.transpose(0, 2, 1), design)
    trace = np.trace(gram, axis1=1, axis2=2)
    theta = np.linalg.solve(gram + (_EPS * trace)[:, None, None] * np.eye(9), design.sum(axis=1)[..., None])
    theta = theta[..., 0]
    quadric, linear = _unpack_symmetric(theta[:, :6]), theta[:, 6:]
    centre = -np.linalg.solve(quadric + _EPS * np.eye(3), linear[..., None])[..., 0]
    level = 1.0 + np.sum(np.matmul(centre[:, None, :], quadric)[:, 0] * centre, axis=1)
    eigenvalues, eigenvectors = np.linalg.eigh(quadric / level[:, None, None])
    good = (
        np.all(eigenvalues > 0, axis=1)
        & np.all(np.isfinite(eigenvalues), axis=1)
        & np.all(np.isfinite(centre), axis=1)
    )
    with np.errstate(invalid="ignore"):
        shape = np.matmul(eigenvectors * np.sqrt(eigenvalues)[:, None, :], eigenvectors.transpose(0, 2, 1))
    start = np.concatenate([centre, shape[:, _PACKED_ROWS, _PACKED_COLS]], axis=1)
    unit_sphere = np.array([0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0])
    return np.where(good[:, None], start, unit_sphere)


def _radial(params: np.ndarray, u: np.ndarray, used: np.ndarray):
    """`numpy_pipeline._radial` on ``(W, 9)``, ``(W, N, 3)``: residual ``(W, N)``, Jacobian ``(W, N, 9)``,
    both zero on the unused rows."""
    shape = _unpack_symmetric(params[:, 3:])
    d = u - params[:, None, :3]
    z = np.matmul(d, shape)
    norm = np.sqrt(np.sum(z * z, axis=-1))
    residual = np.where(used, norm - 1.0, 0.0)
    zs = np.matmul(z, shape)
    columns = [-zs[..., i] for i in range(3)]
    columns += [z[..., i] * d[..., i] for i in range(3)]
    columns += [z[..., j] * d[..., k] + z[..., k] * d[..., j] for j, k in ((0, 1), (0, 2), (1, 2))]
    jac = np.stack(columns, axis=-1) / np.where(norm > 0, norm, 1.0)[..., None]
    return residual, np.where(used[..., None], jac, 0.0)


def _normal_equations(residual: np.ndarray, jac: np.ndarray):
    jac_t = jac.transpose(0, 2, 1)
    return (
        np.matmul(jac_t, jac),
        np.matmul(jac_t, residual[..., None])[..., 0],
        np.sum(residual * residual, 1),
    )


def _levenberg_marquardt(params: np.ndarray, u: np.ndarray, used: np.ndarray, active: np.ndarray):
    """`numpy_pipeline._levenberg_marquardt` for every walk at once: a loop over iterations, per-walk
    damping and flags; only the ``active`` walks iterate. Returns (params, converged, steps)."""
    params = params.copy()
    normal, gradient, cost = _normal_equations(*_radial(params, u, used))
    num_walks = params.shape[0]
    damping = np.full(num_walks, 1e-3)
    converged = np.zeros(num_walks, bool)
    steps = np.full(num_walks, LM_MAX_ITER)
    active = active.copy()
    diagonal = np.arange(9)
    for step in range(1, LM_MAX_ITER + 1):
        a = np.flatnonzero(active)
        if a.size == 0:
            break
        lhs = normal[a]
        lhs[:, diagonal, diagonal] += damping[a, None] * lhs[:, diagonal, diagonal]
        delta = np.linalg.solve(lhs, -gradient[a][..., None])[..., 0]
        candidate = params[a] + delta
        new_residual, new_jac = _radial(candidate, u[a], used[a])
        new_cost = np.sum(new_residual * new_residual, axis=1)
        old_cost = cost[a]
        accept = new_cost <= old_cost
        small_step = np.all(np.abs(delta) <= LM_TOL + LM_TOL * np.abs(candidate), axis=1)
        small_change = np.abs(old_cost - new_cost) <= LM_TOL + LM_TOL * old_cost
        taken = a[accept]
        params[taken] = candidate[accept]
        normal[taken], gradient[taken], cost[taken] = _normal_equations(new_residual[accept], new_jac[accept])
        damping[taken] = np.maximum(damping[taken] / 10.0, 1e-12)
        done = a[accept & small_step & small_change]
        converged[done], steps[done], active[done] = True, step, False
        rejected = a[~accept]
        damping[rejected] *= 10.0
        active[rejected[damping[rejected] > 1e12]] = False  # gives up: not converged, LM_MAX_ITER steps
    return params, converged, steps


def fit_ellipsoid_batch(samples: np.ndarray, used: np.ndarray) -> dict:
    """`numpy_pipeline.fit_ellipsoid` of each walk's used rows: ``ok`` ``(W,)``, ``A`` ``(W, 3, 3)``,
    ``b`` ``(W, 3)``, ``field`` / ``thickness`` ``(W,)``, ``num_steps`` ``(W,)`` (gauge: A SPD, det A = 1)."""
    num_walks = samples.shape[0]
    count = used.sum(axis=1)
    valid = (count >= 9) & np.all(np.isfinite(samples) | ~used[..., None], axis=(1, 2))
    if not valid.any():
        nan = np.full(num_walks, np.nan)
        return {
            "ok": np.zeros(num_walks, bool),
            "A": np.full((num_walks, 3, 3), np.nan),
            "b": np.full((num_walks, 3), np.nan),
            "field": nan,
            "thickness": nan,
            "num_steps": np.zeros(num_walks, np.int64),
        }
    # A walk that cannot be fitted borrows a valid walk's samples (so every batched solve is well posed),
    # takes no LM step and is reported not ok.
    donor = int(np.argmax(valid))
    samples = np.where(valid[:, None, None], samples, samples[donor])
    used = np.where(valid[:, None], used, used[donor])
    count = used.sum(axis=1)
    mean = np.where(used[..., None], samples, 0.0).sum(axis=1) / count[:, None]
    centred = np.where(used[..., None], samples - mean[:, None, :], 0.0)
    principal = np.linalg.eigvalsh(np.matmul(centred.transpose(0, 2, 1), centred) / count[:, None, None])
    scale = np.sqrt(principal.sum(axis=1))
    with np.errstate(divide="ignore", invalid="ignore"):
        thickness = np.sqrt(np.maximum(principal[:, 0], 0.0) / principal[:, 2])
    u = centred / scale[:, None, None]
    params, converged, steps = _levenberg_marquardt(_algebraic_start(u), u, used, valid)
    eigenvalues, eigenvectors = np.linalg.eigh(_unpack_symmetric(params[:, 3:]))
    unit_a = np.matmul(eigenvectors * np.abs(eigenvalues)[:, None, :], eigenvectors.transpose(0, 2, 1))
    unit_a = unit_a / scale[:, None, None]
    field = np.cbrt(np.linalg.det(unit_a)) ** -1
    ok = valid & converged & (thickness >= MIN_THICKNESS)
    b = mean + scale[:, None] * params[:, :3]
    return {
        "ok": ok,
        "A": unit_a * field[:, None, None],
        "b": b,
        "field": field,
        "thickness": thickness,
        "num_steps": np.where(valid, steps, 0),
    }


# ------------------------------------------------------------------------------------ residual-bias UKF


def track_residual_bias(field: np.ndarray, mask: np.ndarray, reference_field: np.ndarray) -> np.ndarray:
    """`numpy_pipeline.track_residual_bias` of every walk: ``ŵ`` ``(W, T, 3)``, a loop over time on
    ``(W, 3)`` / ``(W, 3, 3)`` states (batched Cholesky), updated where a walk is observed."""
    n = 3
    offsets, weights, process, measurement_var, observation = ukf_constants(reference_field)
    num_walks, num = field.shape[:2]
    w = np.zeros((num_walks, n))
    cov = np.broadcast_to(BIAS_INITIAL_STD_UT**2 * np.eye(n), (num_walks, n, n)).copy()
    observed = (mask & np.all(np.isfinite(field), axis=2)).T.copy()  # (T, W)
    any_observed, all_observed = observed.any(axis=1).tolist(), observed.all(axis=1).tolist()
    field_t = np.ascontiguousarray(field.transpose(1, 0, 2))  # (T, W, 3): contiguous rows per sample
    out = np.empty((num, num_walks, n))
    with np.errstate(invalid="ignore"):
        for k in range(num):
            cov = cov + process  # prediction: identity transition
            if any_observed[k]:
                deviations = np.matmul(offsets, np.linalg.cholesky(cov).transpose(0, 2, 1))  # (W, 7, 3)
                residual = field_t[k][:, None, :] - (w[:, None, :] + deviations)
                heights = np.sum(residual * residual, axis=2)  # |M − χ_j|²
                predicted = heights @ weights
                dy = heights - predicted[:, None]
                innovation_var = (dy * dy) @ weights + measurement_var
                gain = np.matmul((weights * dy)[:, None, :], deviations)[:, 0] / innovation_var[:, None]
                new_w = w + gain * (observation - predicted)[:, None]
                new_cov = cov - innovation_var[:, None, None] * (gain[:, :, None] * gain[:, None, :])
                if all_observed[k]:
                    w, cov = new_w, new_cov
                else:
                    obs = observed[k]
                    w = np.where(obs[:, None], new_w, w)
                    cov = np.where(obs[:, None, None], new_cov, cov)
            out[k] = w
    return out.transpose(1, 0, 2)


# ------------------------------------------------------------------------------------------- attitude


def _quat_from_euler(roll: np.ndarray, pitch: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """`numpy_pipeline._quat_from_euler` on arrays: ``(..., 4)``, w ≥ 0."""
    zero = np.zeros(np.broadcast_shapes(np.shape(roll), np.shape(pitch), np.shape(heading)))
    qz = (np.cos(-0.5 * heading) + zero, zero, zero, np.sin(-0.5 * heading) + zero)
    qx = (np.cos(0.5 * pitch) + zero, np.sin(0.5 * pitch) + zero, zero, zero)
    qy = (np.cos(0.5 * roll) + zero, zero, np.sin(0.5 * roll) + zero, zero)
    q = np.stack(_quat_multiply(_quat_multiply(qz, qx), qy), axis=-1)
    return np.where(q[..., :1] < 0, -q, q)


def _right_product_matrices(d: np.ndarray) -> np.ndarray:
    """``R(d)`` with ``q ⊗ d = R(d) q`` (Hamilton, scalar first) for increments ``(..., 4)``: ``(..., 4, 4)``."""
    dw, dx, dy, dz = d[..., 0], d[..., 1], d[..., 2], d[..., 3]
    rows = [(dw, -dx, -dy, -dz), (dx, dw, dz, -dy), (dy, -dz, dw, dx), (dz, dy, -dx, dw)]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def gyro_attitude(
    initial: np.ndarray,
    gyr: np.ndarray,
    dt: np.ndarray,
    bias: np.ndarray,
    start: np.ndarray,
    block: int = 1024,
) -> np.ndarray:
    """`numpy_pipeline.gyro_attitude` for K initial attitudes of each of W walks: ``initial`` ``(K, W, 4)``,
    ``gyr`` ``(W, T, 3)``, ``dt`` ``(W,)``, ``bias`` ``(W, 3)``, ``start`` ``(W,)``. Returns the attitude
    time-major, ``(T, K, W, 4)``: ``initial`` up to ``start``, then ``q_{k+1} = q_k ⊗ exp(½ (ω_k − bias) dt)``
    normalised, as one batched ``4 × 4`` product per sample."""
    rotvec = (gyr - bias[:, None, :]) * dt[:, None, None]
    theta2 = np.sum(rotvec * rotvec, axis=2)
    small = theta2 < _EPS**0.5
    theta = np.sqrt(np.where(small, 1.0, theta2))
    cos_half = np.where(small, 1.0 - theta2 / 8.0 + theta2**2 / 384.0, np.cos(0.5 * theta))
    sin_ratio = np.where(small, 0.5 - theta2 / 48.0 + theta2**2 / 3840.0, np.sin(0.5 * theta) / theta)
    increments = np.concatenate([cos_half[..., None], sin_ratio[..., None] * rotvec], axis=2)  # (W, T, 4)
    num = gyr.shape[1]
    attitude = np.empty((num, *initial.shape))
    first, last = int(start.min()), int(start.max())
    attitude[: first + 1] = initial
    q = initial[..., None].copy()  # (K, W, 4, 1)
    product = np.empty_like(q)
    inv = np.empty((*initial.shape[:2], 1, 1))
    for b0 in range(first, num - 1, block):
        right = np.ascontiguousarray(
            _right_product_matrices(increments[:, b0 : min(b0 + block, num - 1)]).swapaxes(0, 1)
        )
        for j in range(right.shape[0]):
            k = b0 + j
            np.matmul(right[j], q, out=product)
            np.matmul(product.swapaxes(-1, -2), product, out=inv)
            np.divide(1.0, np.sqrt(inv, out=inv), out=inv)
            np.multiply(product, inv, out=product)
            if k < last:  # some walks have not started: they keep their initial attitude
                np.copyto(q, product, where=(k >= start)[None, :, None, None])
            else:
                q, product = product, q
            attitude[k + 1] = q[..., 0]
    return attitude


# ---------------------------------------------------------------------------------------------- steps


def detect_steps(acc: np.ndarray, fs: np.ndarray, mask: np.ndarray, max_steps: int):
    """`numpy_pipeline.detect_steps` of every walk: step indices ``(W, S)`` (0-padded), their mask, and
    the filtered magnitude ``(W, T)``; ``S`` is the most steps of a walk (at most ``max_steps``)."""
    magnitude = np.linalg.norm(acc, axis=2)
    filtered = np.empty_like(magnitude)
    for rate in np.unique(fs):  # one filter per sample rate (a batch normally has one)
        same = fs == rate
        b, a = scipy.signal.butter(2, CUTOFF_HZ / (rate / 2.0))
        filtered[same] = scipy.signal.filtfilt(b, a, magnitude[same], axis=1)
    num_walks, num = filtered.shape
    half = np.round(0.5 * WINDOW_S * fs).astype(np.int64)[:, None]
    weights = mask.astype(np.float64)
    zeros = np.zeros((num_walks, 1))
    csum = np.concatenate([zeros, np.cumsum(filtered * weights, axis=1)], axis=1)
    ccount = np.concatenate([zeros, np.cumsum(weights, axis=1)], axis=1)
    k = np.arange(num)
    lo, hi = np.clip(k - half, 0, num), np.clip(k + half + 1, 0, num)

    def window(c):
        return np.take_along_axis(c, hi, axis=1) - np.take_along_axis(c, lo, axis=1)

    level = window(csum) / np.maximum(window(ccount), 1.0) + THRESHOLD_MPS2
    candidate = np.zeros((num_walks, num), bool)
    centre = filtered[:, 1:-1]
    candidate[:, 1:-1] = (
        (centre > filtered[:, :-2])
        & (centre > filtered[:, 2:])
        & (centre > level[:, 1:-1])
        & mask[:, 1:-1]
        & mask[:, :-2]
        & mask[:, 2:]
    )
    # The candidates of each walk in time order, padded: (W, C).
    rows, cols = np.nonzero(candidate)
    count = candidate.sum(axis=1)
    rank = np.arange(rows.size) - np.repeat(np.cumsum(count) - count, count)
    width = max(int(count.max()), 1)
    times = np.full((num_walks, width), np.nan)
    times[rows, rank] = cols / fs[rows]
    index_c = np.zeros((num_walks, width), np.int64)
    index_c[rows, rank] = cols
    # Refractory rule, a loop over candidate rank with per-walk state (NaN times: no candidate, never taken).
    last = np.full(num_walks, -np.inf)
    taken_count = np.zeros(num_walks, np.int64)
    taken = np.zeros((num_walks, width), bool)
    for j in range(width):
        t = times[:, j]
        take = (t - last > MIN_INTERVAL_S) & (taken_count < max_steps)
        last = np.where(take, t, last)
        taken_count += take
        taken[:, j] = take
    rows, ranks = np.nonzero(taken)
    steps = taken.sum(axis=1)
    slot = np.arange(rows.size) - np.repeat(np.cumsum(steps) - steps, steps)
    width = max(int(steps.max()), 1)
    index = np.zeros((num_walks, width), np.int64)
    index[rows, slot] = index_c[rows, ranks]
    return index, np.arange(width) < steps[:, None], filtered


def step_lengths(index: np.ndarray, step_mask: np.ndarray, filtered: np.ndarray) -> np.ndarray:
    """``τ (A_max − A_min)^p`` ``(W, S)`` (0 on padding), A_min over the samples after the previous step up
    to this one: one `numpy.minimum.reduceat` over all walks' segments."""
    num = filtered.shape[1]
    steps = step_mask.sum(axis=1)
    rows, slot = np.nonzero(step_mask)
    lengths = np.zeros(step_mask.shape)
    if rows.size == 0:
        return lengths
    ends = index[rows, slot] + 1  # segment s: [previous step + 1, step + 1)
    begins = np.where(slot > 0, index[rows, np.maximum(slot - 1, 0)] + 1, 0)
    offset = rows * num
    # reduceat over [begin_s, begin_{s+1}); after each walk's last step, its end closes its segment.
    last = np.cumsum(steps)[steps > 0]
    bounds = np.insert(begins + offset, last, (ends + offset)[last - 1])
    is_begin = np.ones(bounds.size, bool)
    is_begin[last + np.arange(last.size)] = False
    minimum = np.minimum.reduceat(filtered.ravel(), bounds)[is_begin]
    swing = filtered[rows, index[rows, slot]] - minimum
    lengths[rows, slot] = TAU * np.maximum(swing, 0.0) ** EXPONENT
    return lengths


# ---------------------------------------------------------------------------------------------- fusion


def fuse_heading(gyro_heading, mag_heading, initial_heading, initial_gyro, initial_mag, mask) -> np.ndarray:
    """`numpy_pipeline.fuse_heading` (Eq. 33) on ``(..., S)`` headings: a loop over step index with
    ``(...)`` states, frozen on padding steps."""
    weight = BETA / (ALPHA + BETA)
    heading = np.asarray(initial_heading, np.float64)
    previous_gyro, previous_mag = initial_gyro, initial_mag
    out = np.empty(np.shape(gyro_heading))
    for s in range(out.shape[-1]):
        psi_g, psi_m = gyro_heading[..., s], mag_heading[..., s]
        d_gyro = wrap_angle(psi_g - previous_gyro)
        d_mag = wrap_angle(psi_m - previous_mag)
        previous_gyro, previous_mag = psi_g, psi_m
        predicted = heading + d_gyro
        gate = (np.abs(d_mag) <= np.abs(d_gyro)) & (np.abs(wrap_angle(psi_m - heading)) < LAM)
        fused = np.where(
            gate, wrap_angle(predicted + weight * wrap_angle(psi_m - predicted)), wrap_angle(predicted)
        )
        heading = np.where(mask[..., s], fused, heading)
        out[..., s] = heading
    return out


# ------------------------------------------------------------------------------------------- pipeline


def run_numpy_batch_schemes(
    batch: dict, schemes=SCHEMES, max_steps: int = 1024, max_calibration_samples: int = 4096
) -> dict:
    """`run_numpy_batch` for several schemes, sharing the calibration fit and the steps (which do not depend
    on the scheme; `pdrjax.pdr.run_schemes` shares them too): ``{scheme: result}``."""
    unknown = [s for s in schemes if s not in SCHEMES]
    if unknown:
        raise ValueError(f"run_numpy_batch: schemes must be among {SCHEMES}, got {unknown}")
    acc, gyr, mag = batch["acc"], batch["gyr"], batch["mag"]
    num_walks, num = acc.shape[:2]
    fs = np.broadcast_to(np.asarray(batch["fs"], np.float64), (num_walks,))
    valid = batch["valid"]
    walk = batch["walk"] & valid
    if not walk.any(axis=1).all():
        raise ValueError(
            f"run_numpy_batch: walks {np.flatnonzero(~walk.any(axis=1)).tolist()} have no walk phase"
        )
    first_walk = np.argmax(walk, axis=1)
    still = batch["still"] & valid & (np.arange(num) < first_walk[:, None])

    samples, used = calibration_buffer(mag, batch["calibration"] & valid, max_calibration_samples)
    fit = fit_ellipsoid_batch(samples, used)
    ok = fit["ok"]
    if ok.any():
        calibrated = np.where(
            ok[:, None, None], np.matmul(mag - fit["b"][:, None, :], fit["A"].transpose(0, 2, 1)), mag
        )
    else:
        calibrated = mag
    fields = []
    for scheme in schemes:
        field = mag if scheme == "uncalibrated" else calibrated
        if scheme == "online":
            reference = np.where(ok, fit["field"], np.mean(np.linalg.norm(mag, axis=2), axis=1))
            field = field - track_residual_bias(field, walk, reference)
        fields.append(field)

    gyro_bias = _masked_mean(gyr, still)
    roll0, pitch0 = tilt_from_gravity(_masked_mean(acc, still))
    heading0 = np.stack([magnetic_heading(_masked_mean(f, still), roll0, pitch0) for f in fields])  # (K, W)

    index, step_mask, filtered = detect_steps(acc, fs, walk, max_steps)
    lengths = step_lengths(index, step_mask, filtered)
    attitude = gyro_attitude(_quat_from_euler(roll0, pitch0, heading0), gyr, 1.0 / fs, gyro_bias, first_walk)
    walks = np.arange(num_walks)
    at_steps = attitude[index, :, walks[:, None]].transpose(2, 0, 1, 3)  # (K, W, S, 4)
    roll, pitch, gyro_heading = (
        v.reshape(at_steps.shape[:3]) for v in _roll_pitch_heading(at_steps.reshape(-1, 4))
    )
    field_at_steps = np.stack([np.take_along_axis(f, index[..., None], axis=1) for f in fields])
    mag_heading = magnetic_heading(field_at_steps, roll, pitch)
    at_start = attitude[first_walk, :, walks].transpose(1, 0, 2)  # (K, W, 4)
    gyro_at_start = _roll_pitch_heading(at_start.reshape(-1, 4))[2].reshape(at_start.shape[:2])
    heading = fuse_heading(gyro_heading, mag_heading, heading0, gyro_at_start, heading0, step_mask)

    positions = np.cumsum(np.stack([lengths * np.sin(heading), lengths * np.cos(heading)], axis=-1), axis=-2)
    num_steps = step_mask.sum(axis=1)
    with np.errstate(invalid="ignore"):
        closed_loop = (
            100.0 * np.linalg.norm(positions[..., -1, :], axis=-1) / np.maximum(lengths.sum(axis=-1), 1e-9)
        )
    closed_loop = np.where(num_steps > 0, closed_loop, np.nan)
    pad = max_steps - step_mask.shape[1]
    padded_mask = np.pad(step_mask, ((0, 0), (0, pad)))
    results = {}
    for s, scheme in enumerate(schemes):
        results[scheme] = {
            "closed_loop_percent": closed_loop[s],
            "num_steps": num_steps,
            "positions_m": np.pad(positions[s], ((0, 0), (0, pad), (0, 0)), mode="edge"),
            "mask": padded_mask,
            "lengths_m": np.pad(lengths, ((0, 0), (0, pad))),
            "heading_rad": np.pad(heading[s], ((0, 0), (0, pad)), mode="edge"),
            "fit_ok": ok,
        }
    return results


def run_numpy_batch(
    batch: dict, scheme: str, max_steps: int = 1024, max_calibration_samples: int = 4096
) -> dict:
    """The PDR pipeline on W stacked recordings (`batch_to_numpy`), vectorised over walks.

    Returns ``closed_loop_percent`` ``(W,)``, ``num_steps`` ``(W,)``, ``positions_m`` ``(W, max_steps, 2)``
    (after each step; padding rows repeat the end point, as pdrjax's), its ``mask`` ``(W, max_steps)``,
    and ``lengths_m`` / ``heading_rad`` / ``fit_ok`` for inspection.
    """
    if scheme not in SCHEMES:
        raise ValueError(f"run_numpy_batch: scheme must be one of {SCHEMES}, got {scheme!r}")
    return run_numpy_batch_schemes(batch, (scheme,), max_steps, max_calibration_samples)[scheme]


# ------------------------------------------------------------------------------------------ self-check


def check_batch(num_walks: int = 4, rtol: float = 1e-6, tolerance_percent: float = 1.0) -> bool:
    """`run_numpy_batch` against `numpy_pipeline.run_numpy` walk by walk, and against `pdrjax.pdr.run`.

    Walk i is ``simulate(Scenario(calibration_s=10, still_s=2, walk_s=20, max_steps=64), key=PRNGKey(i))``,
    simulated vmapped as `bench_montecarlo.py` does, float64. Passes when, for every scheme and walk, the
    batched and per-walk step counts and fit flags are equal and the closed-loop errors agree to ``rtol``
    relative (the same float64 equations), and pdrjax's step counts are equal with end points within
    ``tolerance_percent`` of the distance (as `numpy_pipeline.check`).
    """
    import time

    import jax

    jax.config.update("jax_enable_x64", True)
    from numpy_pipeline import calibration_samples, recording_to_numpy, run_numpy

    import pdrjax.pdr
    import pdrjax.sim

    scenario = pdrjax.sim.Scenario(calibration_s=10.0, still_s=2.0, walk_s=20.0, max_steps=64)
    max_steps = scenario.max_steps
    keys = jax.numpy.stack([jax.random.PRNGKey(i) for i in range(num_walks)])
    recordings, _ = jax.vmap(lambda k: pdrjax.sim.simulate(scenario, key=k))(keys)
    recordings = jax.device_get(recordings)
    batch = batch_to_numpy(recordings)
    print(
        f"check_batch: {num_walks} walks of {scenario.num_samples} samples (10 s calibration, 2 s still, "
        f"20 s walk, max_steps {max_steps}), float64"
    )
    ok = True
    # The calibration buffer is calibration_samples of each walk.
    samples, used = calibration_buffer(batch["mag"], batch["calibration"] & batch["valid"], 4096)
    for w in range(num_walks):
        mask = batch["calibration"][w] & batch["valid"][w]
        ok &= bool(np.array_equal(samples[w][used[w]], calibration_samples(batch["mag"][w], mask, 4096)))
    print(f"calibration buffer equal to calibration_samples per walk: {ok}")

    start = time.perf_counter()
    batched = run_numpy_batch_schemes(batch, SCHEMES, max_steps=max_steps)
    batch_s = time.perf_counter() - start
    walk_s = 0.0
    print(
        f"{'walk':>4s} {'scheme':>12s} {'steps b':>7s} {'steps w':>7s} {'steps jax':>9s} {'fit b/w':>7s} "
        f"{'CL% batched':>12s} {'CL% per-walk':>12s} {'rel diff':>9s} {'|d pos| m':>9s} "
        f"{'CL% jax':>8s} {'|d end| jax m':>13s} {'% of dist':>9s}"
    )
    worst_rel, worst_pos, worst_jax = 0.0, 0.0, 0.0
    for w in range(num_walks):
        host = jax.tree.map(lambda x, w=w: x[w], recordings)
        rec = recording_to_numpy(host)
        recording = jax.tree.map(jax.numpy.asarray, host)
        for scheme in SCHEMES:
            start = time.perf_counter()
            ours = run_numpy(rec, scheme, max_steps=max_steps)
            walk_s += time.perf_counter() - start
            reference = pdrjax.pdr.run(recording, scheme=scheme, max_steps=max_steps)
            b = batched[scheme]
            steps_b, steps_w = int(b["num_steps"][w]), ours["num_steps"]
            steps_jax = int(reference.steps.num_steps)
            cl_b, cl_w = float(b["closed_loop_percent"][w]), ours["closed_loop_percent"]
            rel = abs(cl_b - cl_w) / max(abs(cl_w), 1e-300)
            same = steps_b == steps_w
            pos = (
                float(np.max(np.abs(b["positions_m"][w, :steps_w] - ours["positions_m"]))) if same else np.inf
            )
            end_jax = np.asarray(reference.positions_m)[steps_jax - 1]
            gap = float(np.linalg.norm(ours["positions_m"][-1] - end_jax))
            percent = 100.0 * gap / float(np.sum(ours["lengths_m"]))
            row_ok = (
                same
                and bool(b["fit_ok"][w]) == ours["fit_ok"]
                and rel <= rtol
                and steps_jax == steps_w
                and percent <= tolerance_percent
            )
            ok &= row_ok
            worst_rel, worst_pos, worst_jax = (
                max(worst_rel, rel),
                max(worst_pos, pos),
                max(worst_jax, percent),
            )
            fit_flags = f"{int(b['fit_ok'][w])}/{int(ours['fit_ok'])}"
            print(
                f"{w:4d} {scheme:>12s} {steps_b:7d} {steps_w:7d} {steps_jax:9d} {fit_flags:>7s} "
                f"{cl_b:12.6f} {cl_w:12.6f} {rel:9.1e} {pos:9.1e} {float(reference.closed_loop_percent):8.3f} "
                f"{gap:13.2e} {percent:9.2e}" + ("" if row_ok else "  MISMATCH")
            )
    # Ragged masks (per-walk calibration counts, a failed fit, later walk starts) and a subsampled calibration
    # phase: batched against per-walk only.
    ragged = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in batch.items()}
    calibration_index = [np.flatnonzero(m) for m in ragged["calibration"]]
    for w in range(num_walks):
        if w % 4 == 1:  # the second half of the calibration phase only
            ragged["calibration"][w, calibration_index[w][: calibration_index[w].size // 2]] = False
        elif w % 4 == 2:  # 5 calibration samples: no fit, the raw readings
            ragged["calibration"][w, calibration_index[w][5:]] = False
        elif w % 4 == 3:  # the walk phase starts 1.5 s later
            ragged["walk"][w, np.flatnonzero(ragged["walk"][w])[:150]] = False
    ragged_b = run_numpy_batch_schemes(ragged, SCHEMES, max_steps=max_steps, max_calibration_samples=700)
    for w in range(num_walks):
        rec = {k: (v[w] if isinstance(v, np.ndarray) else v) for k, v in ragged.items()}
        rec["fs"] = float(ragged["fs"][w])
        for scheme in SCHEMES:
            ours = run_numpy(rec, scheme, max_steps=max_steps, max_calibration_samples=700)
            b = ragged_b[scheme]
            same = int(b["num_steps"][w]) == ours["num_steps"] and bool(b["fit_ok"][w]) == ours["fit_ok"]
            rel = abs(float(b["closed_loop_percent"][w]) - ours["closed_loop_percent"]) / abs(
                ours["closed_loop_percent"]
            )
            pos = (
                float(np.max(np.abs(b["positions_m"][w, : ours["num_steps"]] - ours["positions_m"])))
                if same
                else np.inf
            )
            ok &= same and rel <= rtol
            worst_rel, worst_pos = max(worst_rel, rel), max(worst_pos, pos)
            if not (same and rel <= rtol):
                print(f"ragged masks: walk {w} {scheme} MISMATCH (steps, fit flag or closed loop)")
    fits = ", ".join(f"{int(f)}" for f in ragged_b["initial"]["fit_ok"])
    print(
        f"ragged masks, max_calibration_samples 700: batched vs per-walk compared (fit_ok per walk: {fits})"
    )
    print(
        f"max relative closed-loop difference batched vs per-walk {worst_rel:.1e}, max position difference "
        f"{worst_pos:.1e} m; max end-point gap to pdrjax {worst_jax:.1e} % of the distance"
    )
    print(f"time: batched {batch_s:.2f} s for {num_walks} walks × 3 schemes, per-walk {walk_s:.2f} s")
    print(
        f"check_batch: {'passed' if ok else 'FAILED'} (equal step counts and fit flags, closed loop within "
        f"{rtol:g} relative of the per-walk baseline; pdrjax steps equal, end points within "
        f"{tolerance_percent} % of the distance)"
    )
    return ok


if __name__ == "__main__":
    sys.exit(0 if check_batch() else 1)
