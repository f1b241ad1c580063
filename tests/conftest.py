"""Test-wide JAX settings: float64 and strict rank/dtype promotion, so that silent broadcasting or an
accidental float32/float64 mix fails loudly in tests.

Compiled programs go to one persistent XLA cache per test run (a fresh temporary folder, shared with
the worker processes and the subprocesses the tests start through the environment), so a program that
several tests or processes build — the pipeline on the shared short walk, say — is compiled once per
run. The cache only skips recompiling an identical program; every test still executes it.

XLA's backend (LLVM) optimisation level is 0 in tests: with short test walks compiling, not running, is
most of the suite's time, and level 0 compiles the pipeline in about 60 % of the time. It changes how
fast the machine code runs, not what it computes (XLA CPU does not enable fast-math at any level)."""

import os
import tempfile

if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    # xdist workers inherit the controller's environment, so the folder is made once per run.
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="pdrjax-test-xla-cache-")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.2")
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} --xla_backend_optimization_level=0".strip()

import jax

import pdrjax  # noqa: F401  (applies pdrjax's platform work-arounds before the backend starts)

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_numpy_dtype_promotion", "strict")
