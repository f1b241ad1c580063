"""Per-sample detection of magnetic disturbances, with the reason for every decision.

A calibrated magnetometer measures the Earth's field only where nothing else is near; steel, motors and
electronics indoors add fields of several µT to tens of µT that turn the magnetic heading by tens of
degrees. Four tests look for that, each on its own evidence, and every sample records which ones failed
(a bit mask, `REASONS`), so a gate never fails silently:

- ``magnitude``: ``| |B| − F |`` above ``magnitude_tol_uT``, F the reference field strength;
- ``dip``: the angle between the field and the horizontal plane (the inclination, positive when the
  field points down, as in the northern hemisphere) departs from the reference by more than
  ``dip_tol_rad``; the vertical is the attitude's up direction, i.e. gravity from the accelerometer
  through the gyro-aided tilt estimate (the raw accelerometer carries the walker's accelerations);
- ``nis``: the residual-bias UKF rejected the sample by its innovation gate
  (`pdrjax.magnetics.track_residual_bias` with ``gate_probability``), i.e. the field is inconsistent
  with the bias it has tracked so far;
- ``heading_rate``: over the last ``window_s`` the magnetic heading turned by more than
  ``heading_rate_tol_rad`` away from what the gyro says it turned. This is the per-sample form of the
  consistency test in the paper's Eq. 33 (``|Δψ_m| ≤ |Δψ_g|``, per step), compared as a difference so
  that a turn cannot hide a disturbance.

A sample is ``disturbed`` when a test fails there or failed less than ``hold_s`` ago (bit ``hold``):
the field must pass every test for ``hold_s`` before it is trusted again, so a decision does not
flicker at the edge of a disturbance. With ``debounce_s`` > 0 a failure counts only once failures fill
``debounce_fraction`` of the last ``debounce_s`` (causal), so that isolated alarms of a noisy test
neither flag a sample nor start a hold; off by default (see `DisturbanceTests`).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from pdrjax import geometry
from pdrjax.params import number, require
from pdrjax.pdr.filtering import window_sums
from pdrjax.pdr.heading import magnetic_heading

__all__ = ["REASONS", "Disturbance", "DisturbanceTests", "body_geometry", "detect_disturbance", "inclination"]

REASONS = {"magnitude": 1, "dip": 2, "nis": 4, "heading_rate": 8, "hold": 16}
"""Bit of each reason in `Disturbance.reasons`."""


class DisturbanceTests(eqx.Module):
    """Thresholds and durations of `detect_disturbance`; give them as arrays to sweep them (or vmap over
    recordings of different rates) without recompiling.

    Defaults: 5 µT is ~10 % of the Earth's field, above the slow residual-bias drift of a calibrated
    phone or module (a few µT). 5° of heading change in 1 s is several times the noise of a consumer
    magnetometer (~0.6 µT, i.e. ~0.7° on a 50 µT field). 8° of dip: the dip also carries the error of
    the tilt estimate, and on the hand-held Tyrex texting walks undisturbed stretches reach ±7°
    (4° flagged 9 % of the clean walk; chosen on those two development walks, not held out).

    ``debounce_s`` (default 0: every failure counts) and ``debounce_fraction``: see the module
    docstring. Measured with ``debounce_s=0.5, debounce_fraction=0.8``: on 20 simulated walks past
    dipoles (``python experiments/run.py experiment=disturbance_mc study.num_walks=20
    pdr.fusion.tests.debounce_s=0.5 pdr.fusion.tests.debounce_fraction=0.8``) detection precision 0.28 → 0.67 and recall
    0.96 → 0.68 (9.8 % truly disturbed; detected 34 % → 11 %), the robust heading's RMSE 2.15° → 2.39°;
    on the two Tyrex development walks (``robust_heading(..., fusion=Robust(tests=DisturbanceTests(
    debounce_s=0.5, debounce_fraction=0.8)), alignment=<the phone preset's>)``, scored as the
    ``tyrex_heading`` task scores) 1.35° / 4.66° → 3.50° / 5.93°; on the eight IPIN development logs
    (``experiment=ipin_eval pdr.walking_direction.mode=pose_changes`` with these tests in the phone
    preset's `Robust`) the online scheme's closed loop 4.65 → 5.60 %. Trusting more of these fields
    costs the heading (the filter, not the detector, limits it), so the default stays as it was.
    """

    magnitude_tol_uT: Float[Array, ""] = number(5.0)
    dip_tol_rad: Float[Array, ""] = number(float(np.deg2rad(8.0)))
    heading_rate_tol_rad: Float[Array, ""] = number(float(np.deg2rad(5.0)))
    window_s: Float[Array, ""] = number(1.0)
    hold_s: Float[Array, ""] = number(1.0)
    debounce_s: Float[Array, ""] = number(0.0)
    debounce_fraction: Float[Array, ""] = number(0.5)

    def __check_init__(self):
        for name in ("magnitude_tol_uT", "dip_tol_rad", "heading_rate_tol_rad", "window_s"):
            require(self, name, lambda v: v > 0, "positive")
        for name in ("hold_s", "debounce_s"):
            require(self, name, lambda v: v >= 0, "≥ 0 s")
        require(self, "debounce_fraction", lambda v: (v > 0) & (v <= 1), "in (0, 1]")


class Disturbance(eqx.Module):
    """Output of `detect_disturbance`, time first; ``(T,)`` each.

    Attributes:
        disturbed: True where the field is not trusted.
        reasons: bit mask of `REASONS` per sample (0 where trusted or outside the mask).
        magnitude_error_uT: ``|B| − F``, µT.
        dip_error_rad: inclination minus the reference's, rad.
        heading_rate_error_rad: magnetic minus gyro heading change over the window, rad.
        mask: the samples that were tested.
    """

    disturbed: Bool[Array, " T"]
    reasons: Int[Array, " T"]
    magnitude_error_uT: Float[Array, " T"]
    dip_error_rad: Float[Array, " T"]
    heading_rate_error_rad: Float[Array, " T"]
    mask: Bool[Array, " T"]

    def counts(self) -> dict[str, int]:
        """Samples per reason, and ``disturbed``/``tested`` totals (concrete input; one walk)."""
        reasons = np.asarray(self.reasons)
        mask = np.asarray(self.mask)
        out = {name: int(((reasons & bit) != 0)[mask].sum()) for name, bit in REASONS.items()}
        out["disturbed"] = int(np.asarray(self.disturbed)[mask].sum())
        out["tested"] = int(mask.sum())
        return out

    def explain(self, index: int) -> list[str]:
        """The reasons (names) of sample ``index``'s decision; empty where the field was trusted."""
        bits = int(np.asarray(self.reasons)[index])
        return [name for name, bit in REASONS.items() if bits & bit]


def inclination(
    field_body: Float[ArrayLike, "... 3"], up_body: Float[ArrayLike, "... 3"]
) -> Float[Array, "..."]:
    """Inclination (dip) of a field: its angle below the horizontal plane, rad (positive pointing down)."""
    field_body, up_body = jnp.asarray(field_body), jnp.asarray(up_body)
    norm = jnp.linalg.norm(field_body, axis=-1) * jnp.linalg.norm(up_body, axis=-1)
    sine = -jnp.sum(field_body * up_body, axis=-1) / jnp.where(norm > 0, norm, 1.0)
    return jnp.arcsin(jnp.clip(sine, -1.0, 1.0))


def _window_change(x: Array, lag: Array) -> Array:
    """Wrap-aware change of an angle series over the last ``lag`` samples (since the first sample for
    the first ``lag``); ``lag`` may be traced."""
    previous = x[jnp.maximum(jnp.arange(x.shape[0], dtype=lag.dtype) - lag, 0)]
    return geometry.angle_diff(x, previous)


def detect_disturbance(
    field_body_uT: Float[Array, "T 3"],
    attitude: Float[Array, "T 4"],
    fs: Float[ArrayLike, ""],
    *,
    reference_field_uT: Float[ArrayLike, ""],
    reference_dip_rad: Float[ArrayLike, ""],
    nis_rejected: Bool[Array, " T"] | None = None,
    mask: Bool[Array, " T"] | None = None,
    tests: DisturbanceTests | None = None,
    body: tuple[Array, Array, Array] | None = None,
) -> Disturbance:
    """Test every sample of a calibrated field for a disturbance (see the module docstring).

    Args:
        field_body_uT: ``(T, 3)`` calibrated field in the body frame, µT.
        attitude: ``(T, 4)`` body-to-nav attitude from the gyro (tilt aided by gravity); its roll and
            pitch level the field, its up direction gives the dip, its heading changes are the gyro's.
        fs: sampling rate, Hz (may be traced).
        reference_field_uT, reference_dip_rad: the undisturbed field's strength and inclination (e.g.
            from the still phase before the walk, or from a geomagnetic model).
        nis_rejected: ``(T,)`` samples rejected by the residual-bias filter's innovation gate
            (`pdrjax.magnetics.BiasTrack.gated`); None skips the NIS test.
        mask: ``(T,)`` samples to test (e.g. the walk); others are left undisturbed with no reason.
        tests: the thresholds (default `DisturbanceTests()`).
        body: `body_geometry` of ``(field_body_uT, attitude)`` when the caller has it already.

    Returns:
        A `Disturbance`.
    """
    num = field_body_uT.shape[0]
    if field_body_uT.ndim != 2 or field_body_uT.shape[1] != 3 or attitude.shape != (num, 4):
        raise ValueError(
            "detect_disturbance: field_body_uT must be (T, 3) and attitude (T, 4); got "
            f"{field_body_uT.shape} and {attitude.shape}"
        )
    tests = DisturbanceTests() if tests is None else tests
    mask = jnp.ones(num, bool) if mask is None else jnp.asarray(mask, bool)
    body = body_geometry(field_body_uT, attitude) if body is None else body
    return _detect(field_body_uT, *body, fs, reference_field_uT, reference_dip_rad, nis_rejected, mask, tests)


def body_geometry(
    field_body_uT: Float[Array, "T 3"],
    attitude: Float[Array, "T 4"],
    declination_rad: Float[ArrayLike, ""] = 0.0,
) -> tuple[Float[Array, "T 3"], Float[Array, " T"], Float[Array, " T"]]:
    """What the tests read from the attitude: ``(up direction in the body frame (T, 3), tilt-compensated
    magnetic heading (T,) with ``declination_rad``, gyro heading (T,))``; only heading changes are tested,
    so the declination does not matter to them."""
    up_body = geometry.quat_rotate(
        geometry.quat_conjugate(attitude), jnp.array([0.0, 0.0, 1.0], field_body_uT.dtype)
    )
    roll, pitch, _ = geometry.quat_to_euler(attitude)
    mag_heading = magnetic_heading(field_body_uT, roll, pitch, declination_rad)
    return up_body, mag_heading, geometry.heading_from_quat(attitude)


@eqx.filter_jit
def _detect(
    field_body_uT,
    up_body,
    mag_heading,
    gyro_heading,
    fs,
    reference_field_uT,
    reference_dip_rad,
    nis_rejected,
    mask,
    tests,
):
    num = field_body_uT.shape[0]
    dtype = field_body_uT.dtype
    fs = jnp.asarray(fs, dtype)
    index = jnp.arange(num)
    lag = jnp.maximum(jnp.round(jnp.asarray(tests.window_s, dtype) * fs), 1).astype(index.dtype)
    hold = jnp.maximum(jnp.round(jnp.asarray(tests.hold_s, dtype) * fs), 0).astype(index.dtype)
    magnitude_error = jnp.linalg.norm(field_body_uT, axis=-1) - jnp.asarray(reference_field_uT, dtype)
    dip_error = inclination(field_body_uT, up_body) - jnp.asarray(reference_dip_rad, dtype)
    rate_error = geometry.angle_diff(_window_change(mag_heading, lag), _window_change(gyro_heading, lag))

    failed = {
        "magnitude": jnp.abs(magnitude_error) > tests.magnitude_tol_uT,
        "dip": jnp.abs(dip_error) > tests.dip_tol_rad,
        "nis": jnp.zeros(num, bool) if nis_rejected is None else nis_rejected,
        "heading_rate": jnp.abs(rate_error) > tests.heading_rate_tol_rad,
    }
    reasons = sum(jnp.where(failed[name], REASONS[name], 0) for name in failed)
    reasons = jnp.where(mask, reasons, 0)
    any_failed = reasons != 0
    # Debounce: a failure counts once failures fill `debounce_fraction` of the last `debounce_s`
    # (causal); isolated alarms of a noisy test then neither flag a sample nor start a hold.
    window = jnp.maximum(jnp.round(jnp.asarray(tests.debounce_s, dtype) * fs), 1).astype(index.dtype)
    recent = window_sums(any_failed.astype(index.dtype))(index + 1 - window, index + 1)
    filled = jnp.minimum(index + 1, window).astype(dtype) * jnp.asarray(tests.debounce_fraction, dtype)
    persistent = recent.astype(dtype) >= filled
    any_failed = any_failed & persistent
    reasons = jnp.where(any_failed, reasons, 0)
    # Hold: within `hold` samples after the last failure (causal, so an online user sees the same).
    last_failure = jax.lax.cummax(jnp.where(any_failed, index, -(hold + 1)))
    held = mask & ~any_failed & (index - last_failure <= hold)
    reasons = reasons | jnp.where(held, REASONS["hold"], 0)
    return Disturbance(
        disturbed=reasons != 0,
        reasons=reasons.astype(jnp.int32),
        magnitude_error_uT=magnitude_error,
        dip_error_rad=dip_error,
        heading_rate_error_rad=rate_error,
        mask=mask,
    )
