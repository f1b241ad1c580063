"""Scoring PDR on real recordings against timed landmarks (IPIN's POSI points).

A real recording has no trajectory truth, only landmarks reached at known times. The scores, as the IPIN
reference measurement defines them:

- **closed-loop error**: distance between the estimated positions at the first and the last landmark
  time, in % of the length of the polyline through the landmarks (the walked distance the log defines);
  the ratio is `pdrjax.pdr.trajectory.closed_loop_percent`, the pipeline's own (see `pdrjax.evaluate`);
- **landmark RMSE**: RMS distance between the estimated positions at the landmark times and the
  landmarks, with the track starting at the first landmark;
- **aligned landmark RMSE**: the same after the best rotation of the track about its start (a constant
  heading offset removed, as trajectory alignment does), and that rotation.

The phone's own heading on the same steps (`pdrjax.evaluate.drive_with_heading`) is scored the same way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pdrjax.evaluate.simulated import positions_at
from pdrjax.pdr import PdrResult
from pdrjax.pdr.trajectory import closed_loop_percent
from pdrjax.types import Recording

__all__ = [
    "LandmarkScores",
    "best_rotation",
    "landmark_sample_index",
    "score_landmarks",
    "track_at_landmarks",
]


@dataclass(frozen=True)
class LandmarkScores:
    """Scores of one track against timed landmarks (see the module docstring)."""

    closed_loop_percent: float
    landmark_rmse_m: float
    aligned_rmse_m: float
    alignment_deg: float
    distance_m: float
    path_length_m: float


def best_rotation(estimate_m: np.ndarray, truth_m: np.ndarray) -> float:
    """The rotation about the origin (rad, counter-clockwise in east/north) that best maps ``estimate``
    onto ``truth`` in the least-squares sense (2-D Procrustes without scale)."""
    cross = np.sum(estimate_m[:, 0] * truth_m[:, 1] - estimate_m[:, 1] * truth_m[:, 0])
    return float(np.arctan2(cross, np.sum(estimate_m * truth_m)))


def _rotate(points_m: np.ndarray, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return points_m @ np.array([[c, s], [-s, c]])


def track_at_landmarks(result: PdrResult, recording: Recording, landmark_t_s: np.ndarray) -> np.ndarray:
    """Positions ``(K, 2)`` of the track at the landmark times (on the recording's clock); the track
    starts at the origin at the first landmark time."""
    t0 = float(np.asarray(recording.t)[0])
    landmark_t_s = np.asarray(landmark_t_s, float)
    return positions_at(result, landmark_t_s - t0, walk_start_s=float(landmark_t_s[0]) - t0)


def score_landmarks(
    estimate_m: np.ndarray, landmarks_m: np.ndarray, distance_m: float = np.nan
) -> LandmarkScores:
    """Scores of the positions at the landmark times against the landmarks ``(K, 2)`` (east, north) m,
    relative to the first landmark."""
    estimate_m, landmarks_m = np.asarray(estimate_m, float), np.asarray(landmarks_m, float)
    if estimate_m.shape != landmarks_m.shape or landmarks_m.shape[0] < 2:
        raise ValueError(
            f"score_landmarks: need matching (K, 2) positions with K ≥ 2, got {estimate_m.shape} and {landmarks_m.shape}"
        )
    length = float(np.linalg.norm(np.diff(landmarks_m, axis=0), axis=1).sum())
    rmse = lambda e: float(np.sqrt(np.mean(np.sum((e - landmarks_m) ** 2, axis=1))))  # noqa: E731
    angle = best_rotation(estimate_m, landmarks_m)
    return LandmarkScores(
        closed_loop_percent=float(closed_loop_percent(estimate_m[0], estimate_m[-1], length)),
        landmark_rmse_m=rmse(estimate_m),
        aligned_rmse_m=rmse(_rotate(estimate_m, angle)),
        alignment_deg=float(np.degrees(angle)),
        distance_m=float(distance_m),
        path_length_m=length,
    )


def landmark_sample_index(recording: Recording, landmark_t_s: np.ndarray) -> np.ndarray:
    """The sample index ``(K,)`` nearest each landmark time."""
    t = np.asarray(recording.t)
    return np.clip(np.searchsorted(t, np.asarray(landmark_t_s, float)), 0, t.shape[0] - 1)
