"""The walking direction of a hand-held phone that changes pose: the device heading plus a misalignment
that the acceleration pattern of the steps measures.

The pipeline's heading is that of the device's forward axis. A phone turned in the hand (portrait to
landscape, turned round, ...) turns that axis while the walker goes straight on, and a PDR that steps
along the device heading turns with it. `WalkingDirection` finds such pose changes from the steps:

1. **Forward axis of each step.** Over a window of ``±half_window_s`` around each step, the horizontal
   specific force in the attitude's navigation frame swings along the walking direction (the body
   speeds up and slows down once per step, Zijlstra & Hof 1997) more than across it (sway at half the
   step rate): the principal axis of its 2×2 covariance is the walking axis, its anisotropy
   ``(λ₁ − λ₂) / (λ₁ + λ₂)`` the confidence. Forward and backward along that axis differ by the phase
   of the vertical acceleration: the forward acceleration correlates positively with the vertical
   acceleration ``lag_s`` later (it leads the vertical bounce by about a quarter step; on all eight IPIN
   2023 development logs and in `pdrjax.sim`'s gait), so the sign of
   ``Σ a_forward(t) · (a_up(t + lag) − a_up(t − lag))`` picks the direction.
2. **Misalignment.** ``m_k = wrap(θ_k − ψ_k)``, the forward direction against the device heading of
   the same attitude: the attitude's own heading error cancels, so ``m`` depends on how the phone is
   held, not on the gyro's drift or the field. Averaged (weighted by the anisotropy, circularly) over
   ``window_steps`` steps centred on each step, and referred to its average over the first
   ``2 · window_steps`` steps of the walk: the walk is taken to start with the phone's forward axis
   along the walking direction (texting pose), as the rest of the pipeline assumes.
3. **Pose changes.** The correction ``δ`` starts at 0 and changes only where the averaged misalignment
   departs from it by more than ``threshold_rad`` on ``persist_steps`` steps in a row (from the first
   of those steps on). A turn of the walker turns the device and the step axis together and leaves
   ``m`` alone, so turns do not trigger it (steps whose window turns the device by more than
   ``max_turn_rad``, a turn on the spot or the pose change itself, are left out of the averages with
   the step either side of them, which such a turn disturbs too, and so are steps more than
   ``max_step_gap_s`` from either neighbour: a pause, shuffling on the spot); a walk
   in one pose keeps ``δ = 0`` and the pipeline's result is the same as without it. Each pose found
   this way then gets the mean misalignment of all its steps, against that of the first pose (the walk
   is processed offline, so a pose's correction uses the whole of it).

**Continuous mode** (``mode="continuous"``, the phone preset's): ``δ`` is step 2's averaged
misalignment (against the start) at every step, held through the steps whose window was left out. A
hand does not hold a phone at one angle for minutes: on the IPIN 2023 development log
``Trial03_repetition03`` the device heading of every method, the phone's own AHRS included, departs
from the landmark bearings by up to −27° while this correction rises from 3° to 10–33° over the same
segments (`pdrjax.evaluate.diagnose`'s landmark segments); no pose change in the sense above, a slow
turn of the phone in the hand. Following it changes the eight logs' mean closed loop of the online scheme from
4.65 % to 3.36 % and that of the phone's AHRS walked on the same steps (which gets the same correction)
from 7.61 % to 6.84 %, Trial03_repetition03's from 14.46 % to 4.73 % (``python experiments/run.py
experiment=ipin_eval data.path=DIR``, against ``pdr.walking_direction.mode=pose_changes``). It is not
exact on a walk in one pose: the step-axis estimate's own noise (a few degrees over ``window_steps``
steps) enters the heading.

**Trailing mode** (``mode="trailing"``): the continuous correction in real time. The average runs over
the current and the ``window_steps − 1`` previous steps, the start's average over the first
``2 · window_steps`` steps seen so far, and the exclusions look only at the previous step (a step right
before a turn or a pause still counts): a step's correction is final once its own axis is, i.e.
``half_window_s + lag_s`` (0.72 s) after it. It follows a turn in the hand about ``window_steps / 2``
steps later than the centred average: on the eight IPIN development logs the online scheme closes at
3.54 % instead of 3.36 % (``... experiment=ipin_eval data.path=DIR pdr.walking_direction.mode=trailing``),
on ``experiment=pose_changes`` (90° turns) at 1.98 % instead of 0.98 %.

The walking heading is the fused device heading plus ``δ``. Limits: in the ``pose_changes`` mode a
pose change smaller than the threshold is not seen, and one made while the walker also turns sharply is
found a few steps late; poses in which the phone's forward axis is near vertical (a phone at the ear, in
a trouser pocket) have no device heading to correct. On the eight IPIN development logs (texting
throughout) the ``pose_changes`` mode finds no pose change (``pose_correction_deg`` 0 in the per-log
table of ``python experiments/run.py experiment=ipin_eval data.path=DIR
pdr.walking_direction.mode=pose_changes``), so their scores are unchanged; ``experiment=pose_changes``
measures both modes on simulated walks whose sensor is turned by 90° and back.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from pdrjax import geometry
from pdrjax._platform import stack_last
from pdrjax.geometry import angle_diff, wrap_angle
from pdrjax.params import number, require
from pdrjax.pdr.filtering import window_sums

__all__ = ["StepAxes", "WalkingDirection", "step_axes", "straight_steps", "walking_steps"]

MODES = ("pose_changes", "continuous", "trailing")
"""`WalkingDirection.mode`s."""


class StepAxes(eqx.Module):
    """Per-step forward direction of the walk in an attitude's navigation frame (`step_axes`).

    Attributes:
        forward_rad: ``(S,)`` heading of the walking direction, rad (clockwise from the frame's north).
        anisotropy: ``(S,)`` ``(λ₁ − λ₂) / (λ₁ + λ₂)`` of the horizontal acceleration, in [0, 1]
            (0: no preferred axis); 0 on padding steps.
        misalignment_rad: ``(S,)`` ``wrap(forward − device heading)``, rad.
        turn_rad: ``(S,)`` how far the device heading turns across the window, rad (a walker turning
            on the spot takes steps that do not show the walking direction).
    """

    forward_rad: Float[Array, " S"]
    anisotropy: Float[Array, " S"]
    misalignment_rad: Float[Array, " S"]
    turn_rad: Float[Array, " S"]


def step_axes(
    acc: Float[ArrayLike, "T 3"],
    attitude: Float[ArrayLike, "T 4"],
    step_index: Int[ArrayLike, " S"],
    step_mask: Bool[ArrayLike, " S"],
    fs: Float[ArrayLike, ""],
    valid: Bool[ArrayLike, " T"],
    *,
    half_window_s: Float[ArrayLike, ""] = 0.6,
    lag_s: Float[ArrayLike, ""] = 0.12,
) -> StepAxes:
    """The forward direction of each step from the accelerometer (step 1 of the module docstring).

    Args:
        acc: ``(T, 3)`` specific force, body frame, m/s².
        attitude: ``(T, 4)`` the attitude ``q_nb`` that levels it (any heading error cancels in the
            misalignment).
        step_index, step_mask: the steps' sample indices and which are real (`Steps`).
        fs: sample rate, Hz.
        valid: ``(T,)`` samples that may enter the windows (e.g. the walk).
        half_window_s: half the window around each step, s (default 0.6: about one stride in all).
        lag_s: the lag of the forward/vertical phase test, s (about a quarter of a step period).
    """
    acc, attitude = jnp.asarray(acc), jnp.asarray(attitude)
    dtype = acc.dtype
    fs = jnp.asarray(fs, dtype)
    weight = jnp.asarray(valid).astype(dtype)
    nav = geometry.quat_rotate(attitude, acc) * weight[:, None]
    # The horizontal acceleration in the device's levelled frame (forward, right): the device and the
    # walker turn together, so a turn inside the window does not smear the axis.
    device = geometry.heading_from_quat(attitude)
    sin_psi, cos_psi = jnp.sin(device), jnp.cos(device)
    forward_acc = nav[:, 0] * sin_psi + nav[:, 1] * cos_psi
    right_acc = nav[:, 0] * cos_psi - nav[:, 1] * sin_psi
    up = nav[:, 2]
    size = acc.shape[0]
    samples = jnp.arange(size)
    lag = jnp.maximum(jnp.round(lag_s * fs).astype(samples.dtype), 1)
    ahead = jnp.clip(samples + lag, 0, size - 1)
    behind = jnp.clip(samples - lag, 0, size - 1)
    # The change of the vertical acceleration over ±lag (gravity cancels); 0 unless all three are valid.
    both = weight * weight[ahead] * weight[behind]
    rise = (up[ahead] - up[behind]) * both
    columns = stack_last(
        weight,
        right_acc,
        forward_acc,
        right_acc * right_acc,
        forward_acc * forward_acc,
        right_acc * forward_acc,
        right_acc * rise,
        forward_acc * rise,
        rise,
    )
    index = jnp.asarray(step_index)
    half = jnp.maximum(jnp.round(half_window_s * fs).astype(index.dtype), 1)
    n, sr, sf, srr, sff, srf, srise, sfrise, s_rise = jnp.unstack(
        window_sums(columns)(index - half, index + half), axis=-1
    )
    count = jnp.maximum(n, 1.0)
    mean_r, mean_f = sr / count, sf / count
    crr, cff, crf = srr / count - mean_r**2, sff / count - mean_f**2, srf / count - mean_r * mean_f
    spread = cff - crr
    total = crr + cff
    # The principal axis, as an angle clockwise from the device's forward axis, mod π.
    axis = 0.5 * jnp.arctan2(2.0 * crf, spread)
    strength = jnp.hypot(spread, 2.0 * crf)
    anisotropy = jnp.where(total > 0, strength / jnp.where(total > 0, total, 1.0), 0.0)
    # Forward along the axis where the along-axis acceleration leads the vertical one.
    lead = jnp.sin(axis) * (srise - mean_r * s_rise) + jnp.cos(axis) * (sfrise - mean_f * s_rise)
    misalignment = wrap_angle(jnp.where(lead < 0, axis + math.pi, axis))
    mask = jnp.asarray(step_mask) & (n > 2)
    heading = device[index]
    return StepAxes(
        forward_rad=wrap_angle(heading + misalignment),
        anisotropy=jnp.where(mask, anisotropy, 0.0),
        misalignment_rad=misalignment,
        turn_rad=angle_diff(
            device[jnp.clip(index + half, 0, size - 1)], device[jnp.clip(index - half, 0, size - 1)]
        ),
    )


def _neighbours(x: Array, fill) -> tuple[Array, Array]:
    """Each step's previous and next value of ``x`` ``(S,)``, ``fill`` beyond the ends."""
    pad = jnp.full(1, fill, x.dtype)
    return jnp.concatenate([pad, x[:-1]]), jnp.concatenate([x[1:], pad])


def walking_steps(
    step_index: Int[ArrayLike, " S"],
    step_mask: Bool[ArrayLike, " S"],
    max_gap: Float[ArrayLike, ""],
    *,
    look_ahead: bool = True,
) -> Bool[Array, " S"]:
    """The real steps inside a run of walking: within ``max_gap`` samples of the previous and of the
    next real step (the first and last step of the walk need only the one neighbour they have; a lone
    step is none). ``step_mask`` marks a prefix of real steps, as `pdrjax.pdr.Steps`' does. Without
    ``look_ahead`` (causal) only the previous step counts: the first step of a run is left out."""
    index, step_mask = jnp.asarray(step_index), jnp.asarray(step_mask)
    max_gap = jnp.asarray(max_gap, float)
    previous, following = _neighbours(index, 0)
    has_previous, has_next = _neighbours(step_mask, False)
    close_previous = ~has_previous | ((index - previous).astype(max_gap.dtype) <= max_gap)
    if not look_ahead:
        return step_mask & has_previous & close_previous
    close_next = ~has_next | ((following - index).astype(max_gap.dtype) <= max_gap)
    return step_mask & (has_previous | has_next) & close_previous & close_next


def straight_steps(
    turn_rad: Float[ArrayLike, " S"],
    step_mask: Bool[ArrayLike, " S"],
    max_turn_rad: Float[ArrayLike, ""],
    *,
    look_ahead: bool = True,
) -> Bool[Array, " S"]:
    """Steps away from turns: neither their own window nor a neighbouring real step's turns the device
    by more than ``max_turn_rad`` (a turn on the spot disturbs the steps either side of it too: they
    read up to 180° off). Padding steps are never turns. Without ``look_ahead`` (causal) the next step
    is not looked at."""
    straight = (jnp.abs(jnp.asarray(turn_rad)) <= max_turn_rad) | ~jnp.asarray(step_mask)
    before, after = _neighbours(straight, True)
    if not look_ahead:
        return straight & before
    return straight & before & after


class WalkingDirection(eqx.Module):
    """Walking-direction correction of the heading for a hand-held phone (module docstring).

    Attributes:
        enabled: apply it (static; the paper's waist-mounted preset does not, the phone preset does).
        mode: ``"pose_changes"`` (static, default): ``δ`` changes only at pose changes (step 3 of the
            module docstring), a walk in one pose is left exactly as it was; ``"continuous"``: ``δ`` is
            the averaged misalignment at every step (a hand that slowly turns the phone);
            ``"trailing"``: the same from the current and earlier steps only (real time).
        window_steps: steps in the (centred, or trailing) average of the misalignment (static).
        persist_steps: consecutive steps the average must depart for a pose change (static).
        threshold_rad: the departure that counts, rad (default 60°: a phone turned from portrait to
            landscape turns by 90°).
        max_turn_rad: steps whose window turns the device by more are left out, with their
            neighbours (default 30°; on one IPIN development log at 100 Hz the steps just after a
            turn on the spot read 110–140° off and put a 72° correction on the walk).
        max_step_gap_s: steps further than this from the previous or the next step are left out
            (default 1 s, about twice a walking step's period: isolated steps do not show the walking
            direction; on one IPIN development log a pause of 20 s with four of them read 90–170° off).
        half_window_s, lag_s: `step_axes`' windows.
    """

    enabled: bool = eqx.field(static=True, default=False)
    mode: str = eqx.field(static=True, default="pose_changes")
    window_steps: int = eqx.field(static=True, default=8)
    persist_steps: int = eqx.field(static=True, default=4)
    threshold_rad: Float[Array, ""] = number(math.pi / 3)
    max_turn_rad: Float[Array, ""] = number(math.pi / 6)
    max_step_gap_s: Float[Array, ""] = number(1.0)
    half_window_s: Float[Array, ""] = number(0.6)
    lag_s: Float[Array, ""] = number(0.12)

    def __check_init__(self):
        if not isinstance(self.enabled, bool):
            raise TypeError(f"WalkingDirection: enabled must be a bool, got {self.enabled!r}")
        if self.mode not in MODES:
            raise ValueError(f"WalkingDirection: mode must be one of {MODES}, got {self.mode!r}")
        for name in ("window_steps", "persist_steps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"WalkingDirection: {name} must be an integer ≥ 1, got {value!r}")
        require(self, "threshold_rad", lambda v: (v > 0) & (v < math.pi), "in (0, π) rad")
        for name in ("max_turn_rad", "max_step_gap_s", "half_window_s", "lag_s"):
            require(self, name, lambda v: v > 0, "positive")

    def correction(
        self,
        acc: Float[ArrayLike, "T 3"],
        attitude: Float[ArrayLike, "T 4"],
        step_index: Int[ArrayLike, " S"],
        step_mask: Bool[ArrayLike, " S"],
        fs: Float[ArrayLike, ""],
        valid: Bool[ArrayLike, " T"],
    ) -> Float[Array, " S"]:
        """``δ`` per step, rad: add it to the device heading for the walking direction (zeros when not
        ``enabled``). Made from stop-gradient step axes and constant between steps: it never carries a
        gradient."""
        step_mask = jnp.asarray(step_mask)
        dtype = jnp.asarray(acc).dtype
        if not self.enabled:
            return jnp.zeros(step_mask.shape, dtype)
        axes = step_axes(
            acc,
            attitude,
            step_index,
            step_mask,
            fs,
            valid,
            half_window_s=self.half_window_s,
            lag_s=self.lag_s,
        )
        axes = jax.tree.map(jax.lax.stop_gradient, axes)
        causal = self.mode == "trailing"
        max_gap = jnp.asarray(fs, dtype) * self.max_step_gap_s
        walking = walking_steps(step_index, step_mask, max_gap, look_ahead=not causal)
        straight = straight_steps(axes.turn_rad, step_mask, self.max_turn_rad, look_ahead=not causal)
        weight = jnp.where(walking & straight, axes.anisotropy, 0.0)
        phasor = stack_last(weight * jnp.cos(axes.misalignment_rad), weight * jnp.sin(axes.misalignment_rad))
        size = step_mask.shape[0]
        position = jnp.arange(size)
        begin = position - (self.window_steps - 1 if causal else self.window_steps // 2)
        summed = window_sums(phasor)(begin, begin + self.window_steps)
        averaged = jnp.arctan2(summed[:, 1], summed[:, 0])
        first = (jnp.cumsum(step_mask.astype(jnp.int32)) <= 2 * self.window_steps) & step_mask
        reference = jnp.where(first[:, None], phasor, 0.0)
        # The start's average: over the first 2·window steps, or causally over those seen so far.
        start = jnp.cumsum(reference, axis=0) if causal else jnp.sum(reference, axis=0)[None, :]
        relative = angle_diff(averaged, jnp.arctan2(start[:, 1], start[:, 0]))
        usable = step_mask & (jnp.hypot(summed[:, 0], summed[:, 1]) > 0)
        if self.mode in ("continuous", "trailing"):
            # Steps whose whole window was left out (a turn, a pause) keep the last usable average (0
            # before the first).
            last = jax.lax.cummax(jnp.where(usable, position, -1))
            held = jnp.where(last >= 0, relative[jnp.clip(last, 0)], 0.0)
            return jnp.where(step_mask, held, 0.0)
        # Look ahead over the next persist_steps averages (padding never confirms a change).
        ahead = position[:, None] + jnp.arange(self.persist_steps)[None, :]
        inside = ahead < size
        ahead = jnp.clip(ahead, 0, size - 1)
        upcoming, upcoming_ok = relative[ahead], usable[ahead] & inside

        def decide(delta, inputs):
            values, ok = inputs
            departs = jnp.all(ok & (jnp.abs(angle_diff(values, delta)) > self.threshold_rad))
            delta = jnp.where(departs, values[-1], delta)
            return delta, delta

        _, coarse = jax.lax.scan(decide, jnp.zeros((), dtype), (upcoming, upcoming_ok))
        # Each pose's correction from all of its steps (the walk is offline): the segment's mean
        # misalignment against the first segment's, instead of the one average that confirmed it.
        changed = jnp.concatenate([jnp.zeros(1, bool), coarse[1:] != coarse[:-1]])
        segment = jnp.cumsum(changed.astype(jnp.int32))
        totals = jax.ops.segment_sum(phasor, segment, num_segments=size)
        mean = jnp.arctan2(totals[:, 1], totals[:, 0])
        own = totals[segment]
        refined = jnp.where(jnp.hypot(own[:, 0], own[:, 1]) > 0, angle_diff(mean[segment], mean[0]), coarse)
        return jnp.where(step_mask, jnp.where(segment == 0, 0.0, refined), 0.0)
