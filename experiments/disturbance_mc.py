"""Monte Carlo of magnetic disturbance detection and of the disturbance-aware heading on simulated walks.

usage:
    python experiments/disturbance_mc.py [--walks 20] [--scale 10] [--seed 0] [--phone-gyro] [--out CSV]

Each walk is the paper's scenario (`pdrjax.sim.Scenario`: calibration, rest, one 350 m lap past four
dipoles) with the dipole moments multiplied by ``--scale`` (10: tens of µT at closest approach, as steel
indoors). ``--phone-gyro`` replaces the still-phase bias removal by a phone's gyro (0.15°/s of residual
bias, trusted as delivered), the case where the magnetometer is needed. Ground truth of "disturbed": the
dipoles turn the horizontal field by more than ``--truth-deg`` (default 3°) or change its strength by
more than 5 µT. Per walk: detection precision and recall over the walk samples, and the heading RMSE
against the truth of `pdrjax.pdr.robust_heading` (defaults), of the same filter without detection, of
the gyro attitude alone and of the tilt-compensated magnetic heading.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import equinox as eqx
import jax
import numpy as np
import pandas as pd

from pdrjax import geometry
from pdrjax.pdr import fit_calibration, robust_heading
from pdrjax.pdr.robust_heading import NO_DETECTION
from pdrjax.sim import Scenario, field_disturbance, simulate
from pdrjax.sim.sensors import MPU9250

ROOT = Path(__file__).resolve().parent.parent


def _rmse_deg(heading, truth_heading, mask) -> float:
    error = np.asarray(geometry.angle_diff(heading, truth_heading))[mask]
    return float(np.degrees(np.sqrt(np.mean(error**2))))


def one_walk(scenario: Scenario, seed: int, gyro_bias: str, truth_deg: float) -> dict:
    recording, truth = simulate(scenario, key=jax.random.PRNGKey(seed))
    fit = fit_calibration(recording)
    options = {"gyro_bias": gyro_bias, "declination_rad": scenario.field_declination_rad}
    robust = robust_heading(recording, fit, **options)
    plain = robust_heading(recording, fit, **options, **NO_DETECTION)
    turned, changed = (np.asarray(x) for x in field_disturbance(scenario, truth))
    walk = np.asarray(recording.walk)
    truly = walk & ((np.degrees(turned) > truth_deg) | (changed > 5.0))
    detected = np.asarray(robust.disturbance.disturbed) & walk
    hits = int((truly & detected).sum())
    row = {
        "seed": seed,
        "truth_disturbed_frac": float(truly[walk].mean()),
        "detected_frac": float(detected[walk].mean()),
        "precision": hits / max(int(detected.sum()), 1),
        "recall": hits / max(int(truly.sum()), 1),
        "rmse_robust_deg": _rmse_deg(robust.heading_rad, truth.heading_rad, walk),
        "rmse_no_detection_deg": _rmse_deg(plain.heading_rad, truth.heading_rad, walk),
        "rmse_gyro_deg": _rmse_deg(robust.gyro_heading_rad, truth.heading_rad, walk),
        "rmse_mag_deg": _rmse_deg(robust.mag_heading_rad, truth.heading_rad, walk),
        "rmse_robust_disturbed_deg": _rmse_deg(robust.heading_rad, truth.heading_rad, truly),
        "rmse_no_detection_disturbed_deg": _rmse_deg(plain.heading_rad, truth.heading_rad, truly),
    }
    row.update({f"count_{k}": v for k, v in robust.disturbance.counts().items()})
    return row


def main(argv: list[str] | None = None) -> pd.DataFrame:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--walks", type=int, default=20)
    parser.add_argument("--scale", type=float, default=10.0, help="multiplier of the dipole moments")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--truth-deg", type=float, default=3.0)
    parser.add_argument("--phone-gyro", action="store_true", help="0.15°/s residual gyro bias, not removed")
    parser.add_argument("--out", type=Path, default=ROOT / "outputs" / "disturbance_mc" / "walks.csv")
    args = parser.parse_args(argv)
    jax.config.update("jax_enable_x64", True)

    sensors = (
        eqx.tree_at(lambda s: s.gyro_bias_std, MPU9250, float(np.deg2rad(0.15)))
        if args.phone_gyro
        else MPU9250
    )
    scenario = Scenario(disturbance_scale=args.scale, sensors=sensors)
    gyro_bias = "none" if args.phone_gyro else "still"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    rows = []
    for k in range(args.walks):
        start = time.perf_counter()
        rows.append(one_walk(scenario, args.seed + k, gyro_bias, args.truth_deg))
        # Written after every walk: an interrupted run keeps what it finished.
        table = pd.DataFrame(rows)
        table.to_csv(args.out.with_suffix(".tmp"), index=False)
        args.out.with_suffix(".tmp").replace(args.out)
        print(f"walk {k + 1}/{args.walks} ({time.perf_counter() - start:.1f} s)", flush=True)
    table = pd.DataFrame(rows)
    summary = table.drop(columns="seed").agg(["mean", "median"]).T
    with pd.option_context("display.width", 160):
        print(
            f"scale {args.scale}, {'phone gyro' if args.phone_gyro else 'MPU9250, still-phase bias'}, {args.walks} walks"
        )
        print(summary.round(3).to_string())
    print(f"saved {args.out}")
    return table


if __name__ == "__main__":
    main()
