"""Test-wide JAX settings: float64 and strict rank/dtype promotion, so that silent broadcasting or an
accidental float32/float64 mix fails loudly in tests."""

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_numpy_dtype_promotion", "strict")
