"""The PDR pipeline and the paper's three schemes (hard decisions; `pdrjax.pdr.run_smooth` relaxes them).

``run(recording, params, scheme)``:

1. still phase → gyro bias (mean rate) and initial roll/pitch (mean specific force);
2. magnetometer per scheme: ``uncalibrated`` (raw readings), ``initial`` (ellipsoid fit on the
   calibration phase, Eq. 10), ``online`` (initial + residual-bias UKF during the walk, Eq. 11–24);
   ``gyro_only`` and ``mag_only`` as references;
3. initial heading: tilt-compensated magnetic heading of the mean still-phase field (Eq. 28–30);
4. gyro attitude by quaternion propagation (Eq. 31–32) from that initial attitude;
5. steps (Eq. 26) and their lengths (Eq. 27); per step the gyro heading and the magnetic heading (tilt
   compensated with the gyro's roll and pitch), fused by Eq. 33 (or one of them alone); with
   ``fusion="robust"`` instead, the disturbance-aware per-sample heading of `pdrjax.pdr.robust_heading`
   (detection, held residual-bias filter, gyro heading-rate bias) read at the steps;
6. dead reckoning (Eq. 34) from the origin.
"""

from __future__ import annotations

from typing import Literal

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float

from pdrjax import geometry
from pdrjax._platform import is_traced
from pdrjax.magnetics import NUM_PARAMETERS, EllipsoidFit, fit_ellipsoid, track_residual_bias
from pdrjax.pdr.disturbance import DisturbanceTests
from pdrjax.pdr.fusion import fuse_heading
from pdrjax.pdr.heading import gyro_attitude, initial_attitude, magnetic_heading, masked_mean
from pdrjax.pdr.robust_heading import HeadingFilterParams, fuse_disturbance_aware, held_residual_bias
from pdrjax.pdr.step_length import StepModel, step_lengths
from pdrjax.pdr.steps import Steps, detect_steps
from pdrjax.pdr.trajectory import closed_loop_error_percent, dead_reckon
from pdrjax.types import Recording

__all__ = [
    "FUSIONS",
    "SCHEMES",
    "PdrParams",
    "PdrResult",
    "calibration_samples",
    "fit_calibration",
    "run",
    "run_schemes",
]

Scheme = Literal["uncalibrated", "initial", "online", "gyro_only", "mag_only"]
# Where the gyro bias comes from: the mean rate of the still phase, or nowhere (the gyroscope is
# calibrated already, as Android's TYPE_GYROSCOPE is, and the "still" phase is a hand that drifts).
GyroBias = Literal["still", "none"]
GYRO_BIAS = ("still", "none")
SCHEMES = ("uncalibrated", "initial", "online", "gyro_only", "mag_only")
# How the magnetometer schemes combine gyro and magnetic heading: the paper's Eq. 33 per step, or the
# disturbance-aware filter of `pdrjax.pdr.robust_heading` per sample (beyond the paper).
Fusion = Literal["eq33", "robust"]
FUSIONS = ("eq33", "robust")


class PdrParams(eqx.Module):
    """Continuous parameters of the pipeline (all traced).

    ``tau`` = 0.28 makes the simulator's default gait (0.7 m steps, 3.2 m/s² vertical swing amplitude)
    come out right with p = ½; fit it to your recordings. α, β, λ are not given by the paper.
    ``tilt_gain`` (rad/s per unit of tilt error) turns on the gravity-aided roll/pitch correction of
    `gyro_attitude`; 0, the paper preset, is pure gyro propagation.

    The bias filter's noises match the simulator's default environment: a Gauss–Markov drift of
    stationary σ = 2 µT and correlation time τ = 60 s moves by ``σ √(2Δt/τ)`` ≈ 0.037 µT per 100 Hz
    sample (``bias_process_std_uT`` 0.04), and the measurement noise is the magnetometer's 0.6 µT plus
    modelling error (0.7). On 50 simulated walks, 0.01 / 0.03 / 0.04 / 0.1 µT gave online medians of
    0.84 / 0.76 / 0.69 / 1.35 % (seed 1000).
    """

    tau: Float[ArrayLike, ""] = 0.28
    exponent: Float[ArrayLike, ""] = 0.5
    alpha: Float[ArrayLike, ""] = 0.8
    beta: Float[ArrayLike, ""] = 0.2
    lam: Float[ArrayLike, ""] = 0.35
    threshold_mps2: Float[ArrayLike, ""] = 0.2
    min_interval_s: Float[ArrayLike, ""] = 0.35
    declination_rad: Float[ArrayLike, ""] = 0.0
    bias_process_std_uT: Float[ArrayLike, ""] = 0.04
    bias_measurement_std_uT: Float[ArrayLike, ""] = 0.7
    tilt_gain: Float[ArrayLike, ""] = 0.0


class PdrResult(eqx.Module):
    """Output of `run`.

    Attributes:
        positions_m: ``(S, 2)`` (east, north) after each step, m; the last row is the end point.
        heading_rad: ``(S,)`` heading used for each step.
        lengths_m: ``(S,)`` step lengths.
        steps: the detected `Steps`.
        fused: ``(S,)`` where Eq. 33's fusion case applied.
        closed_loop_percent: ``()`` end-to-start distance in % of the distance walked.
        fit: the `EllipsoidFit` of the calibration phase (its ``ok`` says whether it could be used).
    """

    positions_m: Float[Array, "S 2"]
    heading_rad: Float[Array, " S"]
    lengths_m: Float[Array, " S"]
    steps: Steps
    fused: Bool[Array, " S"]
    closed_loop_percent: Float[Array, ""]
    fit: EllipsoidFit


def _check_recording(recording: Recording, scheme: str) -> None:
    """Clear errors for recordings the pipeline cannot use (concrete input only)."""
    # NumPy throughout: jnp operations would be staged when run is traced over other arguments.
    valid = np.asarray(recording.valid)
    walk = np.asarray(recording.walk) & valid
    if not walk.any():
        raise ValueError("run: the recording has no walk phase (recording.walk is all False)")
    first_walk = int(np.argmax(walk))
    still = (np.asarray(recording.still) & valid)[:first_walk]
    if still.sum() < 2:
        raise ValueError(
            "run: the recording has no still phase before the walk; the gyro bias and the initial tilt "
            "are estimated there (mark at least a second of rest in recording.still)"
        )
    if scheme in ("initial", "online", "mag_only"):
        calibration = int((np.asarray(recording.calibration) & valid).sum())
        if calibration < NUM_PARAMETERS:
            raise ValueError(
                f"run: the calibration phase has {calibration} samples, too short to fit the magnetometer "
                f"(at least {NUM_PARAMETERS}, in practice tens of seconds of rotation); use scheme='uncalibrated' "
                "or 'gyro_only', or record a calibration"
            )


class _Prepared(eqx.Module):
    """What both the hard pipeline and its smooth relaxation need before the steps."""

    field: Array  # (T, 3) the magnetometer as the scheme corrects it
    attitude: Array  # (T, 4) gyro attitude
    walk: Array  # (T,) walking samples
    first_walk: Array  # () index of the first walking sample
    heading0: Array  # () initial (magnetic) heading
    gyro_at_start: Array  # () gyro heading at the start of the walk
    fit: EllipsoidFit
    nis_rejected: Array  # (T,) samples the held residual-bias filter gated (robust online only)
    reference_field: Array  # () undisturbed field strength the scheme's field should have


def calibration_samples(
    mag: Float[Array, "T 3"], mask: Bool[Array, " T"], max_samples: int
) -> tuple[Float[Array, "N 3"], Bool[Array, " N"]]:
    """The masked samples in a fixed-size buffer of ``max_samples`` rows (static), for the ellipsoid fit.

    All of them if they fit, else ``max_samples`` evenly spaced ones (by rank among the masked
    samples); unused rows are masked out. The fit's cost then depends on ``max_samples``, not on the
    length of the recording.
    """
    seen = jnp.cumsum(mask.astype(jnp.int32))  # masked samples up to and including each one
    count = seen[-1]
    slots = jnp.arange(max_samples, dtype=seen.dtype)
    # Slot j takes the masked sample of rank floor(j · count / max_samples) when subsampling, rank j
    # otherwise; the sample of rank r is the first where ``seen`` reaches r + 1.
    wanted = jnp.where(count > max_samples, (slots * count) // max_samples, slots)
    index = jnp.searchsorted(seen, wanted + 1, side="left")
    index = jnp.clip(index, 0, mag.shape[0] - 1)
    used = slots < jnp.minimum(count, max_samples)
    return mag[index], used & mask[index]


def fit_calibration(recording: Recording, max_calibration_samples: int = 4096) -> EllipsoidFit:
    """The ellipsoid fit of the recording's calibration phase, as the schemes use it (never raises;
    check ``ok``). Compute it once and pass it as ``fit=`` when the pipeline runs many times on the
    same recording, e.g. while fitting `PdrParams`: the fit does not depend on them."""
    samples, sample_mask = calibration_samples(
        recording.mag, recording.calibration & recording.valid, max_calibration_samples
    )
    return fit_ellipsoid(samples, mask=sample_mask, throw=False)


def _prepare(
    recording: Recording,
    params: PdrParams,
    scheme: str,
    max_samples: int,
    fit: EllipsoidFit | None = None,
    gyro_bias: GyroBias = "still",
    fusion: Fusion = "eq33",
    tests: DisturbanceTests | None = None,
) -> _Prepared:
    """Steps 1–4 of the module docstring: calibration per scheme, alignment, gyro attitude."""
    if scheme not in SCHEMES:
        raise ValueError(f"run: scheme must be one of {SCHEMES}, got {scheme!r}")
    if fusion not in FUSIONS:
        raise ValueError(f"run: fusion must be one of {FUSIONS}, got {fusion!r}")
    if gyro_bias not in GYRO_BIAS:
        raise ValueError(f"run: gyro_bias must be one of {GYRO_BIAS}, got {gyro_bias!r}")
    if not is_traced(recording.acc, recording.still, recording.walk, recording.calibration):
        _check_recording(recording, scheme)
    dt = 1.0 / recording.fs
    still, walk = recording.still & recording.valid, recording.walk & recording.valid
    # Only the still phase before the walk aligns the sensor.
    first_walk = jnp.argmax(walk)
    still = still & (jnp.arange(still.shape[0]) < first_walk)

    fit = fit_calibration(recording, max_samples) if fit is None else fit
    nis_rejected = jnp.zeros(walk.shape, bool)
    # Without a usable fit the mean magnitude stands in (the result is flagged by fit.ok anyway).
    mean_strength = jnp.mean(jnp.linalg.norm(recording.mag, axis=-1))
    reference_field = jnp.where(fit.ok & (scheme != "uncalibrated"), fit.field, mean_strength)
    if scheme == "uncalibrated":
        field = recording.mag
    else:
        # A failed fit (flagged in result.fit) falls back to the raw readings rather than NaN.
        field = jnp.where(fit.ok, fit.correct(recording.mag), recording.mag)
        if scheme == "online" and fusion == "robust":
            # Held while disturbed: no learning from an implausible strength, gated by its NIS.
            track = held_residual_bias(
                field,
                reference_field_uT=reference_field,
                mask=walk,
                magnitude_tol_uT=None if tests is None else tests.magnitude_tol_uT,
                process_std_uT=params.bias_process_std_uT,
                measurement_std_uT=params.bias_measurement_std_uT,
            )
            field, nis_rejected = track.corrected_uT, track.gated
        elif scheme == "online":
            track = track_residual_bias(
                field,
                reference_field=reference_field,
                process_std_uT=params.bias_process_std_uT,
                measurement_std_uT=params.bias_measurement_std_uT,
                mask=walk,
            )
            field = track.corrected_uT

    bias = jnp.zeros(3, recording.gyr.dtype) if gyro_bias == "none" else masked_mean(recording.gyr, still)
    initial, heading0 = initial_attitude(recording.acc, field, still, params.declination_rad)
    attitude = gyro_attitude(
        initial,
        recording.gyr,
        dt,
        bias,
        start_index=first_walk,
        acc=recording.acc,
        tilt_gain=params.tilt_gain,
    )
    return _Prepared(
        field=field,
        attitude=attitude,
        walk=walk,
        first_walk=first_walk,
        heading0=heading0,
        gyro_at_start=geometry.heading_from_quat(attitude[first_walk]),
        fit=fit,
        nis_rejected=nis_rejected,
        reference_field=reference_field,
    )


def run(
    recording: Recording,
    params: PdrParams | None = None,
    scheme: Scheme = "online",
    max_steps: int = 1024,
    step_model: StepModel = "power",
    max_calibration_samples: int = 4096,
    gyro_bias: GyroBias = "still",
    fusion: Fusion = "eq33",
    disturbance_tests: DisturbanceTests | None = None,
    heading_filter_params: HeadingFilterParams | None = None,
) -> PdrResult:
    """Run the PDR pipeline on one recording with one of the schemes (see the module docstring).

    The exact, hard version (for evaluation); `pdrjax.pdr.run_smooth` is its differentiable
    relaxation. Vmap over walks or over `PdrParams` at the call site. ``max_calibration_samples``
    (static) bounds the ellipsoid fit's work: a longer calibration phase is evenly subsampled
    (`calibration_samples`). ``gyro_bias`` (static): ``"still"`` subtracts the still phase's mean rate
    (the paper's choice, right for a sensor at rest on a table); ``"none"`` trusts the gyroscope as
    delivered (right for phones, whose driver removes the bias, held in a hand that slowly turns by a
    few mrad/s: on the IPIN logs that "bias" is 5–10 mrad/s and would add 0.3–0.6°/s of drift).

    ``fusion`` (static) for the magnetometer schemes: ``"eq33"`` (default, the paper's per-step rule
    exactly as written, `fuse_heading`) or ``"robust"``: per sample, magnetic disturbances are detected
    (`pdrjax.pdr.detect_disturbance`, thresholds ``disturbance_tests``), the online scheme's residual-bias
    filter is held while they last (`pdrjax.pdr.robust_heading.held_residual_bias`), and the heading is
    the disturbance-aware filter's (`pdrjax.pdr.heading_filter`, ``heading_filter_params``), read at the
    steps; ``fused`` then marks steps where the field was trusted.

    Raises:
        ValueError: an unknown scheme; on concrete input also a recording without a walk, without a still
            phase before it, with a calibration phase too short to fit (magnetometer schemes), or in
            which no step is detected. Under jit/vmap these show as ``fit.ok`` False or zero steps.
    """
    params = PdrParams() if params is None else params
    prepared = _prepare(
        recording, params, scheme, max_calibration_samples, None, gyro_bias, fusion, disturbance_tests
    )
    return _run_prepared(
        recording,
        params,
        scheme,
        prepared,
        max_steps,
        step_model,
        fusion,
        disturbance_tests,
        heading_filter_params,
    )


def run_schemes(
    recording: Recording,
    params: PdrParams | None = None,
    schemes=("uncalibrated", "initial", "online"),
    max_steps: int = 1024,
    step_model: StepModel = "power",
    max_calibration_samples: int = 4096,
    gyro_bias: GyroBias = "still",
    fusion: Fusion = "eq33",
    disturbance_tests: DisturbanceTests | None = None,
    heading_filter_params: HeadingFilterParams | None = None,
) -> dict[str, PdrResult]:
    """`run` for several schemes of one recording, sharing the calibration fit: ``{scheme: PdrResult}``."""
    params = PdrParams() if params is None else params
    unknown = [s for s in schemes if s not in SCHEMES]
    if unknown:
        raise ValueError(f"run_schemes: schemes must be among {SCHEMES}, got {unknown}")
    fit = fit_calibration(recording, max_calibration_samples)
    return {
        scheme: _run_prepared(
            recording,
            params,
            scheme,
            _prepare(
                recording, params, scheme, max_calibration_samples, fit, gyro_bias, fusion, disturbance_tests
            ),
            max_steps,
            step_model,
            fusion,
            disturbance_tests,
            heading_filter_params,
        )
        for scheme in schemes
    }


def _run_prepared(
    recording: Recording,
    params: PdrParams,
    scheme: str,
    prepared: _Prepared,
    max_steps: int,
    step_model: str,
    fusion: Fusion = "eq33",
    tests: DisturbanceTests | None = None,
    heading_params: HeadingFilterParams | None = None,
) -> PdrResult:
    dtype = recording.acc.dtype
    attitude, field, walk = prepared.attitude, prepared.field, prepared.walk
    steps = detect_steps(
        recording.acc,
        fs=recording.fs,
        threshold_mps2=params.threshold_mps2,
        min_interval_s=params.min_interval_s,
        mask=walk,
        max_steps=max_steps,
    )
    if not is_traced(steps.num_steps) and int(steps.num_steps) == 0:
        raise ValueError(
            "run: no steps were detected during the walk; check recording.walk and the step thresholds "
            f"(threshold_mps2={float(params.threshold_mps2)}, min_interval_s={float(params.min_interval_s)})"
        )
    lengths = step_lengths(steps, tau=params.tau, exponent=params.exponent, model=step_model)
    at_steps = attitude[steps.index]
    roll, pitch, _ = geometry.quat_to_euler(at_steps)
    gyro_heading = geometry.heading_from_quat(at_steps)
    mag_heading = magnetic_heading(field[steps.index], roll, pitch, params.declination_rad)

    if scheme == "gyro_only":
        heading, fused = gyro_heading, jnp.zeros_like(steps.mask)
    elif scheme == "mag_only":
        heading, fused = mag_heading, steps.mask
    elif fusion == "robust":
        disturbance, track, _, _ = fuse_disturbance_aware(
            field,
            attitude,
            recording.fs,
            mask=walk,
            initial_heading=prepared.heading0,
            reference_field_uT=prepared.reference_field,
            nis_rejected=prepared.nis_rejected if scheme == "online" else None,
            declination_rad=params.declination_rad,
            tests=tests,
            params=heading_params,
        )
        heading = track.heading_rad[steps.index]
        fused = ~disturbance.disturbed[steps.index] & steps.mask
    else:
        heading, fused = fuse_heading(
            gyro_heading,
            mag_heading,
            steps.mask,
            prepared.heading0,
            prepared.gyro_at_start,
            prepared.heading0,
            alpha=params.alpha,
            beta=params.beta,
            lam=params.lam,
        )
    start = jnp.zeros(2, dtype)
    positions = dead_reckon(lengths, heading, steps.mask, start)
    return PdrResult(
        positions_m=positions,
        heading_rad=heading,
        lengths_m=lengths,
        steps=steps,
        fused=fused,
        closed_loop_percent=closed_loop_error_percent(positions, lengths, steps.mask, start),
        fit=prepared.fit,
    )
