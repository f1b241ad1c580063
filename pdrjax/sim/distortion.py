"""Real motion, known distortion: put a chosen magnetometer error onto a calibrated real recording.

Phones deliver a magnetometer already calibrated by their driver (the IPIN logs: Android's calibrated
field), so the paper's three schemes cannot be compared on them as recorded: there is no error left to
calibrate, and no truth for the one there is. `distort_recording` adds one: the paper's error model
``B̂ = D B + b`` (Eq. 9; `pdrjax.magnetics.MagneticErrors`, drawn from ``ranges`` unless given) on every
sample, plus a residual-bias drift (a Gauss–Markov process, `pdrjax.sim.environment.gauss_markov`) that
starts at the first walking sample, as in the simulator: the calibration phase sees the static error
only, the walk the drift on top. The recorded field, taken as the truth, keeps whatever error the
driver left, so the comparison is of the schemes' ability to remove the *added* error.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import jax.random as jr
from jaxtyping import Array, ArrayLike, Float

from pdrjax.magnetics import ErrorRanges, MagneticErrors, sample_errors
from pdrjax.sim.environment import gauss_markov
from pdrjax.sim.scenario import MIMU_ERROR_RANGES
from pdrjax.types import Recording

__all__ = ["distort_recording"]


def distort_recording(
    recording: Recording,
    *,
    key: Array,
    errors: MagneticErrors | None = None,
    ranges: ErrorRanges | None = None,
    drift_std_uT: Float[ArrayLike, ""] = 2.0,
    drift_tau_s: Float[ArrayLike, ""] = 60.0,
) -> tuple[Recording, MagneticErrors, Float[Array, "T 3"]]:
    """``recording`` with its magnetometer distorted by known errors and drift.

    Args:
        recording: a recording whose magnetometer is calibrated (treated as the true field).
        key: PRNG key (errors and drift).
        errors: the static error; default drawn by `sample_errors` from ``ranges`` (default the
            simulator's `pdrjax.sim.MIMU_ERROR_RANGES`).
        drift_std_uT, drift_tau_s: stationary σ and correlation time of the residual-bias drift
            (σ = 0 for none).

    Returns:
        ``(distorted recording, errors, drift (T, 3) µT)``; the reading is ``errors.distort(B) + drift``.
    """
    key_errors, key_drift = jr.split(key)
    dtype = recording.mag.dtype
    if errors is None:
        errors = sample_errors(
            key=key_errors, ranges=MIMU_ERROR_RANGES if ranges is None else ranges, dtype=dtype
        )
    num = recording.mag.shape[0]
    walk = recording.walk & recording.valid
    first_walk = jnp.argmax(walk)
    path = gauss_markov(
        key=key_drift, num_samples=num, dt=1.0 / recording.fs, std=drift_std_uT, tau_s=drift_tau_s
    ).astype(dtype)
    # The drift process starts at 0 at the first walking sample (shifted in time, zero before it).
    index = jnp.arange(num)
    drift = jnp.where((index >= first_walk)[:, None], path[jnp.clip(index - first_walk, 0, num - 1)], 0.0)
    distorted = errors.distort(recording.mag) + drift
    return eqx.tree_at(lambda r: r.mag, recording, distorted), errors, drift
