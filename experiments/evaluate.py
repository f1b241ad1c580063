"""Evaluate pdrjax on real recordings and print/save the table.

usage:
    python experiments/evaluate.py ipin [DIR ...] [--params FIT.json] [--set NAME=VALUE ...] [--out CSV]
    python experiments/evaluate.py ipol [DIR]

``ipin``: every IPIN logfile (``*.txt`` or ``*.txt.gz``) in the directories (default: the logs vendored
in ``data/ipin2023_track3``) is run with pdrjax's schemes and, beside them, with the phone's own fused
orientation (Android's AHRS lines) driving the same steps and step lengths. Scores per log: closed-loop
error (% of the landmark path), landmark RMSE and landmark RMSE after the best constant rotation
(`pdrjax.evaluate.landmarks`). ``--params`` reads the ``values`` of a fit saved by ``experiments/fit.py``;
``--set`` overrides single `PdrParams` fields. The IPIN defaults below (phone gyroscope trusted as
delivered, gravity-aided tilt, declination of the IPIN 2023 site) are used unless overridden.

``--distort SEED`` first adds a known magnetometer error to each log (`pdrjax.sim.distort_recording`:
the simulator's error ranges and a 2 µT residual-bias drift during the walk), since the phones' own
magnetometer is calibrated already: the three schemes then compete on real motion with a known error.

``ipol``: step F1 against the hand-labelled heel strikes (`experiments/ipol_step_f1.py`).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax
import numpy as np
import pandas as pd

from pdrjax.evaluate import PhoneOrientation, drive_with_heading, score_landmarks, track_at_landmarks
from pdrjax.io import load_ipin
from pdrjax.pdr import PdrParams, run_schemes
from pdrjax.sim import distort_recording

ROOT = Path(__file__).resolve().parent.parent
SCHEMES = ("uncalibrated", "initial", "online", "gyro_only")
PHONE = PhoneOrientation("phone_ahrs")  # Android's AHRS lines: a heading from magnetic north

# The IPIN 2023 site (Nuremberg, 49.46 N, 11.11 E): magnetic declination ≈ +4° in 2023 (WMM2020).
# Step threshold 0.6 m/s² and p = 1/4 as in the IPIN reference measurement (a hand-held phone sees more
# acceleration noise than a waist-worn sensor: +0.2 m/s² counts 5–15 % extra steps on these logs);
# τ = 0.45 is that measurement's fit on the eight development logs, a starting point for experiments/fit.py.
IPIN_DEFAULTS = {
    "declination_rad": float(np.radians(4.0)),
    "tilt_gain": 0.1,
    "exponent": 0.25,
    "tau": 0.45,
    "threshold_mps2": 0.6,
}


def ipin_logs(directories: list[Path]) -> list[Path]:
    paths = sorted(p for d in directories for p in [*d.glob("IPIN*.txt"), *d.glob("IPIN*.txt.gz")])
    if not paths:
        raise SystemExit(f"no IPIN logfiles (IPIN*.txt, IPIN*.txt.gz) in {[str(d) for d in directories]}")
    return paths


def ipin_params(fit_json: Path | None, overrides: list[str]) -> PdrParams:
    values = dict(IPIN_DEFAULTS)
    if fit_json is not None:
        values.update(json.loads(Path(fit_json).read_text())["values"])
    for item in overrides:
        name, _, value = item.partition("=")
        if name not in PdrParams.__dataclass_fields__:
            raise SystemExit(f"--set {item}: unknown PdrParams field {name!r}")
        values[name] = float(value)
    return PdrParams(**values)


def evaluate_ipin(
    paths: list[Path],
    params: PdrParams,
    fs: float | None = 50.0,
    distort_seed: int | None = None,
    schemes: tuple[str, ...] = SCHEMES,
) -> pd.DataFrame:
    """One row per log × method (pdrjax's ``schemes`` and ``phone_ahrs``, which walks the same steps)."""
    rows = []
    for number, path in enumerate(paths):
        recording, reference = load_ipin(path, fs=fs)
        if distort_seed is not None:
            key = jax.random.fold_in(jax.random.PRNGKey(distort_seed), number)
            recording, _, _ = distort_recording(recording, key=key)
        results = run_schemes(recording, params, schemes=schemes, max_steps=512, gyro_bias="none")
        phone = PHONE(recording, reference)
        results[PHONE.name] = drive_with_heading(
            results[schemes[0]],
            recording,
            phone.t_s,
            phone.heading_rad,
            offset_rad=float(params.declination_rad),
        )
        for method, result in results.items():
            mask = np.asarray(result.steps.mask)
            distance = float(np.asarray(result.lengths_m)[mask].sum())
            estimate = track_at_landmarks(result, recording, reference.landmark_t_s)
            scores = score_landmarks(estimate, reference.landmarks_en_m, distance)
            rows.append(
                {
                    "log": path.name.split(".")[0],
                    "method": method,
                    "fit_ok": bool(result.fit.ok),
                    "num_steps": int(mask.sum()),
                    **scores.__dict__,
                }
            )
        print(f"  {path.name}: done", file=sys.stderr)
    return pd.DataFrame(rows)


def summary_table(frame: pd.DataFrame) -> str:
    table = frame.groupby("method", sort=False)[
        ["closed_loop_percent", "landmark_rmse_m", "aligned_rmse_m"]
    ].mean()
    lines = ["| method | closed loop % | landmark RMSE m | aligned RMSE m |", "|---|---|---|---|"]
    for method, row in table.iterrows():
        lines.append(
            f"| {method} | {row.closed_loop_percent:.2f} | {row.landmark_rmse_m:.2f} | {row.aligned_rmse_m:.2f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="dataset", required=True)
    ipin = sub.add_parser("ipin", help="closed-loop and landmark errors on IPIN logfiles")
    ipin.add_argument("dirs", nargs="*", type=Path, default=[ROOT / "data" / "ipin2023_track3"])
    ipin.add_argument("--params", type=Path, default=None, help="JSON written by experiments/fit.py")
    ipin.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    ipin.add_argument("--fs", type=float, default=50.0, help="common clock rate, Hz")
    ipin.add_argument("--out", type=Path, default=None, help="CSV of the per-log rows")
    ipin.add_argument(
        "--distort", type=int, default=None, metavar="SEED", help="add a known magnetometer error"
    )
    ipol = sub.add_parser("ipol", help="step F1 on IPOL lower-back trials")
    ipol.add_argument("dir", nargs="?", type=Path, default=ROOT / "data" / "ipol_gait_lowback")
    args = parser.parse_args(argv)

    jax.config.update("jax_enable_x64", True)
    if args.dataset == "ipol":
        sys.path.insert(0, str(ROOT / "experiments"))
        import ipol_step_f1

        ipol_step_f1.main(args.dir)
        return
    params = ipin_params(args.params, args.set)
    frame = evaluate_ipin(ipin_logs(args.dirs), params, fs=args.fs, distort_seed=args.distort)
    with pd.option_context("display.width", 200, "display.max_columns", 20):
        print(frame.round(2).to_string(index=False))
    print()
    print(summary_table(frame))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        frame.to_csv(args.out, index=False)
        print(f"saved {args.out}")


if __name__ == "__main__":
    main()
