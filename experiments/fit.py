"""Fit step length τ and the fusion weights to IPIN logs, cross-validated by route.

usage:
    python experiments/fit.py [DIR ...] [--names tau,alpha,beta,lam] [--max-steps 20] [--out DIR]

The logs (default: those vendored in ``data/ipin2023_track3``) are grouped by route (``TrialNN``); each
fold holds one route out. Per fold, `pdrjax.study.fit_pdr_params` (Levenberg–Marquardt on the relaxed
pipeline) and `pdrjax.study.random_search` under the same number of pipeline evaluations fit the chosen
`PdrParams` to the other routes' walked distance (the landmark path length) and closed loop (end point
= last landmark); both are then scored on the held-out route with the exact pipeline: the fit's residual
RMS and the landmark errors of `experiments/evaluate.py`. Finally one fit on all logs is saved as
``fit.json`` (values and standard errors) for ``evaluate.py --params``.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))
from evaluate import IPIN_DEFAULTS, evaluate_ipin, ipin_logs, summary_table

from pdrjax.io import load_ipin
from pdrjax.pdr import PdrParams
from pdrjax.study import cross_validate, fit_pdr_params
from pdrjax.study.files import atomic_write
from pdrjax.types import stack_recordings

ROOT = Path(__file__).resolve().parent.parent


def route_of(path: Path) -> str:
    match = re.search(r"Trial(\d+)", path.name)
    return match.group(1) if match else path.name


def interleave_by_route(paths: list[Path]) -> tuple[list[Path], int]:
    """Order the logs so that log i is in fold ``i mod num_routes`` = its route (what
    `cross_validate` expects)."""
    routes = sorted({route_of(p) for p in paths})
    queues = {r: [p for p in paths if route_of(p) == r] for r in routes}
    ordered = []
    while any(queues.values()):
        for r in routes:
            ordered.append(queues[r].pop(0) if queues[r] else None)
    # Pad holes (routes with fewer logs) by dropping them: fold = index mod routes must stay the route.
    while ordered and ordered[-1] is None:
        ordered.pop()
    if None in ordered:
        raise SystemExit(
            "fit.py: routes with unequal numbers of logs must come last; give the logs in groups"
        )
    return ordered, len(routes)


def load(paths: list[Path], fs: float):
    recordings, targets = [], {"distance_m": [], "end_m": []}
    for path in paths:
        recording, reference = load_ipin(path, fs=fs)
        recordings.append(recording)
        targets["distance_m"].append(reference.path_length_m)
        targets["end_m"].append(reference.landmarks_en_m[-1])
    batch = stack_recordings(recordings)
    return batch, {k: jnp.asarray(np.asarray(v)) for k, v in targets.items()}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("dirs", nargs="*", type=Path, default=[ROOT / "data" / "ipin2023_track3"])
    parser.add_argument("--names", default="tau,alpha,beta,lam")
    parser.add_argument("--max-steps", type=int, default=20)
    parser.add_argument("--fs", type=float, default=50.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=ROOT / "outputs" / "fit_ipin")
    args = parser.parse_args(argv)
    jax.config.update("jax_enable_x64", True)

    names = [n for n in args.names.split(",") if n]
    paths, num_routes = interleave_by_route(ipin_logs(args.dirs))
    start = PdrParams(**IPIN_DEFAULTS)
    batch, targets = load(paths, args.fs)
    args.out.mkdir(parents=True, exist_ok=True)

    held_out = []
    if num_routes >= 2:
        rows = cross_validate(
            batch,
            targets,
            names,
            folds=num_routes,
            key=jax.random.PRNGKey(args.seed),
            params=start,
            gyro_bias="none",
            max_steps=args.max_steps,
        )
        cv = pd.DataFrame(rows)
        cv["held_out_route"] = [route_of(paths[r["fold"]]) for r in rows]
        print(cv.round(4).to_string(index=False))
        cv.to_csv(args.out / "cross_validation.csv", index=False)
        for row in rows:
            fold_paths = [p for i, p in enumerate(paths) if i % num_routes == row["fold"]]
            fitted = PdrParams(**{**IPIN_DEFAULTS, **{n: row[n] for n in names}})
            frame = evaluate_ipin(fold_paths, fitted, fs=args.fs)
            frame["fitting"] = row["method"]
            held_out.append(frame)
        frame = pd.concat(held_out, ignore_index=True)
        frame.to_csv(args.out / "held_out_landmarks.csv", index=False)
        for method, part in frame.groupby("fitting"):
            print(f"\nheld-out routes, parameters from the {method} fit:")
            print(summary_table(part))

    fit = fit_pdr_params(batch, targets, names, params=start, gyro_bias="none", max_steps=args.max_steps)
    result = {
        "values": fit.values,
        "std": fit.std,
        "residual_rms": fit.residual_rms,
        "initial_residual_rms": fit.initial_residual_rms,
        "num_steps": fit.num_steps,
        "converged": fit.converged,
        "at_bound": list(fit.at_bound),
        "logs": [p.name for p in paths],
    }
    atomic_write(args.out / "fit.json", lambda tmp: tmp.write_text(json.dumps(result, indent=2)))
    print("\nfit on all logs:", {n: f"{fit.values[n]:.4f} ± {fit.std[n]:.4f}" for n in names})
    print(f"saved {args.out / 'fit.json'}")


if __name__ == "__main__":
    main()
