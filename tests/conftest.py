"""Test-wide JAX settings: float64 and strict rank/dtype promotion, so that silent broadcasting or an
accidental float32/float64 mix fails loudly in tests."""

import jax

import pdrjax  # noqa: F401  (applies pdrjax's platform work-arounds before the backend starts)

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_numpy_dtype_promotion", "strict")
