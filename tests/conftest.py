"""Test-wide settings: float64 and strict rank/dtype promotion, so that silent broadcasting or an
accidental float32/float64 mix fails loudly in tests; cheaper machine code, so that programs compile
faster; and one persistent XLA cache per test run.

The cache is a fresh temporary folder passed through the environment (so `make test`'s worker processes
and the subprocesses the tests start, notebooks, README blocks and the entry point, all share it) and
removed at the end: a program that several processes build is compiled once per run. It only skips
recompiling an identical program; every test still executes it.
"""

import atexit
import gc
import os
import shutil
import tempfile

if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="pdrjax-test-xla-cache-")
    atexit.register(shutil.rmtree, os.environ["JAX_COMPILATION_CACHE_DIR"], ignore_errors=True)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.1")
# Compiling, not running, is most of this suite's time, so the tests ask XLA for cheaper machine code:
# LLVM at -O0 (XLA's own graph passes still run, and the arithmetic is the same IEEE arithmetic) and the
# legacy elemental emitter for fused loops instead of the MLIR fusion emitters, which build and lower an
# MLIR module per fusion. Measured on tests/sim/test_sim.py and tests/pdr/test_steps.py, same machine,
# back to back: 213 s at the defaults, 107 s at -O0, 72 s (91 s of CPU instead of 151 s) with both. Set
# before JAX starts; the subprocesses the tests start inherit them. The library itself keeps XLA's
# defaults.
# A flag the caller already set (to any value) is left as it is.
os.environ["XLA_FLAGS"] = " ".join(
    [os.environ.get("XLA_FLAGS", "")]
    + [
        flag
        for flag in ("--xla_backend_optimization_level=0", "--xla_cpu_use_fusion_emitters=false")
        if flag.split("=")[0] not in os.environ.get("XLA_FLAGS", "")
    ]
).strip()

import jax
import pytest

import pdrjax  # noqa: F401  (applies pdrjax's platform work-arounds before the backend starts)

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_numpy_dtype_promotion", "strict")


# Every compiled program keeps its machine code in memory mappings of this process until its cache entry
# goes. A full run compiles ~5 000 programs and would pass Linux's limit of 65 530 mappings per process
# (vm.max_map_count; measured: ~20 000 after 4 minutes of tests), after which XLA aborts or segfaults
# inside a compile. Dropping JAX's caches when the count gets high frees them; later tests recompile
# what they need.
_MAX_MAPPINGS = 30_000


def _mapping_count() -> int:
    try:
        with open("/proc/self/maps", "rb") as maps:
            return sum(1 for _ in maps)
    except OSError:  # not Linux
        return 0


@pytest.fixture(autouse=True, scope="module")
def _bounded_compiled_programs():
    yield
    if _mapping_count() > _MAX_MAPPINGS:
        jax.clear_caches()
        gc.collect()


# Test files that start subprocesses running for minutes go first: under `make test`'s two worker
# processes (pytest-xdist, one file per worker at a time) the short files then fill in beside them
# instead of one long file running alone at the end.
_LONG_FILES_FIRST = ("test_notebooks.py", "test_experiments.py", "test_readme.py")


def pytest_collection_modifyitems(items):
    items.sort(key=lambda item: item.path.name not in _LONG_FILES_FIRST)  # stable: the rest keep their order
