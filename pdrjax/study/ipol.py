"""Task ``ipol_steps``: step-detection F1 on the IPOL lower-back gait trials (`pdrjax.io.load_ipol`).

``data.path`` is a folder of ``S-T_lb.txt`` trials (each with its ``S-T.json`` labels); the repository
vendors three in ``data/ipol_gait_lowback``, the full set has 76. The detector is the configured
pipeline's (``build_params(config.pdr).steps``: with ``pdr=paper`` the default `StepDetection`, paper
Eq. 26), so ``pdr.steps.*`` overrides reach it. A detection matches a labelled heel strike of either foot
within ±0.25 s, each label once, scored inside the trial boundaries (`pdrjax.evaluate.step_scores`).

Table: one row per trial (trial, subject, f1, precision, recall; the detector's ``pdr.steps.*``
values, the settings and the provenance). Summary: mean and min F1 over all
trials and the mean per subject.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd

from pdrjax.evaluate import step_scores
from pdrjax.io import load_ipol
from pdrjax.params import flatten
from pdrjax.pdr import StepDetection
from pdrjax.study.config import Config, build_params
from pdrjax.study.tasks import TaskOutput, real_data_output, register_task, require_path

__all__ = ["SCORES", "ipol_steps_task", "ipol_trials", "score_trials", "summarise_trials"]

SCORES = ["f1", "precision", "recall"]
IPOL_HINT = "/path/to/ipol_gait_lowback (the repository vendors three trials in data/ipol_gait_lowback)"


def ipol_trials(directory: Path) -> list[Path]:
    """The ``*_lb.txt`` trials of a folder, sorted (a ValueError if there are none)."""
    paths = sorted(Path(directory).glob("*_lb.txt"))
    if not paths:
        raise ValueError(f"no '*_lb.txt' trials in {directory}")
    return paths


def score_trials(paths: list[Path], steps: StepDetection, *, progress: bool = True) -> pd.DataFrame:
    """One row per trial: its name, subject and step F1, precision and recall."""
    rows = []
    for path in paths:
        recording, reference = load_ipol(path)
        detected = steps.detect(recording.acc, fs=recording.fs)
        times = np.asarray(detected.times)[np.asarray(detected.mask)] + float(recording.t[0])
        scores = step_scores(times, reference.heel_strikes_s, window_s=reference.trial_s)
        rows.append(
            {
                "trial": path.name.removesuffix("_lb.txt"),
                "subject": int(reference.subject),
                "f1": scores.f1,
                "precision": scores.precision,
                "recall": scores.recall,
            }
        )
        if progress:
            print(f"  {path.name}: F1 {scores.f1:.3f}", file=sys.stderr)
    return pd.DataFrame(rows)


def summarise_trials(table: pd.DataFrame, directory: str) -> tuple[pd.DataFrame, str]:
    """Mean and min F1 over all trials and per subject, and the markdown of it."""
    groups = [("all", table), *((f"subject {s}", part) for s, part in table.groupby("subject"))]
    summary = pd.DataFrame(
        [
            {"group": name, "trials": len(part), "mean_f1": part.f1.mean(), "min_f1": part.f1.min()}
            for name, part in groups
        ]
    )
    per_subject = table.groupby("subject").f1.mean()
    lines = [
        f"{len(table)} trials in {directory}: mean F1 {table.f1.mean():.4f}, min {table.f1.min():.4f}",
        "per subject: " + " ".join(f"{s}:{f1:.3f}" for s, f1 in per_subject.items()),
        "",
        "| trial | subject | F1 | precision | recall |",
        "|---|---|---|---|---|",
        *(
            f"| {r.trial} | {r.subject} | {r.f1:.4f} | {r.precision:.4f} | {r.recall:.4f} |"
            for r in table.itertuples()
        ),
    ]
    return summary, "\n".join(lines) + "\n"


@register_task("ipol_steps", data="ipol")
def ipol_steps_task(config: Config, out_dir: Path, *, progress: bool = True) -> TaskOutput:
    """Step-detection F1 of the configured detector on IPOL lower-back trials (module docstring)."""
    paths = ipol_trials(require_path(config, "ipol_steps", IPOL_HINT))
    steps = build_params(config.pdr).steps

    def compute() -> pd.DataFrame:
        table = score_trials(paths, steps, progress=progress)
        for name, value in flatten(steps, "pdr.steps").items():
            table[name] = value  # the detector's parameters, as a sweep names them
        return table

    def summarise(table: pd.DataFrame):
        return summarise_trials(table, config.data.path)

    return real_data_output(config, out_dir, compute, summarise)
