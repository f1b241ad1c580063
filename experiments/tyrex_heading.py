"""Heading of the phone's +y axis against Qualisys motion capture on the Tyrex texting walks.

usage:
    python experiments/tyrex_heading.py DIR [--calib CALIB_DIR ...] [--sync file|gyro] [--warmup 5]
        [--out CSV] [--json OUT]

``DIR`` holds the benchmark's ``android/<walk>/`` folders and ``qualisys/<walk>.mat``; every texting walk
with a capture is scored by `pdrjax.evaluate.evaluate_walk`. Each walk is paired with the ``calib_mag_*``
folder (under ``DIR/android`` and any ``--calib`` directory) recorded the same local day (UTC+2,
``record.properties`` StartTime), the closest in time if several; pdrjax's ellipsoid
(`pdrjax.magnetics.fit_ellipsoid`) and sphere (`pdrjax.magnetics.fit_sphere`) are fitted on that folder's
raw magnetometer.

The reference estimators (`pdrjax.evaluate.REFERENCE_ESTIMATORS`, see `pdrjax.evaluate.estimators`):

- ``rv``: Android's rotation vector (``rotation-vector.txt``, ENU);
- ``fus_ell``: x-io's Fusion AHRS (``imufusion.Ahrs``, default settings but the sample rate: NWU, gain
  0.5, no rejection), raw magnetometer corrected by the ellipsoid;
- ``fus_rej``: Fusion with the rejection settings of x-io's advanced example (gyroscope range 2000 °/s,
  acceleration and magnetic rejection 10°, rejection timeout 5 s), raw magnetometer minus the sphere's
  centre;
- ``gyro``: gyroscope-only integration from the capture's attitude at the first scored frame.

Alignment, scored frames and errors: `pdrjax.evaluate.mocap`. Columns (degrees): ``offset`` the constant
removed (clockwise heading, so the opposite sign of a counter-clockwise yaw offset), ``rmse``/``max``
after it, ``rmse_start``/``max_start`` with the offset of the first scored second only,
``rmse_1s``/``max_1s`` the error of 1-s heading increments.

pdrjax's own rows (`pdrjax.evaluate.PDRJAX_ESTIMATORS`, on the same samples): ``pdrjax_robust`` =
`pdrjax.pdr.robust_heading` with its defaults (disturbance detection, residual-bias UKF held while
disturbed, heading filter with the gyro's heading-rate bias), the same ellipsoid, Android's calibrated
gyroscope; ``pdrjax_no_detection`` = the same heading filter updated by every sample (no detector, no
gate, no residual-bias filter), i.e. what the detection buys.

More estimators can be scored beside the references with
``evaluate_walk(walk, calibs, [*REFERENCE_ESTIMATORS, mine])``, where ``mine`` is any
`pdrjax.evaluate.Estimator`. imufusion is needed for the Fusion rows only (``pip install
pdrjax[eval]``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax
import pandas as pd

from pdrjax.evaluate import PDRJAX_ESTIMATORS, REFERENCE_ESTIMATORS, evaluate_walk, pooled_table
from pdrjax.evaluate.tyrex import find_calibrations, find_walks

ROOT = Path(__file__).resolve().parent.parent


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("dir", type=Path, help="folder with android/<walk>/ and qualisys/<walk>.mat")
    parser.add_argument("--calib", type=Path, nargs="*", default=[], help="more folders with calib_mag_*")
    parser.add_argument("--sync", choices=("file", "gyro"), default="file", help="time alignment scored")
    parser.add_argument("--warmup", type=float, default=5.0, help="seconds after the first sample not scored")
    parser.add_argument("--out", type=Path, default=ROOT / "outputs" / "tyrex_heading" / "heading.csv")
    parser.add_argument("--json", type=Path, default=None, help="optional JSON of rows and side checks")
    args = parser.parse_args(argv)

    jax.config.update("jax_enable_x64", True)
    calibs = find_calibrations([args.dir, *args.calib])
    evaluations = []
    try:
        walks = find_walks(args.dir)
    except FileNotFoundError as error:
        raise SystemExit(str(error)) from None
    estimators = [*REFERENCE_ESTIMATORS, *PDRJAX_ESTIMATORS]
    for walk in walks:
        evaluations.append(evaluate_walk(walk, calibs, estimators, warmup_s=args.warmup, sync=args.sync))
        print(f"  {walk.name}: done", file=sys.stderr)
    frame = pd.DataFrame([row for e in evaluations for row in e.rows])
    pooled = pd.DataFrame(pooled_table(evaluations))
    checks = pd.DataFrame([e.checks for e in evaluations])
    print(f"heading of the phone +y axis vs Qualisys, sync={args.sync}, warm-up {args.warmup} s (degrees)")
    with pd.option_context("display.width", 200, "display.max_columns", 30):
        print(frame.round(2).to_string(index=False))
        print()
        print(pooled.round(2).to_string(index=False))
        print()
        columns = [
            "walk",
            "calib",
            "time_alignment_file_s",
            "time_alignment_gyro_s",
            "lag_ms",
            "body_to_phone_deg",
            "gravity_tilt_deg",
            "untracked_frames",
            "glitch_frames",
            "dropped_frames",
            "max_departure_deg",
        ]
        print(checks[columns].round(3).to_string(index=False))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    pd.concat([frame, pooled], ignore_index=True).to_csv(args.out, index=False)
    print(f"saved {args.out}")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        report = {
            "sync": args.sync,
            "warmup_s": args.warmup,
            "rows": frame.to_dict("records"),
            "pooled": pooled.to_dict("records"),
            "checks": [e.checks for e in evaluations],
        }
        args.json.write_text(json.dumps(report, indent=1, default=float))
        print(f"saved {args.json}")


if __name__ == "__main__":
    main()
