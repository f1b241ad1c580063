"""Smooth relaxation of the PDR pipeline, for fitting parameters by gradient descent.

`run_smooth` is `run` with every hard decision replaced by a sigmoid of the same comparison, so that a
loss of its output has useful gradients with respect to all `PdrParams` (τ, p, α, β, λ, A_th, T_th,
the UKF noises, …). It works per *sample* instead of per detected step:

- **Peaks** (Eq. 26, ``a_k > a_{k−1}`` and ``a_k > a_{k+1}``): with ``s_k = σ((a_{k+1} − a_k) f_s / w_slope)``
  the soft "still rising" indicator, a peak weighs ``max(s_{k−1} − s_k, 0)``. Its sum over one rise and
  fall telescopes to 1, so a blurred peak still counts as one step.
- **Threshold**: ``× σ((a_k − A_th,k) / w_amplitude)``.
- **Minimum interval**: a budget of one step per T_th: ``w_k = min(c_k, clip(1 − M_k, 0, 1))`` with ``c_k``
  the soft peak-and-threshold weight and ``M_k = Σ_j w_j σ((T_th − (t_k − t_j)) / w_interval)`` the
  step mass of the previous ``interval_window`` samples within T_th (hard: whether a step is ≤ T_th
  ago). Blending the time of the last step instead would let the first half of a blurred peak veto its
  second half.
- Every sample k then is a step of weight ``w_k ∈ [0, 1]``. Its length (Eq. 27) uses the running
  minimum since the last step (restarted by step mass older than T_th) or the mean (Kim model,
  restarted in proportion to ``w_k``); the heading
  update (Eq. 33) uses the gyro and magnetic headings at k against those at the last step, with both
  gates ``σ(· / w_angle)``; position, distance and the last-step state move by ``w_k`` of a full step.

With all widths 0 (`Relaxation.hard`) every gate is the exact comparison and the result equals `run`'s
(the tests check this); positive widths trade that exactness for gradients. Evaluate with `run`.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from pdrjax import geometry
from pdrjax._platform import is_traced
from pdrjax.geometry import angle_diff, wrap_angle
from pdrjax.magnetics import EllipsoidFit
from pdrjax.pdr.heading import magnetic_heading
from pdrjax.pdr.pipeline import GyroBias, PdrParams, Scheme, _prepare
from pdrjax.pdr.step_length import StepModel
from pdrjax.pdr.steps import step_signal
from pdrjax.types import Recording

__all__ = ["Relaxation", "SmoothPdrResult", "run_smooth"]


class Relaxation(eqx.Module):
    """Widths of the sigmoids that replace the pipeline's hard comparisons (0 = the exact comparison).

    Each is in the units of the quantity compared. With the defaults, on 60 s simulated walks
    (`tests/pdr/test_smooth.py`), the soft step count is within 0.1 of the hard one, the distance within
    0.1 % and the end point within 1–1.5 % of the distance: Eq. 33's gates make the hard pipeline itself
    that sensitive to where a step is sampled. Wider widths give smoother losses and larger gaps.

    Attributes:
        slope_mps3: the peak test on the slope of the filtered magnitude, m/s³.
        amplitude_mps2: the threshold test ``a_k > A_th,k``, m/s².
        interval_s: the minimum-interval test ``t − t_last > T_th``, s.
        angle_rad: both gates of Eq. 33, rad.
    """

    slope_mps3: Float[ArrayLike, ""] = 0.1
    amplitude_mps2: Float[ArrayLike, ""] = 0.05
    interval_s: Float[ArrayLike, ""] = 0.02
    angle_rad: Float[ArrayLike, ""] = 0.005

    @classmethod
    def hard(cls) -> Relaxation:
        """All widths 0: `run_smooth` reproduces `run` exactly."""
        return cls(slope_mps3=0.0, amplitude_mps2=0.0, interval_s=0.0, angle_rad=0.0)


class SmoothPdrResult(eqx.Module):
    """Output of `run_smooth`, per sample.

    Attributes:
        positions_m: ``(T, 2)`` (east, north) after each sample, m; the last row is the end point.
        heading_rad: ``(T,)`` heading after each sample (that of the last step, in the soft sense).
        step_weight: ``(T,)`` how much of a step sample k is, in [0, 1].
        distance_m: ``()`` the distance walked (``Σ w_k S_k``).
        num_steps: ``()`` the soft step count ``Σ w_k``.
        closed_loop_percent: ``()`` end-to-start distance in % of the distance walked.
        fit: the `EllipsoidFit` of the calibration phase.
    """

    positions_m: Float[Array, "T 2"]
    heading_rad: Float[Array, " T"]
    step_weight: Float[Array, " T"]
    distance_m: Float[Array, ""]
    num_steps: Float[Array, ""]
    closed_loop_percent: Float[Array, ""]
    fit: EllipsoidFit


def _gate(x: Array, width: ArrayLike) -> Array:
    """``σ(x / width)``, or the exact ``x > 0`` when the width is 0."""
    width = jnp.asarray(width, x.dtype)
    positive = width > 0
    soft = jax.nn.sigmoid(x / jnp.where(positive, width, 1.0))
    return jnp.where(positive, soft, (x > 0).astype(x.dtype))


def _safe_power(x: Array, p: Array) -> Array:
    """``x^p`` for x ≥ 0 with finite gradients at 0 (where the value is 0)."""
    positive = x > 0
    return jnp.where(positive, jnp.where(positive, x, 1.0) ** p, 0.0)


def _peak_candidates(filtered: Array, level: Array, walk: Array, fs: Array, relax: Relaxation) -> Array:
    """Soft ``peak & above threshold & walking`` per sample (before the minimum-interval test)."""
    slope = (filtered[1:] - filtered[:-1]) * fs
    rising = _gate(slope, relax.slope_mps3)  # s_k: a_{k+1} > a_k
    peak = jnp.maximum(rising[:-1] - rising[1:], 0.0)  # s_{k−1} − s_k, inner samples
    inner_walk = (walk[1:-1] & walk[:-2] & walk[2:]).astype(filtered.dtype)
    above = _gate(filtered[1:-1] - level[1:-1], relax.amplitude_mps2)
    zero = jnp.zeros(1, filtered.dtype)
    return jnp.concatenate([zero, peak * above * inner_walk, zero])


def run_smooth(
    recording: Recording,
    params: PdrParams | None = None,
    scheme: Scheme = "online",
    relaxation: Relaxation | None = None,
    step_model: StepModel = "power",
    interval_window: int = 128,
    max_calibration_samples: int = 4096,
    gyro_bias: GyroBias = "still",
    fit: EllipsoidFit | None = None,
) -> SmoothPdrResult:
    """Run the relaxed pipeline (see the module docstring); differentiate a loss of its output.

    Same schemes, inputs and errors as `run`. ``relaxation`` defaults to `Relaxation()`;
    `Relaxation.hard` reproduces `run`. ``interval_window`` (static) is how many past samples the
    minimum-interval test looks at; it must exceed ``T_th · f_s`` (checked on concrete input).
    ``fit`` is a precomputed `pdrjax.pdr.fit_calibration` of this recording (default: fitted here).
    """
    params = PdrParams() if params is None else params
    relax = Relaxation() if relaxation is None else relaxation
    if step_model not in ("power", "kim", "constant"):
        raise ValueError(f"run_smooth: step_model must be 'power', 'kim' or 'constant', got {step_model!r}")
    if not is_traced(recording.fs, params.min_interval_s):
        needed = float(params.min_interval_s) * float(recording.fs)
        if needed >= interval_window:
            raise ValueError(
                f"run_smooth: min_interval_s · fs = {needed:.0f} samples does not fit interval_window="
                f"{interval_window}; pass interval_window={int(needed) + 2} or more"
            )
    prepared = _prepare(recording, params, scheme, max_calibration_samples, fit, gyro_bias)
    lags = jnp.arange(1, interval_window + 1)
    dtype = recording.acc.dtype
    fs = jnp.asarray(recording.fs, dtype)
    time = jnp.arange(recording.acc.shape[0], dtype=dtype) / fs
    filtered, level = step_signal(
        recording.acc,
        prepared.walk,
        fs,
        jnp.asarray(3.0, dtype),
        jnp.asarray(params.threshold_mps2, dtype),
        jnp.asarray(2.0, dtype),
        threshold_mode="adaptive",
    )
    candidate = _peak_candidates(filtered, level, prepared.walk, fs, relax)
    roll, pitch, _ = geometry.quat_to_euler(prepared.attitude)
    gyro_heading = geometry.heading_from_quat(prepared.attitude)
    mag_heading = magnetic_heading(prepared.field, roll, pitch, params.declination_rad)
    alpha, beta = jnp.asarray(params.alpha, dtype), jnp.asarray(params.beta, dtype)
    weight = beta / (alpha + beta)
    tau, exponent = jnp.asarray(params.tau, dtype), jnp.asarray(params.exponent, dtype)

    def step(state, inputs):
        (
            recent,
            taken_before,
            low_fresh,
            low,
            total,
            count,
            psi,
            psi_g_last,
            psi_m_last,
            position,
            distance,
        ) = state
        cand, k, a, psi_g, psi_m = inputs
        # Step mass within T_th before this sample (hard: whether a step is ≤ T_th ago); a step may
        # take only what is left of a budget of one, so a peak blurred over samples still counts once.
        back = k - lags
        elapsed = time[k] - time[jnp.maximum(back, 0)]
        inside = 1.0 - _gate(elapsed - params.min_interval_s, relax.interval_s)
        taken = jnp.sum(jnp.where(back >= 0, recent * inside, 0.0))
        w = jnp.minimum(cand, jnp.clip(1.0 - taken, 0.0, 1.0))
        # Eq. 27 over the samples since the last step, up to and including this one.
        # A_min: the minimum since the last step. A kept step's last step is more than T_th ago, so the
        # running minimum restarts only with step mass leaving the T_th window (from ``low_fresh``, which
        # restarts at each step): the first half of a blurred peak does not restart it for the second.
        leaving = jnp.clip(taken_before + recent[0] - taken, 0.0, 1.0)
        low = jnp.minimum((1.0 - leaving) * low + leaving * low_fresh, a)
        low_fresh = jnp.minimum(low_fresh, a)
        total, count = total + a, count + 1.0
        if step_model == "power":
            length = tau * _safe_power(a - low, exponent)
        elif step_model == "kim":
            length = tau * jnp.cbrt(total / count)
        else:
            length = tau
        # Eq. 33 against the state at the last step.
        d_gyro = angle_diff(psi_g, psi_g_last)
        predicted = psi + d_gyro
        if scheme == "gyro_only":
            new = wrap_angle(predicted)
        elif scheme == "mag_only":
            new = psi_m
        else:
            d_mag = angle_diff(psi_m, psi_m_last)
            consistent = _gate(jnp.abs(d_gyro) - jnp.abs(d_mag), relax.angle_rad) * _gate(
                params.lam - jnp.abs(angle_diff(psi_m, psi)), relax.angle_rad
            )
            new = wrap_angle(predicted + consistent * weight * angle_diff(psi_m, predicted))
        position = position + w * length * jnp.stack([jnp.sin(new), jnp.cos(new)])
        distance = distance + w * length
        state = (
            jnp.concatenate([jnp.reshape(w, (1,)), recent[:-1]]),
            taken,
            (1.0 - w) * low_fresh + w * a,  # restart at the peak, the maximum of its segment
            low,
            (1.0 - w) * total,
            (1.0 - w) * count,
            wrap_angle(psi + w * angle_diff(new, psi)),
            wrap_angle(psi_g_last + w * angle_diff(psi_g, psi_g_last)),
            wrap_angle(psi_m_last + w * angle_diff(psi_m, psi_m_last)),
            position,
            distance,
        )
        return state, (position, state[6], w)

    zero = jnp.zeros((), dtype)
    initial = (
        jnp.zeros(interval_window, dtype),
        zero,
        filtered[0],
        filtered[0],
        zero,
        zero,
        jnp.asarray(prepared.heading0, dtype),
        jnp.asarray(prepared.gyro_at_start, dtype),
        jnp.asarray(prepared.heading0, dtype),
        jnp.zeros(2, dtype),
        zero,
    )
    final, (positions, heading, step_weight) = jax.lax.scan(
        step, initial, (candidate, jnp.arange(time.shape[0]), filtered, gyro_heading, mag_heading)
    )
    distance = final[-1]
    return SmoothPdrResult(
        positions_m=positions,
        heading_rad=heading,
        step_weight=step_weight,
        distance_m=distance,
        num_steps=jnp.sum(step_weight),
        closed_loop_percent=100.0 * jnp.linalg.norm(positions[-1]) / jnp.maximum(distance, 1e-9),
        fit=prepared.fit,
    )
