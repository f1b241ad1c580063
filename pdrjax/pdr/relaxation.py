"""The two decision modes of every stage: a hard comparison, or its sigmoid relaxation of a given width.

Each stage Module (`pdrjax.pdr.StepDetection`, `pdrjax.pdr.Eq33`, …) holds its relaxation widths beside
its parameters and calls `gate` with ``width = 0`` in the exact pipeline (`pdrjax.pdr.run`) and with its
width in the relaxed one (`pdrjax.pdr.run_smooth`), so the two modes share every formula.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike

__all__ = ["gate", "safe_power"]


def gate(x: Array, width: ArrayLike, *, inclusive: bool = False) -> Array:
    """``σ(x / width)``, or the exact ``x > 0`` (``x ≥ 0`` if ``inclusive``) when the width is 0."""
    width = jnp.asarray(width, x.dtype)
    positive = width > 0
    soft = jax.nn.sigmoid(x / jnp.where(positive, width, 1.0))
    hard = (x >= 0) if inclusive else (x > 0)
    return jnp.where(positive, soft, hard.astype(x.dtype))


def safe_power(x: Array, p: ArrayLike) -> Array:
    """``x^p`` for x > 0 and 0 elsewhere, with finite gradients at 0."""
    positive = x > 0
    return jnp.where(positive, jnp.where(positive, x, 1.0) ** p, 0.0)
