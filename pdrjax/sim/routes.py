"""Walking routes as chains of straight and circular segments, parametrised by arc length.

A `Route` is a start point, a start heading and ``S`` segments, each with a length ``ℓ`` (m) and a
signed curvature ``κ`` (1/m; positive turns right, i.e. clockwise seen from above, because heading is
measured clockwise from north). Heading is piecewise linear in arc length, ``ψ(s) = ψ₀ + ∫ κ ds``, and
a segment starting at ``p`` with heading ``ψ`` reaches, after ``σ`` metres,

    p + σ · sinc(κσ/2) · (sin(ψ + κσ/2), cos(ψ + κσ/2))        (E, N), sinc(x) = sin x / x

which is exact for arcs and reduces to a straight line for κ = 0, so one formula serves both and stays
differentiable. Heading and curvature are continuous except at the corners of a polyline, which are
rounded with a turn radius so that a walker's yaw rate stays finite.

Segment counts are static; lengths, curvatures and the start are arrays (traced under jit).
"""

from __future__ import annotations

import itertools
import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from pdrjax.geometry import wrap_angle

__all__ = [
    "ATHLETICS_TRACK_RADIUS_M",
    "ATHLETICS_TRACK_STRAIGHT_M",
    "Route",
    "figure_eight",
    "out_and_back",
    "polyline",
    "rectangle",
    "stadium",
]

# A standard 400 m track (IAAF/World Athletics): 84.39 m straights, 36.5 m inner radius.
ATHLETICS_TRACK_STRAIGHT_M = 84.39
ATHLETICS_TRACK_RADIUS_M = 36.5


def _sinc(x: Array) -> Array:
    """``sin x / x`` with its limit 1 at 0 (jnp.sinc is the normalised ``sin πx / πx``)."""
    return jnp.sinc(x / math.pi)


class Route(eqx.Module):
    """A planar route in the ENU horizontal plane.

    Attributes:
        lengths_m: ``(S,)`` segment lengths, m.
        curvatures: ``(S,)`` signed curvatures, 1/m (0 = straight, > 0 = turning right).
        start_m: ``(2,)`` start (east, north), m.
        start_heading_rad: heading at the start, rad from north, clockwise.
    """

    lengths_m: Float[Array, " S"]
    curvatures: Float[Array, " S"]
    start_m: Float[Array, "2"]
    start_heading_rad: Float[Array, ""]

    @property
    def length_m(self) -> Float[Array, ""]:
        """Total length, m."""
        return jnp.sum(self.lengths_m)

    def _segment_starts(self) -> tuple[Array, Array, Array]:
        """Arc length, position ``(S, 2)`` and heading at the start of every segment."""
        turns = self.curvatures * self.lengths_m
        headings = self.start_heading_rad + jnp.concatenate(
            [jnp.zeros(1, turns.dtype), jnp.cumsum(turns)[:-1]]
        )
        steps = _advance(headings, self.curvatures, self.lengths_m)
        positions = self.start_m[None, :] + jnp.concatenate(
            [jnp.zeros((1, 2), steps.dtype), jnp.cumsum(steps, 0)[:-1]]
        )
        arc = jnp.concatenate([jnp.zeros(1, turns.dtype), jnp.cumsum(self.lengths_m)[:-1]])
        return arc, positions, headings

    def at(self, arc_length_m: Float[ArrayLike, "..."]) -> tuple[Float[Array, "... 2"], Float[Array, "..."]]:
        """Position (east, north) in m and heading in rad at the given arc lengths.

        Arc lengths beyond the ends are clamped to the route (the walker stops at its end).
        """
        s = jnp.clip(jnp.asarray(arc_length_m), 0.0, self.length_m)
        arc, positions, headings = self._segment_starts()
        index = jnp.clip(jnp.searchsorted(arc, s, side="right") - 1, 0, arc.shape[0] - 1)
        local = s - arc[index]
        curvature = self.curvatures[index]
        heading = headings[index]
        position = positions[index] + _advance(heading, curvature, local)
        return position, wrap_angle(heading + curvature * local)

    def curvature_at(self, arc_length_m: Float[ArrayLike, "..."]) -> Float[Array, "..."]:
        """Signed curvature at the given arc lengths, 1/m."""
        s = jnp.clip(jnp.asarray(arc_length_m), 0.0, self.length_m)
        arc, _, _ = self._segment_starts()
        index = jnp.clip(jnp.searchsorted(arc, s, side="right") - 1, 0, arc.shape[0] - 1)
        return self.curvatures[index]

    @property
    def end_m(self) -> Float[Array, "2"]:
        """End point (east, north), m."""
        position, _ = self.at(self.length_m)
        return position

    @property
    def closure_m(self) -> Float[Array, ""]:
        """Distance from the end back to the start, m (0 for a closed route)."""
        return jnp.linalg.norm(self.end_m - self.start_m)


def _advance(heading: Array, curvature: Array, distance: Array) -> Array:
    """Displacement ``(..., 2)`` (east, north) after ``distance`` along an arc of ``curvature``."""
    half_turn = 0.5 * curvature * distance
    chord = distance * _sinc(half_turn)
    mid = heading + half_turn
    return jnp.stack([chord * jnp.sin(mid), chord * jnp.cos(mid)], axis=-1)


def _route(lengths, curvatures, start_m=(0.0, 0.0), start_heading_rad=0.0) -> Route:
    dtype = jnp.zeros(()).dtype
    return Route(
        jnp.asarray(lengths, dtype),
        jnp.asarray(curvatures, dtype),
        jnp.asarray(start_m, dtype),
        jnp.asarray(start_heading_rad, dtype),
    )


def stadium(length_m: float = 350.0, *, start_heading_rad: float = 0.0) -> Route:
    """One lap of an athletics-track shape (the paper's route): two straights and two semicircles.

    The straight-to-radius proportion is that of a standard 400 m track (84.39 m / 36.5 m); the lap is
    scaled to ``length_m`` (350 m: straights 74.2 m, radius 32.1 m). Starts at the beginning of a straight,
    turns right (clockwise), and ends where it started.
    """
    ratio = ATHLETICS_TRACK_STRAIGHT_M / ATHLETICS_TRACK_RADIUS_M
    radius = length_m / (2 * ratio + 2 * math.pi)
    straight, arc = ratio * radius, math.pi * radius
    return _route(
        [straight, arc, straight, arc],
        [0.0, 1 / radius, 0.0, 1 / radius],
        start_heading_rad=start_heading_rad,
    )


def rectangle(width_m: float = 40.0, height_m: float = 25.0, *, corner_radius_m: float = 1.0) -> Route:
    """A closed rectangle walked clockwise from its south-west corner, corners rounded by ``corner_radius_m``."""
    if corner_radius_m <= 0 or 2 * corner_radius_m >= min(width_m, height_m):
        raise ValueError(
            f"rectangle: corner_radius_m must be positive and smaller than half of each side, got {corner_radius_m}"
        )
    corners = [(0.0, 0.0), (0.0, height_m), (width_m, height_m), (width_m, 0.0)]
    return polyline(corners, corner_radius_m=corner_radius_m, closed=True)


def polyline(waypoints_m, *, corner_radius_m: float = 1.0, closed: bool = False) -> Route:
    """Straight legs through waypoints ``(K, 2)`` (east, north, m), each corner rounded by a tangent arc.

    With ``closed=True`` the last waypoint joins the first and that corner is rounded too: the route then
    starts on the first leg, where the closing arc ends, and ends at the same point.
    """
    points = np.asarray(waypoints_m, dtype=float)
    if points.ndim != 2 or points.shape[1] != 2 or points.shape[0] < 2:
        raise ValueError(f"polyline: waypoints_m must have shape (K, 2) with K >= 2, got {points.shape}")
    if closed:
        points = np.concatenate([points, points[:1]])
    legs = np.diff(points, axis=0)
    leg_lengths = np.linalg.norm(legs, axis=1)
    if np.any(leg_lengths <= 0):
        raise ValueError("polyline: consecutive waypoints must differ")
    headings = np.arctan2(legs[:, 0], legs[:, 1])
    corner_headings = list(itertools.pairwise(headings))
    if closed:
        corner_headings.append((headings[-1], headings[0]))
    turns = [float(wrap_angle(b - a)) for a, b in corner_headings]
    trims = [corner_radius_m * abs(math.tan(t / 2)) for t in turns]
    # Leg i loses the tangent length of the arc before it (corner i - 1) and after it (corner i).
    num_legs, num_corners = len(leg_lengths), len(turns)
    before = [trims[(i - 1) % num_corners] if (closed or i > 0) else 0.0 for i in range(num_legs)]
    after = [trims[i] if i < num_corners else 0.0 for i in range(num_legs)]
    lengths, curvatures = [], []
    for i, leg in enumerate(leg_lengths):
        straight = leg - before[i] - after[i]
        if straight < -1e-9:
            raise ValueError(
                f"polyline: leg {i} ({leg:.2f} m) is too short for corner_radius_m={corner_radius_m}; lower it"
            )
        lengths.append(max(straight, 0.0))
        curvatures.append(0.0)
        if i < len(turns):
            lengths.append(corner_radius_m * abs(turns[i]))
            curvatures.append(math.copysign(1 / corner_radius_m, turns[i]) if turns[i] != 0 else 0.0)
    direction = legs[0] / leg_lengths[0]
    start = points[0] + direction * before[0]
    return _route(lengths, curvatures, start_m=start, start_heading_rad=float(headings[0]))


def figure_eight(radius_m: float = 10.0) -> Route:
    """Two full circles of ``radius_m`` in opposite senses, joined where they touch (closed, 4πr long)."""
    if radius_m <= 0:
        raise ValueError(f"figure_eight: radius_m must be positive, got {radius_m}")
    circle = 2 * math.pi * radius_m
    return _route([circle, circle], [1 / radius_m, -1 / radius_m])


def out_and_back(length_m: float = 50.0, *, turn_radius_m: float = 0.5) -> Route:
    """Walk ``length_m`` north, U-turn on a semicircle of ``turn_radius_m``, walk back.

    It ends ``2 · turn_radius_m`` east of the start (its closure), like a real U-turn.
    """
    if length_m <= 0 or turn_radius_m <= 0:
        raise ValueError("out_and_back: length_m and turn_radius_m must be positive")
    return _route([length_m, math.pi * turn_radius_m, length_m], [0.0, 1 / turn_radius_m, 0.0])
