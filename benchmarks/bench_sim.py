"""Benchmark: simulating many walks of the default (paper) scenario.

Measures simulated samples per second (walks × samples per walk / wall time) and the peak resident memory
of ``jax.vmap(lambda k: simulate(scenario, key=k))`` over keys, streamed in chunks of walks so that memory
stays bounded, with the walk axis sharded over one XLA host device per core. The default scenario is a
30 s calibration in the air, a 2 s transition, 10 s still and a 340 s window for the 350 m lap at 100 Hz
(38 200 samples per walk). Compile time is reported separately. Two rows, interleaved over three rounds
(best of each, the load average printed before each round): the walk axis sharded over one host device per
core, and the plain ``jax.jit(jax.vmap(...))`` a user writes (one device). There is no external baseline:
the target is the issue's (≥ 1e6 samples/s on the 2-core CPU).

Run: ``.venv/bin/python benchmarks/bench_sim.py`` (defaults: 1000 walks, chunks of 50, float32, 3 rounds).
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import time


def parse_args():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--walks", type=int, default=1000)
    parser.add_argument("--chunk", type=int, default=50, help="walks per vmapped call")
    parser.add_argument("--dtype", choices=["float32", "float64"], default="float32")
    parser.add_argument(
        "--devices", type=int, default=os.cpu_count(), help="host devices to shard walks over"
    )
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds (best of each is reported)")
    return parser.parse_args()


ARGS = parse_args()
os.environ["XLA_FLAGS"] = (
    f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={ARGS.devices}"
)
# The simulator makes no LAPACK calls, so one thread per core (pdrjax's jaxlib-0.10 guard is not needed).
os.environ.setdefault("PJRT_NPROC", str(os.cpu_count()))
import jax  # noqa: E402

jax.config.update("jax_enable_x64", ARGS.dtype == "float64")
import jax.random as jr  # noqa: E402
import numpy as np  # noqa: E402

from pdrjax.sim import Scenario, simulate  # noqa: E402


def peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _stream(run, keys) -> float:
    """Seconds to simulate every whole chunk of ``keys`` with ``run`` (compiled already)."""
    elapsed = 0.0
    for begin in range(0, ARGS.walks - ARGS.chunk + 1, ARGS.chunk):
        start = time.perf_counter()
        out = jax.block_until_ready(run(keys[begin : begin + ARGS.chunk]))
        elapsed += time.perf_counter() - start
        del out
    return elapsed


def main():
    scenario = Scenario()
    samples_per_walk = scenario.num_samples
    devices = jax.devices()
    print(
        f"machine: {platform.machine()} {platform.processor() or ''}, {os.cpu_count()} cores, "
        f"jax {jax.__version__}, devices {len(devices)}"
    )
    print(
        f"scenario: default (paper), {scenario.fs:.0f} Hz, {samples_per_walk} samples/walk; "
        f"{ARGS.walks} walks in chunks of {ARGS.chunk}; {ARGS.dtype}; {ARGS.rounds} interleaved rounds"
    )
    batched = jax.vmap(lambda k: simulate(scenario, key=k))
    runs = {"plain jit(vmap), one device": jax.jit(batched)}
    if len(devices) > 1 and ARGS.chunk % len(devices) == 0:
        mesh = jax.sharding.Mesh(np.array(devices), ("walks",))
        sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("walks"))
        runs[f"sharded over {len(devices)} devices"] = jax.jit(
            batched, in_shardings=sharding, out_shardings=sharding
        )

    keys = jr.split(jr.PRNGKey(0), ARGS.walks)
    rss_before = peak_rss_mib()
    for name, run in runs.items():
        start = time.perf_counter()
        jax.block_until_ready(run(keys[: ARGS.chunk]))
        print(f"{name}: compile + first chunk {time.perf_counter() - start:.2f} s")
    done = (ARGS.walks // ARGS.chunk) * ARGS.chunk
    best = {name: float("inf") for name in runs}
    for round_index in range(ARGS.rounds):
        print(f"round {round_index + 1}: load average {os.getloadavg()[0]:.2f}")
        for name, run in runs.items():
            seconds = _stream(run, keys)
            best[name] = min(best[name], seconds)
            print(f"  {name:32s} {done * samples_per_walk / seconds:.3e} samples/s ({seconds:.2f} s)")
    print(f"best of {ARGS.rounds}, {done} walks ({done * samples_per_walk:.3e} samples) each:")
    for name, seconds in best.items():
        rate = done * samples_per_walk / seconds
        print(f"  {name:32s} {rate:.3e} samples/s   (walks/s: {done / seconds:.1f})")
    rate = done * samples_per_walk / min(best.values())
    print(f"peak RSS: {peak_rss_mib():.0f} MiB (before the first call: {rss_before:.0f} MiB)")
    print(f"target >= 1e6 samples/s (best row): {'met' if rate >= 1e6 else 'NOT met'}")


if __name__ == "__main__":
    main()
