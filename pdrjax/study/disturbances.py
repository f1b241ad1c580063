"""Task ``disturbance_mc``: Monte Carlo of magnetic disturbance detection and of the disturbance-aware
heading (`pdrjax.pdr.robust_heading`) on simulated walks.

Each walk is the configured scenario (``sim``, ``magnetics``; by default the paper's: calibration, rest,
one 350 m lap past four dipoles) with the dipole moments multiplied by ``sim.disturbance_scale``
(the experiment's 10: tens of µT at closest approach, as steel indoors). ``study.phone_gyro`` gives the
IMU a phone's gyro (0.15°/s of residual turn-on bias) trusted as delivered (`FactoryCalibrated` instead
of the still-phase bias removal), the case where the magnetometer is needed; ``pdr.fusion.tests`` sets the detector
(`pdrjax.pdr.DisturbanceTests`, e.g. its debounce ``pdr.fusion.tests.debounce_s``; 0 s: off).
Walk k is simulated with ``PRNGKey(study.seed + k)``.

Ground truth of "disturbed": the dipoles turn the horizontal field by more than ``study.truth_deg``
or change its strength by more than 5 µT (`pdrjax.sim.field_disturbance`). Per walk: detection
precision and recall over the walk samples, and the heading RMSE against the truth of the robust
heading (``pdr.fusion`` when it is ``robust``, else `Robust`'s defaults; ``pdr.alignment`` and
``pdr.bias_filter`` as configured), of the same filter without detection
(`pdrjax.pdr.no_detection`), of the gyro attitude alone and of the tilt-compensated magnetic heading;
the detector's sample counts per reason (``count_*``).

The rows are also written to ``walks.partial.csv`` after every walk: an interrupted run resumes there.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import equinox as eqx
import jax
import numpy as np
import pandas as pd

from pdrjax import geometry
from pdrjax.pdr import FactoryCalibrated, PdrParams, Robust, fit_calibration, no_detection, robust_heading
from pdrjax.sim import Scenario, field_disturbance, simulate
from pdrjax.study.config import Config, build
from pdrjax.study.files import check_path, damage, log_damage
from pdrjax.study.montecarlo import parameter_columns
from pdrjax.study.provenance import provenance
from pdrjax.study.tasks import TaskOutput, real_data_output, register_task, write_table

__all__ = ["PHONE_GYRO_BIAS_DEG_S", "disturbance_mc_task", "disturbance_setup", "metric_columns", "one_walk"]

PHONE_GYRO_BIAS_DEG_S = 0.15
"""The residual turn-on bias of a phone's gyro (``study.phone_gyro``), °/s."""


def _rmse_deg(heading, truth_heading, mask) -> float:
    if not np.any(mask):
        return float("nan")  # e.g. no truly disturbed sample on a short walk
    error = np.asarray(geometry.angle_diff(heading, truth_heading))[mask]
    return float(np.degrees(np.sqrt(np.mean(error**2))))


def one_walk(scenario: Scenario, params: PdrParams, seed: int, truth_deg: float) -> dict:
    """One simulated walk scored (module docstring); ``params.fusion`` must be a `Robust`."""
    recording, truth = simulate(scenario, key=jax.random.PRNGKey(seed))
    fit = fit_calibration(recording, calibration=params.calibration)
    robust = robust_heading(
        recording, fit, fusion=params.fusion, alignment=params.alignment, bias_filter=params.bias_filter
    )
    plain = robust_heading(recording, fit, alignment=params.alignment, **no_detection())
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


def disturbance_setup(config: Config) -> tuple[Scenario, PdrParams]:
    """The scenario and parameters of the task: ``study.phone_gyro`` applied, the fusion a `Robust`."""
    scenario, params = build(config)
    if config.study.phone_gyro:
        bias = float(np.deg2rad(PHONE_GYRO_BIAS_DEG_S))
        scenario = eqx.tree_at(lambda s: s.sensors.gyro_bias_std, scenario, bias)
        params = eqx.tree_at(lambda p: p.alignment.gyro_bias, params, FactoryCalibrated())
    return scenario, eqx.tree_at(lambda p: p.fusion, params, Robust.of(params.fusion))


def metric_columns(table: pd.DataFrame) -> list[str]:
    """The per-walk scores of a results table (not the seed, parameters, settings or provenance)."""
    recorded = set(provenance())
    return [c for c in table.columns if c != "seed" and "." not in c and c not in recorded]


@register_task("disturbance_mc")
def disturbance_mc_task(config: Config, out_dir: Path, *, progress: bool = True) -> TaskOutput:
    """Disturbance detection and robust heading on simulated walks past dipoles (module docstring)."""
    scenario, params = disturbance_setup(config)
    study = config.study
    partial = out_dir / "walks.partial.csv"

    def compute() -> pd.DataFrame:
        rows = []
        if partial.exists() or check_path(partial).exists():
            reason = damage(partial)
            if reason is None:
                rows = pd.read_csv(partial).to_dict("records")
            else:
                log_damage(partial, reason, "running its walks again")
        for k in range(len(rows), study.num_walks):
            start = time.perf_counter()
            rows.append(one_walk(scenario, params, study.seed + k, study.truth_deg))
            write_table(pd.DataFrame(rows), partial)
            if progress:
                elapsed = time.perf_counter() - start
                print(f"walk {k + 1}/{study.num_walks} ({elapsed:.1f} s)", file=sys.stderr, flush=True)
        table = pd.DataFrame(rows)
        for name, value in parameter_columns(scenario, params).items():
            table[name] = value
        partial.unlink(missing_ok=True)
        check_path(partial).unlink(missing_ok=True)
        return table

    def summarise(table: pd.DataFrame):
        summary = table[metric_columns(table)].agg(["mean", "median"]).T.rename_axis("metric")
        gyro = "phone gyro" if study.phone_gyro else f"{config.sim.sensors.preset}, still-phase bias"
        header = f"scale {config.sim.disturbance_scale}, {gyro}, {study.num_walks} walks"
        lines = ["| metric | mean | median |", "|---|---|---|"]
        lines += [f"| {name} | {r['mean']:.3f} | {r['median']:.3f} |" for name, r in summary.iterrows()]
        return summary.reset_index(), header + "\n\n" + "\n".join(lines) + "\n"

    return real_data_output(config, out_dir, compute, summarise)
