"""Dead reckoning (paper Eq. 34) and the metrics a PDR result is scored by."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float

__all__ = ["closed_loop_error_percent", "closed_loop_percent", "dead_reckon"]


def dead_reckon(
    lengths_m: Float[Array, " S"],
    heading_rad: Float[Array, " S"],
    mask: Bool[Array, " S"],
    start_m: Float[ArrayLike, "2"],
) -> Float[Array, "S 2"]:
    """Position (east, north) after each step: ``E_k = E_{k−1} + S_k sin ψ_k``, ``N_k = N_{k−1} + S_k cos ψ_k``.

    Padding steps add nothing, so the last row is the end point.
    """
    length = jnp.where(mask, lengths_m, 0.0)
    step = jnp.stack([length * jnp.sin(heading_rad), length * jnp.cos(heading_rad)], axis=-1)
    return jnp.asarray(start_m)[None, :] + jnp.cumsum(step, axis=0)


def closed_loop_error_percent(
    positions_m: Float[Array, "S 2"],
    lengths_m: Float[Array, " S"],
    mask: Bool[Array, " S"],
    start_m: Float[ArrayLike, "2"],
) -> Float[Array, ""]:
    """Distance from the end point back to the start, in % of the distance walked (the paper's metric).

    It is blind to a constant heading offset and to a global step-scale error (both leave a closed loop
    closed), which is why trajectory errors against the truth are reported beside it.
    """
    distance = jnp.sum(jnp.where(mask, lengths_m, 0.0))
    return closed_loop_percent(start_m, positions_m[-1], distance)


def closed_loop_percent(
    start_m: Float[ArrayLike, "2"], end_m: Float[ArrayLike, "2"], distance_m: Float[ArrayLike, ""]
) -> Float[Array, ""]:
    """Distance between a start and an end point in % of a distance walked: the closed-loop ratio that
    `closed_loop_error_percent` and `pdrjax.evaluate.score_landmarks` both report (with their own points
    and distances, see `pdrjax.evaluate`)."""
    gap = jnp.linalg.norm(jnp.asarray(end_m) - jnp.asarray(start_m))
    return 100.0 * gap / jnp.maximum(distance_m, 1e-9)
