"""Benchmark: batched ellipsoid calibration, pdrjax against scipy and a numpy algebraic fit.

What is measured (same machine, same simulated sessions for every method; ``--repeats`` interleaved
rounds, default 3, each timing pdrjax, numpy and scipy once, the fastest round of each reported, and the
load average printed):

- **pdrjax**: ``jax.jit(jax.vmap(lambda m: fit_ellipsoid(m, reference_field=50.0)))`` over all sessions at
  once. The first call (compile + run) is timed before the rounds, the steady-state calls in them
  (``jax.block_until_ready``); compile time = first − steady, refined fits/s = sessions / steady time.
- **scipy**: ``scipy.optimize.least_squares(method="lm")``, one session at a time, on the *same* problem
  as pdrjax: the radial residual ``r_i = |S (u_i − c)| − 1`` in normalised coordinates
  ``u = (m − mean) / scale`` (unit RMS radius), the same 9 parameters (``c``, then S's entries xx, yy, zz,
  xy, xz, yz), the same algebraic start, an analytic Jacobian, ``ftol = xtol = gtol = 1.5e-8``
  (≈ sqrt(float64 eps), pdrjax's float64 default tolerance). If fitting every session would take more
  than about two minutes, a subset is timed and fits/s is computed from it (the output says how many).
- **numpy algebraic**: the closed-form quadric fit (linear least squares of
  ``[x², y², z², 2xy, 2xz, 2yz, 2x, 2y, 2z] · θ = 1`` on the normalised samples, centre = −M⁻¹v,
  shape = M / (1 + cᵀ M c), S = sqrtm via eigh), one session at a time, without refinement.

Every result is mapped to the physical gauge of `pdrjax.magnetics.fit_ellipsoid` with a reference field:
``A`` symmetric positive definite with ``|A (m − b)| = 50 µT``, whose truth is ``A = (D Dᵀ)^(-1/2)`` and
``b = errors.b``. Accuracy is the median and 95th percentile over successful fits of ``|b − b_true|``
(µT) and of ``‖A − A_true‖_F / ‖A_true‖_F``; failed fits are counted separately.

Simulated data: each session draws its own error set (`pdrjax.magnetics.sample_errors`), a 50 µT field in
directions uniform on the full sphere, and isotropic Gaussian noise of 0.4 µT per axis; fixed seed.

Run (from the repository root)::

    .venv/bin/python benchmarks/bench_ellipsoid.py
    .venv/bin/python benchmarks/bench_ellipsoid.py --sessions 1000 --samples 1000 --dtype float32
    .venv/bin/python benchmarks/bench_ellipsoid.py --scipy-sessions 200   # time scipy on a subset

The baselines always compute in float64 (numpy); ``--dtype`` selects pdrjax's (and the simulation's)
precision. Target (issue 16): pdrjax ≥ 30× scipy's refined fits/s at equal or better accuracy.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

# Run from a checkout without installing: make the repository's pdrjax importable.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

FIELD_UT = 50.0
NOISE_UT = 0.4
SCIPY_TOL = 1.5e-8
SCIPY_BUDGET_S = 120.0  # fit every session with scipy if that is estimated to take less than this
SCIPY_SUBSET = 200  # otherwise time this many
SPEEDUP_TARGET = 30.0
ACCURACY_SLACK = 1.01  # "equal accuracy": within 1 % of scipy's statistic (both minimise the same cost)


def _parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sessions", type=int, default=1000, help="number of calibration sessions")
    parser.add_argument("--samples", type=int, default=1000, help="readings per session")
    parser.add_argument("--dtype", choices=("float64", "float32"), default="float64", help="pdrjax precision")
    parser.add_argument(
        "--scipy-sessions",
        type=int,
        default=None,
        help=f"sessions to fit with scipy (default: all if estimated under {SCIPY_BUDGET_S:.0f} s, "
        f"else {SCIPY_SUBSET})",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--repeats",
        type=int,
        default=3,
        help="rounds: each times pdrjax (compiled), numpy and scipy once, interleaved; the best of each is reported",
    )
    return parser.parse_args(argv)


# x64 and the thread pool must be set before any jax array exists: parse the arguments, then import.
ARGS = _parse_args(None) if __name__ == "__main__" else None
import pdrjax  # noqa: E402, F401  (importing pdrjax applies its jaxlib thread-pool work-around)

POOL_WORKAROUND = f"PJRT_NPROC={os.environ['PJRT_NPROC']}" if "PJRT_NPROC" in os.environ else None

import jax  # noqa: E402

if ARGS is not None and ARGS.dtype == "float64":
    jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import jax.random as jr  # noqa: E402
import numpy as np  # noqa: E402
import optimistix  # noqa: E402
import scipy  # noqa: E402
import scipy.optimize  # noqa: E402

from pdrjax.magnetics import fit_ellipsoid, sample_errors  # noqa: E402

_SYM_ROWS = np.array([0, 1, 2, 0, 0, 1])
_SYM_COLS = np.array([0, 1, 2, 1, 2, 2])


# --------------------------------------------------------------------------------------------------------
# data


def simulate(
    num_sessions: int, num_samples: int, seed: int, dtype
) -> tuple[jax.Array, np.ndarray, np.ndarray, np.ndarray]:
    """Readings ``(N, T, 3)`` µT (on device, and a numpy copy), true ``A (N, 3, 3)`` and ``b (N, 3)``.

    Drawn in ``dtype``, so a float32 run fits different (equally distributed) sessions than a float64
    run with the same seed. The truth is numpy float64: ``A = (D Dᵀ)^(-1/2)``, ``b = errors.b``.
    """

    def session(key):
        k_err, k_dir, k_noise = jr.split(key, 3)
        errors = sample_errors(key=k_err, dtype=dtype)
        directions = jr.normal(k_dir, (num_samples, 3), dtype)
        directions = directions / jnp.linalg.norm(directions, axis=-1, keepdims=True)
        noise = NOISE_UT * jr.normal(k_noise, (num_samples, 3), dtype)
        return errors.distort(FIELD_UT * directions) + noise, errors.D, errors.b

    keys = jr.split(jr.PRNGKey(seed), num_sessions)
    readings, D, b = jax.block_until_ready(jax.jit(jax.vmap(session))(keys))
    D, b = np.asarray(D, np.float64), np.asarray(b, np.float64)
    A_true = np.stack([_spd_power(d @ d.T, -0.5) for d in D])
    return readings, np.asarray(readings), A_true, b


def _spd_power(matrix: np.ndarray, power: float) -> np.ndarray:
    eigenvalues, eigenvectors = np.linalg.eigh(matrix)
    return (eigenvectors * eigenvalues**power) @ eigenvectors.T


# --------------------------------------------------------------------------------------------------------
# numpy / scipy baselines (float64), sharing pdrjax's normalisation, parameters and gauge


def _symmetric(entries: np.ndarray) -> np.ndarray:
    """(6,) entries (xx, yy, zz, xy, xz, yz) -> symmetric (3, 3)."""
    xx, yy, zz, xy, xz, yz = entries
    return np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])


def normalise(samples: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Centre on the mean and scale to unit RMS radius: ``u = (m − mean) / scale``."""
    mean = samples.mean(axis=0)
    centred = samples - mean
    scale = float(np.sqrt(np.mean(np.sum(centred**2, axis=1))))
    return centred / scale, mean, scale


def algebraic_fit(u: np.ndarray) -> tuple[np.ndarray, bool]:
    """Closed-form quadric ``uᵀ M u + 2 vᵀ u = 1`` -> normalised params (c, S entries) and success flag."""
    x, y, z = u.T
    design = np.stack([x * x, y * y, z * z, 2 * x * y, 2 * x * z, 2 * y * z, 2 * x, 2 * y, 2 * z], axis=1)
    theta = np.linalg.lstsq(design, np.ones(len(u)), rcond=None)[0]
    quadric, linear = _symmetric(theta[:6]), theta[6:]
    centre = -np.linalg.solve(quadric, linear)
    eigenvalues, eigenvectors = np.linalg.eigh(quadric / (1.0 + centre @ quadric @ centre))
    ok = bool(np.all(eigenvalues > 0) and np.all(np.isfinite(centre)))
    if not ok:  # not an ellipsoid: the unit sphere at the origin, as pdrjax does
        return np.array([0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0]), False
    shape = (eigenvectors * np.sqrt(eigenvalues)) @ eigenvectors.T
    return np.concatenate([centre, shape[_SYM_ROWS, _SYM_COLS]]), True


def radial_residual(params: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``|S (u_i − c)| − 1``, the residual pdrjax minimises."""
    corrected = (u - params[:3]) @ _symmetric(params[3:])
    return np.sqrt(np.sum(corrected**2, axis=1)) - 1.0


def radial_jacobian(params: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Analytic Jacobian of `radial_residual`, ``(T, 9)``."""
    shape = _symmetric(params[3:])
    w = u - params[:3]
    y = w @ shape  # = S w, S symmetric
    unit = y / np.sqrt(np.sum(y**2, axis=1))[:, None]
    jac = np.empty((len(u), 9))
    jac[:, :3] = -(unit @ shape)
    jac[:, 3:6] = unit * w
    jac[:, 6] = unit[:, 0] * w[:, 1] + unit[:, 1] * w[:, 0]
    jac[:, 7] = unit[:, 0] * w[:, 2] + unit[:, 2] * w[:, 0]
    jac[:, 8] = unit[:, 1] * w[:, 2] + unit[:, 2] * w[:, 1]
    return jac


def to_physical(params: np.ndarray, mean: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Normalised (c, S) -> physical ``A`` (SPD, ``|A (m − b)| = 50``) and ``b`` µT."""
    eigenvalues, eigenvectors = np.linalg.eigh(_symmetric(params[3:]))
    spd = (eigenvectors * np.abs(eigenvalues)) @ eigenvectors.T  # the residual sees S² only
    return spd * (FIELD_UT / scale), mean + scale * params[:3]


def run_numpy(readings: np.ndarray) -> dict:
    """Algebraic fit of every session, one at a time."""
    n = len(readings)
    A, b, ok = np.empty((n, 3, 3)), np.empty((n, 3)), np.empty(n, bool)
    start = time.perf_counter()
    for i, samples in enumerate(readings):
        u, mean, scale = normalise(samples)
        params, ok[i] = algebraic_fit(u)
        A[i], b[i] = to_physical(params, mean, scale)
    elapsed = time.perf_counter() - start
    return {"A": A, "b": b, "ok": ok, "seconds": elapsed, "timed": n}


def _scipy_one(samples: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool, int]:
    u, mean, scale = normalise(samples)
    start, _ = algebraic_fit(u)
    result = scipy.optimize.least_squares(
        radial_residual,
        start,
        jac=radial_jacobian,
        method="lm",
        ftol=SCIPY_TOL,
        xtol=SCIPY_TOL,
        gtol=SCIPY_TOL,
        args=(u,),
    )
    A, b = to_physical(result.x, mean, scale)
    ok = bool(result.status > 0 and np.all(np.isfinite(result.x)))
    return A, b, ok, int(result.nfev)


def run_scipy(readings: np.ndarray, requested: int | None) -> dict:
    """scipy LM, one session at a time, on all sessions or on a subset (see module docstring)."""
    n = len(readings)
    A, b, ok, nfev = np.empty((n, 3, 3)), np.empty((n, 3)), np.zeros(n, bool), np.zeros(n, int)
    probe = min(n, 20) if requested is None else min(n, requested)
    elapsed = 0.0
    target = probe
    i = 0
    while i < target:
        start = time.perf_counter()
        A[i], b[i], ok[i], nfev[i] = _scipy_one(readings[i])
        elapsed += time.perf_counter() - start
        i += 1
        if requested is None and i == probe:  # decide from the first fits how many to time
            target = n if elapsed / probe * n <= SCIPY_BUDGET_S else min(n, max(probe, SCIPY_SUBSET))
    return {"A": A[:i], "b": b[:i], "ok": ok[:i], "nfev": nfev[:i], "seconds": elapsed, "timed": i}


# --------------------------------------------------------------------------------------------------------
# pdrjax


PDRJAX_FIT = jax.jit(jax.vmap(lambda m: fit_ellipsoid(m, reference_field=FIELD_UT)))
"""The user's path: one ``jit(vmap)`` of `fit_ellipsoid` over the sessions (compiled once per shape)."""


def compile_pdrjax(readings: jax.Array) -> float:
    """The first call's time (compile + run)."""
    start = time.perf_counter()
    jax.block_until_ready(PDRJAX_FIT(readings))
    return time.perf_counter() - start


def run_pdrjax(readings: jax.Array, first: float) -> dict:
    """One steady-state call of the vmapped fit on all sessions."""
    start = time.perf_counter()
    result = jax.block_until_ready(PDRJAX_FIT(readings))
    steady = time.perf_counter() - start
    return {
        "A": np.asarray(result.A, np.float64),
        "b": np.asarray(result.b, np.float64),
        "ok": np.asarray(result.ok),
        "seconds": steady,
        "first_call": first,
        "timed": len(readings),
        "num_steps": np.asarray(result.num_steps),
    }


# --------------------------------------------------------------------------------------------------------
# report


def accuracy(run: dict, A_true: np.ndarray, b_true: np.ndarray, sessions: slice) -> dict:
    """Error statistics over the successful fits among ``sessions``."""
    ok = run["ok"][sessions]
    A, b = run["A"][sessions][ok], run["b"][sessions][ok]
    A_t, b_t = A_true[sessions][ok], b_true[sessions][ok]
    b_err = np.linalg.norm(b - b_t, axis=1)
    A_err = np.linalg.norm(A - A_t, axis=(1, 2)) / np.linalg.norm(A_t, axis=(1, 2))
    return {
        "failed": int(np.sum(~ok)),
        "b_med": np.median(b_err),
        "b_p95": np.percentile(b_err, 95),
        "A_med": np.median(A_err),
        "A_p95": np.percentile(A_err, 95),
    }


def _table(rows: list[tuple[str, dict, dict]], scipy_rate: float, sessions_label: str) -> None:
    print(f"\nAccuracy on {sessions_label}; statistics over successful fits.")
    header = (
        f"{'method':<22}{'timed':>7}{'fits/s':>11}{'vs scipy':>10}{'failed':>8}"
        f"{'|Δb| med':>11}{'|Δb| p95':>11}{'ΔA/A med':>11}{'ΔA/A p95':>11}"
    )
    print(header)
    print("-" * len(header))
    for name, run, acc in rows:
        rate = run["timed"] / run["seconds"]
        print(
            f"{name:<22}{run['timed']:>7d}{rate:>11.1f}{rate / scipy_rate:>9.2f}×{acc['failed']:>8d}"
            f"{acc['b_med']:>8.4f} µT{acc['b_p95']:>8.4f} µT{acc['A_med']:>11.2e}{acc['A_p95']:>11.2e}"
        )


def _print_setup(args: argparse.Namespace) -> None:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    x64 = "on" if jax.config.read("jax_enable_x64") else "off"
    print("Ellipsoid calibration benchmark (pdrjax vs scipy least_squares LM vs numpy algebraic)")
    print(f"machine : {cpu}, os.cpu_count() = {os.cpu_count()}, {platform.system()} {platform.release()}")
    print(
        f"software: python {platform.python_version()}, jax {jax.__version__}, optimistix "
        f"{optimistix.__version__}, numpy {np.__version__}, scipy {scipy.__version__}"
    )
    print(f"devices : {jax.devices()}")
    if POOL_WORKAROUND:
        print(
            f"jax env : {POOL_WORKAROUND} (XLA:CPU pool size; avoids the jaxlib LAPACK deadlock, see source)"
        )
    print(
        f"sizes   : {args.sessions} sessions × {args.samples} samples, field {FIELD_UT} µT, "
        f"noise {NOISE_UT} µT/axis, seed {args.seed}"
    )
    print(f"dtype   : pdrjax {args.dtype} (x64 {x64}); numpy and scipy float64")


def _print_runs(args: argparse.Namespace, pdr: dict, sp: dict, alg: dict) -> None:
    best_of = f" (best of {args.repeats} interleaved rounds)" if args.repeats > 1 else ""
    steps = pdr["num_steps"]
    subset = "" if sp["timed"] == args.sessions else " (fits/s from that subset)"
    print(
        f"\npdrjax  : first call {pdr['first_call']:.2f} s, steady-state call {pdr['seconds']:.2f} s{best_of} "
        f"-> compile time ≈ {pdr['first_call'] - pdr['seconds']:.2f} s"
    )
    print(
        f"          LM steps median {np.median(steps):.0f}, p99 {np.percentile(steps, 99):.0f}, max {steps.max()} "
        f"(session {int(np.argmax(steps))}); the vmapped loop runs every session until the slowest stops"
    )
    print(
        f"scipy   : least_squares(method='lm'), analytic Jacobian, ftol=xtol=gtol={SCIPY_TOL:g}, "
        f"start = numpy algebraic fit"
    )
    print(
        f"          timed {sp['timed']} of {args.sessions} sessions{subset} in {sp['seconds']:.2f} s{best_of}; "
        f"residual evaluations median {np.median(sp['nfev']):.0f}, max {sp['nfev'].max()}"
    )
    print(f"numpy   : algebraic fit (lstsq), {alg['timed']} sessions in {alg['seconds']:.2f} s{best_of}")


def main(args: argparse.Namespace) -> None:
    _print_setup(args)
    dtype = jnp.float64 if args.dtype == "float64" else jnp.float32
    readings_jax, readings, A_true, b_true = simulate(args.sessions, args.samples, args.seed, dtype)
    readings64 = readings.astype(np.float64)

    # Interleaved rounds (pdrjax, numpy, scipy, then again): a change of load hits all three alike; the
    # fastest round of each is reported. Compilation is timed apart, before the rounds.
    first = compile_pdrjax(readings_jax)
    best: dict[str, dict] = {}
    for _ in range(max(1, args.repeats)):
        for name, run in (
            ("pdrjax", lambda: run_pdrjax(readings_jax, first)),
            ("numpy", lambda: run_numpy(readings64)),
            ("scipy", lambda: run_scipy(readings64, args.scipy_sessions)),
        ):
            result = run()
            if name not in best or result["seconds"] < best[name]["seconds"]:
                best[name] = result
    pdr, alg, sp = best["pdrjax"], best["numpy"], best["scipy"]
    print(f"load    : {os.getloadavg()[0]:.2f} (1-min load average after the rounds)")
    _print_runs(args, pdr, sp, alg)

    # Accuracy on the sessions every method fitted (scipy's may be a subset), then on all if they differ.
    common = slice(0, sp["timed"])
    label = "all sessions" if sp["timed"] == args.sessions else f"the {sp['timed']} sessions scipy fitted"
    acc_pdr, acc_sp = accuracy(pdr, A_true, b_true, common), accuracy(sp, A_true, b_true, common)
    pdr_name = f"pdrjax vmap {args.dtype}"
    scipy_rate = sp["timed"] / sp["seconds"]
    rows = [
        (pdr_name, pdr, acc_pdr),
        ("scipy LM (float64)", sp, acc_sp),
        ("numpy algebraic", alg, accuracy(alg, A_true, b_true, common)),
    ]
    _table(rows, scipy_rate, label)
    if sp["timed"] != args.sessions:
        everything = slice(None)
        rows = [
            (pdr_name, pdr, accuracy(pdr, A_true, b_true, everything)),
            ("numpy algebraic", alg, accuracy(alg, A_true, b_true, everything)),
        ]
        _table(rows, scipy_rate, "all sessions (pdrjax and numpy only)")

    both = pdr["ok"][common] & sp["ok"]
    delta_b = np.linalg.norm(pdr["b"][common][both] - sp["b"][both], axis=1)
    delta_A = np.linalg.norm(pdr["A"][common][both] - sp["A"][both], axis=(1, 2))
    print(
        f"\npdrjax vs scipy solutions ({int(both.sum())} sessions both fitted): |Δb| median "
        f"{np.median(delta_b):.2e} µT, max {delta_b.max():.2e} µT; ‖ΔA‖_F median {np.median(delta_A):.2e}, "
        f"max {delta_A.max():.2e}"
    )

    speedup = (pdr["timed"] / pdr["seconds"]) / scipy_rate
    fast = speedup >= SPEEDUP_TARGET
    accurate = acc_pdr["failed"] <= acc_sp["failed"] and all(
        acc_pdr[k] <= ACCURACY_SLACK * acc_sp[k] for k in ("b_med", "b_p95", "A_med", "A_p95")
    )
    print(
        f"\nTarget: ≥ {SPEEDUP_TARGET:.0f}× scipy's refined fits/s at equal or better accuracy "
        f"(equal = every median/p95 within {100 * (ACCURACY_SLACK - 1):.0f} % of scipy's, no more failures)."
    )
    print(f"  speed-up {speedup:.2f}× -> {'met' if fast else 'NOT met'}")
    print(f"  accuracy {'equal or better' if accurate else 'WORSE than scipy'}")
    print(f"  overall : {'MET' if fast and accurate else 'NOT MET'}")


if __name__ == "__main__":
    main(ARGS)
