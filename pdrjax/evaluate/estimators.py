"""Orientation estimators scored beside pdrjax, behind one `Estimator` protocol.

An estimator has a ``name`` (its row in a table) and is called as ``estimator(recording, reference,
context)``: the walk's `pdrjax.types.Recording`, what its loader returned beside it (`pdrjax.io.TyrexReference`,
`pdrjax.io.IpinReference`) and a `WalkContext` (calibration fits, the motion capture; None where nothing
is needed). It returns an `Estimate` on the recording's clock: the heading of the body's +y axis and,
where the source has one, the attitude quaternion (`pdrjax.evaluate.score_heading` needs it; a track
driven by the heading, `drive_with_heading`, does not).

- `PhoneOrientation`: the phone's own orientation: Android's rotation vector (Tyrex, body to ENU) or the
  AHRS lines of an IPIN log (a heading from magnetic north, no attitude);
- `FusionAhrs`: x-io's Fusion AHRS (the optional ``imufusion`` package: ``pip install 'pdrjax[eval]'``),
  on the recording's uniform clock, magnetometer corrected by the context's ellipsoid or sphere;
- `GyroIntegration`: the gyroscope integrated from the capture's attitude at its first scored frame;
- `PdrjaxRobust`: pdrjax's own disturbance-aware heading (`pdrjax.pdr.robust_heading`), scored the same way:
  causal (``pdrjax_robust``, ``pdrjax_no_detection``) or smoothed forward and backward over the whole walk
  (``pdrjax_rts``, ``pdrjax_rts_no_detection``: offline, unlike every reference).

On a Tyrex walk the gyroscope is Android's calibrated one (`pdrjax.io.calibrated_gyro`, the benchmark's
``gyroscope-calibrated`` stream); elsewhere the recording's. Fusion gets it in °/s, the accelerometer in
g, the magnetometer in µT, with ``set_sample_period`` of the clock before each update. On the two Tyrex
development walks this moves the RMSE by at most 0.15° from Fusion fed the raw files' streams (198.6 Hz
gyroscope-calibrated.txt, accelerometer interpolated onto it, magnetometer sample-and-hold); pdrjax's
ellipsoid and sphere fits against purely algebraic ones move it by ≤ 0.02°.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from pdrjax.evaluate.mocap import MocapAlignment, gyro_only_attitude
from pdrjax.geometry import heading_from_quat
from pdrjax.io import IpinReference, TyrexReference, calibrated_gyro
from pdrjax.magnetics import EllipsoidFit, ResidualBiasFilter, SphereFit
from pdrjax.pdr import Alignment, FactoryCalibrated, PdrResult, Robust, robust_heading
from pdrjax.pdr.robust_heading import no_detection
from pdrjax.pdr.trajectory import closed_loop_error_percent, dead_reckon
from pdrjax.types import Recording

__all__ = [
    "PDRJAX_ESTIMATORS",
    "REFERENCE_ESTIMATORS",
    "REJECTION_SETTINGS",
    "Estimate",
    "Estimator",
    "FusionAhrs",
    "GyroIntegration",
    "PdrjaxRobust",
    "PhoneOrientation",
    "WalkContext",
    "drive_with_heading",
    "run_fusion",
]

G0 = 9.80665
# x-io's Examples/Python/advanced_example.py (rejection_timeout in seconds, as AhrsSettings takes it).
REJECTION_SETTINGS = {
    "gyroscope_range": 2000.0,
    "acceleration_rejection": 10.0,
    "magnetic_rejection": 10.0,
    "rejection_timeout": 5.0,
}
MAGNETOMETERS = ("ellipsoid", "sphere", "none")

_heading_from_quat = jax.jit(heading_from_quat)


# ------------------------------------------------------------------------------------------ protocol


@dataclass(frozen=True)
class Estimate:
    """An orientation estimate on the recording's clock (what an `Estimator` returns).

    Attributes:
        t_s: ``(N,)`` increasing times on the recording's clock, s.
        heading_rad: ``(N,)`` heading of the body's +y axis, rad, clockwise from the world's +y (north in
            ENU and for the IPIN AHRS; west in Fusion's NWU: worlds differ by a constant yaw).
        quat: ``(N, 4)`` body-to-world quaternions, scalar first, in the estimator's own z-up world; None
            where the source gives a heading only.
        disturbed: ``(N,)`` the samples whose field the estimator did not trust, where it decides per
            sample (pdrjax's robust heading); None otherwise. ``evaluate_walk`` scores them against the
            capture (`pdrjax.evaluate.score_detection`).
        field_uT: ``(N, 3)`` the calibrated field those decisions were made on, phone axes, µT.
    """

    t_s: np.ndarray
    heading_rad: np.ndarray
    quat: np.ndarray | None = None
    disturbed: np.ndarray | None = None
    field_uT: np.ndarray | None = None

    def __post_init__(self):
        if (self.disturbed is None) != (self.field_uT is None):
            raise ValueError("Estimate: give both disturbed and field_uT, or neither")

    @classmethod
    def from_quat(cls, t_s, quat, **magnetometer) -> Estimate:
        """The estimate of body-to-world quaternions ``(N, 4)`` at times ``(N,)`` (``magnetometer``:
        ``disturbed`` and ``field_uT``, where the estimator has them)."""
        quat = np.asarray(quat, float)
        return cls(np.asarray(t_s, float), np.asarray(_heading_from_quat(quat)), quat, **magnetometer)


@dataclass(frozen=True)
class WalkContext:
    """What an estimator gets besides the walk's `Recording` and reference (`pdrjax.evaluate.evaluate_walk`
    fills it for a Tyrex walk).

    Attributes:
        calib_name: the paired ``calib_mag_*`` folder.
        calib_mag_uT: ``(K, 3)`` its raw magnetometer readings, µT (phone axes).
        ellipsoid: pdrjax's ellipsoid fit on them (``.correct(mag)``: hard and soft iron).
        sphere: pdrjax's sphere fit on them (``.correct(mag)``: hard iron only).
        alignment: the capture on the phone's clock and axes. Truth: only a reference that starts from
            it (`GyroIntegration`) may read it; an estimator under test must not.
    """

    calib_name: str = ""
    calib_mag_uT: np.ndarray | None = None
    ellipsoid: EllipsoidFit | None = None
    sphere: SphereFit | None = None
    alignment: MocapAlignment | None = None


@runtime_checkable
class Estimator(Protocol):
    """An orientation estimator: ``name`` and ``(recording, reference, context) -> Estimate``."""

    name: str

    def __call__(
        self, recording: Recording, reference: Any, context: WalkContext | None = None
    ) -> Estimate: ...


# ------------------------------------------------------------------------------------------ estimators


def _gyro(recording: Recording, reference: Any) -> np.ndarray:
    """The gyroscope to integrate: Android's calibrated one on a Tyrex walk, else the recording's as it is."""
    if isinstance(reference, TyrexReference):
        return calibrated_gyro(recording, reference)
    return np.asarray(recording.gyr)


def _needs(context: WalkContext | None, name: str, who: str):
    value = None if context is None else getattr(context, name)
    if value is None:
        raise ValueError(f"{who}: needs a WalkContext with {name}")
    return value


@dataclass(frozen=True)
class PhoneOrientation:
    """The phone's own orientation: Android's rotation vector (``rotation-vector.txt``, body to ENU) on a
    Tyrex walk; Android's AHRS heading (rad clockwise from magnetic north, no attitude) on an IPIN log."""

    name: str = "rv"

    def __call__(self, recording: Recording, reference: Any, context: WalkContext | None = None) -> Estimate:
        if isinstance(reference, IpinReference):
            return Estimate(reference.ahrs_t_s, reference.ahrs_heading_rad)
        if isinstance(reference, TyrexReference):
            if reference.rotation_vector is None:
                raise ValueError(f"{reference.name}: no rotation-vector.txt")
            return Estimate.from_quat(reference.rotation_vector.t_s, reference.rotation_vector.quat)
        raise TypeError(
            f"PhoneOrientation: a TyrexReference or IpinReference is needed, got {type(reference).__name__}"
        )


def _imufusion():
    try:
        import imufusion
    except ImportError:
        raise ImportError(
            "the Fusion reference rows need imufusion, an evaluation dependency of pdrjax: "
            "pip install 'pdrjax[eval]' (or pip install imufusion)"
        ) from None
    return imufusion


def run_fusion(
    t_s: np.ndarray, gyro_rad_s: np.ndarray, acc_mps2: np.ndarray, mag_uT: np.ndarray, **settings
) -> tuple[np.ndarray, np.ndarray]:
    """x-io's Fusion AHRS over uniform streams; ``settings`` go to ``imufusion.AhrsSettings``.

    Args:
        t_s: ``(T,)`` uniform times, s.
        gyro_rad_s: ``(T, 3)`` bias-corrected rates, rad/s (passed in °/s).
        acc_mps2: ``(T, 3)`` specific force, m/s² (passed in g).
        mag_uT: ``(T, 3)`` calibrated field, µT.

    Returns:
        ``(t (T,), quat (T, 4))``: sensor-to-earth quaternions, scalar first, in Fusion's world (NWU
        unless ``settings`` choose another convention).
    """
    imufusion = _imufusion()
    t_s = np.asarray(t_s, float)
    dt = float(np.median(np.diff(t_s)))
    gyro_dps = np.degrees(np.asarray(gyro_rad_s, float))
    acc_g = np.asarray(acc_mps2, float) / G0
    mag_uT = np.asarray(mag_uT, float)
    ahrs = imufusion.Ahrs()
    ahrs.set_settings(imufusion.AhrsSettings(sample_rate=1.0 / dt, **settings))
    quat = np.empty((t_s.size, 4))
    for k in range(t_s.size):
        ahrs.set_sample_period(dt)
        ahrs.update(gyro_dps[k], acc_g[k], mag_uT[k])
        quat[k] = ahrs.get_quaternion()  # w x y z
    return t_s, quat


@dataclass(frozen=True)
class FusionAhrs:
    """x-io's Fusion AHRS (`run_fusion`) over the recording, body to NWU.

    Attributes:
        name: the row's label.
        magnetometer: the raw magnetometer corrected by the context's ``"ellipsoid"`` (hard and soft iron)
            or ``"sphere"`` (hard iron), or ``"none"``: as recorded (already calibrated, e.g. IPIN's).
        settings: ``imufusion.AhrsSettings`` fields besides the sample rate (default: Fusion's defaults,
            gain 0.5, no rejection; `REJECTION_SETTINGS`: x-io's advanced example).
    """

    name: str = "fus_ell"
    magnetometer: str = "ellipsoid"
    settings: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self):
        if self.magnetometer not in MAGNETOMETERS:
            raise ValueError(
                f"FusionAhrs: magnetometer must be one of {MAGNETOMETERS}, got {self.magnetometer!r}"
            )

    def __call__(self, recording: Recording, reference: Any, context: WalkContext | None = None) -> Estimate:
        mag = recording.mag
        if self.magnetometer != "none":
            mag = _needs(context, self.magnetometer, f"FusionAhrs({self.name})").correct(mag)
        t, quat = run_fusion(
            np.asarray(recording.t),
            _gyro(recording, reference),
            np.asarray(recording.acc),
            np.asarray(mag),
            **self.settings,
        )
        return Estimate.from_quat(t, quat)


@dataclass(frozen=True)
class GyroIntegration:
    """The gyroscope alone (`pdrjax.evaluate.gyro_only_attitude`), from the capture's attitude at the first
    scored frame (body to capture world); needs the context's ``alignment``."""

    name: str = "gyro"

    def __call__(self, recording: Recording, reference: Any, context: WalkContext | None = None) -> Estimate:
        alignment = _needs(context, "alignment", f"GyroIntegration({self.name})")
        return Estimate.from_quat(
            *gyro_only_attitude(alignment, np.asarray(recording.t), _gyro(recording, reference))
        )


@dataclass(frozen=True)
class PdrjaxRobust:
    """pdrjax's disturbance-aware heading (`pdrjax.pdr.robust_heading`) on the whole walk with the context's
    ellipsoid and ``alignment``.

    Attributes:
        name: the row's label.
        detection: False runs the same filter updated by every sample (`pdrjax.pdr.robust_heading.no_detection`:
            no detector, no gate, no residual-bias filter), i.e. what the detection buys.
        alignment: gyro bias, tilt correction (declination: irrelevant to a score that removes the constant
            offset); None: the gyroscope trusted as delivered (Android's calibrated one on a Tyrex walk) and
            a 0.05 rad/s tilt correction. The ``tyrex_heading`` task passes its ``pdr`` preset's
            (``pdr=phone``).
        rts: the filter's forward-backward smoother (`pdrjax.pdr.heading_filter` with ``rts``):
            offline, every heading uses the field before and after it.
        bias_filter: the residual-bias UKF's settings (used with ``detection``); None: its defaults,
            per sample. The ``tyrex_heading`` task passes its ``pdr`` preset's.
        fusion: a `Robust` whose detector (``tests``, used with ``detection``) and filter noise levels
            (``filter``; without ``detection`` with the innovation gate open, as `no_detection` runs it)
            are taken; its ``rts`` is not (the field above is). None: `Robust()`'s. The
            ``tyrex_heading`` task passes its ``pdr`` preset's (`Robust.of`).
        lag_s: with ``rts``, the fixed-lag smoother over the ``lag_s`` seconds after each sample
            (`pdrjax.pdr.heading_filter`'s ``lag_s``: each heading final that long after its sample);
            None: the whole walk.
    """

    name: str = "pdrjax_robust"
    detection: bool = True
    alignment: Alignment | None = None
    rts: bool = False
    bias_filter: ResidualBiasFilter | None = None
    fusion: Robust | None = None
    lag_s: float | None = None

    def __call__(self, recording: Recording, reference: Any, context: WalkContext | None = None) -> Estimate:
        ellipsoid = _needs(context, "ellipsoid", f"PdrjaxRobust({self.name})")
        gyr = jnp.asarray(_gyro(recording, reference), recording.gyr.dtype)
        base = Robust() if self.fusion is None else self.fusion
        options, tests, heading_filter = {}, base.tests, base.filter
        if not self.detection:
            options = no_detection()
            open_gate = options.pop("fusion")
            tests = open_gate.tests
            heading_filter = eqx.tree_at(
                lambda f: f.innovation_gate, heading_filter, open_gate.filter.innovation_gate
            )
        fusion = Robust(tests=tests, filter=heading_filter, rts=self.rts)
        out = robust_heading(
            eqx.tree_at(lambda r: r.gyr, recording, gyr),
            ellipsoid,
            mask=np.asarray(recording.valid),
            alignment=Alignment(gyro_bias=FactoryCalibrated(), tilt_gain=0.05)
            if self.alignment is None
            else self.alignment,
            fusion=fusion,
            bias_filter=ResidualBiasFilter() if self.bias_filter is None else self.bias_filter,
            lag_s=self.lag_s,
            **options,
        )
        return Estimate.from_quat(
            np.asarray(recording.t),
            np.asarray(out.attitude),
            disturbed=~np.asarray(out.track.used),  # the filter uses only what the detector trusts
            field_uT=np.asarray(out.field_uT),
        )


REFERENCE_ESTIMATORS: tuple[Estimator, ...] = (
    PhoneOrientation("rv"),
    FusionAhrs("fus_ell", "ellipsoid"),
    FusionAhrs("fus_rej", "sphere", REJECTION_SETTINGS),
    GyroIntegration("gyro"),
)
PDRJAX_ESTIMATORS: tuple[Estimator, ...] = (
    PdrjaxRobust("pdrjax_robust"),
    PdrjaxRobust("pdrjax_no_detection", detection=False),
    PdrjaxRobust("pdrjax_rts", rts=True),
    PdrjaxRobust("pdrjax_rts_no_detection", detection=False, rts=True),
)


# ------------------------------------------------------------------------------------------ tracks


def drive_with_heading(
    result: PdrResult,
    recording: Recording,
    heading_t_s: np.ndarray,
    heading_rad: np.ndarray,
    offset_rad: float = 0.0,
) -> PdrResult:
    """``result`` with its headings replaced by an external heading signal sampled at the step samples,
    e.g. an `Estimate`'s ``t_s, heading_rad`` (the phone's fused orientation): the steps, the step lengths
    and the pose correction of the walking direction (``result.pose_correction_rad``, which turns a device
    heading into the walking direction) stay, so that a comparison isolates the heading.

    Args:
        heading_t_s: ``(A,)`` times of the signal on the recording's clock.
        heading_rad: ``(A,)`` heading, rad clockwise from north (interpolated after unwrapping).
        offset_rad: added to the signal (e.g. the declination, for a magnetic-north heading).
    """
    t_steps = np.asarray(recording.t)[np.asarray(result.steps.index)]
    unwrapped = np.unwrap(np.asarray(heading_rad, float))
    heading = jnp.asarray(np.interp(t_steps, heading_t_s, unwrapped) + offset_rad, result.lengths_m.dtype)
    heading = heading + result.pose_correction_rad.astype(heading.dtype)
    start = jnp.zeros(2, result.lengths_m.dtype)
    positions = dead_reckon(result.lengths_m, heading, result.steps.mask, start)
    return eqx.tree_at(
        lambda r: (r.heading_rad, r.positions_m, r.closed_loop_percent, r.fused),
        result,
        (
            heading,
            positions,
            closed_loop_error_percent(positions, result.lengths_m, result.steps.mask, start),
            jnp.zeros_like(result.fused),
        ),
    )
