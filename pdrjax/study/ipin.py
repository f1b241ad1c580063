"""Tasks on IPIN 2023 Track 3 logs (`pdrjax.io.load_ipin`): ``ipin_eval`` and ``fit``.

``ipin_eval``: every logfile (``IPIN*.txt``, ``IPIN*.txt.gz``) in ``data.path`` runs through pdrjax's
``study.schemes`` and, beside them, through the phone's own fused orientation (Android's AHRS lines)
driving the same steps and step lengths (`pdrjax.evaluate.drive_with_heading`). Scores per log: the
closed-loop error (% of the landmark path), the landmark RMSE and the landmark RMSE after the best
constant rotation (`pdrjax.evaluate.score_landmarks`). ``study.distort_seed`` first adds a known
magnetometer error to each log (`pdrjax.sim.distort_recording`: the simulator's error ranges and a 2 µT
residual-bias drift during the walk), since the phones' own magnetometer is calibrated already: the
schemes then compete on real motion with a known error. ``study.fit_json`` starts from the values of a
``fit.json`` the ``fit`` task wrote (command-line ``pdr.*`` overrides are applied before it).

``fit``: the logs are grouped by route (``TrialNN``); each fold holds one route out. Per fold,
`pdrjax.study.fit_pdr_params` (Levenberg–Marquardt on the relaxed pipeline) and
`pdrjax.study.random_search` under the same number of pipeline evaluations fit ``study.fit_names`` to the
other routes' walked distance (the landmark path length) and closed loop (end point = last landmark);
both are then scored on the held-out route with the exact pipeline (residual RMS and the landmark
errors of ``ipin_eval``). Finally one fit on all logs is saved as ``fit.json`` (values and standard
errors, by parameter path) for ``study.fit_json``.

The phone preset ``pdr=phone`` holds the IPIN defaults (see ``configs/pdr/phone.yaml``).
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from pdrjax.evaluate import PhoneOrientation, drive_with_heading, score_landmarks, track_at_landmarks
from pdrjax.io import load_ipin
from pdrjax.params import set_paths
from pdrjax.pdr import PdrParams, run_schemes
from pdrjax.sim import distort_recording
from pdrjax.study.config import Config, build_params
from pdrjax.study.files import check_path, damage, write_checked
from pdrjax.study.fitting import cross_validate, fit_pdr_params
from pdrjax.study.summary import frame_markdown
from pdrjax.study.tasks import TaskOutput, real_data_output, register_task, require_path, write_table
from pdrjax.types import stack_recordings

__all__ = [
    "evaluate_ipin",
    "interleave_by_route",
    "ipin_eval_task",
    "ipin_fit_task",
    "ipin_logs",
    "ipin_params",
    "read_fit_json",
    "route_of",
    "summary_table",
]

PHONE = PhoneOrientation("phone_ahrs")  # Android's AHRS lines: a heading from magnetic north
SCORES = ["closed_loop_percent", "landmark_rmse_m", "aligned_rmse_m"]
IPIN_HINT = "/path/to/ipin2023_track3 (the repository vendors two logs in data/ipin2023_track3)"


def ipin_logs(directory: Path) -> list[Path]:
    """The IPIN logfiles of a folder, sorted (a ValueError if there are none)."""
    paths = sorted([*Path(directory).glob("IPIN*.txt"), *Path(directory).glob("IPIN*.txt.gz")])
    if not paths:
        raise ValueError(f"no IPIN logfiles (IPIN*.txt, IPIN*.txt.gz) in {directory}")
    return paths


def ipin_params(config: Config) -> PdrParams:
    """The pipeline of ``config.pdr``, with the values of ``study.fit_json`` set when given."""
    params = build_params(config.pdr)
    if not config.study.fit_json:
        return params
    path = Path(config.study.fit_json)
    values = read_fit_json(path)
    try:
        return set_paths(params, values)
    except ValueError as error:
        raise ValueError(
            f"study.fit_json {path} does not match the composed pdr parameters ({error}); compose "
            "the pdr settings the fit was made with (the fit's study.json records them)"
        ) from None


def read_fit_json(path: str | Path) -> dict[str, float]:
    """The fitted ``values`` (``{parameter path: value}``) of a ``fit.json`` the fit task wrote.

    Raises:
        ValueError: the file is missing, is not whole (its checksum sidecar, when there, disagrees), is not
            JSON, or has no ``values`` mapping of numbers; the message names the file.
    """
    path = Path(path)
    if not path.exists():
        raise ValueError(
            f"study.fit_json {path} does not exist (the fit task writes fit.json in its output folder)"
        )
    reason = damage(path) if check_path(path).exists() else None
    if reason is not None:
        raise ValueError(f"study.fit_json {path} is damaged: {reason}; run the fit task again to rewrite it")
    try:
        values = json.loads(path.read_text())["values"]
        return {str(name): float(value) for name, value in values.items()}
    except (ValueError, KeyError, TypeError, AttributeError, UnicodeDecodeError):
        raise ValueError(
            f'study.fit_json {path} is not a fit.json: expected JSON with "values": {{parameter path: number}}'
        ) from None


def evaluate_ipin(
    paths: list[str | Path],
    params: PdrParams,
    schemes: tuple[str, ...],
    *,
    fs: float | None = 50.0,
    distort_seed: int | None = None,
    progress: bool = True,
) -> pd.DataFrame:
    """One row per log × method (pdrjax's ``schemes`` and ``phone_ahrs``, which walks the same steps);
    ``pose_correction_deg`` is the largest walking-direction correction of the walk (`WalkingDirection`:
    0 where the ``pose_changes`` mode found no pose change)."""
    rows = []
    for number, path in enumerate(map(Path, paths)):
        recording, reference = load_ipin(path, fs=fs)
        if distort_seed is not None:
            key = jax.random.fold_in(jax.random.PRNGKey(distort_seed), number)
            recording, _, _ = distort_recording(recording, key=key)
        results = run_schemes(recording, params, schemes=schemes, max_steps=512)
        phone = PHONE(recording, reference)
        results[PHONE.name] = drive_with_heading(
            results[schemes[0]],
            recording,
            phone.t_s,
            phone.heading_rad,
            offset_rad=float(params.alignment.declination_rad),
        )
        for method, result in results.items():
            mask = np.asarray(result.steps.mask)
            distance = float(np.asarray(result.lengths_m)[mask].sum())
            correction = np.asarray(result.pose_correction_rad)[mask]
            estimate = track_at_landmarks(result, recording, reference.landmark_t_s)
            scores = score_landmarks(estimate, reference.landmarks_en_m, distance)
            rows.append(
                {
                    "log": path.name.split(".")[0],
                    "method": method,
                    "fit_ok": bool(result.fit.ok),
                    "num_steps": int(mask.sum()),
                    "pose_correction_deg": float(np.degrees(np.max(np.abs(correction), initial=0.0))),
                    **scores.__dict__,
                }
            )
        if progress:
            print(f"  {path.name}: done", file=sys.stderr)
    return pd.DataFrame(rows)


def _mean_by_method(frame: pd.DataFrame) -> pd.DataFrame:
    return frame.groupby("method", sort=False)[SCORES].mean().reset_index()


def summary_table(frame: pd.DataFrame) -> str:
    """The mean scores per method, as markdown."""
    lines = ["| method | closed loop % | landmark RMSE m | aligned RMSE m |", "|---|---|---|---|"]
    for _, row in _mean_by_method(frame).iterrows():
        lines.append(
            f"| {row.method} | {row.closed_loop_percent:.2f} | {row.landmark_rmse_m:.2f} | {row.aligned_rmse_m:.2f} |"
        )
    return "\n".join(lines) + "\n"


@register_task("ipin_eval", data="ipin")
def ipin_eval_task(config: Config, out_dir: Path, *, progress: bool = True) -> TaskOutput:
    """pdrjax's schemes and the phone's AHRS on IPIN logs, scored against the landmarks (module docstring)."""
    paths = ipin_logs(require_path(config, "ipin_eval", IPIN_HINT))
    params = ipin_params(config)

    def compute() -> pd.DataFrame:
        return evaluate_ipin(
            paths,
            params,
            tuple(config.study.schemes),
            fs=config.data.fs,
            distort_seed=config.study.distort_seed,
            progress=progress,
        )

    def summarise(table: pd.DataFrame):
        # Results written by earlier versions have no pose_correction_deg column.
        columns = [c for c in ("log", "method", "num_steps", "pose_correction_deg", *SCORES) if c in table]
        per_log = frame_markdown(table[columns])
        return _mean_by_method(table), summary_table(table) + "\nper log:\n\n" + per_log

    return real_data_output(config, out_dir, compute, summarise, params=params)


def route_of(path: Path) -> str:
    """The route of an IPIN log (``TrialNN``)."""
    match = re.search(r"Trial(\d+)", Path(path).name)
    return match.group(1) if match else Path(path).name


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
        raise ValueError("fit: routes with unequal numbers of logs must come last; give the logs in groups")
    return ordered, len(routes)


def _load_batch(paths: list[Path], fs: float | None):
    recordings, targets = [], {"distance_m": [], "end_m": []}
    for path in paths:
        recording, reference = load_ipin(path, fs=fs)
        recordings.append(recording)
        targets["distance_m"].append(reference.path_length_m)
        targets["end_m"].append(reference.landmarks_en_m[-1])
    return stack_recordings(recordings), {k: jnp.asarray(np.asarray(v)) for k, v in targets.items()}


@register_task("fit", data="ipin")
def ipin_fit_task(config: Config, out_dir: Path, *, progress: bool = True) -> TaskOutput:
    """Cross-validated fitting of ``study.fit_names`` to IPIN logs, and ``fit.json`` (module docstring)."""
    names = list(config.study.fit_names)
    paths, num_routes = interleave_by_route(ipin_logs(require_path(config, "fit", IPIN_HINT)))
    start = ipin_params(config)
    schemes = tuple(config.study.schemes)

    def compute() -> pd.DataFrame:
        batch, targets = _load_batch(paths, config.data.fs)
        rows, held_out = [], []
        if num_routes >= 2:
            rows = cross_validate(
                batch,
                targets,
                names,
                folds=num_routes,
                key=jax.random.PRNGKey(config.study.seed),
                params=start,
                max_steps=config.study.fit_max_steps,
            )
            for row in rows:
                row["held_out_route"] = route_of(paths[row["fold"]])
                fold_paths = [p for i, p in enumerate(paths) if i % num_routes == row["fold"]]
                fitted = set_paths(start, {n: row[n] for n in names})
                frame = evaluate_ipin(fold_paths, fitted, schemes, fs=config.data.fs, progress=progress)
                frame["fitting"] = row["method"]
                frame["fold"] = row["fold"]
                held_out.append(frame)
        if held_out:
            write_table(pd.concat(held_out, ignore_index=True), out_dir / "held_out_landmarks.csv")
        fit = fit_pdr_params(batch, targets, names, params=start, max_steps=config.study.fit_max_steps)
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
        write_checked(out_dir / "fit.json", lambda tmp: tmp.write_text(json.dumps(result, indent=2)))
        all_logs = {"fold": -1, "method": "all logs", "train_rms": fit.residual_rms, **fit.values}
        return pd.DataFrame([*rows, all_logs])

    def summarise(table: pd.DataFrame):
        columns = ["fold", "method", "train_rms", "held_out_rms", *names]
        shown = table[[c for c in columns if c in table]]
        markdown = frame_markdown(shown, digits=4)
        held = out_dir / "held_out_landmarks.csv"
        if held.exists():
            frame = pd.read_csv(held)
            for method, part in frame.groupby("fitting"):
                markdown += f"\nheld-out routes, parameters from the {method} fit:\n\n" + summary_table(part)
        markdown += f"\nfit on all logs saved in {out_dir / 'fit.json'}\n"
        return shown, markdown

    return real_data_output(config, out_dir, compute, summarise)
