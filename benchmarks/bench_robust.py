"""Benchmark: the cost of the disturbance-aware heading (issue 8) against Eq. 33 and a NumPy loop.

What is measured (one run, same machine, walks of the paper's scenario with the dipoles x ``--scale``):

- **pipeline, Eq. 33 vs robust**: ``pdrjax.study.montecarlo._run_batch`` (the vmapped pipeline that
  `monte_carlo` runs) for the ``online`` scheme on ``--walks`` pre-simulated walks, with
  ``PdrParams(fusion=Eq33())`` and ``PdrParams(fusion=Robust())``, after a warm-up call each (compile
  time printed separately): walks/s.
- **heading filter alone**: ``pdrjax.pdr.heading_filter`` vmapped over the walks' gyro and magnetic
  headings (from `robust_heading`), against a per-sample NumPy loop of the same filter
  (`numpy_heading_filter`, float64) on the first walk: samples/s and the largest heading difference.

Run (from the repository root)::

    .venv/bin/python benchmarks/bench_robust.py                  # 20 walks, dipoles x 10, float64
    .venv/bin/python benchmarks/bench_robust.py --walks 50 --precision float32
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def numpy_heading_filter(gyro, mag, trusted, fs, initial_heading, p):
    """The filter of `pdrjax.pdr.robust_heading` written as a plain per-sample loop (the baseline)."""
    import numpy as np

    def wrap(a):
        return (a + np.pi) % (2 * np.pi) - np.pi

    dt = 1.0 / fs
    q_heading, q_bias = p["gyro"] ** 2 * dt, p["walk"] ** 2 * dt
    r, sigma2 = p["sigma"] ** 2 * p["corr"] / dt, p["sigma"] ** 2
    cap, reacquire = p["cap"] * dt, p["reacquire"] / dt
    heading, bias, p00, p01, p11, run = initial_heading, 0.0, p["initial"] ** 2, 0.0, p["bias0"] ** 2, 0.0
    out = np.empty(gyro.size)
    previous = gyro[0]
    for k in range(gyro.size):
        turn, previous = wrap(gyro[k] - previous), gyro[k]
        prior = wrap(heading + turn - bias * dt)
        q00 = p00 - 2 * dt * p01 + dt * dt * p11 + q_heading
        q01, q11 = p01 - dt * p11, p11 + q_bias
        nu = wrap(mag[k] - prior)
        reacq = trusted[k] and run >= reacquire
        if reacq:
            q00, q01 = max(q00, nu * nu), 0.0
        s, nis = q00 + r, nu * nu / (q00 + sigma2)
        use = trusted[k] and (nis < p["gate"] or reacq)
        k0, k1 = q00 / s, q01 / s
        wanted = k0 * nu
        scale = 1.0 if wanted == 0 else min(1.0, cap / abs(wanted))
        k0, k1 = (scale * k0, k1 if scale == 1.0 else 0.0) if use else (0.0, 0.0)
        p00, p01, p11 = (
            (1 - k0) ** 2 * q00 + k0 * k0 * r,
            (1 - k0) * (q01 - k1 * q00) + k0 * k1 * r,
            q11 - 2 * k1 * q01 + k1 * k1 * q00 + k1 * k1 * r,
        )
        run = run + 1 if (trusted[k] and not use) else (0.0 if use and nis < p["gate"] else run)
        heading, bias = wrap(prior + k0 * nu), bias + k1 * nu
        out[k] = heading
    return out


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--walks", type=int, default=20)
    parser.add_argument("--scale", type=float, default=10.0)
    parser.add_argument("--precision", choices=("float32", "float64"), default="float64")
    args = parser.parse_args()

    import jax

    jax.config.update("jax_enable_x64", args.precision == "float64")
    import jax.numpy as jnp
    import numpy as np

    from pdrjax import geometry
    from pdrjax.pdr import (
        Eq33,
        HeadingFilterParams,
        PdrParams,
        Robust,
        fit_calibration,
        heading_filter,
        robust_heading,
    )
    from pdrjax.sim import Scenario
    from pdrjax.study.montecarlo import _run_batch, _simulate_batch, _stack_points, walk_keys

    scenario = Scenario(disturbance_scale=args.scale)
    recordings, _ = _simulate_batch(scenario, walk_keys(0, 0, args.walks))
    jax.block_until_ready(recordings)
    samples = recordings.t.shape[1]
    print(f"{platform.processor() or platform.machine()}, jax {jax.__version__}, {args.precision}")
    print(f"{args.walks} walks x {samples} samples, dipoles x {args.scale}")

    for fusion in (Eq33(), Robust()):
        # One parameter point with this heading fusion (its values unbatched, as monte_carlo runs it).
        params, axes = _stack_points([PdrParams(fusion=fusion)])
        start = time.perf_counter()
        jax.block_until_ready(_run_batch(recordings, params, ("online",), scenario.max_steps, axes))
        first = time.perf_counter() - start
        start = time.perf_counter()
        jax.block_until_ready(_run_batch(recordings, params, ("online",), scenario.max_steps, axes))
        steady = time.perf_counter() - start
        print(
            f"pipeline online, fusion={fusion.name:6s}: {args.walks / steady:7.2f} walks/s (compile {first - steady:.1f} s)"
        )

    # The filter alone: headings of every walk from robust_heading (outside the timing).
    one = [jax.tree.map(lambda x, i=i: x[i], recordings) for i in range(args.walks)]
    outs = [robust_heading(r, fit_calibration(r)) for r in one]
    gyro = jnp.stack([o.gyro_heading_rad for o in outs])
    mag = jnp.stack([o.mag_heading_rad for o in outs])
    trusted = jnp.stack([~o.disturbance.disturbed for o in outs])
    initial = jnp.stack([o.heading_rad[0] for o in outs])
    fs = float(np.asarray(one[0].fs))
    vmapped = jax.jit(jax.vmap(lambda g, m, k, h: heading_filter(g, m, k, fs, initial_heading=h).heading_rad))
    jax.block_until_ready(vmapped(gyro, mag, trusted, initial))
    start = time.perf_counter()
    batched = jax.block_until_ready(vmapped(gyro, mag, trusted, initial))
    steady = time.perf_counter() - start
    print(f"heading_filter vmapped: {args.walks * samples / steady / 1e6:7.2f} M samples/s")

    p = HeadingFilterParams()
    baseline = {
        "gyro": p.gyro_noise_rad_sqrt_s,
        "walk": p.bias_walk_rad_s_sqrt_s,
        "bias0": p.initial_bias_std_rad_s,
        "sigma": p.mag_heading_std_rad,
        "corr": p.mag_correlation_s,
        "gate": p.innovation_gate,
        "reacquire": p.reacquire_s,
        "cap": p.max_correction_rad_s,
        "initial": float(np.deg2rad(10.0)),
    }
    start = time.perf_counter()
    reference = numpy_heading_filter(
        np.asarray(gyro[0], float),
        np.asarray(mag[0], float),
        np.asarray(trusted[0]),
        fs,
        float(initial[0]),
        baseline,
    )
    loop = time.perf_counter() - start
    difference = np.degrees(
        np.abs(np.asarray(geometry.angle_diff(batched[0], jnp.asarray(reference, batched.dtype))))
    )
    print(f"numpy per-sample loop:  {samples / loop / 1e6:7.2f} M samples/s (one walk)")
    speedup = (args.walks * samples / steady) / (samples / loop)
    print(f"speed-up {speedup:.0f}x; max |heading difference| {difference.max():.2e} deg")


if __name__ == "__main__":
    main()
