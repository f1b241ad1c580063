"""Zero-phase low-pass filtering of sensor signals (second-order Butterworth, forward-backward), and sums
of a signal over many sample windows from one cumulative sum (`window_sums`)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float, Int

__all__ = ["butter2_lowpass", "filtfilt", "window_sums"]


def window_sums(x: Array):
    """``sums(start, stop)`` = ``Σ x[start_k : stop_k]`` along the first axis for every k (indices clipped
    to the series), from one cumulative sum of ``x`` however many windows are read."""
    num = x.shape[0]
    total = jnp.concatenate([jnp.zeros_like(x[:1]), jnp.cumsum(x, axis=0)])

    def sums(start: Int[Array, " K"], stop: Int[Array, " K"]) -> Array:
        return total[jnp.clip(stop, 0, num)] - total[jnp.clip(start, 0, num)]

    return sums


def butter2_lowpass(cutoff_hz: Float[ArrayLike, ""], fs: Float[ArrayLike, ""]) -> tuple[Array, Array]:
    """Coefficients ``(b, a)`` (3 each, ``a[0] = 1``) of a 2nd-order Butterworth low-pass (bilinear transform
    with pre-warping), differentiable in the cut-off. Matches ``scipy.signal.butter(2, cutoff / (fs / 2))``."""
    k = jnp.tan(math.pi * jnp.asarray(cutoff_hz) / jnp.asarray(fs))
    norm = 1.0 / (1.0 + math.sqrt(2.0) * k + k * k)
    b0 = k * k * norm
    b = jnp.stack([b0, 2.0 * b0, b0])
    a = jnp.stack([jnp.ones_like(k), 2.0 * (k * k - 1.0) * norm, (1.0 - math.sqrt(2.0) * k + k * k) * norm])
    return b, a


def _lfilter(b: Array, a: Array, x: Array, state: Array) -> Array:
    """Direct-form II transposed biquad over the time axis of ``x`` (T,), from ``state`` (2,)."""

    def step(z, xk):
        y = b[0] * xk + z[0]
        z = jnp.stack([b[1] * xk - a[1] * y + z[1], b[2] * xk - a[2] * y])
        return z, y

    _, y = jax.lax.scan(step, state, x)
    return y


def _steady_state(b: Array, a: Array) -> Array:
    """Initial state for which a constant unit input gives a constant unit output (scipy's lfilter_zi)."""
    # DF-II transposed with y = x = 1 at steady state: z0 = 1 − b0, z1 = b2 − a2.
    return jnp.stack([1.0 - b[0], b[2] - a[2]])


def filtfilt(b: Array, a: Array, x: Float[Array, " T"]) -> Float[Array, " T"]:
    """Zero-phase filtering as ``scipy.signal.filtfilt(b, a, x)`` (odd padding of 3·3 samples, steady-state
    initial conditions), for a biquad ``(b, a)``; ``T`` must exceed 9."""
    pad = 9
    start = 2.0 * x[0] - x[pad:0:-1]
    end = 2.0 * x[-1] - x[-2 : -pad - 2 : -1]
    extended = jnp.concatenate([start, x, end])
    zi = _steady_state(b, a)
    forward = _lfilter(b, a, extended, zi * extended[0])
    backward = _lfilter(b, a, forward[::-1], zi * forward[-1])[::-1]
    return backward[pad:-pad]
