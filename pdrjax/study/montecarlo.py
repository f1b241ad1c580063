"""Monte Carlo over simulated walks × schemes × parameter points, streamed in chunks into a tidy table.

`monte_carlo` simulates ``num_walks`` walks (walk i uses ``fold_in(PRNGKey(seed), i)``, so a walk does not
depend on the chunking), runs every scheme on every parameter point and scores each result against the
truth (`pdrjax.evaluate.score_walk`). One row per walk × scheme × parameter point.

- **Parameter points** are the Cartesian product of ``grid`` (``{"pdr.fusion.alpha": [...],
  "sim.drift_std_uT": [...]}``; ``pdr.`` names are dotted paths in `PdrParams`, ``sim.`` names traced
  `Scenario` fields, dotted for nested ones such as ``sim.sensors.gyro_noise_density``, ``magnetics.``
  names `ErrorRanges` fields). All values are traced: a grid never recompiles. The `PdrParams` points of one scenario are vmapped in-process beside the walks.
- **Chunks** of ``chunk_size`` walks bound the memory; with ``out_dir`` each finished chunk is written
  atomically (temporary file, then rename) to ``out_dir/chunks/`` with a checksum sidecar
  (`pdrjax.study.files.write_checked`: size, SHA-256, row count, configuration hash), so an interrupted
  run keeps what it finished, and a rerun with the same configuration loads the chunks that prove whole
  and computes only the rest: a chunk that is missing, truncated, corrupted or without its sidecar is
  computed again, with a logged warning naming it. A directory holding another configuration's results
  (``study.json`` or a chunk's sidecar says so) is refused; a damaged ``study.json`` is written again.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pandas as pd

from pdrjax._platform import release_freed_memory
from pdrjax.evaluate import score_walk
from pdrjax.params import flatten, set_paths
from pdrjax.pdr import SCHEMES, PdrParams, run_schemes
from pdrjax.sim import Scenario, simulate
from pdrjax.study.files import check_path, damage, log_damage, read_check, write_checked
from pdrjax.study.provenance import provenance

__all__ = [
    "GRID_GROUPS",
    "RESULT_CODES",
    "KeptWalk",
    "apply_point",
    "config_hash",
    "describe",
    "grid_points",
    "monte_carlo",
    "named_points",
    "parameter_columns",
    "prepare_out_dir",
    "walk_keys",
]


def walk_keys(seed: int, start: int, stop: int) -> jax.Array:
    """The keys of walks ``start … stop − 1`` of a study seeded with ``seed``."""
    base = jr.PRNGKey(seed)
    return jax.vmap(lambda i: jr.fold_in(base, i))(jnp.arange(start, stop, dtype=jnp.uint32))


GRID_GROUPS = ("pdr", "sim", "magnetics")
"""Where a grid parameter lives: ``pdr.<path>`` in `PdrParams`, ``sim.<path>`` in `Scenario`,
``magnetics.<field>`` in the scenario's `ErrorRanges`."""


def _check_parameter_name(name: str, where: str) -> None:
    if not isinstance(name, str) or name.split(".", 1)[0] not in GRID_GROUPS or "." not in name:
        raise ValueError(
            f"{where}: parameter names start with one of {[g + '.' for g in GRID_GROUPS]} (the dotted path "
            f"in PdrParams, Scenario or its ErrorRanges, e.g. pdr.fusion.alpha), got {name!r}"
        )


def grid_points(grid: Mapping[str, Sequence[float]] | None) -> list[dict[str, float]]:
    """The Cartesian product of a grid, as a list of ``{name: value}`` (one empty point for no grid)."""
    if not grid:
        return [{}]
    for name, values in grid.items():
        _check_parameter_name(name, "grid")
        if isinstance(values, str) or not isinstance(values, Sequence) or len(values) == 0:
            raise ValueError(f"grid: {name} needs a non-empty list of values, got {values!r}")
    names = list(grid)
    return [dict(zip(names, map(float, combo), strict=True)) for combo in itertools.product(*grid.values())]


def named_points(points: Mapping[str, Mapping[str, float]]) -> list[dict[str, float]]:
    """Named parameter points (``{name: {parameter: value}}``, e.g. an ablation: each entry the base
    setting with some parameters changed), checked, in their order, as ``{parameter: value}`` lists."""
    if not isinstance(points, Mapping) or not points:
        raise ValueError(
            f"points: expected a non-empty mapping {{name: {{parameter: value}}}}, got {points!r}"
        )
    checked = []
    for label, overrides in points.items():
        if not isinstance(overrides, Mapping):
            raise ValueError(f"points: {label} must map parameter names to values, got {overrides!r}")
        for name, value in overrides.items():
            _check_parameter_name(name, f"points: {label}")
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"points: {label}: {name} must be a number, got {value!r}")
        checked.append({name: float(value) for name, value in overrides.items()})
    return checked


def apply_point(
    scenario: Scenario, params: PdrParams, point: Mapping[str, float]
) -> tuple[Scenario, PdrParams]:
    """Scenario and parameters with the values of one grid point set."""
    dtype = jnp.zeros(()).dtype
    for name, value in point.items():
        group, path = name.split(".", 1)
        try:
            if group == "pdr":
                params = set_paths(params, {path: value}, dtype=dtype)
                continue
            if group == "magnetics":
                path = f"error_ranges.{path}"
            elif path.split(".", 1)[0] in {
                f for f in scenario.__dataclass_fields__ if _is_static(scenario, f)
            }:
                raise ValueError(
                    f"sim.{path} fixes array shapes (static) and cannot be swept in-process; "
                    "sweep it with a Hydra multirun instead"
                )
            scenario = set_paths(scenario, {path: value}, dtype=dtype)
        except ValueError as error:
            raise ValueError(f"grid: {name}: {error}") from None
    return scenario, params


def _is_static(module, name: str) -> bool:
    return bool(module.__dataclass_fields__[name].metadata.get("static", False))


def parameter_columns(scenario: Scenario, params: PdrParams) -> dict[str, object]:
    """Every parameter of a point by the name a grid gives it, as a results table's columns:
    ``pdr.<path>`` (strategies by name: ``pdr.fusion`` = ``eq33``), ``sim.<path>`` (the scenario's
    scalars) and ``magnetics.<field>`` (its `ErrorRanges`). One column per parameter, holding the value
    actually used."""
    sim = {k: v for k, v in flatten(scenario, "sim").items() if not k.startswith("sim.error_ranges")}
    return {**flatten(params, "pdr"), **sim, **flatten(scenario.error_ranges, "magnetics")}


@eqx.filter_jit
def _simulate_batch(scenario: Scenario, keys: jax.Array):
    return jax.vmap(lambda k: simulate(scenario, key=k))(keys)


class PointAxes(NamedTuple):
    """How `_run_batch` vmaps over parameter points: per `PdrParams` leaf 0 (stacked) or None (shared),
    and the number of points."""

    axes: PdrParams
    count: int


def _stack_points(items: Sequence[PdrParams]) -> tuple[PdrParams, PointAxes]:
    """Parameter points for `_run_batch`: the `PdrParams` with the values that differ between points
    stacked on a leading axis and the others kept once, and the matching `PointAxes`.

    A value shared by every point stays unbatched inside the vmapped pipeline; a shared zero tilt gain
    becomes a constant (`pdrjax.pdr.Alignment.with_constant_zero_gain`), so that the attitude is computed
    as a prefix product, a choice made before tracing."""
    columns = list(zip(*(jax.tree.leaves(item) for item in items), strict=True))
    shared = [
        all(np.array_equal(np.asarray(c[0]), np.asarray(x), equal_nan=True) for x in c[1:]) for c in columns
    ]
    values = [
        jnp.asarray(c[0]) if same else jnp.stack([jnp.asarray(x) for x in c])
        for c, same in zip(columns, shared, strict=True)
    ]
    treedef = jax.tree.structure(items[0])
    axes = jax.tree.unflatten(treedef, [None if same else 0 for same in shared])
    params = jax.tree.unflatten(treedef, values)
    params = eqx.tree_at(lambda p: p.alignment, params, params.alignment.with_constant_zero_gain())
    return params, PointAxes(axes, len(items))


@eqx.filter_jit
def _run_batch(
    recordings,
    params: PdrParams,
    schemes: tuple[str, ...],
    max_steps: int,
    points: PointAxes | None = None,
):
    """Points × walks: vmap over the parameter points (outer: `_stack_points`' values and axes, or every
    leaf stacked on a leading axis when ``points`` is None) and the recordings (inner); all schemes of a
    walk share its calibration fit (`pdrjax.pdr.run_schemes`). ``{scheme: PdrResult}``, each leaf
    ``(points, walks, ...)``."""

    def one(recording, p):
        return run_schemes(recording, p, schemes, max_steps=max_steps)

    def over_walks(p):
        return jax.vmap(lambda r: one(r, p))(recordings)

    if points is None:
        return jax.vmap(over_walks)(params)
    return jax.vmap(over_walks, in_axes=(points.axes,), axis_size=points.count)(params)


def _view(tree, *index):
    return jax.tree.map(lambda x: x[index], tree)


RESULT_CODES = {
    "ok": "every metric finite, the calibration fit successful, the steps within max_steps",
    "fit_<result>": "the ellipsoid fit ended with this optimistix result (e.g. fit_max_steps_reached); the "
    "calibrated schemes then use the raw readings",
    "no_steps": "no step detected: the trajectory and step metrics are NaN",
    "steps_at_capacity": "the detector filled its max_steps slots: later steps were dropped",
    "non_finite": "a metric is not finite for none of the reasons above (a defect to report)",
}
"""``result_code`` of a Monte Carlo row: the codes that apply, joined by ``+`` (``ok`` when none does)."""


def _score(result, recording, truth, max_steps: int) -> dict[str, float]:
    metrics = score_walk(result, recording, truth)
    row = {k: v for k, v in vars(metrics).items() if k != "steps"}
    fit_result = result.fit.result_name  # host arithmetic: this runs once per walk × scheme × point
    num_steps = int(np.sum(result.steps.mask))
    row.update(
        num_steps=num_steps,
        step_precision=metrics.steps.precision,
        step_recall=metrics.steps.recall,
        step_f1=metrics.steps.f1,
        fit_result=fit_result,
        fit_ok=fit_result == "successful",
    )
    codes = [] if fit_result == "successful" else [f"fit_{fit_result}"]
    if num_steps == 0:
        codes.append("no_steps")
    elif num_steps >= max_steps:
        codes.append("steps_at_capacity")
    finite = np.isfinite([v for v in row.values() if isinstance(v, float)]).all()
    if not finite and "no_steps" not in codes:
        codes.append("non_finite")
    row["result_code"] = "+".join(codes) or "ok"
    return row


class KeptWalk(eqx.Module):
    """One walk of a Monte Carlo handed back whole (``monte_carlo(..., keep_walks=...)``), so a figure
    of it does not simulate and run it again.

    Attributes:
        walk, point: its walk index and parameter-point index (rows ``walk``/``point`` of the table).
        recording, truth: the simulated `Recording` and `Truth` (host arrays).
        results: ``{scheme: PdrResult}`` as scored in the table.
    """

    walk: int = eqx.field(static=True)
    point: int = eqx.field(static=True)
    recording: object
    truth: object
    results: dict


def _tree_digest(tree) -> str:
    """A digest of a pytree's structure, static fields and leaf values (repr shows only shapes)."""
    leaves, treedef = jax.tree.flatten(tree)
    digest = hashlib.sha256(str(treedef).encode())
    for leaf in leaves:
        digest.update(np.asarray(leaf).tobytes())
    return digest.hexdigest()[:16]


def config_hash(description: Mapping) -> str:
    return hashlib.sha256(json.dumps(description, sort_keys=True, default=str).encode()).hexdigest()[:16]


def describe(scenario, params, schemes, grid, num_walks, seed, config, points=None) -> dict:
    """What identifies a study's results (hashed into ``study.json``; a rerun must match it)."""
    description = {
        "num_walks": num_walks,
        "seed": seed,
        "schemes": list(schemes),
        "grid": {k: list(map(float, v)) for k, v in (grid or {}).items()},
        "scenario": _tree_digest(scenario),
        "params": _tree_digest(params),
        "config": dict(config or {}),
    }
    if points:  # named points (absent otherwise, so that the hashes of earlier studies stay valid)
        description["points"] = {k: {n: float(v) for n, v in p.items()} for k, p in points.items()}
    return description


def _refuse_other_configuration(out_dir: Path, where: str, stored: object, digest: str) -> None:
    raise ValueError(
        f"out_dir: {out_dir} holds results of another configuration ({where} has hash {stored} vs "
        f"{digest}); use a new out_dir or delete it"
    )


def prepare_out_dir(out_dir: Path, description: Mapping) -> Path:
    """Create ``out_dir`` and its ``chunks/`` for the study ``description`` and return ``chunks/``.

    Writes ``study.json`` (hash, description, provenance, checksummed) unless a whole one of this
    configuration is there; refuses a folder whose ``study.json`` names another configuration, and writes
    a damaged one again (logged)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    chunks = out_dir / "chunks"
    chunks.mkdir(exist_ok=True)
    meta_path = out_dir / "study.json"
    digest = config_hash(description)
    if meta_path.exists() or check_path(meta_path).exists():
        try:
            stored = json.loads(meta_path.read_text()).get("config_hash")
        except (OSError, ValueError, AttributeError):
            stored = None  # unreadable: damaged, judged below
        if stored is not None and stored != digest:
            _refuse_other_configuration(out_dir, "study.json", stored, digest)
        reason = damage(meta_path) or (None if stored == digest else "it names no configuration hash")
        if reason is None:
            return chunks
        log_damage(meta_path, reason, "writing it again (every chunk is checked against the configuration)")
    meta = {"config_hash": digest, "description": description, **provenance()}
    write_checked(meta_path, lambda tmp: tmp.write_text(json.dumps(meta, indent=2, default=str)))
    return chunks


def _chunk_is_whole(path: Path, rows: int, digest: str, out_dir: Path) -> bool:
    """Whether a chunk on disk can be loaded: whole (size, checksum and row count as written) and of this
    configuration. Another configuration's chunk is refused; a damaged one is logged (and recomputed)."""
    if not path.exists() and not check_path(path).exists():
        return False
    stored = (read_check(path) or {}).get("config_hash")
    if stored is not None and stored != digest:
        _refuse_other_configuration(out_dir, check_path(path).name, stored, digest)
    reason = damage(path, rows=rows, extra={"config_hash": digest})
    if reason is not None:
        log_damage(path, reason, "computing its walks again")
    return reason is None


def monte_carlo(
    scenario: Scenario | None = None,
    params: PdrParams | None = None,
    *,
    schemes: Sequence[str] = ("uncalibrated", "initial", "online"),
    grid: Mapping[str, Sequence[float]] | None = None,
    points: Mapping[str, Mapping[str, float]] | None = None,
    num_walks: int = 20,
    seed: int = 0,
    chunk_size: int = 50,
    out_dir: str | Path | None = None,
    config: Mapping | None = None,
    progress: bool | Callable[[str], None] = True,
    keep_walks: Sequence[int] = (),
) -> pd.DataFrame | tuple[pd.DataFrame, list[KeptWalk]]:
    """Run the Monte Carlo study (see the module docstring) and return its table.

    Args:
        scenario, params: the base `Scenario` and `PdrParams` (defaults: the paper's).
        schemes: any of `pdrjax.pdr.SCHEMES`.
        grid: parameter grid, ``{"pdr.<path>" | "sim.<path>" | "magnetics.<field>": [values]}`` (e.g.
            ``pdr.fusion.alpha``, ``sim.sensors.mag_noise_std``).
        points: instead of a grid, named points ``{name: {parameter: value}}`` (an ablation: each the
            base setting with the listed parameters changed; ``{}`` the base itself), run in their order;
            the table's ``point_name`` column holds the name.
        num_walks, seed: walks ``0 … num_walks − 1`` of this seed.
        chunk_size: walks simulated and run at once (memory grows with it, not with ``num_walks``). The
            default scenario on a 2-core CPU, float32, 200 walks: chunks of 10 / 50 / 100 ran 12.0 / 16.0 /
            17.1 walks/s at a peak RSS of 1165 / 1594 / 2183 MiB; the results do not depend on it.
        out_dir: where finished chunks are kept (resume); None keeps everything in memory.
        config: a flat mapping of settings recorded in every row (e.g. `flatten_settings` of the config).
        progress: print progress to stderr (True), not at all (False), or call this function.
        keep_walks: walk indices to hand back whole (recording, truth, results) for figures. A kept walk
            of a chunk already on disk is simulated and run again with its chunk (the table is not).

    Returns:
        ``table``, or ``(table, kept)`` when ``keep_walks`` is given: ``kept`` holds one `KeptWalk` per
        kept walk and parameter point, ordered by point, then walk. ``table`` is a DataFrame, one row per walk × scheme × point: ``walk``, ``seed``, ``scheme``, ``point``, every
        parameter of the point (`parameter_columns`), the metrics of `pdrjax.evaluate.Metrics` (step scores flattened), ``num_steps``,
        ``fit_result`` / ``fit_ok``, ``result_code`` (`RESULT_CODES`: why a row's metrics may not be
        usable), the ``config`` entries and the provenance (versions, git commit).
    """
    scenario = Scenario() if scenario is None else scenario
    params = PdrParams() if params is None else params
    schemes = list(schemes)
    unknown = [s for s in schemes if s not in SCHEMES]
    if unknown or not schemes:
        raise ValueError(f"monte_carlo: schemes must be a non-empty subset of {SCHEMES}, got {schemes}")
    if not isinstance(num_walks, int) or num_walks < 1:
        raise ValueError(f"monte_carlo: num_walks must be a positive integer, got {num_walks!r}")
    if not isinstance(chunk_size, int) or chunk_size < 1:
        raise ValueError(f"monte_carlo: chunk_size must be a positive integer, got {chunk_size!r}")
    keep_walks = list(keep_walks)
    if not all(isinstance(w, int | np.integer) and not isinstance(w, bool) for w in keep_walks) or not all(
        0 <= w < num_walks for w in keep_walks
    ):
        raise ValueError(
            f"monte_carlo: keep_walks must be walk indices in 0 … {num_walks - 1} (num_walks={num_walks}),"
            f" got {keep_walks}"
        )
    keep = sorted({int(w) for w in keep_walks})
    if grid and points:
        raise ValueError("monte_carlo: give a grid or named points, not both")
    point_names = list(points) if points else None
    points = named_points(points) if points else grid_points(grid)
    # Applying every point first also validates the grid before any work.
    applied = [apply_point(scenario, params, point) for point in points]
    config = dict(config or {})
    info = provenance()
    report = (lambda msg: print(msg, file=sys.stderr, flush=True)) if progress is True else progress
    named = None if point_names is None else dict(zip(point_names, points, strict=True))
    description = describe(scenario, params, schemes, grid, num_walks, seed, config, points=named)
    chunk_dir = None if out_dir is None else prepare_out_dir(Path(out_dir), description)
    digest = config_hash(description)

    # Points that share a scenario are vmapped together: (scenario, (PdrParams, axes), point indices).
    by_scenario: dict[tuple, list[int]] = {}
    for i, point in enumerate(points):
        key = tuple(sorted((k, v) for k, v in point.items() if not k.startswith("pdr.")))
        by_scenario.setdefault(key, []).append(i)
    groups = [
        (applied[indices[0]][0], _stack_points([applied[i][1] for i in indices]), indices)
        for indices in by_scenario.values()
    ]
    columns = [parameter_columns(*pair) for pair in applied]
    if point_names is not None:
        columns = [{"point_name": name, **c} for name, c in zip(point_names, columns, strict=True)]

    frames = []
    kept: dict[tuple[int, int], KeptWalk] = {}
    started = time.perf_counter()
    done = 0
    for start in range(0, num_walks, chunk_size):
        stop = min(start + chunk_size, num_walks)
        path = None if chunk_dir is None else chunk_dir / f"walks-{start:07d}-{stop:07d}.csv"
        expected_rows = (stop - start) * len(schemes) * len(points)
        cached = path is not None and _chunk_is_whole(path, expected_rows, digest, Path(out_dir))
        wanted = [w for w in keep if start <= w < stop]
        if cached:
            frames.append(pd.read_csv(path))
            done += stop - start
            if not wanted:
                continue
        keys = walk_keys(seed, start, stop)
        rows = []
        for point_scenario, (stacked, axes), indices in groups:
            recordings, truths = _simulate_batch(point_scenario, keys)
            host_recordings, host_truths = jax.device_get((recordings, truths))
            all_outputs = jax.device_get(
                _run_batch(recordings, stacked, tuple(schemes), scenario.max_steps, axes)
            )
            for j, point_index in enumerate(indices):
                for w in wanted:
                    kept[point_index, w] = KeptWalk(
                        walk=w,
                        point=point_index,
                        recording=_view(host_recordings, w - start),
                        truth=_view(host_truths, w - start),
                        results={s: _view(all_outputs[s], j, w - start) for s in schemes},
                    )
            if cached:
                continue
            for scheme in schemes:
                outputs = all_outputs[scheme]
                for j, point_index in enumerate(indices):
                    for w in range(stop - start):
                        row = {
                            "walk": start + w,
                            "seed": seed,
                            "scheme": scheme,
                            "point": point_index,
                            **columns[point_index],
                        }
                        view = (_view(outputs, j, w), _view(host_recordings, w), _view(host_truths, w))
                        row.update(_score(*view, scenario.max_steps))
                        rows.append(row)
        if cached:
            continue
        frame = pd.DataFrame(rows)
        for name, value in {**config, **info}.items():
            frame[name] = value
        if path is not None:
            write_checked(
                path,
                lambda tmp, frame=frame: frame.to_csv(tmp, index=False),
                rows=len(frame),
                extra={"config_hash": digest},
            )
        frames.append(frame)
        done += stop - start
        release_freed_memory()  # the chunk's host buffers, freed, back to the OS (not to glibc's arenas)
        if report:
            elapsed = time.perf_counter() - started
            report(f"monte_carlo: {done}/{num_walks} walks, {elapsed:.0f} s")
    table = pd.concat(frames, ignore_index=True)
    table = table.sort_values(["point", "scheme", "walk"], kind="stable").reset_index(drop=True)
    if not keep_walks:
        return table
    return table, [kept[key] for key in sorted(kept)]
