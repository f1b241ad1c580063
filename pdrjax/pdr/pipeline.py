"""The PDR pipeline and the paper's three schemes, in two decision modes over one parameter tree.

``run(recording, params, scheme)`` (exact, for evaluation) and ``run_smooth`` (relaxed, for fitting)
consume the same `PdrParams`, a tree of stage Modules, each with its parameters, its single defaults, its
checks and its hard and relaxed form side by side:

1. `Alignment`: still phase → gyro bias (``gyro_bias``) and initial roll/pitch (mean specific force);
2. magnetometer per scheme: ``uncalibrated`` (raw readings), ``initial`` (ellipsoid fit on the
   calibration phase, Eq. 10, `Calibration`: least squares as in the paper, or held near a sphere by a
   prior for phones waved by hand), ``online`` (initial + residual-bias UKF during the walk, Eq. 11–24,
   `pdrjax.magnetics.ResidualBiasFilter`); ``gyro_only`` and ``mag_only`` as references;
3. initial heading: tilt-compensated magnetic heading of the mean still-phase field (Eq. 28–30);
4. gyro attitude by quaternion propagation (Eq. 31–32) from that initial attitude (`Alignment.align`;
   `run_schemes` propagates it once for all schemes when only their initial heading differs);
5. steps (Eq. 26, `StepDetection`) and their lengths (Eq. 27, a `StepLength`: `Power`, `Kim`,
   `Constant`); per step the gyro heading and the magnetic heading (tilt compensated with the gyro's
   roll and pitch), fused by a `HeadingFusion` strategy: `Eq33` (the paper's, default) or `Robust`
   (detection, held residual-bias filter, gyro heading-rate bias, read at the steps);
6. dead reckoning (Eq. 34) from the origin.

The relaxed mode works per *sample* instead of per detected step: every sample k is a step of weight
``w_k ∈ [0, 1]`` (`StepDetection.candidates`, then a budget of one step per T_th: ``w_k = min(c_k,
clip(1 − M_k, 0, 1))`` with ``M_k`` the step mass of the previous ``interval_window`` samples within
T_th); its length uses the running minimum since the last step (restarted by step mass older than T_th)
and the running mean; the heading update is the fusion's own rule against the state at the last step,
with its gates relaxed; position, distance and the last-step state move by ``w_k`` of a full step.
With every width 0 (`PdrParams.hardened`) each gate is the exact comparison and `run_smooth` equals
`run` (the tests check this); positive widths trade that exactness for gradients.
"""

from __future__ import annotations

from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from pdrjax import geometry
from pdrjax._platform import is_traced
from pdrjax.geometry import angle_diff, wrap_angle
from pdrjax.magnetics import NUM_PARAMETERS, EllipsoidFit, ResidualBiasFilter, SpherePrior, fit_ellipsoid
from pdrjax.pdr.fusion import Eq33, FusionInputs, GyroOnly, HeadingFusion, MagOnly, fuse_at_steps
from pdrjax.pdr.heading import Alignment, StillPhaseVectors, magnetic_heading
from pdrjax.pdr.robust_heading import Robust
from pdrjax.pdr.step_length import Power, StepLength
from pdrjax.pdr.steps import StepDetection, Steps
from pdrjax.pdr.trajectory import closed_loop_error_percent, dead_reckon
from pdrjax.pdr.walking_direction import WalkingDirection
from pdrjax.types import Recording

__all__ = [
    "FUSIONS",
    "SCHEMES",
    "Calibration",
    "PdrParams",
    "PdrResult",
    "SmoothPdrResult",
    "calibration_samples",
    "fit_calibration",
    "run",
    "run_schemes",
    "run_smooth",
]

Scheme = Literal["uncalibrated", "initial", "online", "gyro_only", "mag_only"]
SCHEMES = ("uncalibrated", "initial", "online", "gyro_only", "mag_only")
PAPER_SCHEMES = ("uncalibrated", "initial", "online")
"""The paper's three schemes, in its order (Table 1)."""
FUSIONS: dict[str, type[HeadingFusion]] = {f.name: f for f in (Eq33, Robust)}
"""The heading fusion strategies by name (configuration: ``pdr.fusion.rule``)."""
# The reference schemes replace the fusion by one heading source.
_SCHEME_FUSION = {"gyro_only": GyroOnly(), "mag_only": MagOnly()}


class Calibration(eqx.Module):
    """The initial calibration stage: the ellipsoid fit (Eq. 10) of the recording's calibration phase.

    Attributes:
        prior: None (default, the paper's least-squares fit), or a `pdrjax.magnetics.SpherePrior` for the
            maximum a posteriori fit that stays physical on calibrations waved by hand (a field that
            drifts near the body, partial coverage: the phone preset).
    """

    prior: SpherePrior | None = None

    def __check_init__(self):
        if self.prior is not None and not isinstance(self.prior, SpherePrior):
            raise TypeError(f"Calibration: prior must be a SpherePrior or None, got {self.prior!r}")

    def fit(self, recording: Recording, max_samples: int = 4096) -> EllipsoidFit:
        """The fit of the calibration phase, at most ``max_samples`` of it (`calibration_samples`;
        static); never raises: check ``ok``."""
        samples, sample_mask = calibration_samples(
            recording.mag, recording.calibration & recording.valid, max_samples
        )
        return fit_ellipsoid(samples, mask=sample_mask, prior=self.prior, throw=False)


class PdrParams(eqx.Module):
    """Every parameter and strategy of the pipeline: one stage Module each (all numbers traced).

    Attributes:
        steps: `StepDetection` (Eq. 26: A_th, T_th, filter, relaxation widths).
        length: a `StepLength` model (default `Power`, Eq. 27: τ, p).
        fusion: a `HeadingFusion` strategy (default `Eq33`: α, β, λ; or `Robust`).
        bias_filter: `pdrjax.magnetics.ResidualBiasFilter` (the online scheme's UKF noises).
        alignment: `Alignment` (gyro-bias source, tilt gain, declination).
        calibration: `Calibration` (the initial calibration's fit: plain or with a prior).
        walking_direction: `WalkingDirection` (the heading of a hand-held phone that changes pose; off
            by default, on in the phone preset).

    A parameter is named by its path, e.g. ``"fusion.alpha"`` or ``"length.tau"``, in sweeps, fits and
    results tables (`pdrjax.params.set_paths`).
    """

    steps: StepDetection = eqx.field(default_factory=StepDetection)
    length: StepLength = eqx.field(default_factory=Power)
    fusion: HeadingFusion = eqx.field(default_factory=Eq33)
    bias_filter: ResidualBiasFilter = eqx.field(default_factory=ResidualBiasFilter)
    alignment: Alignment = eqx.field(default_factory=Alignment)
    calibration: Calibration = eqx.field(default_factory=Calibration)
    walking_direction: WalkingDirection = eqx.field(default_factory=WalkingDirection)

    def __check_init__(self):
        for name, kind in (
            ("steps", StepDetection),
            ("length", StepLength),
            ("fusion", HeadingFusion),
            ("bias_filter", ResidualBiasFilter),
            ("alignment", Alignment),
            ("calibration", Calibration),
            ("walking_direction", WalkingDirection),
        ):
            if not isinstance(getattr(self, name), kind):
                raise TypeError(f"PdrParams: {name} must be a {kind.__name__}, got {getattr(self, name)!r}")

    def hardened(self) -> PdrParams:
        """Every relaxation width 0: `run_smooth` then reproduces `run`."""
        params = eqx.tree_at(lambda p: p.steps, self, self.steps.hardened())
        if isinstance(params.fusion, Eq33):
            params = eqx.tree_at(lambda p: p.fusion.angle_width_rad, params, jnp.zeros(()))
        return params


def phone_params() -> PdrParams:
    """The ``phone`` preset: a hand-held phone in texting pose (`configs/pdr/phone.yaml`, which the tests
    keep equal to this; the numbers and their sources are there): the gyro bias matched to the rotation
    of gravity and the field over the still phase (`StillPhaseVectors`), gravity-aided tilt (gain 0.1),
    a sphere prior on the hand-waved calibration, a 0.6 m/s² step threshold, Weinberg's p = 1/4 with
    τ = 0.45, the disturbance-aware heading (`Robust`), the IPIN 2023 site's declination (≈ +4°,
    Nuremberg; set ``alignment.declination_rad`` for another site), the walking direction followed
    continuously from the steps' acceleration (`WalkingDirection`, ``mode="continuous"``) and the
    residual-bias filter's noise levels quoted at 50 Hz, the rate they were measured with on the IPIN
    logs, and scaled to the recording's (`ResidualBiasFilter`, ``noise_rate_hz``)."""
    return PdrParams(
        steps=StepDetection(threshold_mps2=0.6),
        length=Power(tau=0.45, exponent=0.25),
        fusion=Robust(),
        bias_filter=ResidualBiasFilter(noise_rate_hz=50.0),
        alignment=Alignment(
            gyro_bias=StillPhaseVectors(), tilt_gain=0.1, declination_rad=0.06981317007977318
        ),
        calibration=Calibration(prior=SpherePrior()),
        walking_direction=WalkingDirection(enabled=True, mode="continuous"),
    )


PRESETS = {"paper": PdrParams, "phone": phone_params}
"""Named pipelines, ``{name: () -> PdrParams}``: ``paper`` (`PdrParams()`, the paper's waist-mounted
sensor, unchanged) and ``phone`` (`phone_params`). ``Recording.pdr_preset`` picks the one `run`,
`run_schemes` and `run_smooth` use when given no parameters."""


def preset_params(recording: Recording) -> PdrParams:
    """The `PdrParams` of ``recording.pdr_preset`` (a ValueError names an unknown one)."""
    if recording.pdr_preset not in PRESETS:
        raise ValueError(
            f"Recording.pdr_preset must be one of {sorted(PRESETS)}, got {recording.pdr_preset!r}"
        )
    return PRESETS[recording.pdr_preset]()


class PdrResult(eqx.Module):
    """Output of `run`.

    Attributes:
        positions_m: ``(S, 2)`` (east, north) after each step, m; the last row is the end point.
        heading_rad: ``(S,)`` heading used for each step (the walking direction: the fused device heading
            plus ``pose_correction_rad``).
        pose_correction_rad: ``(S,)`` `WalkingDirection`'s correction for the phone's pose (0 without
            pose changes, or when it is off).
        lengths_m: ``(S,)`` step lengths.
        steps: the detected `Steps`.
        fused: ``(S,)`` where Eq. 33's fusion case applied.
        closed_loop_percent: ``()`` end-to-start distance in % of the distance walked.
        fit: the `EllipsoidFit` of the calibration phase (its ``ok`` says whether it could be used).
    """

    positions_m: Float[Array, "S 2"]
    heading_rad: Float[Array, " S"]
    pose_correction_rad: Float[Array, " S"]
    lengths_m: Float[Array, " S"]
    steps: Steps
    fused: Bool[Array, " S"]
    closed_loop_percent: Float[Array, ""]
    fit: EllipsoidFit


class SmoothPdrResult(eqx.Module):
    """Output of `run_smooth`, per sample.

    Attributes:
        positions_m: ``(T, 2)`` (east, north) after each sample, m; the last row is the end point.
        heading_rad: ``(T,)`` heading after each sample (that of the last step, in the soft sense; the
            walking direction, with `WalkingDirection`'s pose correction).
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
    """What both decision modes need before the steps."""

    field: Array  # (T, 3) the magnetometer as the scheme corrects it
    attitude: Array  # (T, 4) gyro attitude
    walk: Array  # (T,) walking samples
    heading0: Array  # () initial (magnetic) heading
    gyro_at_start: Array  # () gyro heading at the start of the walk
    fit: EllipsoidFit
    fusion: HeadingFusion  # the scheme's heading source
    context: object  # the fusion's per-sample context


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


def fit_calibration(
    recording: Recording, max_calibration_samples: int = 4096, calibration: Calibration | None = None
) -> EllipsoidFit:
    """The ellipsoid fit of the recording's calibration phase, as the schemes use it (never raises;
    check ``ok``): ``calibration.fit`` (default: the recording's preset's, `preset_params`; pass
    ``params.calibration`` for a pipeline's own). Compute it once and pass it as ``fit=`` when the pipeline
    runs many times on the same recording, e.g. while fitting `PdrParams`: the fit does not depend on the
    other stages."""
    calibration = preset_params(recording).calibration if calibration is None else calibration
    return calibration.fit(recording, max_calibration_samples)


def _prepare(
    recording: Recording,
    params: PdrParams,
    schemes: tuple[str, ...],
    max_samples: int,
    fit: EllipsoidFit | None = None,
) -> dict[str, _Prepared]:
    """Steps 1–4 of the module docstring for each scheme: calibration, alignment, gyro attitude. The
    schemes share the calibration fit, and the attitude propagation where only their initial heading
    differs (`Alignment.align_each`)."""
    unknown = [s for s in schemes if s not in SCHEMES]
    if unknown:
        raise ValueError(f"run: scheme must be one of {SCHEMES}, got {unknown[0]!r}")
    if not isinstance(params, PdrParams):
        raise TypeError(f"run: params must be a PdrParams, got {type(params).__name__}")
    if not is_traced(recording.acc, recording.still, recording.walk, recording.calibration):
        for scheme in schemes:
            _check_recording(recording, scheme)
    still, walk = recording.still & recording.valid, recording.walk & recording.valid
    first_walk = jnp.argmax(walk)

    fit = fit_calibration(recording, max_samples, params.calibration) if fit is None else fit
    # Without a usable fit the mean magnitude stands in (the result is flagged by fit.ok anyway).
    mean_strength = jnp.mean(jnp.linalg.norm(recording.mag, axis=-1))
    calibrated = {}  # scheme: (field, reference field, NIS-rejected samples or None)
    for scheme in schemes:
        reference_field = jnp.where(fit.ok & (scheme != "uncalibrated"), fit.field, mean_strength)
        nis_rejected = None
        if scheme == "uncalibrated":
            field = recording.mag
        else:
            # A failed fit (flagged in result.fit) falls back to the raw readings rather than NaN.
            field = jnp.where(fit.ok, fit.correct(recording.mag), recording.mag)
            if scheme == "online":
                field, nis_rejected = params.fusion.track_bias(
                    field, reference_field, walk, params.bias_filter, recording.fs
                )
        calibrated[scheme] = (field, reference_field, nis_rejected)

    alignment = params.alignment
    aligned = alignment.align_each(
        recording.acc,
        recording.gyr,
        tuple(field for field, _, _ in calibrated.values()),
        recording.fs,
        still,
        first_walk,
    )
    prepared = {}
    for (scheme, (field, reference_field, nis_rejected)), (attitude, heading0) in zip(
        calibrated.items(), aligned, strict=True
    ):
        fusion = _SCHEME_FUSION.get(scheme, params.fusion)
        context = fusion.context(
            FusionInputs(
                field_uT=field,
                attitude=attitude,
                fs=recording.fs,
                walk=walk,
                initial_heading=heading0,
                reference_field_uT=reference_field,
                nis_rejected=nis_rejected,
                declination_rad=alignment.declination_rad,
            )
        )
        prepared[scheme] = _Prepared(
            field=field,
            attitude=attitude,
            walk=walk,
            heading0=heading0,
            gyro_at_start=geometry.heading_from_quat(attitude[first_walk]),
            fit=fit,
            fusion=fusion,
            context=context,
        )
    return prepared


def run(
    recording: Recording,
    params: PdrParams | None = None,
    scheme: Scheme = "online",
    *,
    max_steps: int = 1024,
    max_calibration_samples: int = 4096,
    fit: EllipsoidFit | None = None,
) -> PdrResult:
    """Run the exact PDR pipeline on one recording with one of the schemes (module docstring).

    ``params`` None: the recording's preset (`preset_params`: the paper's pipeline for simulated walks,
    the phone's for `load_ipin` and `load_tyrex` recordings).
    Vmap over walks or over `PdrParams` at the call site. ``max_steps`` (static) sizes the step arrays;
    ``max_calibration_samples`` (static) bounds the ellipsoid fit's work: a longer calibration phase is
    evenly subsampled (`calibration_samples`). ``fit``: a precomputed `fit_calibration` of this
    recording (default: fitted here).

    Raises:
        ValueError: an unknown scheme; on concrete input also a recording without a walk, without a still
            phase before it, with a calibration phase too short to fit (magnetometer schemes), or in
            which no step is detected. Under jit/vmap these show as ``fit.ok`` False or zero steps.
    """
    params = preset_params(recording) if params is None else params
    prepared = _prepare(recording, params, (scheme,), max_calibration_samples, fit)[scheme]
    steps = _detect(recording, params, max_steps)
    return _from_steps(params, recording, prepared, steps, params.length(steps))


def run_schemes(
    recording: Recording,
    params: PdrParams | None = None,
    schemes=PAPER_SCHEMES,
    *,
    max_steps: int = 1024,
    max_calibration_samples: int = 4096,
) -> dict[str, PdrResult]:
    """`run` for several schemes of one recording, sharing the calibration fit: ``{scheme: PdrResult}``
    (``params`` None: the recording's preset)."""
    params = preset_params(recording) if params is None else params
    unknown = [s for s in schemes if s not in SCHEMES]
    if unknown:
        raise ValueError(f"run_schemes: schemes must be among {SCHEMES}, got {unknown}")
    # The calibration fit, the steps, their lengths and (where only the initial heading differs) the
    # attitude do not depend on the scheme: computed once for all of them.
    prepared = _prepare(recording, params, tuple(schemes), max_calibration_samples)
    steps = _detect(recording, params, max_steps)
    lengths = params.length(steps)
    return {scheme: _from_steps(params, recording, prepared[scheme], steps, lengths) for scheme in schemes}


def _headings(attitude: Array, field: Array, declination_rad) -> tuple[Array, Array]:
    """The gyro attitude's heading and the tilt-compensated magnetic heading (the field levelled with the
    attitude's roll and pitch), at each row of ``attitude`` / ``field``."""
    roll, pitch, _ = geometry.quat_to_euler(attitude)
    gyro_heading = geometry.heading_from_quat(attitude)
    return gyro_heading, magnetic_heading(field, roll, pitch, declination_rad)


def _detect(recording: Recording, params: PdrParams, max_steps: int) -> Steps:
    walk = recording.walk & recording.valid
    steps = params.steps.detect(recording.acc, fs=recording.fs, mask=walk, max_steps=max_steps)
    if not is_traced(steps.num_steps) and int(steps.num_steps) == 0:
        raise ValueError(
            "run: no steps were detected during the walk; check recording.walk and the step thresholds "
            f"(steps.threshold_mps2={float(params.steps.threshold_mps2)}, "
            f"steps.min_interval_s={float(params.steps.min_interval_s)})"
        )
    return steps


def _pose_correction(params: PdrParams, recording: Recording, prepared: _Prepared, steps: Steps) -> Array:
    """`WalkingDirection.correction` at the steps (zeros when it is off)."""
    return params.walking_direction.correction(
        recording.acc, prepared.attitude, steps.index, steps.mask, recording.fs, prepared.walk
    )


def _pose_correction_per_sample(params: PdrParams, recording: Recording, prepared: _Prepared) -> Array | None:
    """The pose correction at every sample (that of the last exactly detected step), for `run_smooth`:
    piecewise constant, so it carries no gradient. None when it is off."""
    if not params.walking_direction.enabled:
        return None
    size = recording.acc.shape[0]
    # At most one step per 4 samples: the detector's minimum interval is far longer at any usable rate.
    steps = params.steps.detect(
        recording.acc, fs=recording.fs, mask=prepared.walk, max_steps=max(size // 4, 1)
    )
    correction = _pose_correction(params, recording, prepared, steps)
    ordered = jnp.where(steps.mask, steps.index, size)
    last = jnp.searchsorted(ordered, jnp.arange(size, dtype=ordered.dtype), side="right") - 1
    return jnp.where(last >= 0, correction[jnp.clip(last, 0)], 0.0)


@eqx.filter_jit
def _from_steps(
    params: PdrParams, recording: Recording, prepared: _Prepared, steps: Steps, lengths: Array
) -> PdrResult:
    """Headings, fusion and dead reckoning from the detected steps and their lengths (``params.length(steps)``,
    which no scheme changes): one compiled program per recording shape and strategy, shared by the calls
    (eager, each ``lax.scan`` would compile anew)."""
    gyro_heading, mag_heading = _headings(
        prepared.attitude[steps.index], prepared.field[steps.index], params.alignment.declination_rad
    )
    heading, fused = fuse_at_steps(
        prepared.fusion,
        prepared.context,
        gyro_heading,
        mag_heading,
        steps.index,
        steps.mask,
        prepared.heading0,
        prepared.gyro_at_start,
        prepared.heading0,
    )
    correction = _pose_correction(params, recording, prepared, steps)
    if params.walking_direction.enabled:  # static; off, the headings stay exactly the fusion's
        heading = wrap_angle(heading + correction)
    start = jnp.zeros(2, recording.acc.dtype)
    positions = dead_reckon(lengths, heading, steps.mask, start)
    return PdrResult(
        positions_m=positions,
        heading_rad=heading,
        pose_correction_rad=correction,
        lengths_m=lengths,
        steps=steps,
        fused=fused,
        closed_loop_percent=closed_loop_error_percent(positions, lengths, steps.mask, start),
        fit=prepared.fit,
    )


def run_smooth(
    recording: Recording,
    params: PdrParams | None = None,
    scheme: Scheme = "online",
    *,
    interval_window: int = 128,
    max_calibration_samples: int = 4096,
    fit: EllipsoidFit | None = None,
) -> SmoothPdrResult:
    """Run the relaxed pipeline (module docstring); differentiate a loss of its output.

    Same schemes, parameters (default: the recording's preset), inputs and errors as `run`; the
    stages' relaxation widths come from ``params`` (`PdrParams.hardened` reproduces `run`).
    ``interval_window`` (static) is how many past samples the minimum-interval test looks at; it must
    exceed ``T_th · f_s`` (checked on concrete input). ``fit`` is a precomputed `fit_calibration` of this recording (default: fitted here).
    With the `Robust` fusion the heading is the disturbance-aware filter's at every sample (see `Robust`).
    """
    params = preset_params(recording) if params is None else params
    detector = params.steps
    if not is_traced(recording.fs, detector.min_interval_s):
        needed = float(detector.min_interval_s) * float(recording.fs)
        if needed >= interval_window:
            raise ValueError(
                f"run_smooth: steps.min_interval_s · fs = {needed:.0f} samples does not fit interval_window="
                f"{interval_window}; pass interval_window={int(needed) + 2} or more"
            )
    prepared = _prepare(recording, params, (scheme,), max_calibration_samples, fit)[scheme]
    return _relaxed_from_prepared(recording, params, prepared, interval_window)


@eqx.filter_jit
def _relaxed_from_prepared(
    recording: Recording, params: PdrParams, prepared: _Prepared, interval_window: int
) -> SmoothPdrResult:
    """`run_smooth` after the shared preparation: one compiled program per recording shape and strategy."""
    detector, model = params.steps, params.length
    fusion, context = prepared.fusion, prepared.context
    lags = jnp.arange(1, interval_window + 1)
    dtype = recording.acc.dtype
    fs = jnp.asarray(recording.fs, dtype)
    time = jnp.arange(recording.acc.shape[0], dtype=dtype) / fs
    filtered, level = detector.signal(recording.acc, prepared.walk, fs)
    candidate = detector.candidates(filtered, level, prepared.walk, fs)
    gyro_heading, mag_heading = _headings(prepared.attitude, prepared.field, params.alignment.declination_rad)
    correction = _pose_correction_per_sample(params, recording, prepared)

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
        cand, k, a, psi_g, psi_m, *turn = inputs  # turn: the pose correction, when there is one
        # Step mass within T_th before this sample (hard: whether a step is ≤ T_th ago); a step may
        # take only what is left of a budget of one, so a peak blurred over samples still counts once.
        back = k - lags
        inside = detector.within_interval(time[k] - time[jnp.maximum(back, 0)])
        taken = jnp.sum(jnp.where(back >= 0, recent * inside, 0.0))
        w = jnp.minimum(cand, jnp.clip(1.0 - taken, 0.0, 1.0))
        # Eq. 27's window statistics over the samples since the last step, up to and including this one.
        # A_min: the minimum since the last step. A kept step's last step is more than T_th ago, so the
        # running minimum restarts only with step mass leaving the T_th window (from ``low_fresh``, which
        # restarts at each step): the first half of a blurred peak does not restart it for the second.
        leaving = jnp.clip(taken_before + recent[0] - taken, 0.0, 1.0)
        low = jnp.minimum((1.0 - leaving) * low + leaving * low_fresh, a)
        low_fresh = jnp.minimum(low_fresh, a)
        total, count = total + a, count + 1.0
        length = model.length(a - low, total / count)
        new, _ = fusion.update(
            context,
            psi,
            psi_g,
            angle_diff(psi_g, psi_g_last),
            psi_m,
            angle_diff(psi_m, psi_m_last),
            k,
            relaxed=True,
        )
        walking = new + turn[0] if turn else new  # the walking direction: device heading + pose correction
        position = position + w * length * jnp.stack([jnp.sin(walking), jnp.cos(walking)])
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
        heading_out = wrap_angle(state[6] + turn[0]) if turn else state[6]
        return state, (position, heading_out, w)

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
    inputs = (candidate, jnp.arange(time.shape[0]), filtered, gyro_heading, mag_heading)
    if correction is not None:
        inputs = (*inputs, correction.astype(dtype))
    final, (positions, heading, step_weight) = jax.lax.scan(step, initial, inputs)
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
