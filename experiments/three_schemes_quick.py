"""Quick look at the paper's three-scheme comparison on simulated walks (no Hydra; the full experiment
runner of issue 6 will replace this).

Run: ``.venv/bin/python experiments/three_schemes_quick.py [--walks 20] [--seed 100]``
Prints the median and IQR of the closed-loop error per scheme and how often the paper's ordering holds.
"""

from __future__ import annotations

import argparse

import jax
import jax.random as jr
import numpy as np

from pdrjax.pdr import run
from pdrjax.sim import simulate

PAPER = {"uncalibrated": 6.51, "initial": 3.14, "online": 0.34}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--walks", type=int, default=20)
    parser.add_argument("--seed", type=int, default=100)
    args = parser.parse_args()
    recordings, _ = jax.vmap(lambda k: simulate(key=k))(jr.split(jr.PRNGKey(args.seed), args.walks))
    errors = {}
    for scheme in ["uncalibrated", "initial", "online", "gyro_only", "mag_only"]:
        errors[scheme] = np.asarray(
            jax.jit(jax.vmap(lambda r, s=scheme: run(r, scheme=s).closed_loop_percent))(recordings)
        )
    print(f"{args.walks} simulated walks (default scenario, seed {args.seed}); closed-loop error in %")
    print(f"{'scheme':14s} {'median':>7s} {'IQR':>15s} {'paper':>6s}")
    for scheme, values in errors.items():
        q1, q3 = np.percentile(values, [25, 75])
        paper = f"{PAPER[scheme]:.2f}" if scheme in PAPER else ""
        print(f"{scheme:14s} {np.median(values):7.2f} {q1:7.2f}-{q3:<7.2f} {paper:>6s}")
    order = (errors["uncalibrated"] > errors["initial"]) & (errors["initial"] > errors["online"])
    print(f"paper's ordering (uncalibrated > initial > online) holds in {100 * order.mean():.0f} % of walks")


if __name__ == "__main__":
    main()
