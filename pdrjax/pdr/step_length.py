"""Step-length models (paper Eq. 27 and two common alternatives): one class per model.

Every model turns the statistics of one step's window (the samples after the previous step up to and
including this one) into a length: the swing ``A_max − A_min`` of the filtered acceleration magnitude
and its mean. The exact pipeline computes them per detected step (`StepLength.__call__`), the relaxed
one per sample with running statistics (`pdrjax.pdr.run_smooth`); both call the model's `length`, the
one place its formula is written. A new model is one subclass here with a ``name``.
"""

from __future__ import annotations

import abc
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from pdrjax.params import number, require
from pdrjax.pdr.relaxation import safe_power
from pdrjax.pdr.steps import Steps

__all__ = ["STEP_LENGTH_MODELS", "Constant", "Kim", "Power", "StepLength", "step_lengths"]


class StepLength(eqx.Module):
    """A step-length model; ``tau`` (its scale) is in every model, so fits and sweeps name it alike."""

    tau: eqx.AbstractVar[Float[Array, ""]]
    name: ClassVar[str]

    def __check_init__(self):
        require(self, "tau", lambda v: v > 0, "positive")

    @abc.abstractmethod
    def length(self, swing_mps2: Array, mean_mps2: Array) -> Array:
        """The length, m, of a step whose window has this swing ``A_max − A_min`` and mean magnitude."""

    def __call__(self, steps: Steps) -> Float[Array, " max_steps"]:
        """Length of every detected step, m (0 for padding); the first window starts at sample 0."""
        filtered = steps.filtered_mps2
        num_samples, max_steps = filtered.shape[0], steps.index.shape[0]
        # Segment i holds the samples after step i − 1 up to and including step i; later samples go to
        # a dump segment.
        boundary = (
            jnp.zeros(num_samples + 1, jnp.int32)
            .at[jnp.where(steps.mask, steps.index + 1, num_samples)]
            .add(1)
        )
        segment = jnp.minimum(jnp.cumsum(boundary[:-1]), max_steps)
        segments = max_steps + 1
        a_min = jax.ops.segment_min(filtered, segment, num_segments=segments)[:max_steps]
        total = jax.ops.segment_sum(filtered, segment, num_segments=segments)[:max_steps]
        count = jax.ops.segment_sum(jnp.ones_like(filtered), segment, num_segments=segments)[:max_steps]
        swing = jnp.where(steps.mask, steps.peak_mps2 - a_min, 0.0)
        length = self.length(swing, total / jnp.maximum(count, 1.0))
        return jnp.where(steps.mask, jnp.broadcast_to(length, steps.mask.shape), 0.0)


class Power(StepLength):
    """``S = τ (A_max − A_min)^p`` (Eq. 27 with the paper's p = ½; Weinberg's model is p = ¼).

    τ = 0.28 makes the simulator's default gait (0.7 m steps, 3.2 m/s² vertical swing amplitude) come
    out right with p = ½; fit it to your recordings.
    """

    tau: Float[Array, ""] = number(0.28)
    exponent: Float[Array, ""] = number(0.5)
    name: ClassVar[str] = "power"

    def __check_init__(self):
        require(self, "exponent", lambda v: v > 0, "positive")

    def length(self, swing_mps2, mean_mps2):
        del mean_mps2
        return self.tau * safe_power(swing_mps2, self.exponent)


class Kim(StepLength):
    """``S = τ (mean |a|)^(1/3)`` (Kim et al. 2004)."""

    tau: Float[Array, ""] = number(0.28)
    name: ClassVar[str] = "kim"

    def length(self, swing_mps2, mean_mps2):
        del swing_mps2
        return self.tau * jnp.cbrt(mean_mps2)


class Constant(StepLength):
    """``S = τ``: every step the same length, m."""

    tau: Float[Array, ""] = number(0.28)
    name: ClassVar[str] = "constant"

    def length(self, swing_mps2, mean_mps2):
        del mean_mps2
        return jnp.broadcast_to(self.tau, jnp.shape(swing_mps2)).astype(swing_mps2.dtype)


STEP_LENGTH_MODELS: dict[str, type[StepLength]] = {m.name: m for m in (Power, Kim, Constant)}
"""The models by name (configuration: ``pdr.length.model``)."""


def step_lengths(steps: Steps, model: StepLength | None = None) -> Float[Array, " max_steps"]:
    """``model(steps)``: the length of every detected step, m (default model `Power()`)."""
    return (Power() if model is None else model)(steps)
