"""Benchmark: the paper's 3-state residual-bias UKF over many walks.

Measures filter steps per second (walks × samples / wall time) of

- pdrjax ``track_residual_bias`` vmapped over walks, closed-form path (the default; sharded over the host
  devices, and as the plain ``jit(vmap)`` on one device that a user's call gets) and generic path
  (`pdrjax.filters.ukf_filter`);
- dynamax's ``unscented_kalman_filter`` vmapped over walks (a JAX UKF);
- filterpy's ``UnscentedKalmanFilter`` (per-step Python), one walk at a time;

on the same simulated data (a sensor tumbling about a wandering axis, a drifting bias, 0.5 µT noise,
50 µT field), with the same sigma points (Julier, κ = 0) and noises, in one run. Slow baselines are timed
on a subset of walks (and filterpy on a shorter prefix) and reported as steps/s; the agreement of every
implementation's final bias estimate with pdrjax's (on the walks they share) is printed beside its speed.
Compile time is reported separately; every row is compiled first and then timed in ``--rounds``
interleaved rounds (default 3), best of each, with the load average printed before each round. The speed rows return the filtered
means only (dynamax is asked for ``filtered_means`` alone); a second pdrjax row returns the full
`BiasTrack` (covariances, corrected field, NIS, flags), whose writing dominates at this size.

Run: ``.venv/bin/python benchmarks/bench_ukf.py`` (defaults: 2000 walks × 5000 samples, float32).
Options: ``--walks``, ``--samples``, ``--dtype float32|float64``, ``--dynamax-walks``, ``--generic-walks``,
``--filterpy-samples``; ``--c-reference FILE.c`` times a hand-vectorised C filter of the same model in the
same rounds (compiled with gcc; it reports its own steps/s, on its own random data of the same sizes).
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import tempfile
import time


def parse_args():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--walks", type=int, default=2000)
    parser.add_argument("--samples", type=int, default=5000)
    parser.add_argument("--dtype", choices=["float32", "float64"], default="float32")
    parser.add_argument("--generic-walks", type=int, default=200)
    parser.add_argument("--dynamax-walks", type=int, default=200)
    parser.add_argument("--filterpy-samples", type=int, default=2000)
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds (best of each is reported)")
    parser.add_argument(
        "--c-reference",
        default=None,
        help="a hand-vectorised C filter of the same model to time in the same rounds: a .c source (compiled "
        "here with gcc -O3 -march=native -ffast-math -fopenmp) or a binary; it is run as `BINARY WALKS "
        "SAMPLES` and must print its filter steps/s",
    )
    parser.add_argument(
        "--devices",
        type=int,
        default=os.cpu_count(),
        help="host CPU devices to shard the walk axis over (one per core; 1 = a single device)",
    )
    parser.add_argument(
        "--pool",
        type=int,
        default=os.cpu_count(),
        help="XLA:CPU thread-pool size (PJRT_NPROC). pdrjax's import-time default on jaxlib 0.10 is 8, a "
        "guard against a batched-LAPACK deadlock; the closed-form filter uses no LAPACK, and on 2 cores the "
        "oversized pool measured 1.6x slower, so the benchmark uses one thread per core unless told otherwise",
    )
    return parser.parse_args()


ARGS = parse_args()
os.environ.setdefault("PJRT_NPROC", str(ARGS.pool))
# One XLA host device per core: the walk axis is sharded over them (JAX's own scale-out, no job system).
os.environ["XLA_FLAGS"] = (
    f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={ARGS.devices}"
)
import jax  # noqa: E402  (flags and x64 must be configured before JAX starts)

jax.config.update("jax_enable_x64", ARGS.dtype == "float64")
import jax.numpy as jnp  # noqa: E402
import jax.random as jr  # noqa: E402
import numpy as np  # noqa: E402

from pdrjax import geometry  # noqa: E402
from pdrjax.magnetics import residual_bias_model, track_residual_bias  # noqa: E402

FIELD_UT, NOISE_UT, PROCESS_STD, INITIAL_STD = 50.0, 0.5, 0.01, 5.0


def simulate(key, num_samples, dtype):
    """Corrected-field samples of one walk (body frame) with a random-walk bias."""
    k_rate, k_q, k_w, k_noise = jr.split(key, 4)
    rates = jnp.cumsum(0.05 * jr.normal(k_rate, (num_samples, 3), dtype), axis=0) + jnp.array(
        [[0.6, -0.4, 0.8]], dtype
    )

    def step(q, omega):
        q = geometry.quat_propagate(q, omega, 0.02)
        return q, q

    _, quats = jax.lax.scan(step, geometry.random_quaternion(key=k_q).astype(dtype), rates)
    field_nav = jnp.array([0.0, 34.7, -36.0], dtype) * (FIELD_UT / float(np.hypot(34.7, 36.0)))
    field = geometry.quat_rotate(
        geometry.quat_conjugate(quats), jnp.broadcast_to(field_nav, (num_samples, 3))
    )
    bias = 3.0 * jr.normal(k_w, (1, 3), dtype) + jnp.cumsum(
        PROCESS_STD * jr.normal(k_w, (num_samples, 3), dtype), 0
    )
    return field + bias + NOISE_UT * jr.normal(k_noise, (num_samples, 3), dtype)


def walk_sharding(num_walks):
    """Shard the leading (walk) axis over the host devices when it divides evenly, else None."""
    devices = jax.devices()
    if len(devices) < 2 or num_walks % len(devices):
        return None
    mesh = jax.sharding.Mesh(np.array(devices), ("walks",))
    return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("walks"))


def sharded_jit(fn, samples):
    """jit(vmap(fn)) with the walk axis sharded over the devices; returns the function and its input."""
    sharding = walk_sharding(samples.shape[0])
    if sharding is None:
        return jax.jit(jax.vmap(fn)), samples
    return jax.jit(jax.vmap(fn), in_shardings=sharding, out_shardings=sharding), jax.device_put(
        samples, sharding
    )


def timed(fn, *args):
    start = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return out, time.perf_counter() - start


def prepare_pdrjax(samples, implementation, means_only=False, shard=True):
    """The vmapped pdrjax filter, compiled: ``(fn, input, compile seconds)``; ``means_only`` returns just
    the bias track (as dynamax is asked to); ``shard=False`` is the plain ``jit(vmap)`` a user's call gets
    (one device)."""

    def run(batch):
        track = track_residual_bias(
            batch,
            reference_field=FIELD_UT,
            process_std_uT=PROCESS_STD,
            measurement_std_uT=NOISE_UT,
            initial_std_uT=INITIAL_STD,
            implementation=implementation,
        )
        return track.bias_uT if means_only else track

    fn, samples = sharded_jit(run, samples) if shard else (jax.jit(jax.vmap(run)), samples)
    _, first = timed(fn, samples)
    _, steady = timed(fn, samples)
    return fn, samples, first - steady


def prepare_dynamax(samples):
    from dynamax.nonlinear_gaussian_ssm import ParamsNLGSSM, UKFHyperParams, unscented_kalman_filter

    model, observation = residual_bias_model(
        reference_field=FIELD_UT, process_std_uT=PROCESS_STD, measurement_std_uT=NOISE_UT, dtype=samples.dtype
    )
    num_samples = samples.shape[1]
    emissions = jnp.broadcast_to(observation, (num_samples, 1))
    # dynamax conditions first, then predicts: its initial state is pdrjax's after one identity prediction.
    params = ParamsNLGSSM(
        initial_mean=jnp.zeros(3, samples.dtype),
        initial_covariance=INITIAL_STD**2 * jnp.eye(3, dtype=samples.dtype) + model.process_cov,
        dynamics_function=lambda w, u: w,
        dynamics_covariance=model.process_cov,
        emission_function=model.measurement,
        emission_covariance=model.measurement_cov,
    )
    hyper = UKFHyperParams(alpha=1.0, beta=0.0, kappa=0.0)  # = Julier's scheme with κ = 0

    def run(walk):
        return unscented_kalman_filter(
            params, emissions, hyper, inputs=walk, output_fields=["filtered_means"]
        ).filtered_means

    fn, samples = sharded_jit(run, samples)
    _, first = timed(fn, samples)
    _, steady = timed(fn, samples)
    return fn, samples, first - steady


def bench_filterpy(walk):
    from filterpy.kalman import JulierSigmaPoints, UnscentedKalmanFilter

    model, observation = residual_bias_model(
        reference_field=FIELD_UT, process_std_uT=PROCESS_STD, measurement_std_uT=NOISE_UT, dtype=jnp.float64
    )
    ukf = UnscentedKalmanFilter(
        dim_x=3,
        dim_z=1,
        dt=1.0,
        fx=lambda w, dt: w,
        hx=lambda w, m: np.array([np.sum((m - w) ** 2)]),
        points=JulierSigmaPoints(3, kappa=0.0),
    )
    ukf.x, ukf.P = np.zeros(3), INITIAL_STD**2 * np.eye(3)
    ukf.Q, ukf.R = np.asarray(model.process_cov), np.asarray(model.measurement_cov)
    z = np.asarray(observation, np.float64)
    start = time.perf_counter()
    for m in np.asarray(walk, np.float64):
        ukf.predict()
        ukf.update(z, m=m)
    return ukf.x.copy(), time.perf_counter() - start


def prepare_c_reference(path: str) -> str:
    """The C reference's binary: ``path`` itself, or ``path`` (a ``.c`` source) compiled into a temporary
    folder."""
    if not path.endswith(".c"):
        return path
    binary = os.path.join(tempfile.mkdtemp(prefix="pdrjax-bench-ukf-"), "ukf_reference")
    command = ["gcc", "-O3", "-march=native", "-ffast-math", "-fopenmp", path, "-o", binary, "-lm"]
    print("compiling the C reference:", " ".join(command))
    subprocess.run(command, check=True)
    return binary


def run_c_reference(binary: str, walks: int, num_samples: int) -> float:
    """Steps/s the C reference reports for ``walks`` x ``num_samples`` (it times its own filter loop)."""
    out = subprocess.run([binary, str(walks), str(num_samples)], check=True, capture_output=True, text=True)
    return float(out.stdout.split()[-1])


def main():
    dtype = jnp.float32 if ARGS.dtype == "float32" else jnp.float64
    walks, num_samples = ARGS.walks, ARGS.samples
    print(
        f"machine: {platform.machine()} {platform.processor() or ''}, {os.cpu_count()} cores, jax {jax.__version__}"
    )
    print(f"devices: {jax.devices()} (walk axis sharded over them when it divides evenly)")
    print(f"XLA:CPU pool: PJRT_NPROC={os.environ['PJRT_NPROC']}")
    print(f"data: {walks} walks x {num_samples} samples, {ARGS.dtype}; Julier sigma points (kappa = 0)")
    samples = jax.block_until_ready(
        jax.jit(jax.vmap(lambda k: simulate(k, num_samples, dtype)))(jr.split(jr.PRNGKey(0), walks))
    )

    # Every row compiled first, then timed in interleaved rounds (best of each): a load spike on the
    # shared machine hits one round, not one row.
    prepared = {}  # name: (fn, input, walks, samples, compile s)
    prepared["pdrjax closed-form (vmap)"] = (
        *prepare_pdrjax(samples, "closed_form", True),
        walks,
        num_samples,
    )
    if len(jax.devices()) > 1:
        prepared["pdrjax closed-form, plain jit(vmap), 1 device"] = (
            *prepare_pdrjax(samples, "closed_form", True, shard=False),
            walks,
            num_samples,
        )
    prepared["pdrjax closed-form, full BiasTrack output"] = (
        *prepare_pdrjax(samples, "closed_form"),
        walks,
        num_samples,
    )
    sub = min(ARGS.generic_walks, walks)
    prepared["pdrjax generic ukf_filter (vmap)"] = (
        *prepare_pdrjax(samples[:sub], "generic", True),
        sub,
        num_samples,
    )
    sub = min(ARGS.dynamax_walks, walks)
    try:
        prepared["dynamax unscented_kalman_filter (vmap)"] = (
            *prepare_dynamax(samples[:sub]),
            sub,
            num_samples,
        )
    except ImportError:
        print("dynamax not installed: pip install dynamax (make bench installs it)")
    prefix = min(ARGS.filterpy_samples, num_samples)
    filterpy_name = "filterpy UnscentedKalmanFilter (1 walk, Python)"
    best = {name: float("inf") for name in [*prepared, filterpy_name]}
    c_binary = prepare_c_reference(ARGS.c_reference) if ARGS.c_reference else None
    c_rate = 0.0
    outputs = {}
    for round_index in range(ARGS.rounds):
        print(f"round {round_index + 1}: load average {os.getloadavg()[0]:.2f}")
        for name, (fn, data, *_rest) in prepared.items():
            outputs[name], seconds = timed(fn, data)
            best[name] = min(best[name], seconds)
        final, seconds = bench_filterpy(samples[0, :prefix])
        best[filterpy_name] = min(best[filterpy_name], seconds)
        if c_binary:
            c_rate = max(c_rate, run_c_reference(c_binary, walks, num_samples))

    reference = np.asarray(outputs["pdrjax closed-form (vmap)"][:, -1])
    rows = []
    for name, (_fn, _data, compile_s, w, t) in prepared.items():
        out = outputs[name]
        final_bias = np.asarray((out.bias_uT if hasattr(out, "bias_uT") else out)[:, -1])
        diff = float(np.max(np.abs(final_bias - reference[:w])))
        rows.append((name, w, t, best[name], compile_s, diff))
    short_fn, short_data, _ = prepare_pdrjax(samples[:1, :prefix], "closed_form")
    short, _ = timed(short_fn, short_data)
    diff = float(np.max(np.abs(final - np.asarray(short.bias_uT[0, -1]))))
    rows.append((filterpy_name, 1, prefix, best[filterpy_name], 0.0, diff))
    del outputs

    print()
    print(
        f"best of {ARGS.rounds} rounds:\n{'implementation':50s} {'walks':>6s} {'samples':>8s} {'seconds':>9s} {'steps/s':>11s} "
        f"{'compile s':>9s} {'max |dw| vs pdrjax (uT)':>24s}"
    )
    rates = {}
    for name, w, t, seconds, compile_s, diff in rows:
        rate = w * t / seconds
        rates[name] = rate
        print(f"{name:50s} {w:6d} {t:8d} {seconds:9.3f} {rate:11.3e} {compile_s:9.2f} {diff:24.2e}")
    if c_binary:
        print(
            f"{'C reference (' + os.path.basename(ARGS.c_reference) + ', its own timing)':50s} {walks:6d} "
            f"{num_samples:8d} {walks * num_samples / c_rate:9.3f} {c_rate:11.3e}"
        )
    ours = rates["pdrjax closed-form (vmap)"]
    print()
    print(f"target >= 2e7 steps/s: {ours:.3e} -> {'met' if ours >= 2e7 else 'NOT met'}")
    if c_binary:
        plain = rates.get("pdrjax closed-form, plain jit(vmap), 1 device", ours)
        for label, rate in [("plain jit(vmap)", plain), ("sharded", ours)]:
            print(
                f"vs the C reference, pdrjax {label}: {rate / c_rate:.3f}x (target >= 0.25x on the plain path)"
            )
    for name, factor in [
        ("filterpy UnscentedKalmanFilter (1 walk, Python)", 2000),
        ("dynamax unscented_kalman_filter (vmap)", 10),
    ]:
        if name in rates:
            ratio = ours / rates[name]
            print(
                f"vs {name.split(' ')[0]}: {ratio:,.0f}x (target >= {factor}x) -> {'met' if ratio >= factor else 'NOT met'}"
            )


if __name__ == "__main__":
    main()
