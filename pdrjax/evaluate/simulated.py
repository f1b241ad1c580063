"""Scores of a PDR result against the simulator's truth: trajectory, heading, steps and step length.

The paper scores a walk by its closed-loop error (`pdrjax.pdr.closed_loop_error_percent`): the distance
from the end point back to the start in % of the distance walked. That metric is blind to a constant
heading offset and to a global step-scale error (a rotated or scaled closed loop is still closed), so
`score_walk` reports the errors against the truth beside it: the final-position error, the absolute
trajectory error (ATE: RMS of the time-aligned position errors; against landmarks, with `positions_at`),
the heading RMSE, step precision, recall and F1 (`pdrjax.evaluate.steps`), and the step-length errors of
the matched steps.

The trajectory and heading metrics are JAX functions (usable as fitting losses, e.g. with `run_smooth`).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float

from pdrjax.evaluate.steps import StepScores, match_events
from pdrjax.geometry import angle_diff

__all__ = ["Metrics", "absolute_trajectory_error", "heading_rmse", "positions_at", "score_walk"]


def absolute_trajectory_error(
    estimate_m: Float[ArrayLike, "N 2"],
    truth_m: Float[ArrayLike, "N 2"],
    mask: Bool[ArrayLike, " N"] | None = None,
) -> Float[Array, ""]:
    """RMS distance between time-aligned estimated and true positions (ATE), m.

    The rows must be the same instants (e.g. the positions after each step and the truth at the step
    samples); no rigid alignment is applied, since PDR starts from a known point and heading.
    """
    estimate_m, truth_m = jnp.asarray(estimate_m), jnp.asarray(truth_m)
    if estimate_m.shape != truth_m.shape or estimate_m.shape[-1:] != (2,):
        raise ValueError(
            f"absolute_trajectory_error: estimate and truth must both be (N, 2), got {estimate_m.shape} "
            f"and {truth_m.shape}"
        )
    squared = jnp.sum((estimate_m - truth_m) ** 2, axis=-1)
    weights = jnp.ones(squared.shape, squared.dtype) if mask is None else jnp.asarray(mask, squared.dtype)
    return jnp.sqrt(jnp.sum(squared * weights) / jnp.maximum(jnp.sum(weights), 1.0))


def positions_at(result, times_s: ArrayLike, walk_start_s: float = 0.0) -> np.ndarray:
    """Estimated positions ``(N, 2)`` at given times, e.g. of landmarks reached (for ATE against them).

    The track of a `PdrResult` is its step positions at the step times, linearly interpolated, from the
    origin at ``walk_start_s`` (the recording's time of the walk start, relative to its first sample,
    like `Steps.times`); it holds the last position after the last step.
    """
    mask = np.asarray(result.steps.mask)
    step_times = np.concatenate([[walk_start_s], np.asarray(result.steps.times)[mask]])
    track = np.concatenate([np.zeros((1, 2)), np.asarray(result.positions_m)[mask]])
    times = np.asarray(times_s, float).ravel()
    return np.stack([np.interp(times, step_times, track[:, i]) for i in range(2)], axis=-1)


def heading_rmse(
    estimate_rad: Float[ArrayLike, " N"],
    truth_rad: Float[ArrayLike, " N"],
    mask: Bool[ArrayLike, " N"] | None = None,
) -> Float[Array, ""]:
    """RMS of the wrapped heading errors, rad."""
    error = angle_diff(jnp.asarray(estimate_rad), jnp.asarray(truth_rad))
    weights = jnp.ones(error.shape, error.dtype) if mask is None else jnp.asarray(mask, error.dtype)
    return jnp.sqrt(jnp.sum(error**2 * weights) / jnp.maximum(jnp.sum(weights), 1.0))


@jax.jit
def _trajectory_scores(positions, true_positions, heading, true_heading, mask):
    # One compiled call per walk (the shapes are fixed by max_steps) instead of a dozen eager ones: a
    # Monte Carlo scores every walk × scheme × point on the host.
    ate = absolute_trajectory_error(positions, true_positions, mask)
    return ate, heading_rmse(heading, true_heading, mask)


@dataclass(frozen=True)
class Metrics:
    """All scores of one PDR run against the truth (`score_walk`). Distances in m, angles in rad."""

    closed_loop_percent: float
    final_error_m: float
    ate_m: float
    heading_rmse_rad: float
    distance_error_percent: float
    step_length_mae_m: float
    step_length_bias_m: float
    steps: StepScores


def score_walk(result, recording, truth, *, tolerance_s: float = 0.25) -> Metrics:
    """Score a `PdrResult` of ``recording`` against its simulator `Truth`.

    Positions after each detected step are compared with the true position at that step's sample (the
    truth, like PDR, starts the walk at the origin); the heading likewise. The final-position error
    compares the end point with the true position at the last walking sample. Step lengths are compared
    over the steps matched to true step events within ``tolerance_s``.
    """
    fs = float(recording.fs)
    mask = np.asarray(result.steps.mask)
    # The trajectory metrics take the fixed-size arrays with their mask, so the JAX functions see one
    # shape per study instead of one per step count (each new shape would compile again).
    index = np.where(mask, np.asarray(result.steps.index), 0)
    positions = np.asarray(result.positions_m)
    true_position = np.asarray(truth.position_m)[:, :2]
    true_steps = np.asarray(truth.step_index)[np.asarray(truth.step_mask)]
    walking = np.flatnonzero(np.asarray(recording.walk & recording.valid))
    true_end = true_position[walking[-1] if walking.size else -1]
    count = int(mask.sum())
    final = float(np.linalg.norm(positions[count - 1] - true_end)) if count else float("nan")
    detected_times = np.asarray(result.steps.times)[mask]
    true_times = true_steps / fs
    det_idx, true_idx = match_events(detected_times, true_times, tolerance_s)
    lengths = np.asarray(result.lengths_m)[mask]
    true_lengths = np.asarray(truth.step_length_m)[np.asarray(truth.step_mask)]
    length_error = lengths[det_idx] - true_lengths[true_idx]
    distance = float(lengths.sum())
    true_distance = float(true_lengths.sum())
    ate, heading_error = _trajectory_scores(
        positions,
        true_position[index],
        np.asarray(result.heading_rad),
        np.asarray(truth.heading_rad)[index],
        mask,
    )
    return Metrics(
        closed_loop_percent=float(result.closed_loop_percent),
        final_error_m=final,
        ate_m=float(ate),
        heading_rmse_rad=float(heading_error),
        distance_error_percent=100.0 * (distance - true_distance) / max(true_distance, 1e-9),
        step_length_mae_m=float(np.mean(np.abs(length_error))) if length_error.size else float("nan"),
        step_length_bias_m=float(np.mean(length_error)) if length_error.size else float("nan"),
        steps=StepScores.from_counts(int(det_idx.size), int(detected_times.size), int(true_times.size)),
    )
