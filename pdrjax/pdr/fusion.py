"""Heading fusion strategies: how a step's heading comes from the gyro and the magnetometer.

A strategy is a Module with one `HeadingFusion.update` rule, applied per detected step by the exact
pipeline (`fuse_at_steps`) and per sample, weighted by how much of a step the sample is, by the relaxed
one (`pdrjax.pdr.run_smooth`):

- `Eq33` (default): the paper's per-step rule, exactly as written;
- `GyroOnly`, `MagOnly`: one source alone (the references of the schemes ``gyro_only`` / ``mag_only``);
- `pdrjax.pdr.Robust`: the disturbance-aware per-sample filter of `pdrjax.pdr.robust_heading`, read at
  the steps (beyond the paper).

A strategy may precompute per-sample quantities (`HeadingFusion.context`) and decide how the online
scheme's residual-bias filter runs (`HeadingFusion.track_bias`).
"""

from __future__ import annotations

import abc
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from pdrjax._platform import is_traced
from pdrjax.geometry import angle_diff, wrap_angle
from pdrjax.magnetics import ResidualBiasFilter
from pdrjax.params import number, require
from pdrjax.pdr.relaxation import gate

__all__ = ["Eq33", "FusionInputs", "GyroOnly", "HeadingFusion", "MagOnly", "fuse_at_steps"]


class FusionInputs(eqx.Module):
    """What a strategy may look at before the steps (per sample, ``(T, …)``)."""

    field_uT: Float[Array, "T 3"]
    attitude: Float[Array, "T 4"]
    fs: Float[ArrayLike, ""]
    walk: Bool[Array, " T"]
    initial_heading: Float[Array, ""]
    reference_field_uT: Float[Array, ""]
    nis_rejected: Bool[Array, " T"] | None
    declination_rad: Float[ArrayLike, ""]


class HeadingFusion(eqx.Module):
    """A heading fusion strategy (see the module docstring)."""

    name: ClassVar[str]

    def track_bias(
        self,
        field_uT: Array,
        reference_field_uT: Array,
        walk: Array,
        bias_filter: ResidualBiasFilter,
        fs: Float[ArrayLike, ""] | None = None,
    ) -> tuple[Array, Array | None]:
        """The online scheme's field after the residual-bias filter, and the samples its gate rejected
        (None: no gate). Default: the paper's filter, learning from every walking sample."""
        track = bias_filter.track(field_uT, reference_field_uT=reference_field_uT, mask=walk, fs=fs)
        return track.corrected_uT, None

    def context(self, inputs: FusionInputs):
        """Per-sample quantities `update` reads (default: none)."""
        del inputs
        return None

    @abc.abstractmethod
    def update(
        self,
        context,
        heading: Array,
        gyro_heading: Array,
        gyro_change: Array,
        mag_heading: Array,
        mag_change: Array,
        index: Array,
        *,
        relaxed: bool,
    ) -> tuple[Array, Array]:
        """One step: the new heading and how far the magnetometer was trusted (0–1).

        Args:
            context: `context`'s output.
            heading: the fused heading at the previous step, rad.
            gyro_heading, mag_heading: the gyro attitude's and the magnetic heading at this step, rad.
            gyro_change, mag_change: their wrapped changes since the previous step, rad.
            index: the step's sample index.
            relaxed: use the strategy's relaxation widths (else the exact decisions).
        """


class Eq33(HeadingFusion):
    """The paper's Eq. 33 per step, with wrap-aware angle differences.

    With ``Δψ_g`` the gyro heading change since the previous step and ``ψ_g,k = ψ_{k−1} + Δψ_g``:

    - ``ψ_k = α ψ_g,k + β ψ_m,k`` if ``|ψ_m,k − ψ_m,k−1| ≤ |Δψ_g|`` and ``|ψ_m,k − ψ_{k−1}| < λ``;
    - ``ψ_k = ψ_{k−1} + Δψ_g`` otherwise. The paper leaves "first test passes, second fails" unstated;
      it falls back to the gyro here too (a magnetic heading far from the current one is not trusted).

    The weighted sum is taken on the circle, ``ψ_g,k + β/(α+β)·(ψ_m,k − ψ_g,k)`` wrapped, which equals
    the written form when α + β = 1. The gate compares magnitudes by default (``gate="magnitude"``:
    the written ``≤ Δψ_g`` fails for every left turn otherwise); ``gate="as_written"`` compares with the
    signed gyro change, as printed. α, β, λ are not given by the paper.

    Attributes:
        alpha, beta: the weights α (gyro) and β (magnetometer), ≥ 0 and not both 0.
        lam: the threshold λ, rad.
        angle_width_rad: the width of both gates' sigmoids in the relaxed pipeline, rad.
        gate: ``"magnitude"`` (``|Δψ_m| ≤ |Δψ_g|``) or ``"as_written"`` (``|Δψ_m| ≤ Δψ_g``) (static).
    """

    alpha: Float[Array, ""] = number(0.8)
    beta: Float[Array, ""] = number(0.2)
    lam: Float[Array, ""] = number(0.35)
    angle_width_rad: Float[Array, ""] = number(0.005)
    gate: str = eqx.field(default="magnitude", static=True)
    name: ClassVar[str] = "eq33"
    GATES: ClassVar[tuple[str, ...]] = ("magnitude", "as_written")

    def __check_init__(self):
        require(self, "alpha", lambda v: v >= 0, "≥ 0")
        require(self, "beta", lambda v: v >= 0, "≥ 0")
        if not is_traced(self.alpha, self.beta) and not float(self.alpha) + float(self.beta) > 0:
            raise ValueError("Eq33: alpha and beta must not both be 0")
        require(self, "lam", lambda v: v >= 0, "≥ 0 rad")
        if self.gate not in self.GATES:
            raise ValueError(f"Eq33: gate must be one of {list(self.GATES)}, got {self.gate!r}")
        require(self, "angle_width_rad", lambda v: v >= 0, "≥ 0 (0 is the exact test)")

    def update(self, context, heading, gyro_heading, gyro_change, mag_heading, mag_change, index, *, relaxed):
        del context, gyro_heading, index
        dtype = heading.dtype
        width = self.angle_width_rad if relaxed else 0.0
        weight = jnp.asarray(self.beta, dtype) / (
            jnp.asarray(self.alpha, dtype) + jnp.asarray(self.beta, dtype)
        )
        predicted = heading + gyro_change
        gyro_bound = jnp.abs(gyro_change) if self.gate == "magnitude" else gyro_change
        consistent = gate(gyro_bound - jnp.abs(mag_change), width, inclusive=True) * gate(
            self.lam - jnp.abs(angle_diff(mag_heading, heading)), width
        )
        return wrap_angle(predicted + consistent * weight * angle_diff(mag_heading, predicted)), consistent


class GyroOnly(HeadingFusion):
    """The gyro attitude's own heading (the ``gyro_only`` reference scheme)."""

    name: ClassVar[str] = "gyro_only"

    def update(self, context, heading, gyro_heading, gyro_change, mag_heading, mag_change, index, *, relaxed):
        return gyro_heading, jnp.zeros_like(heading)


class MagOnly(HeadingFusion):
    """The tilt-compensated magnetic heading alone (the ``mag_only`` reference scheme)."""

    name: ClassVar[str] = "mag_only"

    def update(self, context, heading, gyro_heading, gyro_change, mag_heading, mag_change, index, *, relaxed):
        return mag_heading, jnp.ones_like(heading)


def fuse_at_steps(
    fusion: HeadingFusion,
    context,
    gyro_heading: Float[Array, " S"],
    mag_heading: Float[Array, " S"],
    index: Int[Array, " S"],
    mask: Bool[Array, " S"],
    initial_heading: Float[ArrayLike, ""],
    initial_gyro_heading: Float[ArrayLike, ""],
    initial_mag_heading: Float[ArrayLike, ""],
) -> tuple[Float[Array, " S"], Bool[Array, " S"]]:
    """Apply ``fusion.update`` (exact decisions) step by step.

    Args:
        gyro_heading, mag_heading: ``(S,)`` headings at the steps, rad; index: their sample indices.
        mask: ``(S,)`` real steps (padding keeps the heading).
        initial_heading: the fused heading at the start of the walk, rad.
        initial_gyro_heading, initial_mag_heading: the gyro and magnetic headings there, rad.

    Returns:
        ``(heading (S,), fused (S,))``: the heading after each step and whether the magnetometer was
        trusted there.
    """
    dtype = gyro_heading.dtype
    # The first step's changes are measured from the start of the walk.
    start_gyro = jnp.reshape(jnp.asarray(initial_gyro_heading, dtype), (1,))
    start_mag = jnp.reshape(jnp.asarray(initial_mag_heading, dtype), (1,))
    gyro_change = angle_diff(gyro_heading, jnp.concatenate([start_gyro, gyro_heading[:-1]]))
    mag_change = angle_diff(mag_heading, jnp.concatenate([start_mag, mag_heading[:-1]]))

    def step(heading, inputs):
        psi_g, d_gyro, psi_m, d_mag, k, valid = inputs
        new, trusted = fusion.update(context, heading, psi_g, d_gyro, psi_m, d_mag, k, relaxed=False)
        new = jnp.where(valid, new, heading)
        return new, (new, (trusted > 0) & valid)

    _, (heading, fused) = jax.lax.scan(
        step,
        jnp.asarray(initial_heading, dtype),
        (gyro_heading, gyro_change, mag_heading, mag_change, index, mask),
    )
    return heading, fused
