"""Step events scored against true ones: one-to-one matching within a tolerance, precision, recall, F1.

Event matching is discrete and runs in NumPy: vectorised where every detection's nearest true event is
its own (the usual case for steps, which are further apart than twice the tolerance), and otherwise in
plain Python over sorted lists (far faster than NumPy calls per detection for a few hundred events).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from jaxtyping import ArrayLike

__all__ = ["StepScores", "match_events", "step_scores"]


def match_events(
    detected_s: ArrayLike, truth_s: ArrayLike, tolerance_s: float = 0.25
) -> tuple[np.ndarray, np.ndarray]:
    """One-to-one matching of detected to true event times within ``±tolerance_s``.

    Detections are taken in time order, each to the nearest unmatched true event within the tolerance
    (the rule of the IPOL heel-strike scoring). Returns the index pairs ``(detected_index, truth_index)``.
    """
    detected = np.asarray(detected_s, float).ravel()
    truth = np.asarray(truth_s, float).ravel()
    truth_order = np.argsort(truth, kind="stable")
    detection_order = np.argsort(detected, kind="stable")
    sorted_truth = truth[truth_order]
    fast = _nearest_if_unshared(detected, detection_order, sorted_truth, tolerance_s)
    if fast is not None:
        detected_index, sorted_index = fast
        return detected_index, truth_order[sorted_index]
    # A scan with a moving lower bound over the sorted true times.
    times = sorted_truth.tolist()
    used = [False] * len(times)
    lowest = 0
    pairs = []
    for i in detection_order.tolist():
        d = float(detected[i])
        while lowest < len(times) and d - times[lowest] > tolerance_s:
            lowest += 1  # too early for this detection, hence for every later one
        best, best_gap = -1, np.inf
        j = lowest
        while j < len(times) and times[j] - d <= tolerance_s:
            gap = abs(times[j] - d)
            if not used[j] and gap < best_gap:
                best, best_gap = j, gap
            j += 1
        if best >= 0:
            used[best] = True
            pairs.append((i, int(truth_order[best])))
    if not pairs:
        return np.zeros(0, int), np.zeros(0, int)
    detected_index, truth_index = np.array(pairs).T
    return detected_index, truth_index


def _nearest_if_unshared(
    detected: np.ndarray, order: np.ndarray, times: np.ndarray, tolerance_s: float
) -> tuple[np.ndarray, np.ndarray] | None:
    """`match_events`' pairs ``(detected index, index into the sorted times)`` when no two detections
    have the same nearest true event within the tolerance, else None (the greedy rule then decides);
    ``order`` sorts ``detected``, ``times`` are sorted.

    Without such a conflict the rule's choice for each detection is its nearest true event (on a tie
    the earlier one, which the rule's scan meets first): no earlier detection can have used it.
    """
    if not (np.isfinite(detected).all() and np.isfinite(times).all()):
        return None
    if times.size == 0 or detected.size == 0:
        return np.zeros(0, int), np.zeros(0, int)
    d = detected[order]
    right = np.clip(np.searchsorted(times, d, side="left"), 0, times.size - 1)
    left = np.clip(right - 1, 0, times.size - 1)
    # The first of equal times is the one the rule's scan meets first.
    left = np.searchsorted(times, times[left], side="left")
    right = np.searchsorted(times, times[right], side="left")
    gap_left, gap_right = np.abs(times[left] - d), np.abs(times[right] - d)
    nearest = np.where(gap_left <= gap_right, left, right)
    # The rule's window: d − t ≤ tolerance and t − d ≤ tolerance, as two comparisons (not |t − d|).
    within = (d - times[nearest] <= tolerance_s) & (times[nearest] - d <= tolerance_s)
    chosen = nearest[within]
    if np.unique(chosen).size != chosen.size:
        return None
    return order[within], chosen


@dataclass(frozen=True)
class StepScores:
    """Step detection scored against true events (`step_scores`)."""

    precision: float
    recall: float
    f1: float
    true_positives: int
    false_positives: int
    false_negatives: int

    @classmethod
    def from_counts(cls, matched: int, detected: int, truth: int) -> StepScores:
        """The scores of ``matched`` one-to-one pairs among ``detected`` detections and ``truth`` events."""
        precision = matched / max(detected, 1)
        recall = matched / max(truth, 1)
        return cls(
            precision=precision,
            recall=recall,
            f1=2 * precision * recall / max(precision + recall, 1e-12),
            true_positives=matched,
            false_positives=detected - matched,
            false_negatives=truth - matched,
        )


def step_scores(
    detected_s: ArrayLike,
    truth_s: ArrayLike,
    *,
    tolerance_s: float = 0.25,
    window_s: tuple[float, float] | None = None,
) -> StepScores:
    """Precision, recall and F1 of detected step times against true ones (`match_events`).

    ``window_s = (start, end)`` scores only true events inside it and detections within the tolerance
    of it (so that a detection just outside a labelled bout is not a false positive).
    """
    detected = np.asarray(detected_s, float).ravel()
    truth = np.asarray(truth_s, float).ravel()
    if window_s is not None:
        start, end = window_s
        truth = truth[(truth >= start) & (truth <= end)]
        detected = detected[(detected >= start - tolerance_s) & (detected <= end + tolerance_s)]
    matched = match_events(detected, truth, tolerance_s)[0].size
    return StepScores.from_counts(matched, detected.size, truth.size)
