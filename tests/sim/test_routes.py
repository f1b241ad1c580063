import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pdrjax.geometry import angle_diff
from pdrjax.sim import figure_eight, out_and_back, polyline, rectangle, stadium

# Closed-form route geometry in float64: errors are round-off on ~100 m sums, ~1e-13 m.
ATOL_M = 1e-9


def numeric_length(route, num=20001):
    """Length by summing chords of a fine sampling (independent of the segment bookkeeping)."""
    s = jnp.linspace(0.0, route.length_m, num)
    position, _ = route.at(s)
    return float(jnp.sum(jnp.linalg.norm(jnp.diff(position, axis=0), axis=1)))


@pytest.mark.parametrize(
    "make, length, closure",
    [
        (lambda: stadium(350.0), 350.0, 0.0),
        (lambda: rectangle(40.0, 25.0, corner_radius_m=1.0), 2 * (40 + 25) - 8 + 2 * math.pi, 0.0),
        (lambda: figure_eight(10.0), 4 * math.pi * 10.0, 0.0),
        (lambda: out_and_back(50.0, turn_radius_m=0.5), 100.0 + math.pi * 0.5, 1.0),
        (lambda: polyline([(0, 0), (10, 0), (10, 10)], corner_radius_m=1.0), 20.0 - 2.0 + math.pi / 2, None),
    ],
    ids=["stadium", "rectangle", "figure-eight", "out-and-back", "polyline"],
)
def test_length_and_closure_are_known(make, length, closure):
    route = make()
    np.testing.assert_allclose(route.length_m, length, atol=ATOL_M)
    # Chord sum of a 20001-point sampling: the chord deficit on arcs is O(Δs²κ²/24), < 1e-6 m here.
    np.testing.assert_allclose(numeric_length(route), length, atol=1e-5)
    if closure is not None:
        np.testing.assert_allclose(route.closure_m, closure, atol=ATOL_M)


def test_stadium_has_athletics_track_proportions():
    route = stadium(350.0)
    straights = np.asarray(route.lengths_m)[[0, 2]]
    radius = 1.0 / float(route.curvatures[1])
    np.testing.assert_allclose(straights / radius, 84.39 / 36.5, rtol=1e-12)
    np.testing.assert_allclose(radius, 350.0 / (2 * 84.39 / 36.5 + 2 * math.pi), rtol=1e-12)
    # One clockwise lap: the heading turns by exactly 2π.
    np.testing.assert_allclose(jnp.sum(route.curvatures * route.lengths_m), 2 * math.pi, atol=1e-12)


def test_heading_is_the_direction_of_travel():
    route = rectangle(30.0, 20.0, corner_radius_m=2.0)
    s = jnp.linspace(0.0, route.length_m, 5001)[1:-1]  # the ends are clamped (one-sided derivative)
    _, heading = route.at(s)
    velocity = jax.vmap(jax.jacfwd(lambda x: route.at(x)[0]))(s)
    # Unit speed along the path and heading = atan2(east, north) of the velocity.
    np.testing.assert_allclose(jnp.linalg.norm(velocity, axis=1), 1.0, atol=1e-9)
    np.testing.assert_allclose(
        angle_diff(jnp.arctan2(velocity[:, 0], velocity[:, 1]), heading), 0.0, atol=1e-9
    )


def test_rectangle_is_walked_clockwise_from_its_west_side():
    route = rectangle(40.0, 25.0, corner_radius_m=1.0)
    np.testing.assert_allclose(route.start_m, [0.0, 1.0], atol=ATOL_M)
    np.testing.assert_allclose(route.start_heading_rad, 0.0, atol=ATOL_M)  # north along the west side
    position, _ = route.at(jnp.linspace(0.0, route.length_m, 1001))
    assert float(position[:, 0].min()) > -ATOL_M and float(position[:, 0].max()) < 40.0 + ATOL_M
    assert float(position[:, 1].min()) > -ATOL_M and float(position[:, 1].max()) < 25.0 + ATOL_M


def test_arc_length_beyond_the_ends_is_clamped():
    route = out_and_back(10.0)
    start, _ = route.at(-5.0)
    end, _ = route.at(route.length_m + 5.0)
    np.testing.assert_allclose(start, route.start_m, atol=ATOL_M)
    np.testing.assert_allclose(end, route.end_m, atol=ATOL_M)


def test_route_evaluates_under_jit_and_vmap_with_traced_geometry():
    def end_for(length):
        return (
            stadium(350.0)
            .__class__(
                stadium(350.0).lengths_m * length / 350.0,
                stadium(350.0).curvatures * 350.0 / length,
                jnp.zeros(2),
                jnp.zeros(()),
            )
            .end_m
        )

    ends = jax.jit(jax.vmap(end_for))(jnp.array([300.0, 350.0, 400.0]))
    np.testing.assert_allclose(ends, 0.0, atol=1e-9)


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: rectangle(10.0, 10.0, corner_radius_m=6.0), "corner_radius_m"),
        (lambda: polyline([(0, 0)]), "shape"),
        (lambda: polyline([(0, 0), (0, 0), (1, 1)]), "must differ"),
        (lambda: polyline([(0, 0), (1, 0), (1, 1)], corner_radius_m=5.0), "too short"),
        (lambda: figure_eight(-1.0), "radius_m"),
        (lambda: out_and_back(0.0), "positive"),
    ],
)
def test_impossible_routes_raise(make, message):
    with pytest.raises(ValueError, match=message):
        make()
