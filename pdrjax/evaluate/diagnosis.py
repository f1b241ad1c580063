"""A per-recording diagnosis: where a heading departs from a reference, and what the streams looked like.

`diagnose` gathers, for one real recording, what to look at first when pdrjax's heading and another
estimator's (the phone's own orientation, say) disagree:

- the heading of the pipeline's gyro attitude at every sample (`pdrjax.pdr.Alignment.align`, the one
  the schemes use), each scheme's heading at its steps, and the reference heading;
- their **departure**: gyro minus reference heading, unwrapped, zero at the start of the walk (a gyro
  bias shows as a slope, a scale or time-base error as steps at every turn, a lag as spikes at turns);
- the **yaw rates** over windows of ``window_s``: the lag that best aligns them (a clock offset) and,
  at that lag, their least-squares ratio (reference / gyro: 1 unless the gyro's scale or the clock's
  rate is off);
- the **landmark segments**: on a log with timed landmarks, the mean heading of each method between
  two landmarks against the bearing from one to the next (the segments are the walked ones only where
  the route runs straight between landmarks, as on the IPIN 2023 routes), and the walking-direction
  correction the method's heading carries there (`pdrjax.pdr.WalkingDirection`: a device heading that
  departs from the bearings while the correction follows it is the hand turning the phone);
- the **field strength** along the recording, raw and corrected by the calibration fit, and the fit's
  diagnostics;
- the native rate, longest gap and clock offset of each stream where the loader recorded them
  (`pdrjax.io.StreamInfo`).

`diagnosis_figure` draws it. Both work on any `Recording`; the reference, landmarks and stream
information are optional.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from pdrjax.evaluate.estimators import Estimate
from pdrjax.geometry import circular_mean, wrap_angle
from pdrjax.io.streams import StreamInfo
from pdrjax.magnetics import EllipsoidFit
from pdrjax.pdr import PdrParams, PdrResult
from pdrjax.types import Recording

__all__ = ["Diagnosis", "diagnose", "diagnosis_figure"]


@dataclass(frozen=True)
class Diagnosis:
    """What `diagnose` found on one recording (module docstring). Angles in rad, rates in rad/s.

    Attributes:
        t_s: ``(T,)`` the recording's clock; ``walk``: ``(T,)`` its walking samples.
        gyro_heading_rad: ``(T,)`` heading of the pipeline's gyro attitude, unwrapped.
        reference_heading_rad: ``(T,)`` the reference on the same clock, unwrapped (None without one).
        departure_rad: ``(T,)`` gyro minus reference, zero at the walk's first sample (None without one).
        step_headings: ``{method: (t_s (S,), heading (S,))}`` at each method's steps.
        window_t_s, gyro_rate, reference_rate: yaw rates over windows of ``window_s`` during the walk
            (the reference's shifted by ``lag_s``).
        rate_ratio: least-squares reference / gyro rate at the best lag (nan without a reference).
        lag_s: shift of the reference that best matches the gyro's rate (positive: the reference is late).
        segments: one row per landmark segment and method: ``t_start_s``, ``t_end_s``, ``bearing_deg``,
            ``method``, ``error_deg`` (mean heading − bearing, wrapped), ``pose_correction_deg`` (the
            mean walking-direction correction included in that heading; the device heading's error is
            the difference); empty without landmarks.
        field_raw_uT, field_corrected_uT: ``(T,)`` |B| of the raw and the fit-corrected readings.
        fit: the calibration fit's diagnostics (``ok``, ``result``, ``field_uT``, ``rms_uT``,
            ``coverage``, ``eigenvalue_ratio``).
        gyro_bias_rad_s: ``(3,)`` the gyro bias the alignment removed (`Alignment.bias`, with the
            calibrated field), body axes.
        streams: the loader's `StreamInfo` per stream (empty if it recorded none).
    """

    t_s: np.ndarray
    walk: np.ndarray
    calibration: np.ndarray
    gyro_heading_rad: np.ndarray
    reference_heading_rad: np.ndarray | None
    departure_rad: np.ndarray | None
    step_headings: dict[str, tuple[np.ndarray, np.ndarray]]
    window_s: float
    window_t_s: np.ndarray
    gyro_rate: np.ndarray
    reference_rate: np.ndarray | None
    rate_ratio: float
    lag_s: float
    segments: pd.DataFrame
    field_raw_uT: np.ndarray
    field_corrected_uT: np.ndarray
    fit: dict
    gyro_bias_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    streams: dict[str, StreamInfo] = field(default_factory=dict)
    landmark_t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def summary(self) -> dict[str, float]:
        """One row of numbers: the departure at the end of the walk and its RMS, the rate ratio and lag,
        the mean absolute segment error per method, the fit's field and result, the gyro bias removed."""
        row: dict[str, object] = {"rate_ratio": self.rate_ratio, "lag_s": self.lag_s}
        if self.departure_rad is not None:
            walking = self.departure_rad[self.walk]
            row["departure_end_deg"] = float(np.degrees(walking[-1]))
            row["departure_rms_deg"] = float(np.degrees(np.sqrt(np.mean(walking**2))))
        if not self.segments.empty:
            mean_abs = self.segments.groupby("method")["error_deg"].apply(lambda e: float(np.mean(np.abs(e))))
            row.update({f"segment_error_deg.{m}": v for m, v in mean_abs.items()})
        row.update({f"fit.{k}": v for k, v in self.fit.items()})
        row.update(
            {
                f"gyro_bias_deg_s.{a}": float(np.degrees(b))
                for a, b in zip("xyz", self.gyro_bias_rad_s, strict=True)
            }
        )
        return row


def _window_rates(t: np.ndarray, heading: np.ndarray, n: int) -> np.ndarray:
    return (heading[n:] - heading[:-n]) / (t[n:] - t[:-n])


def _best_lag(gyro_rate: np.ndarray, reference_rate: np.ndarray, fs: float, max_lag_s: float) -> float:
    lags = np.arange(-int(max_lag_s * fs), int(max_lag_s * fs) + 1)
    n = gyro_rate.shape[0]
    scores = [
        np.dot(gyro_rate[max(0, -k) : n - max(0, k)], reference_rate[max(0, k) : n - max(0, -k)])
        for k in lags
    ]
    return float(lags[int(np.argmax(scores))] / fs)


def _fit_summary(fit: EllipsoidFit) -> dict:
    return {
        "ok": bool(fit.ok),
        "result": fit.result_name,
        "field_uT": float(fit.field),
        "rms_uT": float(fit.rms_uT),
        "coverage": float(fit.coverage),
        "eigenvalue_ratio": float(fit.eigenvalue_ratio),
    }


def diagnose(
    recording: Recording,
    results: Mapping[str, PdrResult],
    params: PdrParams,
    *,
    reference_t_s: np.ndarray | None = None,
    reference_heading_rad: np.ndarray | None = None,
    landmark_t_s: np.ndarray | None = None,
    landmarks_en_m: np.ndarray | None = None,
    streams: Mapping[str, StreamInfo] | None = None,
    window_s: float = 1.0,
    max_lag_s: float = 2.0,
) -> Diagnosis:
    """Diagnose one recording (module docstring).

    Args:
        recording: the recording the results came from.
        results: ``{method: PdrResult}``, e.g. `pdrjax.pdr.run_schemes`'s, plus
            `pdrjax.evaluate.drive_with_heading` rows; their headings at their steps are compared.
        params: the `PdrParams` the results ran with (its alignment gives the per-sample gyro heading).
        reference_t_s, reference_heading_rad: a reference heading (rad clockwise from north) and its
            times on the recording's clock, e.g. an `Estimate`'s; its constant offset to the gyro's is
            removed at the start of the walk.
        landmark_t_s, landmarks_en_m: timed landmarks ``(K,)``, ``(K, 2)`` (east, north) m.
        streams: the loader's stream information (``IpinReference.streams``).
        window_s: the yaw-rate window; max_lag_s: the largest clock lag searched.
    """
    if not results:
        raise ValueError("diagnose: results is empty; pass run_schemes(recording, params, ...)'s output")
    if (reference_t_s is None) != (reference_heading_rad is None):
        raise ValueError("diagnose: give both reference_t_s and reference_heading_rad, or neither")
    if (landmark_t_s is None) != (landmarks_en_m is None):
        raise ValueError("diagnose: give both landmark_t_s and landmarks_en_m, or neither")
    if not window_s > 0 or not max_lag_s >= 0:
        raise ValueError(f"diagnose: window_s must be > 0 and max_lag_s ≥ 0, got {window_s}, {max_lag_s}")
    t = np.asarray(recording.t, float)
    fs = float(recording.fs)
    valid = np.asarray(recording.valid)
    walk = np.asarray(recording.walk) & valid
    if walk.sum() < 2:
        raise ValueError("diagnose: the recording has no walk phase (recording.walk is all False)")
    start = int(np.argmax(walk))
    any_result = next(iter(results.values()))
    fit = any_result.fit

    field_raw = np.linalg.norm(np.asarray(recording.mag), axis=1)
    corrected = fit.correct(recording.mag) if bool(fit.ok) else recording.mag
    # The calibrated field, as the pipeline's calibrated schemes align with (the gyro bias of
    # `StillPhaseVectors` reads it).
    aligning = (
        recording.acc,
        recording.gyr,
        corrected,
        recording.fs,
        recording.still & recording.valid,
        start,
    )
    attitude, _ = params.alignment.align(*aligning)
    gyro_bias = np.asarray(params.alignment.bias(*aligning))
    gyro_heading = np.unwrap(Estimate.from_quat(t, attitude).heading_rad)

    step_headings, step_corrections = {}, {}
    for method, result in results.items():
        mask = np.asarray(result.steps.mask)
        step_headings[method] = (
            t[np.asarray(result.steps.index)[mask]],
            np.asarray(result.heading_rad)[mask],
        )
        step_corrections[method] = np.asarray(result.pose_correction_rad)[mask]

    n = max(1, round(window_s * fs))
    w = np.flatnonzero(walk)
    window_t = 0.5 * (t[w][n:] + t[w][:-n])
    gyro_rate = _window_rates(t[w], gyro_heading[w], n)
    reference = departure = reference_rate = None
    ratio = lag = float("nan")
    if reference_t_s is not None:
        unwrapped = np.unwrap(np.asarray(reference_heading_rad, float))
        reference = np.interp(t, reference_t_s, unwrapped)
        departure = gyro_heading - reference
        departure = departure - departure[start]
        lag = _best_lag(np.gradient(gyro_heading[w]), np.gradient(reference[w]), fs, max_lag_s)
        # The scale is compared at the best lag, so that a clock offset does not pass for a scale error.
        reference_rate = _window_rates(t[w], np.interp(t[w] + lag, reference_t_s, unwrapped), n)
        ratio = float(np.dot(gyro_rate, reference_rate) / max(np.dot(gyro_rate, gyro_rate), 1e-300))

    rows = []
    if landmark_t_s is not None:
        landmark_t_s = np.asarray(landmark_t_s, float)
        landmarks_en_m = np.asarray(landmarks_en_m, float)
        d_en = np.diff(landmarks_en_m, axis=0)
        segments = np.flatnonzero(
            np.hypot(d_en[:, 0], d_en[:, 1]) >= 1.0
        )  # the same landmark twice: no bearing
        bearing = np.arctan2(d_en[segments, 0], d_en[segments, 1])
        begin, end = landmark_t_s[segments], landmark_t_s[segments + 1]
        errors = {}
        for method, (ts, heading) in step_headings.items():
            # (segments, steps): each segment's steps weigh 1 in its circular mean, one call per method.
            inside = (ts >= begin[:, None]) & (ts < end[:, None])
            error = np.asarray(circular_mean(heading - bearing[:, None], weights=inside, axis=-1))
            correction = np.broadcast_to(step_corrections[method], inside.shape)
            pose = np.asarray(circular_mean(correction, weights=inside, axis=-1))
            errors[method] = (inside.any(axis=1), error, pose)
        for i, k in enumerate(segments):
            for method, (any_step, error, pose) in errors.items():
                if any_step[i]:
                    rows.append(
                        {
                            "segment": int(k),
                            "t_start_s": begin[i],
                            "t_end_s": end[i],
                            "bearing_deg": np.degrees(bearing[i]),
                            "method": method,
                            "error_deg": np.degrees(error[i]),
                            "pose_correction_deg": np.degrees(pose[i]),
                        }
                    )
    return Diagnosis(
        t_s=t,
        walk=walk,
        calibration=np.asarray(recording.calibration) & valid,
        gyro_heading_rad=gyro_heading,
        reference_heading_rad=reference,
        departure_rad=departure,
        step_headings=step_headings,
        window_s=n / fs,
        window_t_s=window_t,
        gyro_rate=gyro_rate,
        reference_rate=reference_rate,
        rate_ratio=ratio,
        lag_s=lag,
        segments=pd.DataFrame(
            rows,
            columns=[
                "segment",
                "t_start_s",
                "t_end_s",
                "bearing_deg",
                "method",
                "error_deg",
                "pose_correction_deg",
            ],
        ),
        field_raw_uT=field_raw,
        field_corrected_uT=np.linalg.norm(np.asarray(corrected), axis=1),
        fit=_fit_summary(fit),
        gyro_bias_rad_s=gyro_bias,
        streams=dict(streams or {}),
        landmark_t_s=np.zeros(0) if landmark_t_s is None else landmark_t_s,
    )


def diagnosis_figure(diagnosis: Diagnosis, *, ax=None, title: str = ""):
    """Four panels over time: headings (wrapped, landmarks marked), the gyro's departure from the
    reference, windowed yaw rates, and |B| raw and corrected (calibration phase shaded). ``ax``: four
    Axes to draw into (default: a new Figure). Returns the Figure."""
    from matplotlib.figure import Figure

    d = diagnosis
    if ax is None:
        fig = Figure(figsize=(11, 10), layout="constrained")
        ax = fig.subplots(4, 1, sharex=True)
    else:
        fig = ax[0].figure
    t0 = d.t_s[np.argmax(d.walk)]
    rel = d.t_s - t0
    wrap = lambda a: np.degrees(np.asarray(wrap_angle(a)))  # noqa: E731
    heading_ax, departure_ax, rate_ax, field_ax = ax
    heading_ax.plot(rel[d.walk], wrap(d.gyro_heading_rad[d.walk]), ",", color="k", label="gyro attitude")
    if d.reference_heading_rad is not None:
        heading_ax.plot(
            rel[d.walk], wrap(d.reference_heading_rad[d.walk]), ",", color="C3", label="reference"
        )
    for i, (method, (ts, heading)) in enumerate(d.step_headings.items()):
        heading_ax.plot(ts - t0, wrap(heading), ".", ms=2, color=f"C{i % 10}", label=method)
    for axis in ax:
        for lt in d.landmark_t_s:
            axis.axvline(lt - t0, color="0.8", lw=0.8, zorder=0)
    heading_ax.set_ylabel("heading (°)")
    heading_ax.legend(loc="upper right", fontsize=7, markerscale=4, ncol=3)
    if d.departure_rad is not None:
        departure_ax.plot(rel[d.walk], np.degrees(d.departure_rad[d.walk]), color="k")
        departure_ax.set_ylabel("gyro − reference (°)")
        departure_ax.set_title(
            f"rate ratio reference/gyro {d.rate_ratio:.3f}, best lag {d.lag_s:+.2f} s", fontsize=9
        )
    else:
        departure_ax.text(0.5, 0.5, "no reference heading", transform=departure_ax.transAxes, ha="center")
    rate_ax.plot(d.window_t_s - t0, np.degrees(d.gyro_rate), color="k", lw=0.8, label="gyro")
    if d.reference_rate is not None:
        rate_ax.plot(d.window_t_s - t0, np.degrees(d.reference_rate), color="C3", lw=0.8, label="reference")
    rate_ax.set_ylabel(f"yaw rate over {d.window_s:g} s (°/s)")
    rate_ax.legend(loc="upper right", fontsize=7)
    field_ax.plot(rel, d.field_raw_uT, color="0.5", lw=0.8, label="raw")
    field_ax.plot(rel, d.field_corrected_uT, color="C0", lw=0.8, label="corrected")
    field_ax.fill_between(
        rel, 0, 1, where=d.calibration, transform=field_ax.get_xaxis_transform(), color="C2", alpha=0.15
    )
    fit = d.fit
    field_ax.set_title(
        f"fit {fit['result']}: field {fit['field_uT']:.1f} µT, rms {fit['rms_uT']:.2f} µT, "
        f"coverage {fit['coverage']:.2f}; shaded: calibration phase",
        fontsize=9,
    )
    field_ax.set_ylabel("|B| (µT)")
    field_ax.set_xlabel("time since the walk started (s)")
    field_ax.legend(loc="upper right", fontsize=7)
    streams = "; ".join(
        f"{s.name} {s.rate_hz:.0f} Hz, gap ≤ {s.max_gap_s * 1e3:.0f} ms, jitter {s.clock_jitter_s * 1e3:.0f} ms"
        for s in d.streams.values()
    )
    fig.suptitle(f"{title}\n{streams}" if streams else title, fontsize=10)
    return fig
