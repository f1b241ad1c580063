"""Benchmark: simulating many walks of the default (paper) scenario.

Measures simulated samples per second (walks × samples per walk / wall time) and the peak resident memory
of ``jax.vmap(lambda k: simulate(scenario, key=k))`` over keys, streamed in chunks of walks so that memory
stays bounded, with the walk axis sharded over one XLA host device per core. The default scenario is a
30 s calibration in the air, a 2 s transition, 10 s still and a 340 s window for the 350 m lap at 100 Hz
(38 200 samples per walk). Compile time is reported separately. There is no external baseline: the
target is the issue's (≥ 1e6 samples/s on the 2-core CPU).

Run: ``.venv/bin/python benchmarks/bench_sim.py`` (defaults: 1000 walks, chunks of 50, float32).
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


def main():
    scenario = Scenario()
    samples_per_walk = scenario.num_samples
    devices = jax.devices()
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, jax {jax.__version__}, devices {len(devices)}"
    )
    print(
        f"scenario: default (paper), {scenario.fs:.0f} Hz, {samples_per_walk} samples/walk; "
        f"{ARGS.walks} walks in chunks of {ARGS.chunk}; {ARGS.dtype}"
    )
    sharding = None
    if len(devices) > 1 and ARGS.chunk % len(devices) == 0:
        mesh = jax.sharding.Mesh(np.array(devices), ("walks",))
        sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("walks"))
    batched = jax.vmap(lambda k: simulate(scenario, key=k))
    run = (
        jax.jit(batched)
        if sharding is None
        else jax.jit(batched, in_shardings=sharding, out_shardings=sharding)
    )

    keys = jr.split(jr.PRNGKey(0), ARGS.walks)
    rss_before = peak_rss_mib()
    start = time.perf_counter()
    jax.block_until_ready(run(keys[: ARGS.chunk]))
    first = time.perf_counter() - start

    done, elapsed = 0, 0.0
    for begin in range(0, ARGS.walks - ARGS.chunk + 1, ARGS.chunk):
        chunk = keys[begin : begin + ARGS.chunk]
        start = time.perf_counter()
        out = jax.block_until_ready(run(chunk))
        elapsed += time.perf_counter() - start
        done += ARGS.chunk
        del out
    rate = done * samples_per_walk / elapsed
    print(f"compile + first chunk: {first:.2f} s")
    print(f"steady state: {done} walks ({done * samples_per_walk:.3e} samples) in {elapsed:.2f} s")
    print(f"samples/s: {rate:.3e}   (walks/s: {done / elapsed:.1f})")
    print(f"peak RSS: {peak_rss_mib():.0f} MiB (before the first call: {rss_before:.0f} MiB)")
    print(f"target >= 1e6 samples/s: {'met' if rate >= 1e6 else 'NOT met'}")


if __name__ == "__main__":
    main()
