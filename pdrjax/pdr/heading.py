"""Attitude and heading: initial tilt from gravity, tilt-compensated magnetic heading, gyro propagation.

Conventions of `pdrjax.geometry` (ENU, RFU body, ``R_nb = Rz(−ψ) Rx(pitch) Ry(roll)``). At rest the
accelerometer measures ``f_b = R_nbᵀ (0, 0, g)``, i.e. ``f/|f| = (−sin r cos p, sin p, cos r cos p)``,
which gives roll and pitch (paper §2, initial alignment). Levelling a body-frame field with the same
roll and pitch, ``m_h = Rx(p) Ry(r) m_b``, leaves only the heading rotation: ``m_h = Rz(ψ) B_n``, so the
magnetic heading is ``atan2(−m_h,x, m_h,y)`` and the true heading adds the declination (east positive).
This is the standard tilt compensation the paper's Eq. 28–30 write with loose symbol names.
"""

from __future__ import annotations

import abc
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from pdrjax import geometry
from pdrjax._platform import is_traced
from pdrjax.params import number, require
from pdrjax.pdr.filtering import window_sums

__all__ = [
    "GYRO_BIAS_SOURCES",
    "Alignment",
    "FactoryCalibrated",
    "GyroBiasSource",
    "StillPhaseMean",
    "StillPhaseVectors",
    "gyro_attitude",
    "initial_attitude",
    "magnetic_heading",
    "masked_mean",
    "tilt_from_gravity",
]


def masked_mean(x: Float[Array, "T C"], mask: Bool[Array, " T"]) -> Float[Array, " C"]:
    """Mean of the rows of ``x`` where ``mask`` is True (0 where none is)."""
    weights = mask.astype(x.dtype)[:, None]
    return jnp.sum(x * weights, axis=0) / jnp.maximum(jnp.sum(weights), 1.0)


def tilt_from_gravity(
    specific_force: Float[ArrayLike, "... 3"],
) -> tuple[Float[Array, "..."], Float[Array, "..."]]:
    """Roll and pitch (rad) of a sensor at rest from its specific force ``(..., 3)``."""
    f = jnp.asarray(specific_force)
    roll = jnp.arctan2(-f[..., 0], f[..., 2])
    pitch = jnp.arctan2(f[..., 1], jnp.hypot(f[..., 0], f[..., 2]))
    return roll, pitch


def magnetic_heading(
    field_body: Float[ArrayLike, "... 3"],
    roll: Float[ArrayLike, "..."],
    pitch: Float[ArrayLike, "..."],
    declination_rad: Float[ArrayLike, ""] = 0.0,
) -> Float[Array, "..."]:
    """Tilt-compensated heading (rad from true north, clockwise) of a body-frame field (paper Eq. 28–30)."""
    field_body, roll, pitch = map(jnp.asarray, (field_body, roll, pitch))
    level = geometry.quat_from_euler(roll, pitch, jnp.zeros_like(roll))
    m = geometry.quat_rotate(level, field_body)
    return geometry.wrap_angle(jnp.arctan2(-m[..., 0], m[..., 1]) + declination_rad)


def initial_attitude(
    acc: Float[Array, "T 3"],
    field_body: Float[Array, "T 3"],
    mask: Bool[Array, " T"],
    declination_rad: Float[ArrayLike, ""] = 0.0,
) -> tuple[Float[Array, "4"], Float[Array, ""]]:
    """Initial alignment (paper §2): roll and pitch from the mean specific force over ``mask`` (the sensor
    at rest), heading from the mean field there (Eq. 28–30). Returns ``(attitude q_nb, heading)``."""
    roll, pitch = tilt_from_gravity(masked_mean(acc, mask))
    heading = magnetic_heading(masked_mean(field_body, mask), roll, pitch, declination_rad)
    return geometry.quat_from_euler(roll, pitch, heading), heading


def gyro_attitude(
    initial: Float[Array, "4"],
    gyr: Float[Array, "T 3"],
    dt: Float[ArrayLike, ""],
    bias: Float[Array, "3"],
    start_index: Int[ArrayLike, ""] = 0,
    *,
    acc: Float[Array, "T 3"] | None = None,
    tilt_gain: Float[ArrayLike, ""] = 0.0,
    bias_gain: Float[ArrayLike, ""] = 0.0,
) -> Float[Array, "T 4"]:
    """Quaternion attitude propagated by the bias-corrected gyro (paper Eq. 31–32).

    The attitude is ``initial`` up to and including ``start_index`` (e.g. the end of the still phase)
    and is propagated from there: sample k holds the attitude at sample k, the rate of sample k acting
    over [k, k+1].

    Gravity-aided tilt correction (beyond the paper; off when ``acc`` is None or ``tilt_gain`` is 0):
    the rate gets ``k (f̂ × v̂)``, with ``f̂`` the measured specific-force direction and ``v̂`` the
    estimated up direction, both in the body frame (Mahony et al. 2008, proportional term only). It turns
    the estimate towards the measured vertical at ``k`` rad/s per radian of tilt error, so roll and pitch
    stop drifting; it is perpendicular to the vertical, so it does not turn the heading. Walking
    accelerations average out when ``1/k`` spans several steps (k ≈ 0.02–0.1 rad/s).

    With ``bias_gain`` ``k_I`` > 0 the correction also has Mahony's integral term: a gyro bias ``b̂``
    estimated online, ``db̂/dt = −k_I (f̂ × v̂)`` (from 0 at ``start_index``), subtracted besides ``bias``.
    A proportional term alone leaves a standing tilt error of ``|b_⊥| / k`` for a bias ``b_⊥`` across
    the vertical (0.36 °/s and k = 0.1: 3.6°), which the tilted field turns into a heading error; the
    integral removes it. It learns only the bias across the vertical at the attitudes the walk visits:
    the heading's own bias (about the vertical) stays unobserved while the phone is held in one tilt.

    Without the correction the attitude is a running product of per-sample rotations, computed as a
    parallel prefix product (`_prefix_attitude`) instead of a loop over the samples when that is known
    before tracing: ``acc`` None, or a concrete zero ``tilt_gain`` (the same product, rounded in another
    order). A traced gain always runs the loop (its derivative in the gain is the loop's); a zero gain
    that is to stay fixed can be made a constant with `Alignment.with_constant_zero_gain`.
    """
    start = jnp.asarray(start_index)
    bias = jnp.asarray(bias, gyr.dtype)
    if acc is None or (_concrete_zero(tilt_gain) and _concrete_zero(bias_gain)):
        return _prefix_attitude(initial, gyr, dt, bias, start)
    gains = (jnp.asarray(tilt_gain, gyr.dtype), jnp.asarray(bias_gain, gyr.dtype))
    return _looped_attitude(initial, gyr, dt, bias, start, acc, *gains)


def _concrete_zero(gain) -> bool:
    """A gain known to be zero before tracing (a traced zero may change between calls)."""
    return not is_traced(gain) and jnp.ndim(gain) == 0 and float(gain) == 0.0


def _prefix_attitude(initial: Array, gyr: Array, dt, bias: Array, start: Array) -> Array:
    """`gyro_attitude` without tilt correction: ``q_k = q₀ ⊗ Δ_s ⊗ … ⊗ Δ_{k−1}`` by `associative_scan`.

    O(T) work in O(log T) vectorised passes, where the loop costs a fixed overhead per sample; the
    products are renormalised once at the end (each factor is a unit quaternion, so the norm drifts by
    round-off only, O(log T) roundings deep instead of O(T))."""
    initial = initial.astype(gyr.dtype)
    if gyr.shape[0] < 2:
        return jnp.broadcast_to(initial, (gyr.shape[0], 4))
    index = jnp.arange(gyr.shape[0])
    rotation = geometry.quat_from_rotvec((gyr - bias[None, :]) * jnp.asarray(dt, gyr.dtype))
    identity = jnp.asarray([1.0, 0.0, 0.0, 0.0], gyr.dtype)
    rotation = jnp.where((index >= start)[:, None], rotation, identity)
    running = jax.lax.associative_scan(geometry.quat_multiply, rotation[:-1])
    propagated = geometry.quat_normalize(geometry.quat_multiply(initial, running))
    return jnp.concatenate([initial[None, :], propagated])


def _looped_attitude(initial, gyr, dt, bias, start, acc, gain, bias_gain=0.0) -> Array:
    """`gyro_attitude` as the loop of its definition, tilt correction (and its integral) included."""
    up = jnp.array([0.0, 0.0, 1.0], gyr.dtype)
    dt = jnp.asarray(dt, gyr.dtype)

    def step(carry, inputs):
        q, learned = carry
        omega, f, k = inputs
        before = k <= start
        q = jnp.where(before, initial, q)
        f_norm = jnp.linalg.norm(f)
        f_unit = f / jnp.where(f_norm > 0, f_norm, 1.0)
        up_body = geometry.quat_rotate(geometry.quat_conjugate(q), up)
        error = jnp.cross(f_unit, up_body)
        learned = jnp.where(before, 0.0, learned - bias_gain * dt * error)
        rate = omega - bias - learned + gain * error
        return (geometry.quat_propagate(q, rate, dt), learned), q

    steps = jnp.arange(gyr.shape[0], dtype=start.dtype)
    _, attitude = jax.lax.scan(step, (initial, jnp.zeros(3, gyr.dtype)), (gyr, acc, steps))
    return attitude


class GyroBiasSource(eqx.Module):
    """Where the gyro bias subtracted before integration comes from."""

    name: ClassVar[str]
    uses_field: ClassVar[bool] = True
    """Whether the estimate may depend on ``field_body``: `Alignment.align_each` then aligns each field
    on its own. True unless a source declares otherwise (a new source that reads the field and forgets
    to say so would otherwise get the first field's bias for every field)."""

    @abc.abstractmethod
    def estimate(
        self,
        gyr: Float[Array, "T 3"],
        still: Bool[Array, " T"],
        *,
        acc: Float[Array, "T 3"],
        field_body: Float[Array, "T 3"],
        fs: Float[ArrayLike, ""],
    ) -> Float[Array, "3"]:
        """The bias, rad/s, from the rates and the still samples before the walk (possibly none); the
        specific force and the (calibrated) field of the same samples, and the rate, for the sources
        that use them."""


class StillPhaseMean(GyroBiasSource):
    """The mean rate of the still phase (the paper's choice, right for a sensor at rest on a table);
    zero when there is no still phase of at least two samples."""

    name: ClassVar[str] = "still"
    uses_field: ClassVar[bool] = False

    def estimate(self, gyr, still, **_):
        return jnp.where(jnp.sum(still) >= 2, masked_mean(gyr, still), 0.0)


class FactoryCalibrated(GyroBiasSource):
    """None: the gyroscope is trusted as delivered, as a phone's driver means it to be (Android's
    TYPE_GYROSCOPE removes a bias estimate). Better than `StillPhaseMean` for a phone, whose "still" phase
    is a hand that slowly turns (on the IPIN logs 5–10 mrad/s, which subtracted as a bias adds 0.3–0.6°/s
    of drift); the drivers still leave up to ~0.5°/s per axis there, which `StillPhaseVectors` separates
    from the turn. The choice without any still phase (e.g. the Tyrex walks)."""

    name: ClassVar[str] = "none"
    uses_field: ClassVar[bool] = False

    def estimate(self, gyr, still, **_):
        return jnp.zeros(gyr.shape[-1:], gyr.dtype)


class StillPhaseVectors(GyroBiasSource):
    """The bias that makes the gyro's rotation over the still phase match the rotation of the two
    vectors measured there: gravity (the specific force) and the calibrated magnetic field.

    A hand-held phone's "still" phase is a hand that slowly turns, so its mean rate is that turn plus
    the bias (`StillPhaseMean` takes both for bias). At one place both vectors are fixed in the world
    frame, so their change in the body frame is the true rotation, whatever the field's strength or
    direction there (a disturbed field serves as long as it does not change). A world-fixed unit vector
    seen in the body frame obeys ``dv/dt = −(ω − b) × v``; over a window of ``window_s`` from sample s,

        ``y = v̄(s + W) − v̄(s) + Σ_k ω_k × v_k Δt  =  b × Σ_k v_k Δt``

    (``v̄`` averaged over ``endpoint_s`` around each end, against the noise of one sample), linear in
    ``b``. The bias is the least-squares solution over every window that lies inside the still phase,
    for both vectors: gravity makes the rotation about the field observable, the field the rotation
    about the vertical, i.e. the heading's. Windows of a few seconds: long enough that the bias turns
    the vectors measurably (0.2°/s over 5 s is 1°), short enough that the gyro's own noise stays small,
    and much longer than the magnetometer's filter lag, which a slow turn makes harmless. Zero when no
    window fits in the still phase.

    The field must be calibrated (hard iron removed: ``ω × v`` of an offset field is not its change);
    the pipeline passes the scheme's field, the calibrated one for ``initial`` and ``online``.
    """

    window_s: Float[Array, ""] = number(5.0)
    endpoint_s: Float[Array, ""] = number(0.5)
    name: ClassVar[str] = "still_vectors"

    def __check_init__(self):
        require(self, "endpoint_s", lambda v: v >= 0, "≥ 0 s")
        require(self, "window_s", lambda v: v > 0, "positive (s)")

    def estimate(self, gyr, still, *, acc, field_body, fs):
        dtype = gyr.dtype
        index = jnp.arange(gyr.shape[0])
        fs = jnp.asarray(fs, dtype)
        width = jnp.maximum(jnp.round(self.window_s * fs), 1).astype(index.dtype)
        half = jnp.maximum(jnp.round(0.5 * self.endpoint_s * fs), 0).astype(index.dtype)
        first, last = index - half, index + width + half + 1  # the samples a window reads
        inside = (first >= 0) & (last <= gyr.shape[0])
        inside = inside & (window_sums(still.astype(index.dtype))(first, last) == last - first)
        weight = inside.astype(dtype)[:, None]
        ends = (2 * half + 1).astype(dtype)
        normal, rhs = jnp.zeros((3, 3), dtype), jnp.zeros(3, dtype)
        for vector in (acc, field_body):
            norm = jnp.linalg.norm(vector, axis=-1, keepdims=True)
            unit = vector / jnp.where(norm > 0, norm, 1.0)
            unit_sums = window_sums(unit)
            change = (
                unit_sums(index + width - half, index + width + half + 1)
                - unit_sums(index - half, index + half + 1)
            ) / ends
            y = change + window_sums(jnp.cross(gyr, unit))(index, index + width) / fs
            m = unit_sums(index, index + width) / fs * weight
            # Normal equations of y = −[m]× b: Σ (|m|² I − m mᵀ) b = Σ m × y.
            normal = normal + jnp.sum(m * m) * jnp.eye(3, dtype=dtype) - m.T @ m
            rhs = rhs + jnp.sum(jnp.cross(m, y), axis=0)
        # A vanishing ridge: zero bias when no window fits (and along a direction nothing observes).
        ridge = 1e-9 * (jnp.trace(normal) + 1.0) * jnp.eye(3, dtype=dtype)
        return jnp.linalg.solve(normal + ridge, rhs)


GYRO_BIAS_SOURCES: dict[str, type[GyroBiasSource]] = {
    c.name: c for c in (StillPhaseMean, FactoryCalibrated, StillPhaseVectors)
}
"""The sources by name (configuration: ``pdr.alignment.gyro_bias``)."""


class Alignment(eqx.Module):
    """Initial alignment and attitude propagation: the one function (`align`) both the pipeline and the
    robust heading use, with one set of defaults (the paper's).

    Attributes:
        gyro_bias: a `GyroBiasSource` (default `StillPhaseMean`, the paper's).
        tilt_gain: gravity-aided roll/pitch correction of `gyro_attitude`, rad/s per unit of tilt
            error; 0, the paper's, is pure gyro propagation.
        bias_gain: the integral term of that correction (`gyro_attitude`'s ``bias_gain``, 1/s²): the
            gyro bias across the vertical learned online during the walk, on top of ``gyro_bias``'s
            estimate before it; 0, the paper's, learns none.
        declination_rad: magnetic declination added to every magnetic heading (east positive), rad.
        fallback_s: without a still phase of at least two samples before the start, the initial tilt
            and heading are the means over the first ``fallback_s`` seconds from the start (static).
    """

    gyro_bias: GyroBiasSource = eqx.field(default_factory=StillPhaseMean)
    tilt_gain: Float[Array, ""] = number(0.0)
    bias_gain: Float[Array, ""] = number(0.0)
    declination_rad: Float[Array, ""] = number(0.0)
    fallback_s: float = eqx.field(default=0.5, static=True)

    def __check_init__(self):
        if not isinstance(self.gyro_bias, GyroBiasSource):
            raise TypeError(
                f"Alignment: gyro_bias must be a GyroBiasSource (one of {sorted(GYRO_BIAS_SOURCES)}: "
                f"{', '.join(c.__name__ for c in GYRO_BIAS_SOURCES.values())}), got {self.gyro_bias!r}"
            )
        require(self, "tilt_gain", lambda v: v >= 0, "≥ 0 (rad/s)")
        require(self, "bias_gain", lambda v: v >= 0, "≥ 0 (1/s²)")
        if not self.fallback_s > 0:
            raise ValueError(f"Alignment: fallback_s must be positive, got {self.fallback_s}")

    def with_constant_zero_gain(self) -> Alignment:
        """This alignment with a concrete zero ``tilt_gain`` and ``bias_gain`` held as the Python
        constants 0.0 (else unchanged). A jitted pipeline then knows before tracing that there is no tilt
        correction, and `gyro_attitude` takes its prefix product; a zero that is an array leaf is traced
        and runs the loop. For values that stay fixed across calls (a constant is part of the compiled
        program)."""
        if not (_concrete_zero(self.tilt_gain) and _concrete_zero(self.bias_gain)):
            return self
        return eqx.tree_at(lambda alignment: (alignment.tilt_gain, alignment.bias_gain), self, (0.0, 0.0))

    @eqx.filter_jit
    def bias(
        self,
        acc: Float[Array, "T 3"],
        gyr: Float[Array, "T 3"],
        field_body: Float[Array, "T 3"],
        fs: Float[ArrayLike, ""],
        still: Bool[Array, " T"],
        start: Int[ArrayLike, ""],
    ) -> Float[Array, "3"]:
        """The gyro bias `align` subtracts, rad/s: ``gyro_bias``'s estimate from the still samples
        before ``start`` (the same arguments as `align`)."""
        still = still & (jnp.arange(still.shape[0]) < start)
        return self.gyro_bias.estimate(gyr, still, acc=acc, field_body=field_body, fs=fs)

    # One compiled program per recording shape, shared by every scheme and every call (an eager
    # ``lax.scan`` would compile its closure again on each call).
    @eqx.filter_jit
    def align(
        self,
        acc: Float[Array, "T 3"],
        gyr: Float[Array, "T 3"],
        field_body: Float[Array, "T 3"],
        fs: Float[ArrayLike, ""],
        still: Bool[Array, " T"],
        start: Int[ArrayLike, ""],
    ) -> tuple[Float[Array, "T 4"], Float[Array, ""]]:
        """The attitude ``(T, 4)`` propagated from ``start`` and the initial heading (rad).

        Roll, pitch and heading at ``start`` from the still samples before it (`initial_attitude`), or,
        with fewer than two, from the first ``fallback_s`` seconds from it; the gyro bias from
        ``gyro_bias``; then `gyro_attitude` with ``tilt_gain``.
        """
        still, aligning = self._aligning(still, fs, start)
        initial, heading0 = initial_attitude(acc, field_body, aligning, self.declination_rad)
        attitude = gyro_attitude(
            initial,
            gyr,
            1.0 / fs,
            self.bias(acc, gyr, field_body, fs, still, start),
            start_index=start,
            acc=acc,
            tilt_gain=self.tilt_gain,
            bias_gain=self.bias_gain,
        )
        return attitude, heading0

    def _aligning(self, still: Array, fs, start) -> tuple[Array, Array]:
        """The still samples before ``start``, and the samples the initial attitude is taken from: those,
        or the first ``fallback_s`` seconds from ``start`` when there are fewer than two."""
        index = jnp.arange(still.shape[0])
        still = still & (index < start)
        samples = jnp.maximum(2, jnp.round(self.fallback_s * jnp.asarray(fs))).astype(index.dtype)
        window = (index >= start) & (index < start + samples)
        return still, jnp.where(jnp.sum(still) >= 2, still, window)

    @eqx.filter_jit
    def align_each(
        self,
        acc: Float[Array, "T 3"],
        gyr: Float[Array, "T 3"],
        fields_body: tuple[Float[Array, "T 3"], ...],
        fs: Float[ArrayLike, ""],
        still: Bool[Array, " T"],
        start: Int[ArrayLike, ""],
    ) -> tuple[tuple[Float[Array, "T 4"], Float[Array, ""]], ...]:
        """`align` for several fields of one recording (the schemes' calibrations): one ``(attitude,
        heading0)`` per field.

        When the gyro bias does not use the field (``gyro_bias.uses_field`` False), the fields differ
        only in the initial heading, and the attitude is propagated once and turned about the vertical
        for each of the others: exact, since such a turn of the initial attitude commutes with the
        propagation (the rates act in the body frame, and the tilt correction only sees the body-frame
        vertical, which a turn about the world vertical leaves alone). Equal to `align` per field to
        round-off (`tests/pdr/test_pdr.py`).
        """
        if not fields_body:
            return ()
        if self.gyro_bias.uses_field:
            return tuple(self.align(acc, gyr, f, fs, still, start) for f in fields_body)
        attitude, heading0 = self.align(acc, gyr, fields_body[0], fs, still, start)
        _, aligning = self._aligning(still, fs, start)
        aligned = [(attitude, heading0)]
        for field_body in fields_body[1:]:
            _, heading = initial_attitude(acc, field_body, aligning, self.declination_rad)
            turn = geometry.quat_from_euler(0.0, 0.0, heading - heading0).astype(attitude.dtype)
            aligned.append((geometry.quat_multiply(turn, attitude), heading))
        return tuple(aligned)
