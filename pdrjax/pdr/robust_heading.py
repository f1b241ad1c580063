"""Heading that survives magnetic disturbances: gyro propagation, magnetometer updates only when trusted.

Beyond the paper (whose per-step fusion, Eq. 33, stays in `pdrjax.pdr.fusion`). Per sample, a two-state
Kalman filter carries the heading ψ and the bias b of the gyro's heading rate:

- predict: ``ψ⁻ = ψ + Δψ_g − b Δt`` (``Δψ_g`` the gyro attitude's heading change over the sample),
  ``b⁻ = b``, with random walks of ``gyro_noise_rad_sqrt_s`` on ψ and ``bias_walk_rad_s_sqrt_s`` on b;
- update, only where `pdrjax.pdr.disturbance.detect_disturbance` trusts the field and the innovation
  ``ν = wrap(ψ_m − ψ⁻)`` passes its own χ² gate (``ν² / (P_ψ + σ_m²)`` below ``innovation_gate``: a
  disagreement the heading's uncertainty and one magnetic heading's error can explain): the magnetic
  heading ψ_m with variance
  ``σ_m² · τ_c · fs`` per sample (σ_m the magnetic heading's error, τ_c its correlation time: the errors of
  an indoor field are not white, so 100 samples a second carry the information of ~1/τ_c independent ones).

While the field is disturbed the filter only predicts: the heading follows the gyro, the bias learned
while the field was trusted keeps correcting it, and the variance grows. On recovery the gain is large
again, but the correction of ψ per sample is capped at ``max_correction_rad_s / fs``: **no jump on
recovery exceeds that bound** (default 3°/s, i.e. 0.03° per sample at 100 Hz), the heading slews towards
the magnetometer instead. A capped update uses the reduced gain in the covariance update (Joseph form),
so the variance stays that of the estimate actually made, and does not update the bias (the innovation
is then mostly the correction not yet applied). A trusted field that the innovation gate has
rejected for ``reacquire_s`` in a row is taken as evidence that the heading, not the field, is wrong
(after a long disturbance, or a gyro error the model does not expect): its disagreement becomes
heading variance, not bias, and the heading slews over at the capped rate.

Offline (``rts``: `Robust(rts=True)`, ``pdr.fusion.rts=true``) the same model runs forward
without the cap and a Rauch–Tung–Striebel pass runs back over it: a gyro bias that only a later stretch
of trusted field reveals then corrects the whole walk, not just what follows. That is what a phone's
gyro without a still phase needs (on the Tyrex perturbed development walk the bias of Android's
calibrated gyro, +0.19°/s, is learned as +0.16°/s smoothed and not at all causally); after a still-phase
gyro bias (the IPIN logs) it only lets more of the indoor field in (``experiment=ipin_eval
pdr.fusion.rts=true``: online closed loop 3.36 → 5.07 % over the 8 development logs), and the phone
preset keeps it off. With ``lag_s`` (`heading_filter`, `robust_heading`) the pass is a fixed-lag
smoother: each sample smoothed over only the ``lag_s`` seconds after it, a heading final that long
after its sample.

`robust_heading` puts this together from a `Recording`: calibration (ellipsoid, then optionally the
residual-bias UKF held while disturbed), gyro attitude, detection, the filter, and the attitude with its
heading replaced.
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float

from pdrjax import geometry
from pdrjax._platform import is_traced
from pdrjax.magnetics import BiasTrack, EllipsoidFit, ResidualBiasFilter
from pdrjax.params import number, require
from pdrjax.pdr.disturbance import (
    Disturbance,
    DisturbanceTests,
    body_geometry,
    detect_disturbance,
    inclination,
)
from pdrjax.pdr.fusion import FusionInputs, HeadingFusion
from pdrjax.pdr.heading import Alignment
from pdrjax.types import Recording

__all__ = [
    "INITIAL_HEADING_STD_RAD",
    "HeadingFilterParams",
    "HeadingTrack",
    "Robust",
    "RobustContext",
    "RobustHeading",
    "fuse_disturbance_aware",
    "heading_filter",
    "held_residual_bias",
    "no_detection",
    "robust_heading",
]

INITIAL_HEADING_STD_RAD = float(np.deg2rad(10.0))
"""Default σ of the initial (magnetic) heading, rad."""


class HeadingFilterParams(eqx.Module):
    """Noise levels and bounds of `heading_filter` (give arrays to sweep without recompiling).

    Defaults are for a consumer MEMS gyro (angle random walk ~0.3°/√s including tilt-estimation
    errors folded into the heading) and an indoor magnetic heading good to ~5° with errors correlated
    over ~5 s of walking. Chosen on the two Tyrex development walks (heading RMSE, clean / perturbed,
    at an earlier state of this filter): 1 s 1.38° / 5.19°, 5 s 1.38° / 5.17°, 20 s 1.35° / 5.62°.

    ``mag_std_window_s`` > 0 replaces the fixed ``mag_heading_std_rad`` by an innovation-based estimate
    (covariance matching): the running mean square over that window of the trusted samples'
    innovations, each clipped at the innovation gate, less the predicted heading variance, and never
    below half the nominal σ_m; the gate and the update both use it. Off by default: measured with 10 s
    (and 30 s) on the Tyrex development walks (``tyrex_heading``), pdrjax robust 1.39° / 3.94° (1.39 /
    3.98) against 1.39 / 3.97 with the fixed σ_m, the filter without detection 3.20 / 3.65 (3.38 / 2.59)
    against 3.09 / 2.71; on the eight IPIN development logs (``ipin_eval``, 10 s) the online scheme
    closes at 3.24 % against 3.36 %, initial 3.90 against 3.91 %, uncalibrated 8.78 against 8.45 %.
    """

    gyro_noise_rad_sqrt_s: Float[Array, ""] = number(float(np.deg2rad(0.3)))
    bias_walk_rad_s_sqrt_s: Float[Array, ""] = number(float(np.deg2rad(0.002)))
    initial_bias_std_rad_s: Float[Array, ""] = number(float(np.deg2rad(0.2)))
    mag_heading_std_rad: Float[Array, ""] = number(float(np.deg2rad(5.0)))
    mag_correlation_s: Float[Array, ""] = number(5.0)
    innovation_gate: Float[Array, ""] = number(9.0)  # χ²(1) at 0.9973, a 3σ innovation
    reacquire_s: Float[Array, ""] = number(2.0)
    max_correction_rad_s: Float[Array, ""] = number(float(np.deg2rad(3.0)))
    mag_std_window_s: Float[Array, ""] = number(0.0)

    def __check_init__(self):
        for name in ("gyro_noise_rad_sqrt_s", "bias_walk_rad_s_sqrt_s", "initial_bias_std_rad_s"):
            require(self, name, lambda v: v >= 0, "≥ 0")
        for name in ("mag_heading_std_rad", "mag_correlation_s", "innovation_gate", "max_correction_rad_s"):
            require(self, name, lambda v: v > 0, "positive")
        require(self, "reacquire_s", lambda v: v >= 0, "≥ 0 s")
        require(self, "mag_std_window_s", lambda v: v >= 0, "≥ 0 s (0: a fixed mag_heading_std_rad)")


class HeadingTrack(eqx.Module):
    """Output of `heading_filter`, ``(T,)`` each.

    Attributes:
        heading_rad: the heading after each sample, rad from north, clockwise.
        bias_rad_s: the estimated heading-rate bias of the gyro, rad/s (subtracted from its turn rate).
        heading_std_rad: the filter's standard deviation of the heading, rad.
        used: the magnetic heading updated the filter at this sample.
        innovation_rejected: trusted by the detector but rejected by the innovation gate.
        correction_rad: the change of heading the update made at this sample (bounded by
            ``max_correction_rad_s / fs``).
        mag_std_rad: the magnetic heading's σ the update used (``mag_heading_std_rad``, or its
            innovation-based estimate with ``mag_std_window_s`` > 0).
    """

    heading_rad: Float[Array, " T"]
    bias_rad_s: Float[Array, " T"]
    heading_std_rad: Float[Array, " T"]
    used: Bool[Array, " T"]
    innovation_rejected: Bool[Array, " T"]
    correction_rad: Float[Array, " T"]
    mag_std_rad: Float[Array, " T"]


def _rts_step(smoothed, filtered, predicted_next, passed, dt):
    """One Rauch–Tung–Striebel step back: the smoothed state (heading, bias, P00, P01, P11) at a sample
    from its filtered state, the next sample's prediction and the next sample's smoothed state
    (F = [[1, −dt], [0, 1]]; elementwise, so that it serves one sample or a batch). Where the next sample
    did not move the state (``passed`` False: outside the mask), the smoothed state passes through."""
    s_heading, s_bias, s00, s01, s11 = smoothed
    heading, bias, f00, f01, f11 = filtered
    prior_heading, prior_bias, q00, q01, q11 = predicted_next
    # C = P_f Fᵀ P_p⁻¹ with P_p the next sample's prediction (2×2 inverse in closed form).
    a00, a01 = f00 - dt * f01, f01
    a10, a11 = f01 - dt * f11, f11
    det = q00 * q11 - q01**2
    # A bias without uncertainty (initial σ and random walk both 0) makes P_p singular: then its
    # pseudo-inverse, which leaves the bias alone.
    singular = ~(det > 0)
    safe_det = jnp.where(singular, 1.0, det)
    i00 = jnp.where(singular, 1.0 / q00, q11 / safe_det)
    i01 = jnp.where(singular, 0.0, -q01 / safe_det)
    i11 = jnp.where(singular, 0.0, q00 / safe_det)
    c00, c01 = a00 * i00 + a01 * i01, a00 * i01 + a01 * i11
    c10, c11 = a10 * i00 + a11 * i01, a10 * i01 + a11 * i11
    d_heading = geometry.angle_diff(s_heading, prior_heading)
    d_bias = s_bias - prior_bias
    # P_s = P_f + C (P_s' − P_p) Cᵀ
    e00, e01, e11 = s00 - q00, s01 - q01, s11 - q11
    m00, m01 = c00 * e00 + c01 * e01, c00 * e01 + c01 * e11
    m10, m11 = c10 * e00 + c11 * e01, c10 * e01 + c11 * e11
    new = (
        geometry.wrap_angle(heading + c00 * d_heading + c01 * d_bias),
        bias + c10 * d_heading + c11 * d_bias,
        f00 + m00 * c00 + m01 * c01,
        f01 + m00 * c10 + m01 * c11,
        f11 + m10 * c10 + m11 * c11,
    )
    return tuple(jnp.where(passed, a, b) for a, b in zip(new, smoothed, strict=True))


def _rts_pass(state, predicted, mask, dt):
    """Rauch–Tung–Striebel pass over the forward filter's posteriors ``state`` and its predictions
    ``predicted`` (heading, bias, P00, P01, P11 per sample)."""

    def back(carry, k):
        new = _rts_step(
            carry, tuple(x[k] for x in state), tuple(x[k + 1] for x in predicted), mask[k + 1], dt
        )
        return new, new

    last = tuple(x[-1] for x in state)
    _, earlier = jax.lax.scan(back, last, jnp.arange(state[0].shape[0] - 2, -1, -1))
    return tuple(jnp.concatenate([x[::-1], end[None]]) for x, end in zip(earlier, last, strict=True))


def _fixed_lag_pass(state, predicted, mask, dt, lag: int):
    """Fixed-lag smoothing: each sample's state smoothed by the Rauch–Tung–Striebel steps from ``lag``
    samples later (or the last sample) back to it, i.e. from the data up to then only. All samples at
    once: ``lag`` steps, each on the whole (T,) batch, O(T · lag) work."""
    size = state[0].shape[0]
    index = jnp.arange(size)
    start = jnp.minimum(index + lag, size - 1)

    def back(carry, m):
        k = start - m  # the sample each lane is smoothing now
        active = k >= index  # lanes that reached their own sample (or started there) stop
        at = jnp.clip(k, 0, size - 2)
        new = _rts_step(
            carry, tuple(x[at] for x in state), tuple(x[at + 1] for x in predicted), mask[at + 1], dt
        )
        return tuple(jnp.where(active, a, b) for a, b in zip(new, carry, strict=True)), None

    smoothed, _ = jax.lax.scan(back, tuple(x[start] for x in state), jnp.arange(1, lag + 1))
    return smoothed


def _lag_samples(lag_s: float, fs) -> int:
    """The fixed lag in samples (at least one); ``fs`` must be concrete, as the lag sets the scan's length."""
    if not float(lag_s) > 0:
        raise ValueError(f"heading_filter: lag_s must be a positive number of seconds, got {lag_s}")
    if is_traced(fs):
        raise ValueError("heading_filter: with lag_s, fs must be a concrete rate (the lag is a loop length)")
    return max(1, round(float(lag_s) * float(fs)))


@eqx.filter_jit
def heading_filter(
    gyro_heading: Float[Array, " T"],
    mag_heading: Float[Array, " T"],
    trusted: Bool[Array, " T"],
    fs: Float[ArrayLike, ""],
    *,
    initial_heading: Float[ArrayLike, ""],
    initial_std_rad: Float[ArrayLike, ""] = INITIAL_HEADING_STD_RAD,
    params: HeadingFilterParams | None = None,
    mask: Bool[Array, " T"] | None = None,
    rts: bool = False,
    lag_s: float | None = None,
) -> HeadingTrack:
    """Run the heading filter of the module docstring over one walk.

    With ``rts`` (offline: the whole walk is known) the forward pass is the uncapped filter (the cap
    bounds a causal output's jumps; a smoothed track has none to bound) and a Rauch–Tung–Striebel pass
    runs back over it: every heading and bias then rests on the magnetometer before and after it, so a
    gyro bias that only the end of the walk reveals also corrects its beginning.

    Args:
        gyro_heading: ``(T,)`` heading of the gyro attitude, rad (only its changes are used).
        mag_heading: ``(T,)`` tilt-compensated magnetic heading, rad (declination included).
        trusted: ``(T,)`` samples whose field may update the heading (``~Disturbance.disturbed``).
        fs: sampling rate, Hz.
        initial_heading, initial_std_rad: the heading at the first sample and its σ, rad.
        params: noise levels and bounds.
        mask: ``(T,)`` samples to process (default all); outside it the state is held.
        rts: Rauch–Tung–Striebel smoothing (offline) instead of the causal filter (static).
        lag_s: with ``rts``, smooth each sample over only the ``lag_s`` seconds after it (a fixed-lag
            smoother: a heading is final that long after its sample, for a near-real-time track);
            None, the default, over the whole walk (static).

    Returns:
        A `HeadingTrack`; smoothed, its heading, bias and σ are the smoother's, ``used``,
        ``innovation_rejected`` and ``correction_rad`` the forward pass's.
    """
    if lag_s is not None and not rts:
        raise ValueError(
            f"heading_filter: lag_s={lag_s} is the RTS smoother's window; give rts=True with it "
            "(robust_heading: fusion=Robust(rts=True))"
        )
    dtype = gyro_heading.dtype
    params = HeadingFilterParams() if params is None else params
    mask = jnp.ones(gyro_heading.shape, bool) if mask is None else mask
    dt = 1.0 / jnp.asarray(fs, dtype)
    p = jax.tree_util.tree_map(lambda v: jnp.asarray(v, dtype), params)
    q_heading = p.gyro_noise_rad_sqrt_s**2 * dt
    q_bias = p.bias_walk_rad_s_sqrt_s**2 * dt
    sigma2_nominal = p.mag_heading_std_rad**2
    adaptive = p.mag_std_window_s > 0
    learn_rate = jnp.where(adaptive, dt / jnp.where(adaptive, p.mag_std_window_s, 1.0), 0.0)
    max_correction = p.max_correction_rad_s * dt
    reacquire = p.reacquire_s / dt
    turn = geometry.angle_diff(gyro_heading, jnp.concatenate([gyro_heading[:1], gyro_heading[:-1]]))

    def step(carry, inputs):
        heading, bias, p00, p01, p11, run, spread = carry
        d_gyro, psi_m, ok, valid = inputs
        # predict with F = [[1, −dt], [0, 1]]
        prior = geometry.wrap_angle(heading + d_gyro - bias * dt)
        q00 = p00 - 2 * dt * p01 + dt * dt * p11 + q_heading
        q01 = p01 - dt * p11
        q11 = p11 + q_bias
        innovation = geometry.angle_diff(psi_m, prior)
        # Re-acquisition: a trusted field that has disagreed for `reacquire_s` in a row means the heading
        # is wrong, not the field. The disagreement then becomes heading variance (not bias: the bias
        # cannot be told from a one-off gyro error), and the capped update slews the heading over.
        reacquiring = ok & valid & (run >= reacquire)
        q00 = jnp.where(reacquiring, jnp.maximum(q00, innovation * innovation), q00)
        q01 = jnp.where(reacquiring, 0.0, q01)
        # Innovation-based σ_m (covariance matching): the trusted innovations' running mean square,
        # less the heading's own variance, at least a quarter of the nominal variance.
        sigma2 = jnp.where(adaptive, jnp.maximum(spread - q00, 0.25 * sigma2_nominal), sigma2_nominal)
        r = sigma2 * p.mag_correlation_s / dt
        s = q00 + r
        # Gate on one sample's worth of error (σ_m², not the correlation-inflated r): a disagreement
        # that the heading's uncertainty and the magnetic heading's own error cannot explain.
        nis = innovation * innovation / (q00 + sigma2)
        # Each trusted innovation enters the mean square clipped at the gate, so that one outlier
        # moves it by a bounded amount; a sustained disagreement still raises it, and σ_m with it.
        clipped = jnp.minimum(innovation * innovation, p.innovation_gate * (q00 + sigma2))
        spread = jnp.where(ok & valid, spread + learn_rate * (clipped - spread), spread)
        use = ok & valid & ((nis < p.innovation_gate) | reacquiring)
        k0, k1 = q00 / s, q01 / s
        wanted = jnp.abs(k0 * innovation)
        # No cap on the smoother's forward pass.
        scale = (
            1.0
            if rts
            else jnp.where(wanted > max_correction, max_correction / jnp.maximum(wanted, max_correction), 1.0)
        )
        # While slewing (correction capped) the innovation is mostly the correction not yet applied: it
        # says nothing about the bias, so the bias learns only from uncapped updates.
        k0, k1 = jnp.where(use, scale * k0, 0.0), jnp.where(use & (scale == 1.0), k1, 0.0)
        # Joseph form with H = [1, 0]: valid for the capped gain too.
        n00 = (1 - k0) ** 2 * q00 + k0 * k0 * r
        n01 = (1 - k0) * (q01 - k1 * q00) + k0 * k1 * r
        n11 = q11 - 2 * k1 * q01 + k1 * k1 * q00 + k1 * k1 * r
        rejected = ok & valid & ~use
        # The run counts trusted samples the gate rejected; an accepted one within the gate ends it.
        run = jnp.where(rejected, run + 1.0, jnp.where(use & (nis < p.innovation_gate), 0.0, run))
        new = (geometry.wrap_angle(prior + k0 * innovation), bias + k1 * innovation, n00, n01, n11)
        held = (heading, bias, p00, p01, p11)
        state = jax.tree_util.tree_map(lambda a, b: jnp.where(valid, a, b), new, held)
        # The smoother also needs the prediction it compares the next posterior with.
        predicted = (prior, bias, q00, q01, q11) if rts else ()
        outputs = (state, predicted, use, rejected, k0 * innovation, jnp.sqrt(sigma2))
        return (*state, run, spread), outputs

    initial = (
        jnp.asarray(initial_heading, dtype),
        jnp.zeros((), dtype),
        jnp.asarray(initial_std_rad, dtype) ** 2,
        jnp.zeros((), dtype),
        p.initial_bias_std_rad_s**2,
        jnp.zeros((), dtype),  # samples in the current run of gate rejections
        sigma2_nominal + jnp.asarray(initial_std_rad, dtype) ** 2,  # innovations' mean square, a priori
    )
    _, (state, predicted, used, rejected, correction, mag_std) = jax.lax.scan(
        step, initial, (turn, mag_heading, trusted, mask)
    )
    if rts and lag_s is None:
        state = _rts_pass(state, predicted, mask, dt)
    elif rts:
        state = _fixed_lag_pass(state, predicted, mask, dt, _lag_samples(lag_s, fs))
    heading, bias, p00 = state[0], state[1], state[2]
    return HeadingTrack(
        heading_rad=heading,
        bias_rad_s=bias,
        heading_std_rad=jnp.sqrt(p00),
        used=used,
        innovation_rejected=rejected,
        correction_rad=correction,
        mag_std_rad=mag_std,
    )


class RobustHeading(eqx.Module):
    """Output of `robust_heading`.

    Attributes:
        attitude: ``(T, 4)`` body-to-nav attitude: the gyro's roll and pitch, the filter's heading.
        heading_rad: ``(T,)`` the filter's heading (of the body's forward, +y, axis; ``track.heading_rad``).
        mag_heading_rad: ``(T,)`` the tilt-compensated magnetic heading of the corrected field.
        gyro_heading_rad: ``(T,)`` the gyro attitude's own heading.
        field_uT: ``(T, 3)`` the corrected field (ellipsoid, then residual bias if tracked).
        disturbance: the per-sample decisions and reasons.
        track: the filter's `HeadingTrack`.
    """

    attitude: Float[Array, "T 4"]
    mag_heading_rad: Float[Array, " T"]
    gyro_heading_rad: Float[Array, " T"]
    field_uT: Float[Array, "T 3"]
    disturbance: Disturbance
    track: HeadingTrack

    @property
    def heading_rad(self) -> Float[Array, " T"]:
        return self.track.heading_rad


def _masked_median(x: Array, mask: Array) -> Array:
    return jnp.nanmedian(jnp.where(mask, x, jnp.nan))


def held_residual_bias(
    field_uT: Float[Array, "T 3"],
    *,
    reference_field_uT: Float[ArrayLike, ""],
    mask: Bool[Array, " T"],
    magnitude_tol_uT: Float[ArrayLike, ""] | None = None,
    bias_filter: ResidualBiasFilter | None = None,
    fs: Float[ArrayLike, ""] | None = None,
) -> BiasTrack:
    """The residual-bias UKF (`pdrjax.magnetics.ResidualBiasFilter`) held while the field is disturbed:
    it learns only from samples of ``mask`` whose strength is within ``magnitude_tol_uT`` of the
    reference (default: `DisturbanceTests`'), and its χ² gate (``bias_filter.gate_probability``) skips
    the rest; ``BiasTrack.gated`` is the detector's NIS test. ``fs``: the recording's rate (needed with
    the filter's ``noise_rate_hz``)."""
    magnitude_tol_uT = DisturbanceTests().magnitude_tol_uT if magnitude_tol_uT is None else magnitude_tol_uT
    bias_filter = ResidualBiasFilter() if bias_filter is None else bias_filter
    strength = jnp.linalg.norm(field_uT, axis=-1)
    plausible = mask & (jnp.abs(strength - reference_field_uT) <= magnitude_tol_uT)
    return bias_filter.track(
        field_uT, reference_field_uT=reference_field_uT, mask=plausible, gated=True, fs=fs
    )


def fuse_disturbance_aware(
    field_uT: Float[Array, "T 3"],
    attitude: Float[Array, "T 4"],
    fs: Float[ArrayLike, ""],
    *,
    mask: Bool[Array, " T"],
    initial_heading: Float[ArrayLike, ""],
    reference_field_uT: Float[ArrayLike, ""],
    reference_dip_rad: Float[ArrayLike, ""] | None = None,
    nis_rejected: Bool[Array, " T"] | None = None,
    declination_rad: Float[ArrayLike, ""] = 0.0,
    tests: DisturbanceTests | None = None,
    params: HeadingFilterParams | None = None,
    rts: bool = False,
    lag_s: float | None = None,
) -> tuple[Disturbance, HeadingTrack, Float[Array, " T"], Float[Array, " T"]]:
    """Detection and heading filter on a corrected field and a gyro attitude (jit/vmap-able).

    ``reference_dip_rad`` None: the median inclination over the samples of ``mask`` whose strength passes
    the magnitude test; ``rts``, ``lag_s``: `heading_filter`'s. Returns ``(disturbance, track, magnetic heading,
    gyro heading)``, ``(T,)`` each but the first two.
    """
    tests = DisturbanceTests() if tests is None else tests
    body = body_geometry(field_uT, attitude, declination_rad)
    up, mag_heading, gyro_heading = body
    if reference_dip_rad is None:
        strength = jnp.linalg.norm(field_uT, axis=-1)
        plausible = mask & (jnp.abs(strength - reference_field_uT) <= tests.magnitude_tol_uT)
        reference_dip_rad = _masked_median(inclination(field_uT, up), plausible)
    disturbance = detect_disturbance(
        field_uT,
        attitude,
        fs,
        reference_field_uT=reference_field_uT,
        reference_dip_rad=reference_dip_rad,
        nis_rejected=nis_rejected,
        mask=mask,
        tests=tests,
        body=body,
    )
    track = heading_filter(
        gyro_heading,
        mag_heading,
        ~disturbance.disturbed,
        fs,
        initial_heading=initial_heading,
        params=params,
        mask=mask,
        rts=rts,
        lag_s=lag_s,
    )
    return disturbance, track, mag_heading, gyro_heading


def robust_heading(
    recording: Recording,
    fit: EllipsoidFit | None = None,
    *,
    mask: Bool[ArrayLike, " T"] | None = None,
    fusion: Robust | None = None,
    alignment: Alignment | None = None,
    bias_filter: ResidualBiasFilter | None = None,
    residual_bias: bool = True,
    reference_field_uT: Float[ArrayLike, ""] | None = None,
    reference_dip_rad: Float[ArrayLike, ""] | None = None,
    lag_s: float | None = None,
) -> RobustHeading:
    """Disturbance-aware heading of a recording (module docstring), sample by sample.

    Args:
        recording: the session; processed over ``mask`` (default: its walk, or every valid sample when
            it has no walk phase).
        fit: the magnetometer calibration (`pdrjax.magnetics.fit_ellipsoid`, e.g. of a separate
            calibration recording); None uses the raw readings.
        fusion: the detector's thresholds and the filter's noise levels (default: the recording's
            preset's, `pdrjax.pdr.preset_params`, when that is a `Robust` (the phone preset's), else
            `Robust()`: the paper preset fuses by Eq. 33).
        alignment: initial alignment, gyro bias, tilt correction and declination (default: the
            recording's preset's; the paper's is still-phase gyro bias, no tilt correction; for phones
            e.g. ``Alignment(gyro_bias=StillPhaseVectors(), tilt_gain=0.1)`` with a still phase before
            the walk, ``Alignment(gyro_bias=FactoryCalibrated(), tilt_gain=0.05)`` without one).
        bias_filter: the residual-bias UKF's settings (default: the recording's preset's; the phone
            preset quotes its noise levels at 50 Hz). With every default, `robust_heading` and
            `pdrjax.pdr.run` treat a recording alike.
        residual_bias: track the residual bias with the UKF, learning only from samples that pass the
            magnitude test; its innovation gate is the detector's NIS test.
        reference_field_uT, reference_dip_rad: the undisturbed field; default: the fit's field strength
            (else the median strength) and the median inclination of the corrected field over the samples
            whose strength passes the magnitude test (the undisturbed majority's; it looks at the whole
            walk, so give a reference, e.g. from a geomagnetic model, for a strictly causal run).
        lag_s: with ``fusion.rts``, smooth over only the ``lag_s`` seconds after each sample (a fixed-lag
            smoother, `heading_filter`'s); None: the whole walk.
    """
    if fusion is None or alignment is None or bias_filter is None:
        from pdrjax.pdr.pipeline import preset_params  # the pipeline imports this module

        preset = preset_params(recording)
        fusion = Robust.of(preset.fusion) if fusion is None else fusion
        alignment = preset.alignment if alignment is None else alignment
        bias_filter = preset.bias_filter if bias_filter is None else bias_filter
    tests = fusion.tests
    fs = float(np.asarray(recording.fs))
    valid = np.asarray(recording.valid, bool)
    if mask is None:
        walk = np.asarray(recording.walk, bool) & valid
        mask = walk if walk.any() else valid
    mask = np.asarray(mask, bool) & valid
    if not mask.any():
        raise ValueError("robust_heading: no sample to process (mask and recording.valid are all False)")
    start = int(np.argmax(mask))
    still = jnp.asarray(np.asarray(recording.still, bool) & valid)
    mask = jnp.asarray(mask)

    field = recording.mag if fit is None else jnp.where(fit.ok, fit.correct(recording.mag), recording.mag)
    attitude, heading0 = alignment.align(recording.acc, recording.gyr, field, fs, still, start)

    if reference_field_uT is None:
        strength = jnp.linalg.norm(field, axis=-1)
        reference_field_uT = fit.field if fit is not None else _masked_median(strength, mask)
    nis_rejected = None
    if residual_bias:
        bias_track = held_residual_bias(
            field,
            reference_field_uT=reference_field_uT,
            mask=mask,
            magnitude_tol_uT=tests.magnitude_tol_uT,
            bias_filter=bias_filter,
            fs=fs,
        )
        field, nis_rejected = bias_track.corrected_uT, bias_track.gated
    disturbance, track, mag_heading, gyro_heading = fuse_disturbance_aware(
        field,
        attitude,
        fs,
        mask=mask,
        initial_heading=heading0,
        reference_field_uT=reference_field_uT,
        reference_dip_rad=reference_dip_rad,
        nis_rejected=nis_rejected,
        declination_rad=alignment.declination_rad,
        tests=tests,
        params=fusion.filter,
        rts=fusion.rts,
        lag_s=lag_s,
    )
    # Replace the heading: a rotation about the vertical by the filter's correction of the gyro heading.
    correction = geometry.angle_diff(track.heading_rad, gyro_heading)
    zeros = jnp.zeros_like(correction)
    corrected = geometry.quat_multiply(geometry.quat_from_euler(zeros, zeros, correction), attitude)
    return RobustHeading(
        attitude=corrected,
        mag_heading_rad=mag_heading,
        gyro_heading_rad=gyro_heading,
        field_uT=field,
        disturbance=disturbance,
        track=track,
    )


class RobustContext(eqx.Module):
    """`Robust.context`: the detector's decisions and the filter's track over the walk."""

    disturbance: Disturbance
    track: HeadingTrack


class Robust(HeadingFusion):
    """Disturbance-aware heading fusion (beyond the paper): per sample, magnetic disturbances are
    detected (`pdrjax.pdr.detect_disturbance`, thresholds ``tests``), the online scheme's residual-bias
    filter is held while they last (`held_residual_bias`), and the heading is `heading_filter`'s
    (noise levels ``filter``), read at the steps; a step is "fused" where the field was trusted. With
    ``rts`` (static) the filter is `heading_filter`'s forward-backward smoother: offline, the heading
    at every step uses the field of the whole walk.

    In the relaxed pipeline the track is read at every sample the same way: the detector's decisions and
    the filter's gates stay hard (its heading is differentiable in the step and alignment parameters,
    not in the detector's thresholds, which no walked-distance or end-point loss identifies).
    """

    tests: DisturbanceTests = eqx.field(default_factory=DisturbanceTests)
    filter: HeadingFilterParams = eqx.field(default_factory=HeadingFilterParams)
    rts: bool = eqx.field(default=False, static=True)
    name: ClassVar[str] = "robust"

    @classmethod
    def of(cls, fusion: HeadingFusion) -> Robust:
        """``fusion`` itself when it is a `Robust`, else `Robust()`: the disturbance-aware heading of a
        preset that fuses by Eq. 33 (the paper's) takes the defaults."""
        return fusion if isinstance(fusion, cls) else cls()

    def track_bias(self, field_uT, reference_field_uT, walk, bias_filter, fs=None):
        track = held_residual_bias(
            field_uT,
            reference_field_uT=reference_field_uT,
            mask=walk,
            magnitude_tol_uT=self.tests.magnitude_tol_uT,
            bias_filter=bias_filter,
            fs=fs,
        )
        return track.corrected_uT, track.gated

    def context(self, inputs: FusionInputs) -> RobustContext:
        disturbance, track, _, _ = fuse_disturbance_aware(
            inputs.field_uT,
            inputs.attitude,
            inputs.fs,
            mask=inputs.walk,
            initial_heading=inputs.initial_heading,
            reference_field_uT=inputs.reference_field_uT,
            nis_rejected=inputs.nis_rejected,
            declination_rad=inputs.declination_rad,
            tests=self.tests,
            params=self.filter,
            rts=self.rts,
        )
        return RobustContext(disturbance=disturbance, track=track)

    def update(self, context, heading, gyro_heading, gyro_change, mag_heading, mag_change, index, *, relaxed):
        trusted = ~context.disturbance.disturbed[index]
        return context.track.heading_rad[index], trusted.astype(heading.dtype)


def no_detection() -> dict:
    """`robust_heading` options for the same filter updated by every sample: no detector, no innovation
    gate, no residual-bias filter (``robust_heading(recording, fit, **no_detection())``: what the
    detection buys)."""
    return {
        "fusion": Robust(
            tests=DisturbanceTests(
                magnitude_tol_uT=1e9, dip_tol_rad=1e9, heading_rate_tol_rad=1e9, hold_s=0.0
            ),
            filter=HeadingFilterParams(innovation_gate=1e12),
        ),
        "residual_bias": False,
    }
