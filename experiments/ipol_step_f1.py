"""Step-detection F1 of `pdrjax.pdr.detect_steps` (default thresholds) on the IPOL lower-back trials.

usage: python experiments/ipol_step_f1.py [DIR]   (default: the trials vendored in data/ipol_gait_lowback;
pass the directory of the full IPOL lower-back set to score all 76 trials)

A detection matches a labelled heel strike of either foot within ±0.25 s, each label once, scored inside
the trial boundaries. Prints the mean and minimum F1 and the mean per subject.
"""

import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from pdrjax.evaluate import step_scores
from pdrjax.io import load_ipol
from pdrjax.pdr import detect_steps


def main(directory: Path | None = None) -> None:
    """Score the trials in ``directory`` (default: the first command-line argument, else the vendored ones)."""
    if directory is None:
        root = Path(__file__).resolve().parent.parent
        directory = Path(sys.argv[1]) if len(sys.argv) > 1 else root / "data" / "ipol_gait_lowback"
    per_subject = defaultdict(list)
    scores = []
    for path in sorted(directory.glob("*_lb.txt")):
        recording, reference = load_ipol(path)
        steps = detect_steps(recording.acc, fs=recording.fs)
        times = np.asarray(steps.times)[np.asarray(steps.mask)] + float(recording.t[0])
        f1 = step_scores(times, reference.heel_strikes_s, window_s=reference.trial_s).f1
        scores.append(f1)
        per_subject[reference.subject].append(f1)
    if not scores:
        raise SystemExit(f"no '*_lb.txt' trials in {directory}")
    print(f"{len(scores)} trials in {directory}: mean F1 {np.mean(scores):.4f}, min {np.min(scores):.4f}")
    print("per subject:", " ".join(f"{s}:{np.mean(v):.3f}" for s, v in sorted(per_subject.items())))


if __name__ == "__main__":
    main()
