"""Baseline: pdrjax's per-walk PDR pipeline written as a NumPy user would write it (per-sample Python loops).

The same equations as `pdrjax.pdr.run` (schemes ``uncalibrated``, ``initial``, ``online``), one walk at a
time, in float64 NumPy, for `bench_montecarlo.py` to time against pdrjax:

1. **ellipsoid calibration** on the calibration-phase samples (evenly subsampled to at most 4096, as the
   pipeline does; `pdrjax.magnetics.fit_ellipsoid` without a reference field, as the pipeline calls it):
   samples centred on their mean and scaled to unit RMS radius, the closed-form algebraic quadric fit
   ``uᵀ M u + 2 vᵀ u = 1`` (``numpy.linalg``) as the start, then a Python loop of Levenberg–Marquardt
   iterations (vectorised over samples) on the radial residual ``|S (u − c)| − 1`` (i.e.
   ``|A (m − b)| − F`` in physical units); gauge: ``A`` symmetric positive
   definite with ``det A = 1``, ``F`` the fitted field strength. A degenerate (planar) calibration or an
   LM that does not converge falls back to the raw readings, as the pipeline does when ``fit.ok`` is False;
2. **online** (residual bias, paper Eq. 11–24): a per-sample Python loop UKF on the 3-D bias ``w``,
   random-walk process ``P⁻ = P + σ_ρ² I``, measurement ``|M − w|²`` against ``F²`` with
   ``R = (2 F σ_m)² + 6 σ_m⁴``, Julier sigma points (κ = 0) redrawn from the prior with
   ``numpy.linalg.cholesky``; prior ``w = 0``, ``P = 5² I``; σ_ρ = 0.04 µT, σ_m = 0.7 µT (`pdrjax.magnetics.ResidualBiasFilter`);
   updates only during the walk; corrected field ``M − ŵ_k`` (mirrors `pdrjax.magnetics.online`);
3. **alignment** on the still phase before the walk: gyro bias = mean rate, roll/pitch from the mean
   specific force, heading = tilt-compensated magnetic heading of the mean (corrected) field
   (ENU, body RFU, ``R_nb = Rz(−ψ) Rx(pitch) Ry(roll)``, ``ψ = atan2(−m_h,x, m_h,y)``);
4. **gyro attitude**: the exact constant-rate rotation of each sample ``q ← q ⊗ exp(½ ω dt)`` in a
   per-sample Python loop (the increments ``exp(½ ω dt)`` themselves are computed vectorised, and the
   Hamilton product is written on Python floats, which in a Python loop is faster than small NumPy
   arrays: the baseline is what a careful NumPy user writes, not a straw man);
5. **steps** (`pdrjax.pdr.steps`): ``scipy.signal`` 2nd-order Butterworth 3 Hz ``filtfilt`` of ``|acc|``,
   adaptive threshold = centred 2 s moving mean (of the walk samples) + 0.2 m/s², strict local maxima,
   ``T_th`` = 0.35 s in a per-sample loop; length ``τ (A_max − A_min)^p`` with τ = 0.28, p = ½;
6. **heading fusion** Eq. 33 per step in a Python loop exactly as `pdrjax.pdr.Eq33` (applied by `pdrjax.pdr.fuse_at_steps`)
   (α = 0.8, β = 0.2, λ = 0.35 rad), dead reckoning and the closed-loop error in % of the distance.

``run_numpy(recording_to_numpy(recording), scheme)`` returns ``closed_loop_percent``, ``positions_m``
(``(S, 2)`` after each detected step) and ``num_steps``. ``python benchmarks/numpy_pipeline.py`` runs
`check`, which compares it with `pdrjax.pdr.run` on a few short simulated walks in float64.
"""

from __future__ import annotations

import inspect
import math

import numpy as np
import scipy.signal

from pdrjax.magnetics import fit_ellipsoid
from pdrjax.params import default_value
from pdrjax.pdr import PdrParams

__all__ = ["SCHEMES", "calibration_samples", "check", "recording_to_numpy", "run_numpy"]

SCHEMES = ("uncalibrated", "initial", "online")

# The PdrParams defaults, read from the stage classes of pdrjax.pdr.PdrParams() as declared (never
# restated: a changed default changes the baseline with it), and the building blocks' fixed settings.
_DEFAULTS = PdrParams()


def _declared(stage, *names):
    return tuple(default_value(type(stage), n) for n in names)


TAU, EXPONENT = _declared(_DEFAULTS.length, "tau", "exponent")
ALPHA, BETA, LAM = _declared(_DEFAULTS.fusion, "alpha", "beta", "lam")
THRESHOLD_MPS2, WINDOW_S, MIN_INTERVAL_S, CUTOFF_HZ = _declared(
    _DEFAULTS.steps, "threshold_mps2", "window_s", "min_interval_s", "cutoff_hz"
)
BIAS_PROCESS_STD_UT, BIAS_MEASUREMENT_STD_UT, BIAS_INITIAL_STD_UT = _declared(
    _DEFAULTS.bias_filter, "process_std_uT", "measurement_std_uT", "initial_std_uT"
)
(DECLINATION_RAD,) = _declared(_DEFAULTS.alignment, "declination_rad")
MIN_THICKNESS = inspect.signature(fit_ellipsoid).parameters["min_thickness"].default
LM_TOL, LM_MAX_ITER = 1e-6, 100  # fit_ellipsoid's float64 tolerance on the normalised parameters

_PACKED_ROWS, _PACKED_COLS = (0, 1, 2, 0, 0, 1), (0, 1, 2, 1, 2, 2)


def recording_to_numpy(recording) -> dict:
    """A `pdrjax.types.Recording` (or anything with its fields) as a dict of float64 / bool NumPy arrays."""
    out = {name: np.asarray(getattr(recording, name), np.float64) for name in ("t", "acc", "gyr", "mag")}
    out["fs"] = float(np.asarray(recording.fs))
    for name in ("calibration", "still", "walk", "valid"):
        out[name] = np.asarray(getattr(recording, name), bool)
    return out


# ----------------------------------------------------------------------------------------- small helpers


def wrap_angle(a):
    r = np.remainder(np.asarray(a, np.float64) + np.pi, 2.0 * np.pi) - np.pi
    return np.where(r >= np.pi, r - 2.0 * np.pi, r)


def _wrap(a: float) -> float:
    r = math.fmod(a + math.pi, 2.0 * math.pi)
    r = r + 2.0 * math.pi if r < 0 else r
    r -= math.pi
    return r - 2.0 * math.pi if r >= math.pi else r


# _SYMMETRIC[i, j]: the packed index of entry (i, j) of a symmetric 3 × 3.
_SYMMETRIC = np.empty((3, 3), np.int64)
for _k, (_i, _j) in enumerate(zip(_PACKED_ROWS, _PACKED_COLS, strict=True)):
    _SYMMETRIC[_i, _j] = _SYMMETRIC[_j, _i] = _k


def _unpack_symmetric(p: np.ndarray) -> np.ndarray:
    """``(..., 6)`` packed entries -> ``(..., 3, 3)`` symmetric matrices."""
    return p[..., _SYMMETRIC]


def _pack_symmetric(m: np.ndarray) -> np.ndarray:
    return m[_PACKED_ROWS, _PACKED_COLS]


def _masked_mean(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
    return x[mask].mean(axis=0) if mask.any() else np.zeros(x.shape[1])


def _quat_multiply(p, q):
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return (
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    )


def _quat_from_euler(roll: float, pitch: float, heading: float):
    """q_nb of ``R_nb = Rz(−ψ) Rx(pitch) Ry(roll)`` (Hamilton, scalar first, w ≥ 0)."""
    qz = (math.cos(-0.5 * heading), 0.0, 0.0, math.sin(-0.5 * heading))
    qx = (math.cos(0.5 * pitch), math.sin(0.5 * pitch), 0.0, 0.0)
    qy = (math.cos(0.5 * roll), 0.0, math.sin(0.5 * roll), 0.0)
    q = _quat_multiply(_quat_multiply(qz, qx), qy)
    return tuple(-c for c in q) if q[0] < 0 else q


def tilt_from_gravity(f: np.ndarray):
    """Roll and pitch of specific-force rows (at rest ``f ∝ (−sin r cos p, sin p, cos r cos p)``)."""
    return np.arctan2(-f[..., 0], f[..., 2]), np.arctan2(f[..., 1], np.hypot(f[..., 0], f[..., 2]))


def magnetic_heading(field: np.ndarray, roll, pitch) -> np.ndarray:
    """Tilt-compensated heading of body-field rows: ``m_h = Rx(pitch) Ry(roll) m``, ``atan2(−m_hx, m_hy)``."""
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    x, y, z = field[..., 0], field[..., 1], field[..., 2]
    # Ry(roll) m, then Rx(pitch).
    x1, z1 = cr * x + sr * z, -sr * x + cr * z
    hx, hy = x1, cp * y - sp * z1
    return wrap_angle(np.arctan2(-hx, hy) + DECLINATION_RAD)


# -------------------------------------------------------------------------------------- ellipsoid fit


def _algebraic_start(u: np.ndarray) -> np.ndarray:
    """Closed-form quadric fit ``uᵀ M u + 2 vᵀ u = 1`` -> (centre, S entries) with ``S² ∝ M``."""
    x, y, z = u[:, 0], u[:, 1], u[:, 2]
    design = np.stack([x * x, y * y, z * z, 2 * x * y, 2 * x * z, 2 * y * z, 2 * x, 2 * y, 2 * z], axis=-1)
    gram = design.T @ design
    eps = np.finfo(np.float64).eps
    theta = np.linalg.solve(gram + eps * np.trace(gram) * np.eye(9), design.sum(axis=0))
    quadric, linear = _unpack_symmetric(theta[:6]), theta[6:]
    centre = -np.linalg.solve(quadric + eps * np.eye(3), linear)
    level = 1.0 + centre @ quadric @ centre
    eigenvalues, eigenvectors = np.linalg.eigh(quadric / level)
    if not (np.all(eigenvalues > 0) and np.all(np.isfinite(eigenvalues)) and np.all(np.isfinite(centre))):
        return np.concatenate([np.zeros(3), _pack_symmetric(np.eye(3))])  # unit sphere at the origin
    shape = (eigenvectors * np.sqrt(eigenvalues)) @ eigenvectors.T
    return np.concatenate([centre, _pack_symmetric(shape)])


def _radial(params: np.ndarray, u: np.ndarray, jacobian: bool = True):
    """Residual ``|S (u − c)| − 1`` ``(N,)`` and its Jacobian ``(N, 9)`` w.r.t. (c, S entries)."""
    shape = _unpack_symmetric(params[3:])
    d = u - params[:3]
    z = d @ shape  # S symmetric: rows of (S d)
    norm = np.sqrt(np.sum(z * z, axis=1))
    residual = norm - 1.0
    if not jacobian:
        return residual, None
    columns = [-(z @ shape)[:, i] for i in range(3)]
    columns += [z[:, i] * d[:, i] for i in range(3)]
    columns += [z[:, j] * d[:, k] + z[:, k] * d[:, j] for j, k in ((0, 1), (0, 2), (1, 2))]
    return residual, np.stack(columns, axis=-1) / np.where(norm > 0, norm, 1.0)[:, None]


def _levenberg_marquardt(params: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, bool, int]:
    """LM with Marquardt's diagonal scaling, a Python loop over steps; returns (params, converged, steps)."""
    residual, jac = _radial(params, u)
    cost = residual @ residual
    damping = 1e-3
    for step in range(1, LM_MAX_ITER + 1):
        normal = jac.T @ jac
        gradient = jac.T @ residual
        delta = np.linalg.solve(normal + damping * np.diag(np.diag(normal)), -gradient)
        candidate = params + delta
        new_residual, new_jac = _radial(candidate, u)
        new_cost = new_residual @ new_residual
        if new_cost <= cost:
            small_step = np.all(np.abs(delta) <= LM_TOL + LM_TOL * np.abs(candidate))
            small_change = abs(cost - new_cost) <= LM_TOL + LM_TOL * cost
            params, residual, jac, cost = candidate, new_residual, new_jac, new_cost
            damping = max(damping / 10.0, 1e-12)
            if small_step and small_change:
                return params, True, step
        else:
            damping *= 10.0
            if damping > 1e12:
                break
    return params, False, LM_MAX_ITER


def fit_ellipsoid(mag: np.ndarray, mask: np.ndarray) -> dict:
    """Ellipsoid calibration ``B' = A (B̂ − b)`` of the masked samples (gauge: A SPD, det A = 1)."""
    samples = mag[mask]
    if samples.shape[0] < 9 or not np.all(np.isfinite(samples)):
        return {"ok": False}
    mean = samples.mean(axis=0)
    centred = samples - mean
    principal = np.linalg.eigvalsh(centred.T @ centred / samples.shape[0])  # ascending
    scale = math.sqrt(principal.sum())
    thickness = math.sqrt(max(principal[0], 0.0) / principal[2])
    u = centred / scale
    params, converged, steps = _levenberg_marquardt(_algebraic_start(u), u)
    # Gauge: the residual depends on S² only, so take the SPD square root of S².
    eigenvalues, eigenvectors = np.linalg.eigh(_unpack_symmetric(params[3:]))
    unit_A = (eigenvectors * np.abs(eigenvalues)) @ eigenvectors.T / scale
    b = mean + scale * params[:3]
    field = np.cbrt(np.linalg.det(unit_A)) ** -1  # det A = 1
    ok = converged and thickness >= MIN_THICKNESS
    return {"ok": ok, "A": unit_A * field, "b": b, "field": field, "num_steps": steps, "thickness": thickness}


# ------------------------------------------------------------------------------------ residual-bias UKF


def ukf_constants(reference_field):
    """The residual-bias UKF's fixed parts: Julier sigma-point offsets ``(7, 3)`` and weights (κ = 0), the
    process covariance, and R and the observation ``F²`` of the squared residual (``reference_field`` a
    number or an array of them, one per walk)."""
    n, kappa = 3, 0.0
    offsets = np.vstack([np.zeros(n), math.sqrt(n + kappa) * np.eye(n), -math.sqrt(n + kappa) * np.eye(n)])
    weights = np.concatenate([[kappa / (n + kappa)], np.full(2 * n, 1.0 / (2 * (n + kappa)))])
    process = BIAS_PROCESS_STD_UT**2 * np.eye(n)
    sigma_m = BIAS_MEASUREMENT_STD_UT
    measurement_var = (2.0 * reference_field * sigma_m) ** 2 + 6.0 * sigma_m**4
    return offsets, weights, process, measurement_var, reference_field**2


def track_residual_bias(field: np.ndarray, mask: np.ndarray, reference_field: float) -> np.ndarray:
    """Filtered residual bias ``ŵ_k`` ``(T, 3)``: per-sample UKF, Julier sigma points (κ = 0), redrawn."""
    n = 3
    offsets, weights, process, measurement_var, observation = ukf_constants(reference_field)
    w = np.zeros(n)
    cov = BIAS_INITIAL_STD_UT**2 * np.eye(n)
    out = np.empty_like(field)
    observed = mask & np.all(np.isfinite(field), axis=1)
    for k in range(field.shape[0]):
        cov = cov + process  # prediction: identity transition
        if observed[k]:
            deviations = offsets @ np.linalg.cholesky(cov).T  # (7, 3) = L ξ_j
            residual = field[k] - (w + deviations)
            heights = np.sum(residual * residual, axis=1)  # |M − χ_j|²
            predicted = weights @ heights
            dy = heights - predicted
            innovation_var = weights @ (dy * dy) + measurement_var
            gain = ((weights * dy) @ deviations) / innovation_var
            w = w + gain * (observation - predicted)
            cov = cov - innovation_var * np.outer(gain, gain)
        out[k] = w
    return out


# ------------------------------------------------------------------------------------------- attitude


def gyro_attitude(initial, gyr: np.ndarray, dt: float, bias: np.ndarray, start: int) -> np.ndarray:
    """``(T, 4)`` attitude: ``initial`` up to ``start``, then ``q_{k+1} = q_k ⊗ exp(½ (ω_k − bias) dt)``."""
    rotvec = (gyr - bias) * dt
    theta2 = np.sum(rotvec * rotvec, axis=1)
    small = theta2 < np.finfo(np.float64).eps ** 0.5
    theta = np.sqrt(np.where(small, 1.0, theta2))
    cos_half = np.where(small, 1.0 - theta2 / 8.0 + theta2**2 / 384.0, np.cos(0.5 * theta))
    sin_ratio = np.where(small, 0.5 - theta2 / 48.0 + theta2**2 / 3840.0, np.sin(0.5 * theta) / theta)
    increments = np.concatenate([cos_half[:, None], sin_ratio[:, None] * rotvec], axis=1).tolist()
    num = gyr.shape[0]
    attitude = np.empty((num, 4))
    attitude[: start + 1] = initial
    qw, qx, qy, qz = initial
    for k in range(start, num - 1):
        dw, dx, dy, dz = increments[k]
        w = qw * dw - qx * dx - qy * dy - qz * dz
        x = qw * dx + qx * dw + qy * dz - qz * dy
        y = qw * dy - qx * dz + qy * dw + qz * dx
        z = qw * dz + qx * dy - qy * dx + qz * dw
        inv = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
        qw, qx, qy, qz = w * inv, x * inv, y * inv, z * inv
        attitude[k + 1] = (qw, qx, qy, qz)
    return attitude


def _roll_pitch_heading(q: np.ndarray):
    """Roll, pitch (third row of R_nb) and heading of the forward axis ``R[:, 1]`` of quaternion rows."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    r20, r21, r22 = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    r01, r11 = 2 * (x * y - w * z), 1 - 2 * (x * x + z * z)
    roll, pitch = tilt_from_gravity(np.stack([r20, r21, r22], axis=-1))
    return roll, pitch, wrap_angle(np.arctan2(r01, r11))


# ---------------------------------------------------------------------------------------------- steps


def detect_steps(acc: np.ndarray, fs: float, mask: np.ndarray, max_steps: int):
    """Step peak indices and the filtered magnitude (adaptive threshold, refractory ``T_th``)."""
    b, a = scipy.signal.butter(2, CUTOFF_HZ / (fs / 2.0))
    filtered = scipy.signal.filtfilt(b, a, np.linalg.norm(acc, axis=1))
    num = filtered.shape[0]
    half = round(0.5 * WINDOW_S * fs)
    weights = mask.astype(np.float64)
    csum = np.concatenate([[0.0], np.cumsum(filtered * weights)])
    ccount = np.concatenate([[0.0], np.cumsum(weights)])
    k = np.arange(num)
    lo, hi = np.clip(k - half, 0, num), np.clip(k + half + 1, 0, num)
    level = (csum[hi] - csum[lo]) / np.maximum(ccount[hi] - ccount[lo], 1.0) + THRESHOLD_MPS2
    candidate = np.zeros(num, bool)
    centre = filtered[1:-1]
    candidate[1:-1] = (
        (centre > filtered[:-2])
        & (centre > filtered[2:])
        & (centre > level[1:-1])
        & mask[1:-1]
        & mask[:-2]
        & mask[2:]
    )
    index, last = [], -math.inf
    for i, is_peak in enumerate(candidate.tolist()):
        t = i / fs
        if is_peak and t - last > MIN_INTERVAL_S:
            last = t
            index.append(i)
            if len(index) == max_steps:
                break
    return np.asarray(index, dtype=np.int64), filtered


def step_lengths(index: np.ndarray, filtered: np.ndarray) -> np.ndarray:
    """``τ (A_max − A_min)^p``, A_min over the samples after the previous step up to this one."""
    lengths = np.empty(index.shape[0])
    begin = 0
    for s, i in enumerate(index):
        swing = filtered[i] - filtered[begin : i + 1].min()
        lengths[s] = TAU * max(swing, 0.0) ** EXPONENT
        begin = i + 1
    return lengths


# ---------------------------------------------------------------------------------------------- fusion


def fuse_heading(gyro_heading, mag_heading, initial_heading, initial_gyro, initial_mag) -> np.ndarray:
    """Eq. 33 per step, exactly as `pdrjax.pdr.Eq33` (applied by `pdrjax.pdr.fuse_at_steps`) (wrap-aware, magnitude gate)."""
    weight = BETA / (ALPHA + BETA)
    heading = initial_heading
    previous_gyro, previous_mag = initial_gyro, initial_mag
    out = np.empty(len(gyro_heading))
    for s, (psi_g, psi_m) in enumerate(zip(gyro_heading.tolist(), mag_heading.tolist(), strict=True)):
        d_gyro = _wrap(psi_g - previous_gyro)
        d_mag = _wrap(psi_m - previous_mag)
        previous_gyro, previous_mag = psi_g, psi_m
        predicted = heading + d_gyro
        if abs(d_mag) <= abs(d_gyro) and abs(_wrap(psi_m - heading)) < LAM:
            heading = _wrap(predicted + weight * _wrap(psi_m - predicted))
        else:
            heading = _wrap(predicted)
        out[s] = heading
    return out


# ------------------------------------------------------------------------------------------- pipeline


def calibration_samples(mag: np.ndarray, mask: np.ndarray, max_samples: int) -> np.ndarray:
    """The masked samples, or ``max_samples`` of them evenly spaced by rank (as the pipeline's)."""
    index = np.flatnonzero(mask)
    if index.size > max_samples:
        index = index[(np.arange(max_samples) * index.size) // max_samples]
    return mag[index]


def run_numpy(
    recording_np: dict, scheme: str, max_steps: int = 1024, max_calibration_samples: int = 4096
) -> dict:
    """The PDR pipeline on one recording (see the module docstring).

    ``max_steps`` caps the steps and ``max_calibration_samples`` subsamples a longer calibration phase,
    as `pdrjax.pdr.run`'s arguments of the same names. The ellipsoid fit runs for every scheme, as in
    `pdrjax.pdr.run` (which reports it in ``result.fit``); ``uncalibrated`` does not use it.

    Returns:
        ``closed_loop_percent`` (float), ``positions_m`` ``(S, 2)`` (east, north) after each step, m,
        ``num_steps`` (int), and ``fit_ok`` / ``lengths_m`` / ``heading_rad`` for inspection.
    """
    if scheme not in SCHEMES:
        raise ValueError(f"run_numpy: scheme must be one of {SCHEMES}, got {scheme!r}")
    r = recording_np
    acc, gyr, mag, fs = r["acc"], r["gyr"], r["mag"], r["fs"]
    dt = 1.0 / fs
    valid = r["valid"]
    walk = r["walk"] & valid
    if not walk.any():
        raise ValueError("run_numpy: the recording has no walk phase")
    first_walk = int(np.argmax(walk))
    still = r["still"] & valid
    still[first_walk:] = False

    calibration = calibration_samples(mag, r["calibration"] & valid, max_calibration_samples)
    fit = fit_ellipsoid(calibration, np.ones(calibration.shape[0], bool))
    if scheme == "uncalibrated" or not fit["ok"]:
        field = mag
    else:
        field = (mag - fit["b"]) @ fit["A"].T
    if scheme == "online":
        reference = fit["field"] if fit["ok"] else float(np.mean(np.linalg.norm(mag, axis=1)))
        field = field - track_residual_bias(field, walk, reference)

    gyro_bias = _masked_mean(gyr, still)
    roll0, pitch0 = (float(v) for v in tilt_from_gravity(_masked_mean(acc, still)))
    heading0 = float(magnetic_heading(_masked_mean(field, still), roll0, pitch0))
    attitude = gyro_attitude(_quat_from_euler(roll0, pitch0, heading0), gyr, dt, gyro_bias, first_walk)

    index, filtered = detect_steps(acc, fs, walk, max_steps)
    if index.size == 0:
        raise ValueError("run_numpy: no steps were detected during the walk")
    lengths = step_lengths(index, filtered)
    roll, pitch, gyro_heading = _roll_pitch_heading(attitude[index])
    mag_heading = magnetic_heading(field[index], roll, pitch)
    gyro_at_start = float(_roll_pitch_heading(attitude[first_walk : first_walk + 1])[2][0])
    heading = fuse_heading(gyro_heading, mag_heading, heading0, gyro_at_start, heading0)

    positions = np.cumsum(np.stack([lengths * np.sin(heading), lengths * np.cos(heading)], axis=-1), axis=0)
    closed_loop = 100.0 * float(np.linalg.norm(positions[-1])) / max(float(lengths.sum()), 1e-9)
    return {
        "closed_loop_percent": closed_loop,
        "positions_m": positions,
        "num_steps": int(index.size),
        "lengths_m": lengths,
        "heading_rad": heading,
        "fit_ok": bool(fit["ok"]),
    }


# ------------------------------------------------------------------------------------------ self-check


def check(num_walks: int = 3, tolerance_percent: float = 1.0) -> bool:
    """Compare `run_numpy` with `pdrjax.pdr.run` on short simulated walks in float64; prints a table.

    Walk i is ``simulate(Scenario(calibration_s=15, still_s=5, walk_s=60), key=PRNGKey(i))``. Passes when
    every scheme's step count is equal and the end points differ by at most ``tolerance_percent`` of the
    distance walked.
    """
    import time

    import jax

    jax.config.update("jax_enable_x64", True)
    import pdrjax.pdr
    import pdrjax.sim

    scenario = pdrjax.sim.Scenario(calibration_s=15.0, still_s=5.0, walk_s=60.0)
    print(
        f"check: {num_walks} walks of {scenario.num_samples} samples "
        "(15 s calibration, 5 s still, 60 s walk), float64"
    )
    print(
        f"{'walk':>4s} {'scheme':>12s} {'steps np':>8s} {'steps jax':>9s} {'end np (E, N) m':>20s} "
        f"{'|d end| m':>10s} {'% of dist':>9s} {'CL% np':>8s} {'CL% jax':>8s} {'np s':>6s}"
    )
    ok = True
    for i in range(num_walks):
        recording, _ = pdrjax.sim.simulate(scenario, key=jax.random.PRNGKey(i))
        rec = recording_to_numpy(recording)
        for scheme in SCHEMES:
            reference = pdrjax.pdr.run(recording, scheme=scheme)
            start = time.perf_counter()
            ours = run_numpy(rec, scheme)
            seconds = time.perf_counter() - start
            steps_jax = int(reference.steps.num_steps)
            end_jax = np.asarray(reference.positions_m)[steps_jax - 1]
            end_np = ours["positions_m"][-1]
            distance = float(np.sum(ours["lengths_m"]))
            gap = float(np.linalg.norm(end_np - end_jax))
            percent = 100.0 * gap / distance
            row_ok = ours["num_steps"] == steps_jax and percent <= tolerance_percent
            ok &= row_ok
            print(
                f"{i:4d} {scheme:>12s} {ours['num_steps']:8d} {steps_jax:9d} "
                f"{f'({end_np[0]:.2f}, {end_np[1]:.2f})':>20s} {gap:10.2e} {percent:9.2e} "
                f"{ours['closed_loop_percent']:8.3f} {float(reference.closed_loop_percent):8.3f} "
                f"{seconds:6.2f}" + ("" if row_ok else "  MISMATCH")
            )
    print(
        f"check: {'passed' if ok else 'FAILED'} "
        f"(equal step counts, end points within {tolerance_percent} % of the distance)"
    )
    return ok


if __name__ == "__main__":
    import sys

    sys.exit(0 if check() else 1)
