"""Phone heading against motion capture: aligning the capture with the phone, and scoring a heading.

Built for the Tyrex texting walks (`pdrjax.io.load_tyrex`: a Nexus 5 held flat in front of the walker,
Qualisys capture of a rigid body on the phone), but every step here takes plain arrays; the Tyrex adapter
(`align_tyrex`, the pairing with calibration folders, `evaluate_walk`) is `pdrjax.evaluate.tyrex`, the
estimators scored are in `pdrjax.evaluate.estimators`.

**Frames.** The capture gives, per frame, the rotation ``R_mocap`` from the rigid body's axes to the
capture world (z up, yaw origin the room's). The rigid body's axes are not exactly the phone's: a fixed
rotation ``X`` maps one to the other, ``ω_phone = X ω_body``. It is fitted without any magnetometer, by
a Kabsch/Wahba SVD fit (`pdrjax.geometry.fit_rotation`) of the phone's gyroscope rates against the
capture's body rates (``ω_k = log(R_kᵀ R_{k+1}) · frame rate``, at the middle of each frame pair) over
the whole walk. The reference attitude of the phone (body RFU = Android device axes, to the capture
world) is then ``R_ref = R_mocap Xᵀ``.

**Time.** Frame times are taken on the phone clock, ``mocap time − alignment`` (the loader applies the
file's ``timeAlignment.txt``). The alignment is also re-estimated, coarse to fine (10 ms steps over
±8 s, then 1 ms steps over ±20 ms), by least squares between the gyroscope's rate norm ``|ω|`` and the
capture's: on the Tyrex walks the file's alignment is ~27–30 ms late. Scoring uses the file's alignment
by default (``sync="file"``) and the re-estimated one with ``sync="gyro"``; both are always reported.
The body rates for these fits are computed twice: first with rates above 15 rad/s discarded (spikes of
mis-identified poses), then without the frames the glitch screen below drops.

**Scored frames.** A frame is scored when its pose is tracked, it is more than 3 frames from an
untracked or glitched frame, its time lies in ``[first phone sample + warm-up, last phone sample]``
(every estimator runs from the first sample; the warm-up, default 5 s, lets filters converge), and the
phone's +y axis is not within ~17° of vertical. Glitches are frames whose attitude departs by more than
10° from a gyroscope integration, relative to the 5-s running median of that discrepancy (which drifts
only slowly, with the gyroscope's bias and scale): a screen for finite but wrong poses.

**Heading and the constant offset.** The heading ψ of the phone's +y axis is read with
`pdrjax.geometry.heading_from_quat` (``atan2(x, y)`` of the axis, clockwise from the world's +y) in each
estimator's own z-up world: ENU for Android's rotation vector, NWU for x-io's Fusion, the capture world
for the reference. Right-handed z-up worlds differ by a constant yaw, so the error
``e = wrap(ψ_est − ψ_ref)`` is scored after removing a constant ``c``: the circular mean of ``e`` over the
walk (RMSE and max of ``wrap(e − c)``), or over the first scored second only (the "start" variant: the
error of the heading change since the start, what a navigator initialised with a known heading sees).
The 1-s increment error ``wrap(e(t + 1 s) − e(t))`` needs no offset. The estimator's heading is
interpolated at the frame times through unwrapping (NaN outside its time span). With ψ clockwise, ``c``
has the opposite sign of a counter-clockwise yaw offset.

**The magnetometer's truth.** The capture also says how far the field itself can be trusted:
`magnetic_heading_error` levels each sample's calibrated field with the capture's attitude (no
tilt-estimation error) and compares its magnetic heading with the capture's heading, constant offset
removed. Where it departs by more than a threshold (default 5°, the robust filter's σ_m) the field is
truly disturbed for heading purposes (a nearby source, the room's own field, a calibration error);
`score_detection` scores an estimator's per-sample trust decisions against that (precision, recall).
"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np

from pdrjax import geometry
from pdrjax.io.streams import resample
from pdrjax.pdr.disturbance import body_geometry
from pdrjax.pdr.heading import gyro_attitude

__all__ = [
    "DetectionScore",
    "HeadingScore",
    "MocapAlignment",
    "align_mocap",
    "estimate_time_alignment",
    "fit_body_alignment",
    "gyro_only_attitude",
    "integrate_gyro",
    "magnetic_heading_error",
    "mocap_body_rates",
    "pooled_rows",
    "score_detection",
    "score_heading",
    "screen_glitches",
]

SYNCS = ("file", "gyro")
# Horizontal part of the unit +y axis below which its heading is not scored: sin(17.5°) ≈ 0.3.
MIN_HORIZONTAL = 0.3
# First-pass limit on capture body rates: a texting walk turns at < 5 rad/s, faster is a pose glitch.
MAX_RATE_RAD_S = 15.0

# Jitted once per input shape: eager dispatch would compile each primitive inside them on first use.
_geo = SimpleNamespace(
    **{
        name: jax.jit(getattr(geometry, name))
        for name in (
            "angle_diff",
            "circular_mean",
            "fit_rotation",
            "heading_from_quat",
            "quat_conjugate",
            "quat_from_matrix",
            "quat_from_rotvec",
            "quat_multiply",
            "quat_rotate",
            "quat_slerp",
            "quat_to_rotvec",
        )
    }
)
_propagate = jax.jit(gyro_attitude)
_body_geometry = jax.jit(body_geometry)
# Magnetic heading error above which a field counts as truly disturbed: the size of indoor magnetic
# heading errors the robust filter assumes (`HeadingFilterParams.mag_heading_std_rad`'s default).
DISTURBED_DEG = 5.0


# ------------------------------------------------------------------------------------------ containers


@dataclass(frozen=True)
class MocapAlignment:
    """The capture put on the phone's clock and axes, with the frames to score (see the module docstring).

    Attributes:
        t_s: ``(M,)`` phone time of each capture frame under the scoring alignment (``sync``), s.
        quat_ref: ``(M, 4)`` reference attitude of the phone, body (RFU) to capture world, scalar first;
            NaN where the pose is not tracked.
        heading_ref_rad: ``(M,)`` heading of the phone's +y axis in the capture world, rad, clockwise
            from the world's +y; NaN where untracked.
        scored: ``(M,)`` True for the frames to score.
        frame_rate_hz: the capture rate, Hz.
        sync: ``"file"`` or ``"gyro"``, the alignment ``t_s`` uses.
        time_alignment_file_s: capture time minus phone time given with the data, s.
        time_alignment_gyro_s: the same re-estimated from the angular-rate norms, s.
        rate_mse_file: mean squared ``|ω_gyro| − |ω_mocap|`` at the file's alignment, (rad/s)².
        rate_mse_gyro: the same at the re-estimated alignment, (rad/s)².
        body_to_phone: ``(3, 3)`` the fixed rotation X, ``ω_phone = X ω_body``.
        body_to_phone_deg: the angle of X, degrees.
        rate_residual_rad_s: RMS of ``|ω_phone − X ω_body|`` after the fit, rad/s.
        gravity_tilt_deg: angle between +z and the walk-mean specific force rotated into the capture world
            by ``R_ref`` (≈ 0 when the capture world is z-up and X, sync are sane); NaN without ``acc``.
        untracked_frames, glitch_frames, dropped_frames: frames without a pose, flagged by the glitch
            screen, and dropped after dilating both by 3 frames.
        max_departure_deg: the glitch screen's largest departure, degrees.
    """

    t_s: np.ndarray
    quat_ref: np.ndarray
    heading_ref_rad: np.ndarray
    scored: np.ndarray
    frame_rate_hz: float
    sync: str
    time_alignment_file_s: float
    time_alignment_gyro_s: float
    rate_mse_file: float
    rate_mse_gyro: float
    body_to_phone: np.ndarray
    body_to_phone_deg: float
    rate_residual_rad_s: float
    gravity_tilt_deg: float
    untracked_frames: int
    glitch_frames: int
    dropped_frames: int
    max_departure_deg: float

    @property
    def lag_ms(self) -> float:
        """Re-estimated minus file alignment, ms (negative: the capture frames belong later on the phone
        clock than the file says)."""
        return 1000.0 * (self.time_alignment_gyro_s - self.time_alignment_file_s)

    def checks(self) -> dict:
        """The side checks as a flat dict of numbers (for tables and JSON)."""
        scored_t = self.t_s[self.scored]
        return {
            "sync": self.sync,
            "time_alignment_file_s": self.time_alignment_file_s,
            "time_alignment_gyro_s": self.time_alignment_gyro_s,
            "lag_ms": self.lag_ms,
            "rate_mse_file": self.rate_mse_file,
            "rate_mse_gyro": self.rate_mse_gyro,
            "body_to_phone_deg": self.body_to_phone_deg,
            "rate_residual_rad_s": self.rate_residual_rad_s,
            "gravity_tilt_deg": self.gravity_tilt_deg,
            "untracked_frames": self.untracked_frames,
            "glitch_frames": self.glitch_frames,
            "dropped_frames": self.dropped_frames,
            "max_departure_deg": self.max_departure_deg,
            "scored_frames": int(self.scored.sum()),
            "scored_from_s": float(scored_t[0]) if scored_t.size else float("nan"),
            "scored_to_s": float(scored_t[-1]) if scored_t.size else float("nan"),
        }


@dataclass(frozen=True)
class HeadingScore:
    """Heading errors of one estimator on one walk (see the module docstring), rad.

    Attributes:
        n: number of scored frames the estimate covers.
        offset_rad: the constant removed (circular mean of the error over the walk).
        offset_start_rad: the same over the first scored second.
        error_rad: ``(n,)`` errors after ``offset_rad``.
        error_start_rad: ``(n,)`` errors after ``offset_start_rad``.
        error_1s_rad: ``(n1,)`` errors of the 1-s heading increments (pairs of scored frames 1 s apart).
    """

    n: int
    offset_rad: float
    offset_start_rad: float
    error_rad: np.ndarray
    error_start_rad: np.ndarray
    error_1s_rad: np.ndarray

    def row(self) -> dict:
        """n, offset and the RMSE / max of the three errors, in degrees."""
        return {"n": self.n, "offset_deg": float(np.degrees(self.offset_rad)), **_rmse_max(self)}


def pooled_rows(scores: list[HeadingScore]) -> dict:
    """n and RMSE / max (degrees) of the errors of several walks pooled (no offset: each is per walk)."""
    if not scores:
        raise ValueError("pooled_rows: no scores to pool")
    pooled = HeadingScore(
        n=sum(s.n for s in scores),
        offset_rad=float("nan"),
        offset_start_rad=float("nan"),
        error_rad=np.concatenate([s.error_rad for s in scores]),
        error_start_rad=np.concatenate([s.error_start_rad for s in scores]),
        error_1s_rad=np.concatenate([s.error_1s_rad for s in scores]),
    )
    return {"n": pooled.n, **_rmse_max(pooled)}


def _rmse_max(score: HeadingScore) -> dict:
    out = {}
    for name, error in (
        ("", score.error_rad),
        ("_start", score.error_start_rad),
        ("_1s", score.error_1s_rad),
    ):
        degrees = np.degrees(error)
        out[f"rmse{name}_deg"] = float(np.sqrt(np.mean(degrees**2))) if degrees.size else float("nan")
        out[f"max{name}_deg"] = float(np.max(np.abs(degrees))) if degrees.size else float("nan")
    return out


# ------------------------------------------------------------------------------------------ helpers


def _np(x) -> np.ndarray:
    return np.asarray(x, dtype=float)


def _check_times(t: np.ndarray, name: str, function: str) -> None:
    if t.ndim != 1 or t.size < 2 or not np.all(np.isfinite(t)) or not np.all(np.diff(t) > 0):
        raise ValueError(f"{function}: {name} must be (N,) finite, strictly increasing times, N ≥ 2")


def _check_rows(x: np.ndarray, t: np.ndarray, name: str, function: str, width=(3,)) -> None:
    if x.shape != (t.size, *width):
        raise ValueError(
            f"{function}: {name} must have shape ({t.size}, {', '.join(map(str, width))}) "
            f"like its times, got {x.shape}"
        )


def _bracket(t_new: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each of ``t_new`` (clipped to ``t``'s span) the index i of the samples ``t[i], t[i + 1]`` around
    it and its fraction of the way between them."""
    tc = np.clip(t_new, t[0], t[-1])
    i = np.clip(np.searchsorted(t, tc, side="right") - 1, 0, t.size - 2)
    return i, (tc - t[i]) / (t[i + 1] - t[i])


def _quat_at(t_new: np.ndarray, t: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """Attitudes ``(N, 4)`` at ``t_new`` by slerp between the bracketing samples (held at the ends)."""
    i, u = _bracket(t_new, t)
    return _np(_geo.quat_slerp(quat[i], quat[i + 1], u))


def _forward_heading(quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Heading (rad, clockwise from the world's +y) of the body +y axis, and where it is not near vertical."""
    forward = _np(_geo.quat_rotate(quat, np.array([0.0, 1.0, 0.0])))
    horizontal = np.hypot(forward[:, 0], forward[:, 1])
    return _np(_geo.heading_from_quat(quat)), horizontal > MIN_HORIZONTAL


def _running_median(x: np.ndarray, window: int) -> np.ndarray:
    """Centred running median of ``x (N, C)`` over ``window`` (odd) samples, ends padded by repetition."""
    half = window // 2
    padded = np.pad(x, ((half, half), (0, 0)), mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(padded, window, axis=0)  # (N, C, window)
    return np.median(windows, axis=-1)


def _dilate(mask: np.ndarray, frames: int) -> np.ndarray:
    """True within ``frames`` samples of a True."""
    return np.convolve(mask.astype(float), np.ones(2 * frames + 1), mode="same") > 0.5


def _rotation_angle_deg(quat: np.ndarray) -> np.ndarray:
    return np.degrees(np.linalg.norm(_np(_geo.quat_to_rotvec(quat)), axis=-1))


# ------------------------------------------------------------------------------------------ steps


def mocap_body_rates(
    t_s: np.ndarray, rotation: np.ndarray, tracked: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Body angular rates of the capture from consecutive poses.

    Args:
        t_s: ``(M,)`` frame times (uniform), s.
        rotation: ``(M, 3, 3)`` body-to-world rotations (NaN allowed where untracked).
        tracked: ``(M,)`` True where the pose is valid.

    Returns:
        ``(t_mid (M−1,), omega (M−1, 3), ok (M−1,))``: the middle time of each frame pair, s; the body
        rate ``log(R_kᵀ R_{k+1}) / Δt`` in body axes, rad/s (zero where not ok); True where both frames
        are tracked.
    """
    t_s, rotation, tracked = _np(t_s), _np(rotation), np.asarray(tracked, bool)
    _check_times(t_s, "t_s", "mocap_body_rates")
    _check_rows(rotation, t_s, "rotation", "mocap_body_rates", (3, 3))
    _check_rows(tracked, t_s, "tracked", "mocap_body_rates", ())
    quat = _np(_geo.quat_from_matrix(np.where(tracked[:, None, None], rotation, np.eye(3))))
    step = _np(_geo.quat_multiply(_geo.quat_conjugate(quat[:-1]), quat[1:]))
    omega = _np(_geo.quat_to_rotvec(step)) / np.diff(t_s)[:, None]
    ok = tracked[:-1] & tracked[1:]
    return 0.5 * (t_s[:-1] + t_s[1:]), np.where(ok[:, None], omega, 0.0), ok


def estimate_time_alignment(
    t_gyro: np.ndarray,
    gyro: np.ndarray,
    t_rates: np.ndarray,
    rates: np.ndarray,
    ok: np.ndarray,
    *,
    search_s: float = 8.0,
    coarse_step_s: float = 0.01,
    fine_span_s: float = 0.02,
    fine_step_s: float = 0.001,
    min_overlap_s: float = 5.0,
) -> tuple[float, float, float]:
    """Time shift of the capture that best matches the rate norms, coarse to fine.

    The cost of a shift ``s`` is the mean of ``(|gyro|(t_rates + s) − |rates|)²`` over the ``ok`` rates
    that fall inside the gyroscope's span; shifts covering less than ``min_overlap_s`` of rates are
    refused. The coarse grid is ``s ∈ [−search_s, search_s)`` by ``coarse_step_s``, the fine one
    ``± fine_span_s`` around the coarse minimum by ``fine_step_s``.

    Args:
        t_gyro: ``(T,)`` gyroscope times on the phone clock, s.
        gyro: ``(T, 3)`` gyroscope rates, rad/s (bias-corrected).
        t_rates: ``(K,)`` capture rate times on the phone clock under the current alignment, s.
        rates: ``(K, 3)`` capture body rates, rad/s (`mocap_body_rates`).
        ok: ``(K,)`` True for the rates to use.

    Returns:
        ``(shift_s, cost_at_shift, cost_at_zero)``: the capture frames belong at ``t + shift_s`` on the
        phone clock (so the capture-minus-phone alignment is the current one minus ``shift_s``); the two
        costs in (rad/s)².
    """
    t_gyro, gyro, t_rates, rates = _np(t_gyro), _np(gyro), _np(t_rates), _np(rates)
    ok = np.asarray(ok, bool)
    _check_times(t_gyro, "t_gyro", "estimate_time_alignment")
    _check_rows(gyro, t_gyro, "gyro", "estimate_time_alignment")
    _check_rows(rates, t_rates, "rates", "estimate_time_alignment")
    _check_rows(ok, t_rates, "ok", "estimate_time_alignment", ())
    gyro_norm = np.linalg.norm(gyro, axis=1)
    rate_norm = np.linalg.norm(rates, axis=1)
    rate_hz = 1.0 / np.median(np.diff(t_rates))
    min_count = min_overlap_s * rate_hz

    def cost(shift: float) -> float:
        x = np.interp(t_rates + shift, t_gyro, gyro_norm, left=np.nan, right=np.nan)
        use = ok & np.isfinite(x)
        return float(np.mean((x[use] - rate_norm[use]) ** 2)) if use.sum() >= min_count else np.inf

    coarse = np.arange(-search_s, search_s, coarse_step_s)
    coarse_costs = np.array([cost(s) for s in coarse])
    if not np.isfinite(coarse_costs).any():
        raise ValueError(
            f"estimate_time_alignment: no shift within ±{search_s} s overlaps the gyroscope for "
            f"{min_overlap_s} s of usable capture rates"
        )
    centre = coarse[np.argmin(coarse_costs)]
    fine = np.arange(centre - fine_span_s, centre + fine_span_s + 1e-9, fine_step_s)
    fine_costs = np.array([cost(s) for s in fine])
    best = int(np.argmin(fine_costs))
    return float(fine[best]), float(fine_costs[best]), cost(0.0)


def fit_body_alignment(
    t_gyro: np.ndarray, gyro: np.ndarray, t_rates: np.ndarray, rates: np.ndarray, ok: np.ndarray
) -> tuple[np.ndarray, float]:
    """The fixed rotation X from the capture's rigid-body axes to the phone's, ``ω_phone = X ω_body``.

    Args:
        t_gyro, gyro: ``(T,)`` phone times, s, and ``(T, 3)`` gyroscope rates, rad/s.
        t_rates, rates: ``(K,)`` capture rate times on the phone clock (already aligned), s, and ``(K, 3)``
            body rates, rad/s.
        ok: ``(K,)`` True for the rates to use.

    Returns:
        ``(X (3, 3), residual_rad_s)``: the least-squares rotation (Kabsch/Wahba) and the RMS of
        ``|ω_phone − X ω_body|``.
    """
    phone = resample(_np(t_gyro), _np(gyro), _np(t_rates), outside=np.nan)
    use = np.asarray(ok, bool) & np.isfinite(phone).all(axis=1)
    if use.sum() < 3:
        raise ValueError("fit_body_alignment: fewer than 3 capture rates overlap the gyroscope")
    body = _np(rates)[use]
    X = _np(_geo.fit_rotation(body, phone[use]))
    residual = float(np.sqrt(np.mean(np.sum((phone[use] - body @ X.T) ** 2, axis=1))))
    return X, residual


def integrate_gyro(
    t_s: np.ndarray, gyro: np.ndarray, t0_s: float, quat0: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Gyroscope-only attitude from ``quat0`` at the first sample at or after ``t0_s``.

    Uses `pdrjax.pdr.heading.gyro_attitude` with the mean of the rates at the two ends of each sample
    interval (second-order accurate, and no half-sample lag).

    Args:
        t_s: ``(T,)`` uniform sample times, s.
        gyro: ``(T, 3)`` bias-corrected body rates, rad/s.
        t0_s: start time, s, inside ``[t_s[0], t_s[-1])``.
        quat0: ``(4,)`` body-to-world attitude at the start, scalar first.

    Returns:
        ``(t (N,), quat (N, 4))`` from the start sample on.
    """
    t_s, gyro, quat0 = _np(t_s), _np(gyro), _np(quat0)
    _check_times(t_s, "t_s", "integrate_gyro")
    _check_rows(gyro, t_s, "gyro", "integrate_gyro")
    dt = np.diff(t_s)
    if np.ptp(dt) > 1e-3 * np.median(dt):
        raise ValueError("integrate_gyro: the samples must be on a uniform clock (e.g. a Recording's)")
    if quat0.shape != (4,) or not np.all(np.isfinite(quat0)):
        raise ValueError(f"integrate_gyro: quat0 must be a finite (4,) quaternion, got {quat0}")
    start = int(np.searchsorted(t_s, t0_s))
    if not 0 <= start < t_s.size - 1:
        raise ValueError(f"integrate_gyro: t0_s = {t0_s} is outside the samples [{t_s[0]}, {t_s[-1]})")
    midpoint = np.concatenate([0.5 * (gyro[1:] + gyro[:-1]), gyro[-1:]])
    quat = _propagate(jnp.asarray(quat0), jnp.asarray(midpoint), float(np.median(dt)), jnp.zeros(3), start)
    return t_s[start:], _np(quat)[start:]


def screen_glitches(
    t_s: np.ndarray,
    quat_ref: np.ndarray,
    tracked: np.ndarray,
    t_gyro: np.ndarray,
    gyro: np.ndarray,
    *,
    window_s: float = 5.0,
    threshold_deg: float = 10.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Capture frames whose attitude jumps away from the gyroscope (finite but wrong poses).

    The discrepancy ``D = R_ref R_gyroᵀ`` between the reference and a gyroscope integration started
    from the first tracked frame inside the gyroscope's span varies slowly; a frame is flagged when
    ``D`` departs by more than ``threshold_deg`` from its running median over ``window_s``.

    Args:
        t_s: ``(M,)`` frame times on the phone clock, s.
        quat_ref: ``(M, 4)`` reference phone attitudes (NaN where untracked).
        tracked: ``(M,)`` True where the pose is valid.
        t_gyro, gyro: ``(T,)`` uniform phone times, s, and ``(T, 3)`` bias-corrected rates, rad/s.

    Returns:
        ``(flagged (M,), departure_deg (M,))``; the departure is NaN outside the screened frames.
    """
    t_s, quat_ref, tracked, t_gyro = _np(t_s), _np(quat_ref), np.asarray(tracked, bool), _np(t_gyro)
    inside = np.flatnonzero(tracked & (t_s > t_gyro[0]) & (t_s < t_gyro[-1]))
    departure = np.full(t_s.size, np.nan)
    if inside.size == 0:
        return np.zeros(t_s.size, bool), departure
    k0 = inside[0]
    tg, qg = integrate_gyro(t_gyro, gyro, t_s[k0], quat_ref[k0])
    gyro_at = _quat_at(t_s[inside], tg, qg)
    discrepancy = _geo.quat_multiply(quat_ref[inside], _geo.quat_conjugate(gyro_at))
    rotvec = _np(_geo.quat_to_rotvec(discrepancy))
    window = round(window_s / np.median(np.diff(t_s))) | 1
    median = _running_median(rotvec, window)
    relative = _geo.quat_multiply(
        _geo.quat_from_rotvec(rotvec), _geo.quat_conjugate(_geo.quat_from_rotvec(median))
    )
    departure[inside] = _rotation_angle_deg(relative)
    return np.nan_to_num(departure, nan=0.0) > threshold_deg, departure


def align_mocap(
    t_gyro: np.ndarray,
    gyro: np.ndarray,
    mocap_t_s: np.ndarray,
    mocap_rotation: np.ndarray,
    tracked: np.ndarray,
    *,
    time_alignment_s: float = 0.0,
    span_s: tuple[float, float] | None = None,
    acc: np.ndarray | None = None,
    warmup_s: float = 5.0,
    sync: str = "file",
    dilate_frames: int = 3,
) -> MocapAlignment:
    """Put a motion capture on the phone's clock and axes and choose the frames to score.

    Args:
        t_gyro: ``(T,)`` phone times on a uniform clock, s.
        gyro: ``(T, 3)`` bias-corrected gyroscope rates, body (RFU) axes, rad/s.
        mocap_t_s: ``(M,)`` frame times on the phone clock under the given alignment, s.
        mocap_rotation: ``(M, 3, 3)`` rigid-body-to-capture-world rotations (NaN where untracked).
        tracked: ``(M,)`` True where the pose is valid.
        time_alignment_s: capture minus phone time that ``mocap_t_s`` applied (for the report), s.
        span_s: the phone time span every estimator covers; default the gyroscope's.
        acc: ``(T, 3)`` specific force on ``t_gyro``, m/s², for the gravity-tilt check (optional).
        warmup_s: seconds after ``span_s[0]`` not scored.
        sync: ``"file"`` scores at ``mocap_t_s``; ``"gyro"`` at the re-estimated alignment.
        dilate_frames: frames dropped on each side of an untracked or glitched frame.

    Returns:
        A `MocapAlignment`.
    """
    if sync not in SYNCS:
        raise ValueError(f"align_mocap: sync must be one of {SYNCS}, got {sync!r}")
    t_gyro, gyro = _np(t_gyro), _np(gyro)
    mocap_t_s, mocap_rotation, tracked = _np(mocap_t_s), _np(mocap_rotation), np.asarray(tracked, bool)
    _check_times(t_gyro, "t_gyro", "align_mocap")
    _check_rows(gyro, t_gyro, "gyro", "align_mocap")
    if acc is not None:
        acc = _np(acc)
        _check_rows(acc, t_gyro, "acc", "align_mocap")
    span = (float(t_gyro[0]), float(t_gyro[-1])) if span_s is None else tuple(map(float, span_s))
    t_mid, omega, ok_pairs = mocap_body_rates(mocap_t_s, mocap_rotation, tracked)
    quat_mocap = np.full((mocap_t_s.size, 4), np.nan)
    quat_mocap[tracked] = _np(_geo.quat_from_matrix(mocap_rotation[tracked]))

    def reference(shift: float, usable: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
        X, residual = fit_body_alignment(t_gyro, gyro, t_mid + shift, omega, usable)
        # R_ref = R_mocap Xᵀ: the phone's axes to the capture world.
        quat_x = _np(_geo.quat_from_matrix(X))
        return X, residual, _np(_geo.quat_multiply(quat_mocap, _geo.quat_conjugate(quat_x)))

    def dropped(t_frames: np.ndarray, quat_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        glitch, departure = screen_glitches(t_frames, quat_ref, tracked, t_gyro, gyro)
        return _dilate(glitch | ~tracked, dilate_frames), glitch, departure

    # First pass without rate spikes; the glitch screen at the given alignment; then the fits again
    # without the frames it drops (the screen tolerates the ~30 ms of a first alignment).
    usable = ok_pairs & (np.linalg.norm(omega, axis=1) < MAX_RATE_RAD_S)
    shift, _, _ = estimate_time_alignment(t_gyro, gyro, t_mid, omega, usable)
    _, _, quat_ref = reference(shift, usable)
    drop, _, _ = dropped(mocap_t_s, quat_ref)
    usable &= ~drop[:-1] & ~drop[1:]
    shift, cost_gyro, cost_file = estimate_time_alignment(t_gyro, gyro, t_mid, omega, usable)
    X, residual, quat_ref = reference(shift, usable)
    t_frames = mocap_t_s + (shift if sync == "gyro" else 0.0)
    drop, glitch, departure = dropped(t_frames, quat_ref)

    heading_ref, horizontal = _forward_heading(quat_ref)
    scored = ~drop & horizontal & (t_frames >= span[0] + warmup_s) & (t_frames <= span[1])
    tilt = float("nan")
    if acc is not None and scored.any():
        specific = resample(t_gyro, acc, t_frames[scored], outside=np.nan)
        mean_world = np.nanmean(_np(_geo.quat_rotate(quat_ref[scored], specific)), axis=0)
        tilt = float(np.degrees(np.arccos(mean_world[2] / np.linalg.norm(mean_world))))
    return MocapAlignment(
        t_s=t_frames,
        quat_ref=quat_ref,
        heading_ref_rad=heading_ref,
        scored=scored,
        frame_rate_hz=float(1.0 / np.median(np.diff(mocap_t_s))),
        sync=sync,
        time_alignment_file_s=float(time_alignment_s),
        time_alignment_gyro_s=float(time_alignment_s - shift),
        rate_mse_file=cost_file,
        rate_mse_gyro=cost_gyro,
        body_to_phone=X,
        body_to_phone_deg=float(_rotation_angle_deg(_np(_geo.quat_from_matrix(X)))),
        rate_residual_rad_s=residual,
        gravity_tilt_deg=tilt,
        untracked_frames=int((~tracked).sum()),
        glitch_frames=int(glitch.sum()),
        dropped_frames=int(drop.sum()),
        max_departure_deg=float(np.nanmax(departure)) if np.isfinite(departure).any() else float("nan"),
    )


def gyro_only_attitude(
    alignment: MocapAlignment, t_gyro: np.ndarray, gyro: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The gyroscope-only reference: `integrate_gyro` from the reference attitude at the first scored frame.

    Args:
        alignment: from `align_mocap` / `pdrjax.evaluate.align_tyrex`.
        t_gyro, gyro: ``(T,)`` uniform phone times, s, and ``(T, 3)`` bias-corrected rates, rad/s.

    Returns:
        ``(t (N,), quat (N, 4))``, body to capture world, from the first sample at or after that frame.
    """
    if not alignment.scored.any():
        raise ValueError("gyro_only_attitude: the alignment has no scored frame")
    k0 = int(np.flatnonzero(alignment.scored)[0])
    return integrate_gyro(t_gyro, gyro, float(alignment.t_s[k0]), alignment.quat_ref[k0])


def score_heading(alignment: MocapAlignment, t_est: np.ndarray, attitude: np.ndarray) -> HeadingScore:
    """Heading errors of an attitude estimate against the capture (see the module docstring).

    Args:
        alignment: from `align_mocap` / `pdrjax.evaluate.align_tyrex`.
        t_est: ``(N,)`` estimate times on the phone clock, s, increasing.
        attitude: ``(N, 4)`` body-to-world quaternions (scalar first) or ``(N, 3, 3)`` rotation matrices,
            in any z-up world (a constant yaw away from the capture's).

    Returns:
        A `HeadingScore`.
    """
    t_est, attitude = _np(t_est), _np(attitude)
    _check_times(t_est, "t_est", "score_heading")
    if attitude.shape == (t_est.size, 3, 3):
        attitude = _np(_geo.quat_from_matrix(attitude))
    elif attitude.shape != (t_est.size, 4):
        raise ValueError(
            f"score_heading: attitude must be ({t_est.size}, 4) quaternions or ({t_est.size}, 3, 3) "
            f"matrices like t_est, got {attitude.shape}"
        )
    heading, horizontal = _forward_heading(attitude)
    use = horizontal & np.isfinite(heading)
    if use.sum() < 2:
        raise ValueError("score_heading: fewer than 2 estimates with a +y axis away from vertical")
    at_frames = np.interp(alignment.t_s, t_est[use], np.unwrap(heading[use]), left=np.nan, right=np.nan)
    error = _np(_geo.angle_diff(at_frames, alignment.heading_ref_rad))
    mask = alignment.scored & np.isfinite(error)
    if not mask.any():
        raise ValueError(
            f"score_heading: the estimate ({t_est[0]:.2f}–{t_est[-1]:.2f} s) covers no scored frame"
        )
    offset = float(_geo.circular_mean(error[mask]))
    first_second = mask & (alignment.t_s < alignment.t_s[mask][0] + 1.0)
    offset_start = float(_geo.circular_mean(error[first_second]))
    lag = round(alignment.frame_rate_hz)
    increments = _np(_geo.angle_diff(error[lag:], error[:-lag]))
    pairs = mask[lag:] & mask[:-lag]
    return HeadingScore(
        n=int(mask.sum()),
        offset_rad=offset,
        offset_start_rad=offset_start,
        error_rad=_np(_geo.angle_diff(error[mask], offset)),
        error_start_rad=_np(_geo.angle_diff(error[mask], offset_start)),
        error_1s_rad=increments[pairs],
    )


# ------------------------------------------------------------------------------------------ magnetometer


@dataclass(frozen=True)
class DetectionScore:
    """Per-sample magnetometer trust decisions against the capture's truth (`score_detection`).

    Attributes:
        tested: samples with a truth (bracketed by scored capture frames).
        truth_frac: the fraction of them whose magnetic heading is off by more than the threshold.
        detected_frac: the fraction flagged as disturbed.
        precision: of the flagged samples, the fraction truly off (NaN when none is flagged).
        recall: of the samples truly off, the fraction flagged (NaN when none is off).
    """

    tested: int
    truth_frac: float
    detected_frac: float
    precision: float
    recall: float

    def row(self) -> dict:
        """The fields as a flat dict (for tables)."""
        return dict(self.__dict__)


def magnetic_heading_error(
    alignment: MocapAlignment, t_s: np.ndarray, field_body_uT: np.ndarray
) -> np.ndarray:
    """Error of the magnetic heading of a calibrated field, levelled with the capture's attitude, against
    the capture's heading, with the constant offset (circular mean) removed (module docstring).

    Args:
        alignment: from `align_mocap` / `pdrjax.evaluate.align_tyrex`.
        t_s: ``(T,)`` sample times on the phone clock, s, increasing.
        field_body_uT: ``(T, 3)`` the field in the phone's axes, µT (as the estimator corrected it).

    Returns:
        ``(T,)`` error, rad; NaN where the two capture frames around the sample are not both scored.
    """
    t_s, field = _np(t_s), _np(field_body_uT)
    _check_times(t_s, "t_s", "magnetic_heading_error")
    _check_rows(field, t_s, "field_body_uT", "magnetic_heading_error")
    frames = alignment.t_s
    i, _ = _bracket(t_s, frames)
    truth = alignment.scored[i] & alignment.scored[i + 1] & (t_s >= frames[0]) & (t_s <= frames[-1])
    if not truth.any():
        raise ValueError("magnetic_heading_error: no sample lies between two scored capture frames")
    quat = np.where(np.isfinite(alignment.quat_ref), alignment.quat_ref, np.array([1.0, 0.0, 0.0, 0.0]))
    attitude = _quat_at(t_s[truth], frames, quat)
    _, mag_heading, heading = _body_geometry(field[truth], attitude)
    error = _np(_geo.angle_diff(mag_heading, heading))
    out = np.full(t_s.size, np.nan)
    out[truth] = _np(_geo.angle_diff(error, float(_geo.circular_mean(error))))
    return out


def score_detection(
    alignment: MocapAlignment,
    t_s: np.ndarray,
    field_body_uT: np.ndarray,
    disturbed: np.ndarray,
    threshold_deg: float = DISTURBED_DEG,
) -> DetectionScore:
    """Score per-sample disturbance decisions (``disturbed``, ``(T,)`` bool on ``t_s``) against the
    capture's truth: a sample is truly disturbed where `magnetic_heading_error` exceeds
    ``threshold_deg``."""
    disturbed = np.asarray(disturbed, bool)
    if disturbed.shape != np.shape(t_s):
        raise ValueError(
            f"score_detection: disturbed must have the shape of t_s {np.shape(t_s)}, got {disturbed.shape}"
        )
    if not threshold_deg > 0:
        raise ValueError(f"score_detection: threshold_deg must be positive, got {threshold_deg}")
    error = magnetic_heading_error(alignment, t_s, field_body_uT)
    tested = np.isfinite(error)
    truth = np.abs(np.degrees(error[tested])) > threshold_deg
    flagged = disturbed[tested]
    hits = int(np.sum(flagged & truth))
    return DetectionScore(
        tested=int(tested.sum()),
        truth_frac=float(truth.mean()),
        detected_frac=float(flagged.mean()),
        precision=hits / int(flagged.sum()) if flagged.any() else float("nan"),
        recall=hits / int(truth.sum()) if truth.any() else float("nan"),
    )
