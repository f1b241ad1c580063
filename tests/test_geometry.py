"""Tests of pdrjax.geometry against known answers and scipy.spatial.transform (an independent reference).

scipy stores quaternions scalar LAST ([x, y, z, w]); ``_to_scipy``/``_from_scipy`` convert. Tolerances are
round-off bounds for float64 (ε ≈ 2.2e-16): a few hundred ε for short compositions of O(1) quantities,
loosened only where the conditioning of the problem demands it (said at each place).
"""

import math
import os
import subprocess
import sys
import textwrap
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest
import scipy.linalg
import scipy.stats
from _paths import ROOT
from scipy.spatial.transform import Rotation

from pdrjax import geometry

# The tests call jitted versions (eager op-by-op dispatch is several times slower here);
# test_jit_vmap_and_dtype checks that eager calls agree.
_STATIC = {"random_quaternion": "shape", "circular_mean": "axis"}
g = SimpleNamespace(
    **{n: jax.jit(getattr(geometry, n), static_argnames=_STATIC.get(n, ())) for n in geometry.__all__}
)
EPS = np.finfo(np.float64).eps
TOL = 1e-13  # ≈ 450 ε: short chains of float64 operations on O(1) numbers
PI = np.pi
_Q4 = [0.6, 0.2, -0.5, 0.59160797831]  # a generic unit quaternion (to 1e-11), all components nonzero


def _to_scipy(q):
    return np.asarray(q)[..., [1, 2, 3, 0]]


def _from_scipy(q):
    return np.asarray(q)[..., [3, 0, 1, 2]]


def _same_rotation(p, q):
    """Max distance between quaternions up to the sign ambiguity q ~ −q."""
    p, q = np.asarray(p), np.asarray(q)
    return np.max(np.minimum(np.abs(p - q).max(-1), np.abs(p + q).max(-1)))


def _rand_q(seed, shape=(200,)):
    return g.random_quaternion(key=jr.key(seed), shape=shape)


def _euler_grid(seed, n=500, max_pitch=PI / 2):
    rng = np.random.default_rng(seed)
    return (
        rng.uniform(-PI, PI, n),
        rng.uniform(-max_pitch, max_pitch, n),
        rng.uniform(-PI, PI, n),
    )


def _central_jacobian(f, x, h):
    x = np.asarray(x, dtype=np.float64)
    cols = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e.flat[i] = h
        cols.append((np.asarray(f(x + e)) - np.asarray(f(x - e))) / (2 * h))
    return np.stack(cols, axis=-1)


# ---------------------------------------------------------------------------------------- quaternions


def test_hamilton_units():
    one, i, j, k = np.eye(4)
    assert np.array_equal(g.quat_multiply(i, j), k)
    assert np.array_equal(g.quat_multiply(j, k), i)
    assert np.array_equal(g.quat_multiply(k, i), j)
    assert np.array_equal(g.quat_multiply(j, i), -k)
    for u in (i, j, k):
        assert np.array_equal(g.quat_multiply(u, u), -one)
    assert np.array_equal(g.quat_multiply(i, g.quat_multiply(j, k)), -one)


def test_quat_multiply_matches_scipy():
    p, q = _rand_q(0), _rand_q(1)
    ref = (Rotation.from_quat(_to_scipy(p)) * Rotation.from_quat(_to_scipy(q))).as_quat()
    assert _same_rotation(g.quat_multiply(p, q), _from_scipy(ref)) < TOL
    # R(p ⊗ q) = R(p) R(q): composition order of body-to-nav rotations.
    lhs = g.quat_to_matrix(g.quat_multiply(p, q))
    rhs = g.quat_to_matrix(p) @ g.quat_to_matrix(q)
    assert np.abs(lhs - rhs).max() < TOL


def test_conjugate_is_inverse():
    q = _rand_q(2)
    ident = np.broadcast_to(np.eye(4)[0], q.shape)
    assert np.abs(g.quat_multiply(q, g.quat_conjugate(q)) - ident).max() < TOL
    assert (
        np.abs(g.quat_to_matrix(g.quat_conjugate(q)) - np.swapaxes(g.quat_to_matrix(q), -1, -2)).max() < TOL
    )


def test_quat_normalize():
    q = jnp.asarray([[0.0, 0.0, 0.0, 0.0], [2.0, 0.0, 0.0, 0.0], [0.0, -3.0, 4.0, 0.0]])
    expected = np.array([[1.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, -0.6, 0.8, 0.0]])
    assert np.abs(g.quat_normalize(q) - expected).max() < 4 * EPS
    # Sign is preserved (no canonicalisation).
    assert np.array_equal(g.quat_normalize(jnp.asarray([-2.0, 0.0, 0.0, 0.0])), [-1.0, 0.0, 0.0, 0.0])
    grad = jax.grad(lambda q: jnp.sum(g.quat_normalize(q) * jnp.arange(4.0)))(jnp.zeros(4))
    assert np.all(np.isfinite(grad))


def test_quat_rotate_matches_scipy_and_broadcasts():
    q = _rand_q(3, (50,))
    v = np.random.default_rng(3).normal(size=(50, 3))
    ref = Rotation.from_quat(_to_scipy(q)).apply(v)
    assert np.abs(g.quat_rotate(q, v) - ref).max() < TOL
    # One rotation, many vectors; and an outer-product batch (50, 1, 4) x (7, 3) -> (50, 7, 3).
    assert np.abs(g.quat_rotate(q[0], v) - Rotation.from_quat(_to_scipy(q[0])).apply(v)).max() < TOL
    outer = g.quat_rotate(q[:, None, :], v[:7])
    assert outer.shape == (50, 7, 3)
    assert np.abs(outer[4] - Rotation.from_quat(_to_scipy(q[4])).apply(v[:7])).max() < TOL
    # Agrees with the definition q ⊗ [0, v] ⊗ q*.
    pure = np.concatenate([np.zeros((50, 1)), v], axis=-1)
    sandwich = g.quat_multiply(g.quat_multiply(q, pure), g.quat_conjugate(q))
    assert np.abs(sandwich[:, 1:] - g.quat_rotate(q, v)).max() < TOL
    assert np.abs(sandwich[:, 0]).max() < TOL


def test_quat_to_matrix_matches_scipy_and_is_rotation():
    q = _rand_q(4)
    R = np.asarray(g.quat_to_matrix(q))
    assert np.abs(R - Rotation.from_quat(_to_scipy(q)).as_matrix()).max() < TOL
    assert np.abs(R @ np.swapaxes(R, -1, -2) - np.eye(3)).max() < TOL
    assert np.abs(np.linalg.det(R) - 1.0).max() < TOL


def test_quat_from_matrix_matches_scipy_and_round_trips():
    q = _rand_q(5)
    R = Rotation.from_quat(_to_scipy(q)).as_matrix()
    got = np.asarray(g.quat_from_matrix(R))
    ref = _from_scipy(Rotation.from_matrix(R).as_quat(canonical=False))
    assert _same_rotation(got, ref) < TOL
    assert np.all(got[:, 0] >= 0)
    assert np.abs(got - np.asarray(q)).max() < TOL  # q is canonical too, so no sign ambiguity
    assert np.abs(g.quat_to_matrix(got) - R).max() < TOL


@pytest.mark.parametrize(
    ("axis", "angle", "largest"),
    [
        # Each of the four Shepperd branches: the largest of |w|, |x|, |y|, |z| picks the row of K.
        ((1.0, 0.2, -0.3), 0.3, 0),
        ((1.0, 0.2, -0.3), PI, 1),
        ((0.1, -1.0, 0.3), PI - 1e-9, 2),
        ((0.2, 0.3, 1.0), PI - 0.4, 3),
        # Exactly 180° about the nav axes (trace = −1, w = 0: the naive formula divides by zero).
        ((1.0, 0.0, 0.0), PI, 1),
        ((0.0, 1.0, 0.0), PI, 2),
        ((0.0, 0.0, 1.0), PI, 3),
        ((1.0, 1.0, 1.0), PI, None),  # a three-way tie between x, y, z
    ],
)
def test_quat_from_matrix_branches_and_half_turns(axis, angle, largest):
    rotvec = angle * np.asarray(axis) / np.linalg.norm(axis)
    R = Rotation.from_rotvec(rotvec).as_matrix()
    q = np.asarray(g.quat_from_matrix(R))
    if largest is not None:
        assert np.argmax(np.abs(q)) == largest
    assert q[0] >= 0
    assert _same_rotation(q, _from_scipy(Rotation.from_rotvec(rotvec).as_quat())) < TOL
    assert np.abs(g.quat_to_matrix(q) - R).max() < TOL


def test_quat_from_matrix_half_turn_family():
    """Rotations within 1e-12..1e-3 rad of 180° about random axes keep full accuracy."""
    rng = np.random.default_rng(6)
    axes = rng.normal(size=(300, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    angles = PI - np.logspace(-12, -3, 300)
    R = Rotation.from_rotvec(axes * angles[:, None]).as_matrix()
    q = g.quat_from_matrix(R)
    assert np.abs(g.quat_to_matrix(q) - R).max() < TOL
    assert np.abs(np.linalg.norm(q, axis=-1) - 1.0).max() < 8 * EPS


def test_rotvec_matches_scipy_and_round_trips():
    rng = np.random.default_rng(7)
    axes = rng.normal(size=(300, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    angles = np.concatenate(
        [rng.uniform(0, PI, 290), [0.0, 1e-300, 1e-12, 1e-8, 1e-4, PI - 1e-9, 1.0, 2.0, 3.0, PI]]
    )
    rotvec = axes * angles[:, None]
    q = g.quat_from_rotvec(rotvec)
    assert np.abs(q - _from_scipy(Rotation.from_rotvec(rotvec).as_quat(canonical=False))).max() < TOL
    back = np.asarray(g.quat_to_rotvec(q))
    assert np.abs(back[:-1] - rotvec[:-1]).max() < 1e-12  # angle error ≈ ε/sin(θ/2) away from 180°
    assert np.abs(back - Rotation.from_quat(_to_scipy(q)).as_rotvec()).max() < 1e-12
    # At exactly 180° the axis sign is ambiguous; both represent the same rotation.
    assert _same_rotation(g.quat_from_rotvec(back[-1]), q[-1]) < TOL
    assert np.array_equal(g.quat_from_rotvec(np.zeros(3)), [1.0, 0.0, 0.0, 0.0])
    assert np.array_equal(g.quat_to_rotvec(np.array([1.0, 0.0, 0.0, 0.0])), np.zeros(3))


def test_quat_from_rotvec_beyond_pi_and_to_rotvec_sign():
    v = np.array([0.0, 0.0, 1.5 * PI])
    q = g.quat_from_rotvec(v)
    assert q[0] < 0  # not canonicalised: smooth in the rotation vector
    assert np.abs(g.quat_to_rotvec(q) - np.array([0.0, 0.0, -0.5 * PI])).max() < TOL
    assert np.abs(g.quat_to_rotvec(-q) - g.quat_to_rotvec(q)).max() == 0.0


def test_rotvec_small_angle_series_is_continuous():
    """The Taylor branch and the exact branch agree across their switch point (value and Jacobian)."""
    threshold = EPS**0.25  # |θ| where θ² = √ε
    direction = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    below, above = direction * threshold * (1 - 1e-12), direction * threshold * (1 + 1e-12)
    for v in (below, above):
        theta = np.linalg.norm(v)  # numpy's closed form is accurate to an ulp at this angle
        ref = np.concatenate([[np.cos(theta / 2)], np.sin(theta / 2) / theta * v])
        assert np.abs(g.quat_from_rotvec(v) - ref).max() < 2 * EPS
    jac = jax.jacfwd(g.quat_from_rotvec)
    assert np.abs(jac(below) - jac(above)).max() < 1e-12
    q_below, q_above = g.quat_from_rotvec(below), g.quat_from_rotvec(above)
    assert np.abs(g.quat_to_rotvec(q_below) - below).max() < 4 * EPS * threshold
    assert np.abs(g.quat_to_rotvec(q_above) - above).max() < 4 * EPS * threshold
    jac_inv = jax.jacfwd(g.quat_to_rotvec)
    assert np.abs(jac_inv(q_below) - jac_inv(q_above)).max() < 1e-12


# ------------------------------------------------------------------------------------------ Euler angles


def test_euler_matches_scipy():
    # Our R = Rz(−ψ) Rx(pitch) Ry(roll) is scipy's intrinsic "ZXY" with angles (−ψ, pitch, roll).
    roll, pitch, heading = _euler_grid(8)
    ref = Rotation.from_euler("ZXY", np.stack([-heading, pitch, roll], axis=-1))
    assert _same_rotation(g.quat_from_euler(roll, pitch, heading), _from_scipy(ref.as_quat())) < TOL
    assert np.abs(g.matrix_from_euler(roll, pitch, heading) - ref.as_matrix()).max() < TOL
    q = _rand_q(9)
    r2, p2, h2 = g.quat_to_euler(q)
    ref_angles = Rotation.from_quat(_to_scipy(q)).as_euler("ZXY")
    # Angles are ill-conditioned like ε/cos(pitch); the random set stays clear of the lock.
    assert np.min(np.cos(p2)) > 1e-2
    assert np.abs(g.angle_diff(h2, -ref_angles[:, 0])).max() < 1e-12
    assert np.abs(p2 - ref_angles[:, 1]).max() < 1e-12
    assert np.abs(g.angle_diff(r2, ref_angles[:, 2])).max() < 1e-12


def test_euler_round_trips_and_ranges():
    roll, pitch, heading = _euler_grid(10, max_pitch=1.5)
    for r2, p2, h2 in (
        g.quat_to_euler(g.quat_from_euler(roll, pitch, heading)),
        g.euler_from_matrix(g.matrix_from_euler(roll, pitch, heading)),
    ):
        # Condition number of roll/heading is 1/cos(pitch) ≤ 14 here.
        assert np.abs(g.angle_diff(r2, roll)).max() < 1e-12
        assert np.abs(p2 - pitch).max() < 1e-12
        assert np.abs(g.angle_diff(h2, heading)).max() < 1e-12
    # Rotation-level round trip and ranges for arbitrary rotations, lock included.
    q = _rand_q(11, (2000,))
    r3, p3, h3 = g.quat_to_euler(q)
    assert np.abs(g.quat_from_euler(r3, p3, h3) - q).max() < TOL
    assert np.all((-PI <= r3) & (r3 < PI)) and np.all((-PI <= h3) & (h3 < PI))
    assert np.all((-PI / 2 <= p3) & (p3 <= PI / 2))


def test_euler_out_of_range_input_is_normalised():
    # pitch beyond 90° is the same rotation as pitch' = π − pitch with roll and heading turned by π.
    r, p, h = g.quat_to_euler(g.quat_from_euler(0.3, 2.0, 0.5))
    assert abs(p - (PI - 2.0)) < TOL
    assert abs(g.angle_diff(r, 0.3 + PI)) < TOL and abs(g.angle_diff(h, 0.5 + PI)) < TOL


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_gimbal_lock(sign):
    rng = np.random.default_rng(12)
    roll, heading = rng.uniform(-PI, PI, 200), rng.uniform(-PI, PI, 200)
    pitch = np.full(200, sign * PI / 2)
    q = g.quat_from_euler(roll, pitch, heading)
    for r2, p2, h2 in (g.quat_to_euler(q), g.euler_from_matrix(g.quat_to_matrix(q))):
        assert np.all(r2 == 0.0)  # the documented choice
        assert np.abs(p2 - pitch).max() < TOL
        # Only heading − roll (pitch +π/2) or heading + roll (pitch −π/2) is defined.
        assert np.abs(g.angle_diff(h2, heading - sign * roll)).max() < 1e-12
        assert np.abs(g.quat_from_euler(r2, p2, h2) - q).max() < TOL
        # Heading after pitching back to level about the right axis: forward axis at ψ.
        level = g.quat_multiply(q, g.quat_from_rotvec(np.array([-sign * PI / 2, 0.0, 0.0])))
        assert np.abs(g.angle_diff(g.heading_from_quat(level), h2)).max() < 1e-12
    # [½, ½, ±½, ±½] turns the forward axis exactly onto ±up (no rounding): heading_from_quat gives the
    # documented 0, quat_to_euler the un-pitched heading (right axis north, so forward points west).
    exact = jnp.asarray([0.5, sign * 0.5, sign * 0.5, 0.5])
    assert np.array_equal(g.quat_rotate(exact, np.array([0.0, 1.0, 0.0])), [0.0, 0.0, sign])
    assert g.heading_from_quat(exact) == 0.0
    assert np.abs(np.stack(g.quat_to_euler(exact)) - [0.0, sign * PI / 2, -PI / 2]).max() < TOL
    for f in (lambda q: sum(g.quat_to_euler(q)), g.heading_from_quat):
        assert np.all(np.isfinite(jax.vmap(jax.grad(f))(q)))
        assert np.all(np.isfinite(jax.grad(f)(exact)))


def test_near_gimbal_lock_round_trip():
    """Between the lock threshold and well-conditioned pitch, angles rebuild the rotation to round-off."""
    rng = np.random.default_rng(13)
    n = 300
    delta = np.logspace(-16, -2, n)
    pitch = rng.choice([-1.0, 1.0], n) * (PI / 2 - delta)
    q = g.quat_from_euler(rng.uniform(-PI, PI, n), pitch, rng.uniform(-PI, PI, n))
    assert np.abs(g.quat_from_euler(*g.quat_to_euler(q)) - q).max() < TOL
    assert (
        np.abs(g.matrix_from_euler(*g.euler_from_matrix(g.quat_to_matrix(q))) - g.quat_to_matrix(q)).max()
        < TOL
    )


# ------------------------------------------------------------------------------------------ convention


def test_convention_axes():
    e = np.eye(3)
    R = np.asarray(g.matrix_from_euler(0.0, 0.0, 0.0))
    assert np.array_equal(R, e)  # level, heading 0: forward (+y_b) is north, right (+x_b) east
    R = np.asarray(g.matrix_from_euler(0.0, 0.0, PI / 2))
    assert np.abs(R[:, 1] - e[0]).max() < 4 * EPS  # heading +π/2: forward points east
    assert np.abs(R[:, 0] + e[1]).max() < 4 * EPS  # ... and the right axis south
    R = np.asarray(g.matrix_from_euler(0.0, 0.3, 0.0))
    assert np.abs(R[:, 1] - [0.0, np.cos(0.3), np.sin(0.3)]).max() < 4 * EPS  # pitch up lifts forward
    R = np.asarray(g.matrix_from_euler(0.3, 0.0, 0.0))
    assert np.abs(R[:, 0] - [np.cos(0.3), 0.0, -np.sin(0.3)]).max() < 4 * EPS  # roll puts right side down
    assert np.abs(R[:, 1] - e[1]).max() < 4 * EPS  # roll is about the forward axis


def test_step_displacement_eq34():
    heading = np.linspace(-PI, PI, 25)
    q = g.quat_from_euler(np.zeros(25), np.zeros(25), heading)
    step = g.quat_rotate(q, np.array([0.0, 0.7, 0.0]))  # a 0.7 m step along the forward axis
    assert np.abs(step[:, 0] - 0.7 * np.sin(heading)).max() < 4 * EPS
    assert np.abs(step[:, 1] - 0.7 * np.cos(heading)).max() < 4 * EPS
    assert np.abs(step[:, 2]).max() < 4 * EPS


def test_heading_from_quat():
    roll, pitch, heading = _euler_grid(14, max_pitch=1.5)
    got = g.heading_from_quat(g.quat_from_euler(roll, pitch, heading))
    assert np.abs(g.angle_diff(got, heading)).max() < 1e-12  # conditioning 1/cos(pitch) ≤ 14
    q = _rand_q(15)
    assert np.abs(g.angle_diff(g.heading_from_quat(q), g.quat_to_euler(q)[2])).max() < 1e-12
    assert g.heading_from_quat(g.quat_from_euler(0.0, 0.0, PI)) == -PI  # wrapped to [−π, π)


# ------------------------------------------------------------------------------------------- kinematics


def test_rate_matrix_known_answer_and_properties():
    wx, wy, wz = 0.3, -1.2, 2.5
    expected = np.array([[0, -wx, -wy, -wz], [wx, 0, wz, -wy], [wy, -wz, 0, wx], [wz, wy, -wx, 0]])
    omega = np.array([wx, wy, wz])
    Om = np.asarray(g.rate_matrix(omega))
    assert np.array_equal(Om, expected)
    assert np.abs(Om @ Om + (omega @ omega) * np.eye(4)).max() < TOL
    q = _rand_q(16, (20,))
    rates = np.random.default_rng(16).normal(size=(20, 3))
    pure = np.concatenate([np.zeros((20, 1)), rates], axis=-1)
    lhs = 0.5 * np.einsum("nij,nj->ni", g.rate_matrix(rates), q)
    assert np.abs(lhs - 0.5 * g.quat_multiply(q, pure)).max() < TOL


def test_quat_propagate_is_matrix_exponential():
    q = _rand_q(17, (20,))
    omega = np.random.default_rng(17).normal(scale=2.0, size=(20, 3))
    dt = 0.37
    got = g.quat_propagate(q, omega, dt)
    for n in range(20):
        ref = scipy.linalg.expm(0.5 * np.asarray(g.rate_matrix(omega[n])) * dt) @ np.asarray(q[n])
        assert np.abs(got[n] - ref).max() < TOL
    # Per-sample dt broadcasts against the batch; scalar dt equals a constant array.
    dts = np.full(20, dt)
    assert np.abs(g.quat_propagate(q, omega, dts) - got).max() == 0.0
    assert g.quat_propagate(q[0], omega, dts).shape == (20, 4)


def test_quat_propagate_composes_exactly():
    q0 = _rand_q(18, ())
    omega = jnp.asarray([0.4, -0.9, 1.7])
    n, t = 1000, 2.3

    def step(q, _):
        return g.quat_propagate(q, omega, t / n), None

    q_small, _ = jax.lax.scan(step, q0, None, length=n)
    # Each step rounds to a few ε and the errors add up: ≈ n · few ε ≈ 1e-12.
    assert np.abs(q_small - g.quat_propagate(q0, omega, t)).max() < 2e-12


def test_yaw_rate_changes_heading():
    heading0, wz, t = 0.4, 0.9, 7.0  # 6.3 rad of turn: crosses the ±π seam
    q = g.quat_propagate(g.quat_from_euler(0.0, 0.0, heading0), jnp.asarray([0.0, 0.0, wz]), t)
    expected = g.wrap_angle(heading0 - wz * t)  # counter-clockwise about up lowers ψ
    assert abs(g.angle_diff(g.heading_from_quat(q), expected)) < TOL
    r, p, h = g.quat_to_euler(q)
    assert abs(r) < TOL and abs(p) < TOL and abs(g.angle_diff(h, expected)) < TOL


# ------------------------------------------------------------------------------------------- gradients


def test_gradients_finite_at_zero_rotation():
    zero3 = jnp.zeros(3)
    identity = jnp.asarray([1.0, 0.0, 0.0, 0.0])
    jac = jax.jacfwd(g.quat_from_rotvec)(zero3)
    assert np.array_equal(jac, np.vstack([np.zeros(3), 0.5 * np.eye(3)]))  # dq/dv = [0; ½ I]
    hess = jax.hessian(lambda v: g.quat_from_rotvec(v)[0])(zero3)
    assert np.abs(hess + np.eye(3) / 4.0).max() < 4 * EPS  # w = cos(|v|/2) ≈ 1 − |v|²/8
    jac_inv = jax.jacfwd(g.quat_to_rotvec)(identity)
    assert np.array_equal(jac_inv, np.hstack([np.zeros((3, 1)), 2.0 * np.eye(3)]))
    jac_prop = jax.jacfwd(g.quat_propagate, argnums=(0, 1, 2))(identity, zero3, 0.1)
    assert all(np.all(np.isfinite(j)) for j in jac_prop)
    assert np.abs(jac_prop[1] - 0.1 * np.vstack([np.zeros(3), 0.5 * np.eye(3)])).max() < 4 * EPS
    for f in (
        lambda q: sum(g.quat_to_euler(q)),
        g.heading_from_quat,
        lambda q: jnp.sum(g.quat_from_matrix(g.quat_to_matrix(q))),
        lambda q: jnp.sum(g.quat_to_rotvec(q)),
    ):
        assert np.all(np.isfinite(jax.grad(f)(identity)))
    assert np.all(np.isfinite(jax.grad(lambda v: jnp.sum(g.quat_to_rotvec(g.quat_from_rotvec(v))))(zero3)))


@pytest.mark.parametrize(
    ("name", "f", "x"),
    [
        ("quat_from_rotvec", g.quat_from_rotvec, [0.3, -0.7, 1.1]),
        ("quat_from_rotvec_small", g.quat_from_rotvec, [2e-5, -3e-5, 1e-5]),
        ("quat_to_rotvec", g.quat_to_rotvec, _Q4),
        ("quat_to_euler", lambda q: jnp.stack(g.quat_to_euler(q)), _Q4),
        ("heading_from_quat", g.heading_from_quat, _Q4),
        ("quat_from_euler", lambda a: g.quat_from_euler(a[0], a[1], a[2]), [0.4, -0.8, 2.9]),
        ("quat_to_matrix", g.quat_to_matrix, _Q4),
        ("quat_from_matrix", lambda m: g.quat_from_matrix(m.reshape(3, 3)), None),
        ("quat_propagate", lambda x: g.quat_propagate(x[:4], x[4:7], x[7]), None),
        ("circular_mean", lambda a: g.circular_mean(a[:3], a[3:]), [3.0, -3.1, 2.7, 1.0, 2.0, 0.5]),
    ],
)
def test_gradient_matches_central_differences(name, f, x):
    if name == "quat_from_matrix":
        x = Rotation.from_rotvec([0.5, -1.0, 2.0]).as_matrix().ravel()
    elif name == "quat_propagate":
        x = np.concatenate([_Q4, [0.7, -0.2, 1.3], [0.25]])
    x = np.asarray(x, dtype=np.float64)
    # Central differences: truncation ≈ h²|f'''|/6 and round-off ≈ ε/h; h = 1e-5 balances them near
    # 1e-10, so 1e-8 (absolute, O(1) derivatives) is a safe bound without hiding a wrong derivative.
    # The small-angle case needs h = 1e-7 to stay inside the series branch (round-off ε/h ≈ 2e-9).
    h = 1e-5 if name != "quat_from_rotvec_small" else 1e-7
    fd = _central_jacobian(f, x, h)
    ad = np.asarray(jax.jacfwd(f)(jnp.asarray(x)))
    assert np.abs(ad.reshape(fd.shape) - fd).max() < 1e-8
    assert np.abs(np.asarray(jax.jacrev(f)(jnp.asarray(x))).reshape(fd.shape) - fd).max() < 1e-8


# ---------------------------------------------------------------------------------------------- angles


def test_wrap_angle_edges():
    assert g.wrap_angle(PI) == -PI
    assert g.wrap_angle(-PI) == -PI
    assert g.wrap_angle(0.0) == 0.0
    assert abs(g.wrap_angle(3 * PI) + PI) < 4 * EPS * 3 * PI
    assert abs(g.wrap_angle(-3 * PI) + PI) < 4 * EPS * 3 * PI
    assert abs(g.wrap_angle(PI / 2 + 2 * PI) - PI / 2) < 4 * EPS * 2 * PI
    # Just below −π wraps to just below +π, never to +π itself.
    below = np.nextafter(-PI, -np.inf)
    assert -PI <= g.wrap_angle(below) < PI
    a = np.concatenate([np.linspace(-50.0, 50.0, 1001), [1e6 + 0.3, -1e6, 1e10, np.nextafter(PI, 0.0)]])
    w = np.asarray(g.wrap_angle(a))
    assert w.shape == a.shape
    assert np.all((-PI <= w) & (w < PI))
    # Reference: Python's IEEE remainder (exact); the only rounding is in a + π, ≈ ulp(a).
    ref = np.array([math.remainder(x, 2 * PI) for x in a])
    ref = np.where(ref >= PI, ref - 2 * PI, ref)
    diff = np.abs(np.asarray(g.angle_diff(w, ref)))
    assert np.all(diff <= 4 * np.spacing(np.maximum(np.abs(a), 2 * PI)))
    assert jax.grad(g.wrap_angle)(10.0) == 1.0


def test_angle_diff_across_seam():
    assert abs(g.angle_diff(-PI + 0.1, PI - 0.1) - 0.2) < 16 * EPS
    assert abs(g.angle_diff(PI - 0.1, -PI + 0.1) + 0.2) < 16 * EPS
    assert abs(g.angle_diff(0.3, 0.1) - 0.2) < 16 * EPS
    assert g.angle_diff(0.5, 0.5 + PI) == -PI  # half a turn: the −π end of the range
    a = np.linspace(-10, 10, 50)
    assert np.abs(g.angle_diff(a + 0.25, a) - 0.25).max() < 1e-13


def test_circular_mean():
    assert abs(g.angle_diff(g.circular_mean(jnp.asarray([PI - 0.1, -PI + 0.1])), PI)) < 16 * EPS
    assert g.circular_mean(jnp.asarray([PI - 0.1, -PI + 0.1])) == -PI  # wrapped to [−π, π)
    assert abs(g.circular_mean(jnp.asarray([PI - 0.1, -PI + 0.3])) - (-PI + 0.1)) < 16 * EPS
    angles = jnp.asarray([PI - 0.2, -PI + 0.1, 0.4, 2.0])
    weights = jnp.asarray([3.0, 1.0, 0.5, 0.0])
    ref = np.angle(np.sum(np.asarray(weights) * np.exp(1j * np.asarray(angles))))
    assert abs(g.circular_mean(angles, weights) - ref) < 16 * EPS
    # Bool weights (a mask) are cast; the zero-weight sample is ignored.
    mask = jnp.asarray([True, True, True, False])
    assert abs(g.circular_mean(angles, mask) - g.circular_mean(angles[:3])) < 16 * EPS
    # axis argument and batching.
    stacked = jnp.stack([angles, angles + 1.0], axis=0)
    means = g.circular_mean(stacked, axis=0)
    assert means.shape == (4,)
    assert np.abs(g.angle_diff(means, angles + 0.5)).max() < 1e-13


def test_circular_mean_zero_resultant():
    angles = jnp.asarray([0.3, 1.0])
    assert g.circular_mean(angles, jnp.zeros(2)) == 0.0
    grad = jax.grad(lambda a, w: g.circular_mean(a, w), argnums=(0, 1))(angles, jnp.zeros(2))
    assert all(np.all(np.isfinite(x)) for x in grad)
    opposite = jnp.asarray([PI / 2, -PI / 2])
    assert np.isfinite(g.circular_mean(opposite))
    assert np.all(np.isfinite(jax.grad(g.circular_mean)(opposite)))


# ---------------------------------------------------------------------------------------------- random


def test_random_quaternion():
    q = g.random_quaternion(key=jr.key(19), shape=(20000,))
    assert q.shape == (20000, 4) and q.dtype == jnp.float64
    assert np.abs(np.linalg.norm(q, axis=-1) - 1.0).max() < 8 * EPS
    assert np.all(q[:, 0] >= 0)
    assert np.array_equal(q, g.random_quaternion(key=jr.key(19), shape=(20000,)))
    assert not np.array_equal(q, g.random_quaternion(key=jr.key(20), shape=(20000,)))
    assert g.random_quaternion(key=jr.key(0)).shape == (4,)
    assert g.random_quaternion(key=jr.key(0), shape=(2, 3)).shape == (2, 3, 4)
    # Haar measure: the rotation angle θ has CDF (θ − sin θ)/π on [0, π], and R e is uniform on S².
    theta = np.linalg.norm(g.quat_to_rotvec(q), axis=-1)
    assert scipy.stats.kstest(theta, lambda t: (t - np.sin(t)) / PI).pvalue > 1e-3
    up = np.asarray(g.quat_rotate(q, np.array([0.0, 0.0, 1.0])))
    # Mean of a uniform unit vector is 0 with per-component sd 1/√(3n) ≈ 0.004; 5 sd bound.
    assert np.abs(up.mean(axis=0)).max() < 5 / np.sqrt(3 * 20000)
    assert scipy.stats.kstest(up[:, 2], "uniform", args=(-1, 2)).pvalue > 1e-3  # Archimedes


# ------------------------------------------------------------------------------ jit, vmap, shapes, dtype

_CASES = {
    "quat_multiply": (geometry.quat_multiply, lambda k: (_rand_q(k, (5, 4)), _rand_q(k + 1, (5, 4)))),
    "quat_conjugate": (geometry.quat_conjugate, lambda k: (_rand_q(k, (5, 4)),)),
    "quat_normalize": (geometry.quat_normalize, lambda k: (2.0 * _rand_q(k, (5, 4)),)),
    "quat_rotate": (geometry.quat_rotate, lambda k: (_rand_q(k, (5, 4)), jr.normal(jr.key(k), (5, 4, 3)))),
    "quat_to_matrix": (geometry.quat_to_matrix, lambda k: (_rand_q(k, (5, 4)),)),
    "quat_from_matrix": (geometry.quat_from_matrix, lambda k: (g.quat_to_matrix(_rand_q(k, (5, 4))),)),
    "quat_from_rotvec": (geometry.quat_from_rotvec, lambda k: (jr.normal(jr.key(k), (5, 4, 3)),)),
    "quat_to_rotvec": (geometry.quat_to_rotvec, lambda k: (_rand_q(k, (5, 4)),)),
    "quat_from_euler": (geometry.quat_from_euler, lambda k: tuple(jr.normal(jr.key(k), (3, 5, 4)))),
    "quat_to_euler": (geometry.quat_to_euler, lambda k: (_rand_q(k, (5, 4)),)),
    "matrix_from_euler": (geometry.matrix_from_euler, lambda k: tuple(jr.normal(jr.key(k), (3, 5, 4)))),
    "euler_from_matrix": (geometry.euler_from_matrix, lambda k: (g.quat_to_matrix(_rand_q(k, (5, 4))),)),
    "heading_from_quat": (geometry.heading_from_quat, lambda k: (_rand_q(k, (5, 4)),)),
    "rate_matrix": (geometry.rate_matrix, lambda k: (jr.normal(jr.key(k), (5, 4, 3)),)),
    "quat_propagate": (
        geometry.quat_propagate,
        lambda k: (_rand_q(k, (5, 4)), jr.normal(jr.key(k), (5, 4, 3)), jr.uniform(jr.key(k + 1), (5, 4))),
    ),
    "wrap_angle": (geometry.wrap_angle, lambda k: (10.0 * jr.normal(jr.key(k), (5, 4)),)),
    "angle_diff": (geometry.angle_diff, lambda k: tuple(10.0 * jr.normal(jr.key(k), (2, 5, 4)))),
    "circular_mean": (
        geometry.circular_mean,
        lambda k: (jr.normal(jr.key(k), (5, 4, 6)), jr.uniform(jr.key(k), (5, 4, 6))),
    ),
}


_ANGLE_OUTPUTS = {
    "quat_to_euler",
    "euler_from_matrix",
    "heading_from_quat",
    "wrap_angle",
    "angle_diff",
    "circular_mean",
}


@pytest.mark.parametrize("name", sorted(_CASES))
def test_jit_vmap_and_dtype(name):
    f, make = _CASES[name]
    args = make(21)
    eager = jax.tree.leaves(f(*args))
    jitted = jax.tree.leaves(jax.jit(f)(*args))
    # XLA may fuse/reassociate under jit, so agreement is to round-off, not bit-exact.
    for a, b in zip(eager, jitted, strict=True):
        assert a.shape == b.shape and a.dtype == jnp.float64
        assert np.abs(np.asarray(a) - np.asarray(b)).max() < TOL
    # vmap over the leading axis equals the batched call.
    mapped = jax.tree.leaves(jax.vmap(f)(*args))
    for a, b in zip(eager, mapped, strict=True):
        assert a.shape == b.shape
        assert np.abs(np.asarray(a) - np.asarray(b)).max() < TOL
    # float32 in, float32 out, and close to the float64 answer. Rounding the inputs (|x| ≲ 30) to float32
    # alone moves results by up to ε32/2 · 30 ≈ 2e-6; 1e-5 leaves a few ε32 for the computation. Angle
    # outputs are compared modulo 2π, since the two precisions may land on either side of the seam.
    args32 = tuple(jnp.asarray(a, jnp.float32) for a in args)
    out32 = jax.tree.leaves(jax.jit(f)(*args32))
    for a, b in zip(eager, out32, strict=True):
        assert b.dtype == jnp.float32
        err = np.asarray(b, np.float64) - np.asarray(a)
        if name in _ANGLE_OUTPUTS:
            err = np.asarray(g.angle_diff(err, 0.0))
        assert np.abs(err).max() < 1e-5


def test_float32_without_x64():
    """The module works with x64 off (default float32) under strict promotion; run in a fresh interpreter."""
    code = textwrap.dedent(
        """
        import jax
        jax.config.update("jax_numpy_rank_promotion", "raise")
        jax.config.update("jax_numpy_dtype_promotion", "strict")
        import jax.numpy as jnp, jax.random as jr
        from types import SimpleNamespace
        from pdrjax import geometry
        g = SimpleNamespace(**{n: jax.jit(getattr(geometry, n)) for n in geometry.__all__})
        g.random_quaternion = jax.jit(geometry.random_quaternion, static_argnames="shape")
        q = g.random_quaternion(key=jr.key(0), shape=(8,))
        assert q.dtype == jnp.float32, q.dtype
        outs = [
            g.quat_from_matrix(g.quat_to_matrix(q)), g.quat_to_rotvec(q), g.quat_from_rotvec(jnp.zeros(3)),
            *g.quat_to_euler(q), *g.euler_from_matrix(g.matrix_from_euler(0.1, 0.2, 0.3)),
            g.quat_propagate(q, jnp.ones((8, 3)), 0.01), g.heading_from_quat(q), g.rate_matrix(jnp.ones(3)),
            g.wrap_angle(3), g.angle_diff(1.0, -1.0), g.circular_mean(jnp.ones(4)), g.quat_normalize(jnp.zeros(4)),
            g.quat_rotate(q[0], jnp.ones((8, 3))), jax.grad(lambda v: g.quat_from_rotvec(v)[0])(jnp.zeros(3)),
        ]
        assert all(o.dtype == jnp.float32 for o in outs), [o.dtype for o in outs]
        assert all(bool(jnp.all(jnp.isfinite(o))) for o in outs)
        assert float(jnp.abs(g.quat_from_matrix(g.quat_to_matrix(q)) - q).max()) < 1e-6
        r, p, h = g.quat_to_euler(g.quat_from_euler(0.4, jnp.float32(jnp.pi / 2), -1.0))
        assert r == 0.0, r
        """
    )
    env = {**os.environ, "JAX_ENABLE_X64": "0", "JAX_PLATFORMS": "cpu"}
    root = str(ROOT)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [root, env.get("PYTHONPATH")]))
    result = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stderr


def test_quat_slerp_is_the_constant_rate_geodesic():
    q0 = geometry.quat_from_euler(0.1, -0.2, 0.3)
    q1 = geometry.quat_from_euler(-0.4, 0.5, 2.0)
    u = jnp.linspace(0.0, 1.0, 11)
    path = geometry.quat_slerp(q0, q1, u)
    np.testing.assert_allclose(geometry.quat_to_matrix(path[0]), geometry.quat_to_matrix(q0), atol=1e-12)
    np.testing.assert_allclose(geometry.quat_to_matrix(path[-1]), geometry.quat_to_matrix(q1), atol=1e-12)
    # Equal fractions give equal rotation angles between consecutive points (constant rate).
    steps = geometry.quat_to_rotvec(geometry.quat_multiply(geometry.quat_conjugate(path[:-1]), path[1:]))
    np.testing.assert_allclose(jnp.linalg.norm(steps, axis=1), jnp.linalg.norm(steps[0]), atol=1e-12)
