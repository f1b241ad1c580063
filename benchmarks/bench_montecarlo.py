"""Benchmark: end-to-end Monte Carlo throughput (simulate + calibrate + UKF + PDR + metrics, three schemes).

What is measured (one run, same machine):

- **pdrjax end to end**: ``pdrjax.study.monte_carlo(Scenario(), num_walks=N, chunk_size=C, progress=False)``
  with the schemes ``uncalibrated``, ``initial`` and ``online``: per chunk of C walks it simulates them
  (vmapped), runs the pipeline of every scheme on them (vmapped: ellipsoid fit, residual-bias UKF,
  alignment, gyro attitude, steps, fusion, dead reckoning) and scores every walk × scheme against the
  truth (`pdrjax.evaluate.score_walk`, on the host) into a table. Default scenario: the paper's 350 m lap at
  100 Hz (30 s calibration, 2 s transition, 10 s still, 340 s walk window: 38 200 samples per walk).
  A warm-up call with the same chunk shapes compiles first; its time is printed separately, and the
  timed call then runs compiled code only. Reported as walks/s, all three schemes together.
- **pdrjax without simulation and scoring**: ``pdrjax.study.montecarlo._run_batch`` (the vmapped
  pipeline monte_carlo calls per scheme) for the three schemes on C pre-simulated walks, after a
  first call timed apart (monte_carlo's warm-up has compiled it): the like-for-like counterpart of the
  NumPy baselines.
- **NumPy vectorised over walks** (`numpy_batched.run_numpy_batch_schemes`, float64): the same pipeline
  on the same C pre-simulated walks at once, arrays ``(C, T, 3)``, Python loops over time / LM
  iterations / steps only; the three schemes share the calibration fit and the steps, as in
  `_run_batch`. Its step counts and end points are compared with pdrjax's on all C walks.
- **NumPy per walk** (`numpy_pipeline.run_numpy`, per-sample Python loops, float64): the same pipeline
  for the three schemes on the first ``--numpy-walks`` of those pre-simulated walks. Its step counts and
  end points are compared with pdrjax's (pdrjax in ``--precision``; the baselines always in float64) and
  with the batched baseline's.
- The three rows above are timed interleaved: ``--rounds`` rounds (default 3) of _run_batch, the batched
  NumPy and the per-walk NumPy in turn, best of each; the load average is printed before each round
  (simulation and the conversion to NumPy are not timed). Printed: pdrjax / batched NumPy in walks/s,
  and the speed-ups over the per-walk NumPy.
- **memory**: ``--memory`` runs monte_carlo once on ``--walks`` walks (compile included) and prints the
  peak resident set size (``ru_maxrss``); ``--memory-scan 20,40,80`` runs that for each size in a fresh
  subprocess and tabulates peak RSS against the number of walks (flat: memory is bounded by the chunk).

Run (from the repository root)::

    .venv/bin/python benchmarks/bench_montecarlo.py                         # 200 walks, chunks of 50, float32
    .venv/bin/python benchmarks/bench_montecarlo.py --walks 1000 --chunk 50 --precision float64
    .venv/bin/python benchmarks/bench_montecarlo.py --memory --walks 10000 --chunk 50
    .venv/bin/python benchmarks/bench_montecarlo.py --memory-scan 100,200,400 --chunk 50
    .venv/bin/python benchmarks/bench_montecarlo.py --walks 8 --chunk 8 --numpy-walks 1   # a quick try

The XLA:CPU thread pool is left as pdrjax sets it at import (``PJRT_NPROC=8`` on jaxlib 0.10.x/0.11.0,
the guard against the batched-LAPACK deadlock, which the vmapped ellipsoid fit could hit here).
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

# Run from a checkout without installing: make the repository's pdrjax and numpy_pipeline importable.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

SCHEMES = ("uncalibrated", "initial", "online")


def parse_args():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--walks", type=int, default=200, help="walks of the timed monte_carlo call")
    parser.add_argument(
        "--chunk", type=int, default=50, help="monte_carlo chunk_size (walks vmapped at once)"
    )
    parser.add_argument("--precision", choices=["float32", "float64"], default="float32")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--numpy-walks", type=int, default=2, help="walks the NumPy baseline is timed on (0: skip it)"
    )
    parser.add_argument(
        "--rounds",
        type=int,
        default=3,
        help="interleaved rounds of _run_batch / NumPy vectorised over walks / per-walk NumPy (best of each)",
    )
    parser.add_argument(
        "--memory", action="store_true", help="only run monte_carlo once on --walks walks and print peak RSS"
    )
    parser.add_argument(
        "--memory-scan",
        type=str,
        default=None,
        metavar="N1,N2,...",
        help="run --memory for each number of walks in a fresh subprocess and tabulate peak RSS",
    )
    return parser.parse_args()


ARGS = parse_args()

import jax  # noqa: E402  (x64 must be configured before any array is made)

jax.config.update("jax_enable_x64", ARGS.precision == "float64")
import numpy as np  # noqa: E402

import pdrjax  # noqa: E402, F401  (sets the XLA:CPU pool guard before the backend starts)
from pdrjax.pdr import PdrParams  # noqa: E402
from pdrjax.sim import Scenario  # noqa: E402
from pdrjax.study import montecarlo  # noqa: E402


def peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def print_header(scenario: Scenario) -> None:
    import jaxlib

    print(
        f"machine: {cpu_model()}, {os.cpu_count()} cores; "
        f"jax {jax.__version__}, jaxlib {jaxlib.__version__}, "
        f"PJRT_NPROC={os.environ.get('PJRT_NPROC', 'unset')}, devices {len(jax.devices())}"
    )
    print(
        f"scenario: default (paper), {scenario.fs:.0f} Hz, {scenario.num_samples} samples/walk, "
        f"max_steps {scenario.max_steps}; schemes {', '.join(SCHEMES)}; pdrjax {ARGS.precision}"
    )


def run_monte_carlo(num_walks: int, chunk: int, seed: int):
    return montecarlo.monte_carlo(
        Scenario(), schemes=SCHEMES, num_walks=num_walks, chunk_size=chunk, seed=seed, progress=False
    )


def warmup_walks(num_walks: int, chunk: int) -> int:
    """A walk count whose chunks have every shape the timed call will use (C, and the remainder)."""
    return num_walks if num_walks <= chunk else chunk + num_walks % chunk


# ---------------------------------------------------------------------------------------------- modes


def memory_mode() -> None:
    start = time.perf_counter()
    table = run_monte_carlo(ARGS.walks, ARGS.chunk, ARGS.seed)
    seconds = time.perf_counter() - start
    print(
        f"memory: {ARGS.walks} walks in chunks of {ARGS.chunk}, {ARGS.precision}: {len(table)} rows in "
        f"{seconds:.1f} s (compile included)"
    )
    print(f"peak RSS: {peak_rss_mib():.0f} MiB")


def memory_scan(sizes: list[int]) -> None:
    print_header(Scenario())
    print(f"memory scan: fresh process per size, chunks of {ARGS.chunk}, {ARGS.precision}")
    print(f"{'walks':>8s} {'peak RSS MiB':>13s} {'wall s':>8s}")
    for size in sizes:
        command = [
            sys.executable,
            str(Path(__file__).resolve()),
            "--memory",
            "--walks",
            str(size),
            "--chunk",
            str(ARGS.chunk),
            "--precision",
            ARGS.precision,
            "--seed",
            str(ARGS.seed),
        ]
        start = time.perf_counter()
        done = subprocess.run(command, capture_output=True, text=True, check=False)
        seconds = time.perf_counter() - start
        rss = [line for line in done.stdout.splitlines() if line.startswith("peak RSS:")]
        if done.returncode != 0 or not rss:
            print(f"{size:8d} failed (exit {done.returncode}):\n{done.stderr[-2000:]}")
            continue
        print(f"{size:8d} {float(rss[0].split()[2]):13.0f} {seconds:8.1f}")


def load_average() -> str:
    return "load average " + " / ".join(f"{v:.2f}" for v in os.getloadavg()) + " (1 / 5 / 15 min)"


def throughput_mode() -> None:
    from numpy_batched import batch_to_numpy, run_numpy_batch_schemes
    from numpy_pipeline import recording_to_numpy, run_numpy

    scenario = Scenario()
    print_header(scenario)
    walks, chunk, rounds = ARGS.walks, ARGS.chunk, ARGS.rounds
    num_numpy = min(ARGS.numpy_walks, chunk)
    print(
        f"sizes: monte_carlo {walks} walks in chunks of {chunk}; _run_batch and NumPy vectorised over walks "
        f"on the same {chunk} pre-simulated walks; per-walk NumPy on the first {num_numpy} of them; "
        f"{scenario.num_samples} samples/walk; {rounds} interleaved rounds, best of each"
    )
    rss_start = peak_rss_mib()

    # (a) pdrjax end to end.
    print(f"monte_carlo: {load_average()}")
    warm = warmup_walks(walks, chunk)
    start = time.perf_counter()
    run_monte_carlo(warm, chunk, ARGS.seed)
    warmup_s = time.perf_counter() - start
    start = time.perf_counter()
    table = run_monte_carlo(walks, chunk, ARGS.seed)
    steady_s = time.perf_counter() - start
    e2e_rate = walks / steady_s
    compile_s = warmup_s - warm / e2e_rate
    ok = table.groupby("scheme")["fit_ok"].mean()
    closed_loop = table.groupby("scheme")["closed_loop_percent"].median()

    # (b) pdrjax without simulation and scoring, and the NumPy baselines, on the same pre-simulated walks
    # (simulation and the conversion to NumPy are not timed).
    params, axes = montecarlo._stack_points([PdrParams()])
    recordings, _ = montecarlo._simulate_batch(scenario, montecarlo.walk_keys(ARGS.seed, 0, chunk))
    recordings = jax.block_until_ready(recordings)
    host = jax.device_get(recordings)
    batch_np = batch_to_numpy(host)
    walks_np = [recording_to_numpy(jax.tree.map(lambda x, w=w: x[w], host)) for w in range(num_numpy)]

    def run_pdrjax():
        # All three schemes in one call: they share each walk's calibration fit and steps (run_schemes).
        return jax.device_get(
            jax.block_until_ready(
                montecarlo._run_batch(recordings, params, SCHEMES, scenario.max_steps, axes)
            )
        )

    def run_batched():
        # The three schemes share the fit and the steps here too (run_numpy_batch_schemes).
        return run_numpy_batch_schemes(batch_np, SCHEMES, max_steps=scenario.max_steps)

    def run_per_walk():
        return [
            {scheme: run_numpy(rec, scheme, max_steps=scenario.max_steps) for scheme in SCHEMES}
            for rec in walks_np
        ]

    # monte_carlo's warm-up compiled _run_batch for these shapes already; this first call is timed apart.
    start = time.perf_counter()
    run_pdrjax()
    batch_first_s = time.perf_counter() - start
    timed = [("pdrjax", run_pdrjax), ("batched", run_batched)]
    if num_numpy:
        timed.append(("per-walk", run_per_walk))
    best = {name: float("inf") for name, _ in timed}
    outputs = {}
    for r in range(rounds):
        print(f"round {r + 1}/{rounds}: {load_average()}")
        for name, fn in timed:
            start = time.perf_counter()
            outputs[name] = fn()
            seconds = time.perf_counter() - start
            best[name] = min(best[name], seconds)
            print(f"  {name:>9s} {seconds:8.3f} s")
    batch_rate = chunk / best["pdrjax"]
    batched_rate = chunk / best["batched"]
    numpy_rate = num_numpy / best["per-walk"] if num_numpy else float("nan")
    jax_out, batched = outputs["pdrjax"], outputs["batched"]

    def pdrjax_end(scheme, w):
        out = jax_out[scheme]
        steps = int(np.sum(out.steps.mask[0, w]))
        return steps, np.asarray(out.positions_m[0, w, steps - 1], np.float64)

    # Agreement: batched NumPy vs pdrjax on all the walks, per-walk NumPy vs pdrjax and vs batched NumPy.
    batched_rows = []
    for scheme in SCHEMES:
        b = batched[scheme]
        for w in range(chunk):
            steps, end = pdrjax_end(scheme, w)
            n = int(b["num_steps"][w])
            gap = float(np.linalg.norm(b["positions_m"][w, -1] - end))
            batched_rows.append(
                (scheme, n == steps, 100.0 * gap / max(float(np.sum(b["lengths_m"][w])), 1e-9))
            )
    numpy_rows = []
    for w, per_walk in enumerate(outputs.get("per-walk", [])):
        for scheme in SCHEMES:
            ours = per_walk[scheme]
            steps, end = pdrjax_end(scheme, w)
            distance = float(np.sum(ours["lengths_m"]))
            gap = float(np.linalg.norm(ours["positions_m"][-1] - end))
            b = batched[scheme]
            same = int(b["num_steps"][w]) == ours["num_steps"]
            rel = abs(float(b["closed_loop_percent"][w]) - ours["closed_loop_percent"]) / abs(
                ours["closed_loop_percent"]
            )
            numpy_rows.append((w, scheme, ours["num_steps"], steps, gap, 100.0 * gap / distance, same, rel))

    print()
    print(
        f"{'implementation':62s} {'walks':>6s} {'seconds':>9s} {'walks/s':>10s} {'s/walk/scheme':>14s} "
        f"{'compile s':>9s}"
    )
    rows = [
        ("pdrjax monte_carlo end to end (sim + 3 schemes + metrics)", walks, steady_s, compile_s),
        (f"pdrjax _run_batch, 3 schemes (pre-simulated, {ARGS.precision})", chunk, best["pdrjax"], None),
        ("NumPy vectorised over walks, 3 schemes (pre-simulated, float64)", chunk, best["batched"], None),
    ]
    if num_numpy:
        rows.append(
            ("NumPy per-sample loops, 3 schemes (pre-simulated, float64)", num_numpy, best["per-walk"], None)
        )
    for name, n, seconds, compile_time in rows:
        print(
            f"{name:62s} {n:6d} {seconds:9.3f} {n / seconds:10.3f} {seconds / n / len(SCHEMES):14.4f} "
            + (f"{compile_time:9.2f}" if compile_time is not None else f"{'-':>9s}")
        )
    print()
    print(
        f"warm-up monte_carlo call ({warm} walks, compile + run): {warmup_s:.2f} s; "
        f"compile ~ {compile_s:.2f} s "
        "(warm-up minus its walks at the steady rate)"
    )
    print(
        "_run_batch first call on the pre-simulated batch (3 schemes, compiled by monte_carlo's warm-up): "
        f"{batch_first_s:.2f} s (best timed call {best['pdrjax']:.2f} s)"
    )
    print(f"pdrjax s/walk, 3 schemes together: {best['pdrjax'] / chunk:.4f}")
    print(f"NumPy vectorised over walks s/walk, 3 schemes together: {best['batched'] / chunk:.4f}")
    if num_numpy:
        print(f"NumPy per-walk s/walk, 3 schemes: {best['per-walk'] / num_numpy:.4f}")
    print(
        "end-to-end table: fit_ok "
        + ", ".join(f"{s} {ok[s]:.2f}" for s in SCHEMES)
        + "; median closed-loop % "
        + ", ".join(f"{s} {closed_loop[s]:.2f}" for s in SCHEMES)
    )
    print(
        f"pdrjax / NumPy vectorised over walks, walks/s (_run_batch vs batched NumPy, {chunk} walks): "
        f"{batch_rate / batched_rate:,.2f}x"
    )
    if num_numpy:
        print(
            f"speed-up over NumPy per walk, like for like (_run_batch vs NumPy): {batch_rate / numpy_rate:,.1f}x"
        )
        print(
            "speed-up over NumPy per walk, pdrjax end to end (incl. simulation + metrics) "
            "vs NumPy (excl. simulation): "
            f"{e2e_rate / numpy_rate:,.1f}x"
        )
        print(f"NumPy vectorised over walks / NumPy per walk, walks/s: {batched_rate / numpy_rate:,.1f}x")
    equal = sum(same for _, same, _ in batched_rows)
    worst = max(percent for _, _, percent in batched_rows)
    print()
    print(
        f"NumPy vectorised over walks vs pdrjax ({ARGS.precision}), {chunk} walks x 3 schemes: equal step "
        f"counts {equal}/{len(batched_rows)}, largest end-point gap {worst:.2e} % of the distance"
    )
    if num_numpy:
        print(f"per-walk NumPy vs pdrjax ({ARGS.precision}) and vs NumPy vectorised over walks, same walks:")
        print(
            f"{'walk':>4s} {'scheme':>12s} {'steps np':>8s} {'steps jax':>9s} "
            f"{'|d end| m':>10s} {'% of dist':>9s} {'steps = batched':>15s} {'CL rel diff batched':>19s}"
        )
        for w, scheme, steps_np, steps_jax, gap, percent, same, rel in numpy_rows:
            print(
                f"{w:4d} {scheme:>12s} {steps_np:8d} {steps_jax:9d} {gap:10.2e} {percent:9.2e} "
                f"{same!s:>15s} {rel:19.1e}"
            )
    print()
    print(f"peak RSS: {peak_rss_mib():.0f} MiB (after imports: {rss_start:.0f} MiB)")


def main():
    if ARGS.memory_scan:
        memory_scan([int(s) for s in ARGS.memory_scan.split(",") if s.strip()])
    elif ARGS.memory:
        memory_mode()
    else:
        throughput_mode()


if __name__ == "__main__":
    main()
