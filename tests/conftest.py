"""Test-wide JAX settings: float64 and strict rank/dtype promotion, so that silent broadcasting or an
accidental float32/float64 mix fails loudly in tests.

The subprocesses the tests start (notebooks, README blocks, the entry point) share one persistent XLA
cache per test run, a fresh temporary folder passed through the environment and removed at the end, so a
program that several of them build is compiled once per run. The cache only skips recompiling an
identical program; every test still executes it. This process does not write to it: its float64
programs are not the ones its float32 children compile, and its own in-memory cache already shares
programs between tests.
"""

import atexit
import gc
import os
import shutil
import tempfile

if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="pdrjax-test-xla-cache-")
    atexit.register(shutil.rmtree, os.environ["JAX_COMPILATION_CACHE_DIR"], ignore_errors=True)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.2")

import jax
import pytest

import pdrjax  # noqa: F401  (applies pdrjax's platform work-arounds before the backend starts)

jax.config.update("jax_enable_compilation_cache", False)  # this process only; children read the variable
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
