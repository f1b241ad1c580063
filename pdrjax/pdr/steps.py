"""Step detection by peak and threshold on the acceleration magnitude (paper Eq. 26).

A step is detected at sample k when the low-pass filtered acceleration magnitude ``a_k`` is a local
maximum (``a_k > a_{k−1}``, ``a_k > a_{k+1}``), exceeds the threshold ``A_th`` and comes more than
``T_th`` after the previously detected step (Eq. 26). Two choices go beyond the paper's text:

- the threshold is, by default, *adaptive*: ``A_th,k`` = the moving mean of ``a`` over ``window_s``
  around k plus ``threshold_mps2`` (so it follows gravity-magnitude offsets and walking intensity);
  ``threshold_mode="absolute"`` gives the paper's fixed ``A_th = threshold_mps2``;
- the filtered magnitude peaks slightly before the heel strike; ``delay_s`` is added to the reported
  step times.

Defaults (3 Hz Butterworth, +0.2 m/s² over a 2 s mean, T_th = 0.35 s, delay 0.10 s) come from a study on
the IPOL lower-back recordings (all 13 subjects; leave-subjects-out gave the same values) and are not
tuned to one file.
"""

from __future__ import annotations

from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from pdrjax._platform import is_traced
from pdrjax.params import number, require
from pdrjax.pdr.filtering import butter2_lowpass, filtfilt, window_sums
from pdrjax.pdr.relaxation import gate

__all__ = ["THRESHOLD_MODES", "StepDetection", "Steps", "detect_steps", "step_signal"]

ThresholdMode = Literal["adaptive", "absolute"]
THRESHOLD_MODES = ("adaptive", "absolute")


class Steps(eqx.Module):
    """Detected steps in fixed-size arrays (entries beyond ``num_steps`` are padding, ``mask`` False).

    Attributes:
        index: ``(max_steps,)`` sample index of each step's acceleration peak.
        times: ``(max_steps,)`` step times, s (peak time plus ``delay_s``, an estimate of the heel strike).
        mask: ``(max_steps,)`` True for real steps.
        peak_mps2: ``(max_steps,)`` filtered acceleration magnitude at the peak, m/s².
        num_steps: ``()`` number of detected steps (capped at ``max_steps``).
        filtered_mps2: ``(T,)`` the filtered acceleration magnitude the detector used, m/s².
        threshold_mps2: ``(T,)`` the threshold ``A_th,k``, m/s².
    """

    index: Int[Array, " max_steps"]
    times: Float[Array, " max_steps"]
    mask: Bool[Array, " max_steps"]
    peak_mps2: Float[Array, " max_steps"]
    num_steps: Int[Array, ""]
    filtered_mps2: Float[Array, " T"]
    threshold_mps2: Float[Array, " T"]


def _moving_mean(x: Array, half_width: Array, valid: Array) -> Array:
    """Centred moving mean over ``±half_width`` samples of the valid samples (a traced width)."""
    weights = valid.astype(x.dtype)
    k = jnp.arange(x.shape[0], dtype=half_width.dtype)
    lo, hi = k - half_width, k + half_width + 1
    return window_sums(x * weights)(lo, hi) / jnp.maximum(window_sums(weights)(lo, hi), 1.0)


def step_signal(
    acc: Array,
    mask: Array,
    fs: Array,
    cutoff_hz: Array,
    threshold: Array,
    window_s: Array,
    *,
    threshold_mode: ThresholdMode,
) -> tuple[Array, Array]:
    """The filtered acceleration magnitude and the threshold ``A_th,k`` of Eq. 26 (both ``(T,)``, m/s²).

    Shared by the hard detector and its relaxation (`StepDetection.candidates`).
    """
    magnitude = jnp.linalg.norm(acc, axis=-1)
    b, a = butter2_lowpass(cutoff_hz, fs)
    filtered = filtfilt(b.astype(acc.dtype), a.astype(acc.dtype), magnitude)
    if threshold_mode == "adaptive":
        half = jnp.round(0.5 * window_s * fs).astype(jnp.int32)
        level = _moving_mean(filtered, half, mask) + threshold
    else:
        level = jnp.broadcast_to(threshold, filtered.shape)
    return filtered, level


def _detect(
    acc: Array,
    mask: Array,
    fs: Array,
    cutoff_hz: Array,
    threshold: Array,
    window_s: Array,
    min_interval_s: Array,
    delay_s: Array,
    *,
    threshold_mode: ThresholdMode,
    max_steps: int,
) -> Steps:
    dtype = acc.dtype
    filtered, level = step_signal(
        acc, mask, fs, cutoff_hz, threshold, window_s, threshold_mode=threshold_mode
    )
    rising = filtered[1:-1] > filtered[:-2]
    falling = filtered[1:-1] > filtered[2:]
    inner = rising & falling & (filtered[1:-1] > level[1:-1]) & mask[1:-1] & mask[:-2] & mask[2:]
    candidate = jnp.concatenate([jnp.zeros(1, bool), inner, jnp.zeros(1, bool)])
    time = jnp.arange(acc.shape[0], dtype=dtype) / fs

    def refractory(last, inputs):
        is_peak, t = inputs
        keep = is_peak & (t - last > min_interval_s)
        return jnp.where(keep, t, last), keep

    _, kept = jax.lax.scan(refractory, jnp.asarray(-jnp.inf, dtype), (candidate, time))
    (index,) = jnp.nonzero(kept, size=max_steps, fill_value=0)
    count = jnp.minimum(jnp.sum(kept.astype(jnp.int32)), max_steps)
    step_mask = jnp.arange(max_steps) < count
    return Steps(
        index=index.astype(jnp.int32),
        times=jnp.where(step_mask, time[index] + delay_s, 0.0),
        mask=step_mask,
        peak_mps2=jnp.where(step_mask, filtered[index], 0.0),
        num_steps=count,
        filtered_mps2=filtered,
        threshold_mps2=level,
    )


_detect_jit = eqx.filter_jit(_detect)


class StepDetection(eqx.Module):
    """The step detector's parameters (Eq. 26), hard and relaxed (module docstring for the defaults).

    Attributes:
        threshold_mps2: ``A_th``: the margin above the moving mean (``"adaptive"``) or the absolute
            threshold (``"absolute"``, the paper's form, e.g. 10.5), m/s².
        min_interval_s: ``T_th``, the minimum time between steps, s.
        cutoff_hz: cut-off of the zero-phase 2nd-order Butterworth low-pass, Hz.
        window_s: length of the moving-mean window of the adaptive threshold, s.
        delay_s: added to each peak time to estimate the heel strike, s.
        threshold_mode: ``"adaptive"`` or ``"absolute"`` (static).
        slope_width_mps3, amplitude_width_mps2, interval_width_s: the widths of the sigmoids that replace
            the peak test (on the slope of the filtered magnitude), the threshold test and the
            minimum-interval test in the relaxed pipeline (`pdrjax.pdr.run_smooth`); 0 is the exact test.
    """

    threshold_mps2: Float[Array, ""] = number(0.2)
    min_interval_s: Float[Array, ""] = number(0.35)
    cutoff_hz: Float[Array, ""] = number(3.0)
    window_s: Float[Array, ""] = number(2.0)
    delay_s: Float[Array, ""] = number(0.10)
    threshold_mode: ThresholdMode = eqx.field(default="adaptive", static=True)
    slope_width_mps3: Float[Array, ""] = number(0.1)
    amplitude_width_mps2: Float[Array, ""] = number(0.05)
    interval_width_s: Float[Array, ""] = number(0.02)

    def __check_init__(self):
        if self.threshold_mode not in THRESHOLD_MODES:
            raise ValueError(
                f"StepDetection: threshold_mode must be one of {THRESHOLD_MODES}, got {self.threshold_mode!r}"
            )
        require(self, "min_interval_s", lambda v: v >= 0, "≥ 0 s")
        require(self, "cutoff_hz", lambda v: v > 0, "positive (Hz)")
        require(self, "window_s", lambda v: v > 0, "positive (s)")
        for name in ("slope_width_mps3", "amplitude_width_mps2", "interval_width_s"):
            require(self, name, lambda v: v >= 0, "≥ 0 (0 is the exact test)")

    def hardened(self) -> StepDetection:
        """The same detector with every relaxation width 0."""
        return eqx.tree_at(
            lambda d: (d.slope_width_mps3, d.amplitude_width_mps2, d.interval_width_s),
            self,
            (jnp.zeros(()), jnp.zeros(()), jnp.zeros(())),
        )

    def signal(self, acc: Array, mask: Array, fs: Array) -> tuple[Array, Array]:
        """The filtered acceleration magnitude and the threshold ``A_th,k`` (both ``(T,)``, m/s²)."""
        dtype = acc.dtype
        return step_signal(
            acc,
            mask,
            jnp.asarray(fs, dtype),
            jnp.asarray(self.cutoff_hz, dtype),
            jnp.asarray(self.threshold_mps2, dtype),
            jnp.asarray(self.window_s, dtype),
            threshold_mode=self.threshold_mode,
        )

    def detect(
        self,
        acc: Float[ArrayLike, "T 3"],
        *,
        fs: Float[ArrayLike, ""],
        mask: Bool[ArrayLike, " T"] | None = None,
        max_steps: int = 1024,
    ) -> Steps:
        """Detect steps in a body-frame accelerometer signal (the hard form).

        Jit-compiled; every parameter is traced (a sweep never recompiles); vmap over walks at the call
        site.

        Args:
            acc: specific force ``(T, 3)``, m/s², body frame (any frame: only its magnitude is used).
            fs: sample rate, Hz.
            mask: ``(T,)`` False for samples to ignore (e.g. not walking); default all.
            max_steps: size of the output arrays (static).

        Raises:
            ValueError: wrong shapes, fewer than 10 samples, or (on concrete input) a non-positive fs or
                a cut-off at or above Nyquist.
        """
        acc = jnp.asarray(acc)
        if acc.ndim != 2 or acc.shape[-1] != 3:
            raise ValueError(f"detect_steps: acc must have shape (T, 3) (m/s²), got {acc.shape}")
        if acc.shape[0] < 10:
            raise ValueError(f"detect_steps: need at least 10 samples to filter, got {acc.shape[0]}")
        if not jnp.issubdtype(acc.dtype, jnp.floating):
            acc = acc.astype(jnp.zeros(()).dtype)
        mask = jnp.ones(acc.shape[0], bool) if mask is None else jnp.asarray(mask, bool)
        if mask.shape != acc.shape[:1]:
            raise ValueError(f"detect_steps: mask must have shape ({acc.shape[0]},), got {mask.shape}")
        if not is_traced(fs, self.cutoff_hz):
            if not float(fs) > 0:
                raise ValueError(f"detect_steps: fs must be positive, got {float(fs)}")
            if not 0 < float(self.cutoff_hz) < float(fs) / 2:
                raise ValueError(
                    f"detect_steps: cutoff_hz must lie in (0, fs/2), got {float(self.cutoff_hz)}"
                )
        values = [fs, self.cutoff_hz, self.threshold_mps2, self.window_s, self.min_interval_s, self.delay_s]
        return _detect_jit(
            acc,
            mask,
            *(jnp.asarray(v, acc.dtype) for v in values),
            threshold_mode=self.threshold_mode,
            max_steps=max_steps,
        )

    def candidates(self, filtered: Array, level: Array, walk: Array, fs: Array) -> Array:
        """Relaxed ``peak & above threshold & walking`` per sample, before the minimum-interval test.

        With ``s_k = σ((a_{k+1} − a_k) f_s / w_slope)`` the soft "still rising" indicator, a peak weighs
        ``max(s_{k−1} − s_k, 0)``: its sum over one rise and fall telescopes to 1, so a blurred peak
        still counts as one step; the threshold multiplies by ``σ((a_k − A_th,k) / w_amplitude)``.
        """
        slope = (filtered[1:] - filtered[:-1]) * fs
        rising = gate(slope, self.slope_width_mps3)  # s_k: a_{k+1} > a_k
        peak = jnp.maximum(rising[:-1] - rising[1:], 0.0)  # s_{k−1} − s_k, inner samples
        inner_walk = (walk[1:-1] & walk[:-2] & walk[2:]).astype(filtered.dtype)
        above = gate(filtered[1:-1] - level[1:-1], self.amplitude_width_mps2)
        zero = jnp.zeros(1, filtered.dtype)
        return jnp.concatenate([zero, peak * above * inner_walk, zero])

    def within_interval(self, elapsed_s: Array) -> Array:
        """Relaxed ``elapsed ≤ T_th`` (whether an earlier step still blocks this one)."""
        return 1.0 - gate(elapsed_s - self.min_interval_s, self.interval_width_s)


def detect_steps(
    acc: Float[ArrayLike, "T 3"],
    *,
    fs: Float[ArrayLike, ""],
    mask: Bool[ArrayLike, " T"] | None = None,
    max_steps: int = 1024,
    **parameters,
) -> Steps:
    """``StepDetection(**parameters).detect(acc, fs=fs, mask=mask, max_steps=max_steps)`` (paper Eq. 26):
    the detector with some of its `StepDetection` fields set, e.g. ``detect_steps(acc, fs=100.0,
    min_interval_s=0.3)``."""
    return StepDetection(**parameters).detect(acc, fs=fs, mask=mask, max_steps=max_steps)
