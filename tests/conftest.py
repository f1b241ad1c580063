"""Test-wide JAX settings: float64 and strict rank/dtype promotion, so that silent broadcasting or an
accidental float32/float64 mix fails loudly in tests.

Compiled programs go to one persistent XLA cache per test run (a fresh temporary folder, removed at the
end, shared with the subprocesses the tests start through the environment: notebooks, README blocks, the
entry point), so a program that several tests or processes build is compiled once per run. The cache
only skips recompiling an identical program; every test still executes it.
"""

import atexit
import os
import shutil
import tempfile

if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="pdrjax-test-xla-cache-")
    atexit.register(shutil.rmtree, os.environ["JAX_COMPILATION_CACHE_DIR"], ignore_errors=True)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.2")

import jax

import pdrjax  # noqa: F401  (applies pdrjax's platform work-arounds before the backend starts)

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_numpy_dtype_promotion", "strict")
