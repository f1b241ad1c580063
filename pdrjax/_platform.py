"""Small platform helpers: tracing checks, and work-arounds for the JAX releases pdrjax runs on."""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import importlib.metadata
import os
import re
import warnings

import jax


def is_traced(*values) -> bool:
    """True if any value is a JAX tracer (inside jit/vmap/grad): value checks must then be skipped and
    problems reported as data (result codes) instead of exceptions."""
    return any(isinstance(v, jax.core.Tracer) for v in values)


@functools.cache
def _malloc_trim():
    """glibc's ``malloc_trim``, looked up once (``find_library`` runs a subprocess), or None."""
    name = ctypes.util.find_library("c")
    if name is None:
        return None
    try:
        trim = ctypes.CDLL(name).malloc_trim
    except (OSError, AttributeError):
        return None
    trim.argtypes, trim.restype = [ctypes.c_size_t], ctypes.c_int
    return trim


def release_freed_memory() -> bool:
    """Hand the memory the process has freed back to the OS (glibc's ``malloc_trim``); False where there
    is no glibc (macOS, musl, Windows), where it does nothing.

    XLA:CPU allocates and frees each chunk's host buffers from several pool threads, and glibc keeps what
    each thread's arena freed for reuse: over a 400-walk Monte Carlo in chunks of 50 the peak RSS grew
    from 1.8 to 2.9 GiB with every buffer freed (1.8 GiB with one arena, ``MALLOC_ARENA_MAX=1``).
    Trimming after each chunk returns it.
    """
    trim = _malloc_trim()
    if trim is None:
        return False
    trim(0)
    return True


def _jaxlib_version() -> tuple[int, ...] | None:
    try:
        return tuple(int(part) for part in re.findall(r"\d+", importlib.metadata.version("jaxlib"))[:3])
    except importlib.metadata.PackageNotFoundError:
        return None


def _jaxlib_in(low: tuple[int, ...], high: tuple[int, ...]) -> bool:
    """Whether the installed jaxlib is at least ``low`` and below ``high`` (False when it is not found)."""
    version = _jaxlib_version()
    return version is not None and low <= version < high


YNN_FUSION_FLAG = "--xla_cpu_experimental_ynn_fusion_type"


def avoid_ynn_miscompile() -> str | None:
    """Turn off XLA:CPU's YNNPACK fusions on jaxlib 0.10.x: they compute some float32 reductions wrong.

    Found on jaxlib 0.10.2 in the simulator's dipole field (`pdrjax.sim.environment.dipole_field` as a
    sum over ``(N, J, 3)`` arrays, jitted, float32): from about 4000 positions on, errors of 200 % of the
    field (4.6 µT on a 1.6 µT disturbance), where the same code eager, in float64, or with
    ``XLA_FLAGS=--xla_cpu_experimental_ynn_fusion_type=`` agrees with a float64 NumPy reference to 1e-6
    (`tests/test_platform.py` keeps a copy of that expression as a sentinel). Every jitted float32
    computation is exposed, so the fusions are turned off for the whole process; an explicit setting of
    the flag in ``XLA_FLAGS`` is left alone. Like `avoid_lapack_pool_deadlock`, it only takes effect if
    the JAX backend has not started yet.

    Returns:
        What was set, or None.
    """
    flags = os.environ.get("XLA_FLAGS", "")
    if YNN_FUSION_FLAG in flags or not _jaxlib_in((0, 10, 0), (0, 11, 0)):
        return None
    if _backend_started():
        # Too late to change: say so instead of computing wrong in silence.
        warnings.warn(
            f"pdrjax: JAX started before pdrjax was imported, so XLA:CPU's YNNPACK fusions stay on; on "
            f"jaxlib {'.'.join(map(str, _jaxlib_version()))} they compute some jitted float32 reductions wrong. "
            f"Import pdrjax before the first JAX computation, or set XLA_FLAGS={YNN_FUSION_FLAG}= "
            "(or compute in float64)",
            RuntimeWarning,
            stacklevel=3,
        )
        return None
    os.environ["XLA_FLAGS"] = f"{flags} {YNN_FUSION_FLAG}=".strip()
    return f"{YNN_FUSION_FLAG}="


def _backend_started() -> bool:
    try:
        from jax._src import xla_bridge
    except ImportError:  # a JAX without this private module: assume it has not started
        return False
    started = getattr(xla_bridge, "backends_are_initialized", None)
    return bool(started()) if callable(started) else False


def avoid_lapack_pool_deadlock() -> str | None:
    """Enlarge XLA:CPU's thread pool on jaxlib 0.10.x/0.11.0, where batched LAPACK calls can deadlock.

    Those releases split a batched LAPACK call (``vmap`` of eigh, inv, QR, ...) into chunks on the
    intra-op thread pool and block until the chunks finish. The pool has one thread per core, so when as
    many batched LAPACK calls run at once as there are cores (two, on a 2-core machine) every thread
    waits on chunks that no thread is left to run, and the call never returns; this was observed with a
    1000-session ``jax.vmap(fit_ellipsoid)`` on 2 cores (gdb: both pool threads in ``lapack_*_ffi`` under
    ``ParallelBatchMap``). A larger pool (``PJRT_NPROC``, read when the CPU client starts) makes that
    impossible and measured no slower. It only takes effect if the JAX backend has not started yet (it
    starts lazily, at the first computation); an explicit ``PJRT_NPROC``/``NPROC`` is left alone.

    Returns:
        What was set (``"PJRT_NPROC=8"``), or None.
    """
    if "PJRT_NPROC" in os.environ or "NPROC" in os.environ:
        return None
    if not _jaxlib_in((0, 10, 0), (0, 11, 1)):
        return None
    os.environ["PJRT_NPROC"] = str(max(8, os.cpu_count() or 1))
    return f"PJRT_NPROC={os.environ['PJRT_NPROC']}"


def stack_last(*components):
    """``jnp.stack(components, axis=-1)`` for a few equally shaped arrays, as a select over the new axis.

    Same values. XLA:CPU (jaxlib 0.10) compiles a concatenate along a small last axis into a slow loop:
    nine ``(1000, 1000)`` products took 9 ms to compute and 40–45 ms more to stack; a select over an iota
    builds the same array in one vectorised pass. For vector components (quaternions, the columns of a
    tall Jacobian), not for stacking long arrays.
    """
    import jax.numpy as jnp

    columns = [jnp.expand_dims(c, -1) for c in jnp.broadcast_arrays(*components)]
    out = columns[-1]
    lane = jnp.arange(len(columns)).reshape((1,) * (out.ndim - 1) + (len(columns),))
    for index in range(len(columns) - 2, -1, -1):
        out = jnp.where(lane == index, columns[index], out)
    return out


def carried_scan(step, init, xs, *, unroll: int = 1):
    """``jax.lax.scan(step, init, xs)`` with each step's input handed over in the loop carry.

    Same result as ``lax.scan`` (same step order, same values, gradients and ``vmap`` included). The
    difference is for XLA:CPU (jaxlib 0.10): a scanned input's per-step ``dynamic-slice`` is fused into
    every kernel of the loop body that reads it, and those kernels then reload the slice index for every
    element and are not vectorised. Here the scanned sequence is the *following* input, which the body only
    forwards to the carry, so the kernels that compute read plain buffers: the vmapped residual-bias filter
    ran 2.1x faster with it (2000 walks x 5000 samples, float32, plain `jit(vmap)`).

    ``xs`` must be a non-empty pytree of arrays with a common leading axis (``lax.scan``'s ``length`` and
    ``reverse`` are not offered).
    """
    leaves = jax.tree.leaves(xs)
    if not leaves or leaves[0].shape[0] == 0:
        return jax.lax.scan(step, init, xs, unroll=unroll)
    first = jax.tree.map(lambda x: x[0], xs)
    # Step k receives input k + 1; the last step receives input 0, which it never uses.
    following = jax.tree.map(lambda x: jax.numpy.concatenate([x[1:], x[:1]]), xs)

    def handover(carry, next_input):
        state, current = carry
        state, output = step(state, current)
        return (state, next_input), output

    (final, _), outputs = jax.lax.scan(handover, (init, first), following, unroll=unroll)
    return final, outputs
