"""Rotation math for the whole package: quaternions, rotation matrices, Euler angles, angle wrapping.

Conventions (stated here once; every other module relies on them):

* Navigation frame n: ENU, x east, y north, z up.
* Body frame b: RFU, x right, y forward, z up (Android device axes of a phone lying flat with its top
  pointing forward; loaders rotate other conventions into this one). The body's forward axis is +y_b.
* Quaternions: Hamilton product, scalar first ``[w, x, y, z]``. A quaternion ``q`` (also written q_nb)
  maps body vectors into the navigation frame, ``v_n = q ⊗ [0, v_b] ⊗ q* = R(q) v_b``, where
  ``R = quat_to_matrix(q)`` is the body-to-nav direction cosine matrix (its columns are the body axes in
  nav coordinates). Unless stated otherwise, functions expect unit quaternions and do not renormalise.
  Quaternions returned by conversions have the canonical sign w ≥ 0.
* Heading ψ: angle of the body forward axis +y_b projected on the horizontal plane, measured from north,
  clockwise (towards east). A step of length S therefore moves (ΔE, ΔN) = (S sin ψ, S cos ψ).
* Euler angles (roll, pitch, heading): ``R_nb = Rz(−ψ) · Rx(pitch) · Ry(roll)``, with Rz, Rx, Ry the
  right-handed active rotations about z, x, y. Pitch turns about the right axis (forward axis up is
  positive), roll about the forward axis (right side down is positive), and yaw about up is −ψ because ψ
  is clockwise. Ranges: roll in [−π, π), pitch in [−π/2, π/2], heading in [−π, π).
* Gimbal lock (pitch = ±π/2, forward axis vertical): only heading − roll (pitch +π/2) or heading + roll
  (pitch −π/2) is defined. There roll is set to 0 and heading is the heading the forward axis would have
  once the device is pitched back to level about its right axis. The lock is taken to hold when pitch is
  within about 64 ε of ±π/2 (1.4e-14 rad in float64, 7.6e-6 rad in float32), so the choice moves the
  rotation by round-off only; just outside, roll and heading are individually ill-conditioned (as they
  must be) but still rebuild the rotation to round-off, and no result or gradient is ever NaN.
  ``heading_from_quat`` reads the forward axis itself and returns 0 when it is exactly vertical.
* Angles are in rad and wrapped to [−π, π).

Every function is pure, jit- and vmap-able, batches over leading dimensions (``(..., 4)`` quaternions,
``(..., 3)`` vectors, ``(..., 3, 3)`` matrices), keeps the input float dtype, and has finite gradients
everywhere, including at the zero rotation.
"""

from collections.abc import Sequence

import jax.numpy as jnp
import jax.random as jr
from jaxtyping import Array, ArrayLike, Float, PRNGKeyArray

from pdrjax._platform import stack_last

__all__ = [
    "angle_diff",
    "circular_mean",
    "euler_from_matrix",
    "fit_rotation",
    "heading_from_quat",
    "matrix_from_euler",
    "quat_conjugate",
    "quat_from_euler",
    "quat_from_matrix",
    "quat_from_rotvec",
    "quat_multiply",
    "quat_normalize",
    "quat_propagate",
    "quat_rotate",
    "quat_slerp",
    "quat_to_euler",
    "quat_to_matrix",
    "quat_to_rotvec",
    "random_quaternion",
    "rate_matrix",
    "wrap_angle",
]

# Gimbal lock is declared when |cos b − sin b| (or |cos b + sin b|) ≤ this many ε times the other
# modulus, i.e. |pitch ∓ π/2| ≲ 64 ε; setting roll = 0 there moves the quaternion by at most ~this many ε.
_LOCK_EPS = 32.0


# --------------------------------------------------------------------------------------------- helpers


def _float(x: ArrayLike) -> Array:
    x = jnp.asarray(x)
    return x if jnp.issubdtype(x.dtype, jnp.floating) else x.astype(jnp.result_type(float))


def _eps(x: Array) -> float:
    return float(jnp.finfo(x.dtype).eps)


def _broadcast_batch(a: Array, b: Array, core_a: int, core_b: int) -> tuple[Array, Array]:
    """Broadcast the leading (batch) dimensions of a and b explicitly, leaving their last core_* dims."""
    batch = jnp.broadcast_shapes(a.shape[: a.ndim - core_a], b.shape[: b.ndim - core_b])
    return (
        jnp.broadcast_to(a, batch + a.shape[a.ndim - core_a :]),
        jnp.broadcast_to(b, batch + b.shape[b.ndim - core_b :]),
    )


def _safe_sqrt(x: Array) -> Array:
    # Double where: the gradient of sqrt at 0 is inf, and inf * 0 would poison the chain rule with NaN.
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def _safe_atan2(y: Array, x: Array) -> Array:
    # atan2(0, 0) = 0 by convention, but its gradient there is 0/0; route that point to a harmless input.
    zero = (x == 0) & (y == 0)
    return jnp.where(zero, 0.0, jnp.arctan2(y, jnp.where(zero, 1.0, x)))


def _canonical(q: Array) -> Array:
    return jnp.where(q[..., :1] < 0, -q, q)


# ---------------------------------------------------------------------------------------- quaternions


def quat_multiply(p: Float[ArrayLike, "... 4"], q: Float[ArrayLike, "... 4"]) -> Float[Array, "... 4"]:
    """Hamilton product p ⊗ q (scalar first).

    Args:
        p: Left factor, shape (..., 4).
        q: Right factor, shape (..., 4); batch dimensions broadcast with those of p.

    Returns:
        p ⊗ q, shape (broadcast batch, 4). For rotations, ``R(p ⊗ q) = R(p) R(q)``.
    """
    p, q = _broadcast_batch(_float(p), _float(q), 1, 1)
    pw, px, py, pz = (p[..., i] for i in range(4))
    qw, qx, qy, qz = (q[..., i] for i in range(4))
    # w = pw qw − pu·qu, u = pw qu + qw pu + pu × qu, written on components (and assembled without a
    # minor-axis concatenate, which XLA:CPU compiles into a slow loop: `stack_last`).
    return stack_last(
        pw * qw - (px * qx + py * qy + pz * qz),
        pw * qx + qw * px + (py * qz - pz * qy),
        pw * qy + qw * py + (pz * qx - px * qz),
        pw * qz + qw * pz + (px * qy - py * qx),
    )


def quat_conjugate(q: Float[ArrayLike, "... 4"]) -> Float[Array, "... 4"]:
    """Conjugate q* = [w, −x, −y, −z]; the inverse rotation (nav to body) for a unit quaternion.

    Args:
        q: Quaternion, shape (..., 4).

    Returns:
        q*, shape (..., 4).
    """
    q = _float(q)
    sign = jnp.where(jnp.arange(4) == 0, 1.0, -1.0).astype(q.dtype)
    return q * sign.reshape((1,) * (q.ndim - 1) + (4,))


def quat_normalize(q: Float[ArrayLike, "... 4"]) -> Float[Array, "... 4"]:
    """Scale q to unit norm; a zero (or underflowing) quaternion becomes the identity [1, 0, 0, 0].

    The sign is kept (no canonicalisation), so the map is smooth along a trajectory.

    Args:
        q: Quaternion, shape (..., 4), any non-negative norm.

    Returns:
        Unit quaternion, shape (..., 4).
    """
    q = _float(q)
    n2 = jnp.sum(q * q, axis=-1, keepdims=True)
    pos = n2 > 0
    unit = q * jnp.where(pos, jnp.reciprocal(jnp.sqrt(jnp.where(pos, n2, 1.0))), 0.0)
    identity = jnp.zeros_like(q).at[..., 0].set(1.0)
    return jnp.where(pos, unit, identity)


def quat_rotate(q: Float[ArrayLike, "... 4"], v: Float[ArrayLike, "... 3"]) -> Float[Array, "... 3"]:
    """Rotate body vectors into the navigation frame, v_n = R(q) v_b = q ⊗ [0, v_b] ⊗ q*.

    Args:
        q: Unit quaternion q_nb, shape (..., 4).
        v: Vector(s) in the body frame (any unit), shape (..., 3); batch dimensions broadcast with q.

    Returns:
        The same vector(s) in the navigation frame (same unit), shape (broadcast batch, 3).
    """
    q, v = _broadcast_batch(_float(q), _float(v), 1, 1)
    w, x, y, z = (q[..., i] for i in range(4))
    vx, vy, vz = (v[..., i] for i in range(3))
    # Expanded sandwich product for unit q: v + w t + u × t with t = 2 u × v, on components.
    tx, ty, tz = 2.0 * (y * vz - z * vy), 2.0 * (z * vx - x * vz), 2.0 * (x * vy - y * vx)
    return stack_last(
        vx + w * tx + (y * tz - z * ty), vy + w * ty + (z * tx - x * tz), vz + w * tz + (x * ty - y * tx)
    )


def quat_to_matrix(q: Float[ArrayLike, "... 4"]) -> Float[Array, "... 3 3"]:
    """Body-to-nav direction cosine matrix R(q) = R_nb.

    Args:
        q: Unit quaternion q_nb, shape (..., 4).

    Returns:
        R, shape (..., 3, 3), with ``v_n = R @ v_b``; column j is body axis j in ENU coordinates.
    """
    q = _float(q)
    # Rotating the three basis vectors gives the columns; this keeps a single rotation formula.
    columns = quat_rotate(q[..., None, :], jnp.eye(3, dtype=q.dtype))
    return jnp.swapaxes(columns, -1, -2)


def quat_from_matrix(R: Float[ArrayLike, "... 3 3"]) -> Float[Array, "... 4"]:
    """Unit quaternion of a rotation matrix, robust for every rotation (Shepperd's method).

    The symmetric matrix K = 4 q qᵀ is linear in R. Its diagonal (4w², 4x², 4y², 4z²) sums to 4, so the
    largest entry is at least 1: dividing its row by 2√K_kk recovers q without cancellation, for any
    rotation angle including 180°. The choice is a select, so the function jits and differentiates.

    Args:
        R: Body-to-nav rotation matrix, shape (..., 3, 3). Slightly non-orthogonal input is tolerated
            (the result is renormalised).

    Returns:
        q_nb with ``quat_to_matrix(q) ≈ R``, shape (..., 4), canonical sign w ≥ 0.
    """
    R = _float(R)
    r = [[R[..., i, j] for j in range(3)] for i in range(3)]
    tr = r[0][0] + r[1][1] + r[2][2]
    sx, sy, sz = r[2][1] - r[1][2], r[0][2] - r[2][0], r[1][0] - r[0][1]
    pxy, pxz, pyz = r[0][1] + r[1][0], r[0][2] + r[2][0], r[1][2] + r[2][1]
    K = jnp.stack(
        [
            jnp.stack([1.0 + tr, sx, sy, sz], axis=-1),
            jnp.stack([sx, 1.0 + 2.0 * r[0][0] - tr, pxy, pxz], axis=-1),
            jnp.stack([sy, pxy, 1.0 + 2.0 * r[1][1] - tr, pyz], axis=-1),
            jnp.stack([sz, pxz, pyz, 1.0 + 2.0 * r[2][2] - tr], axis=-1),
        ],
        axis=-2,
    )
    diag = jnp.diagonal(K, axis1=-2, axis2=-1)
    k = jnp.argmax(diag, axis=-1)
    row = jnp.take_along_axis(K, k[..., None, None], axis=-2)[..., 0, :]
    kk = jnp.take_along_axis(diag, k[..., None], axis=-1)
    return _canonical(quat_normalize(row / (2.0 * jnp.sqrt(kk))))


def quat_from_rotvec(rotvec: Float[ArrayLike, "... 3"]) -> Float[Array, "... 4"]:
    """Quaternion exp([0, θ/2 · n]) = [cos(θ/2), sin(θ/2) n] of a rotation vector θ n.

    Args:
        rotvec: Rotation vector (axis times angle), rad, shape (..., 3). Any length; no wrapping needed.

    Returns:
        Unit quaternion, shape (..., 4). Its sign is not canonicalised (w < 0 for angles beyond π), so
        the map stays smooth; gradients are exact and finite at the zero rotation.
    """
    rotvec = _float(rotvec)
    theta2 = jnp.sum(rotvec * rotvec, axis=-1, keepdims=True)
    # Both factors are even in θ, i.e. functions of θ²; near 0 use their series (error ≪ ε in value and
    # first derivatives) and keep the sqrt branch away from θ² = 0 so its gradient stays finite.
    small = theta2 < _eps(rotvec) ** 0.5
    theta = jnp.sqrt(jnp.where(small, 1.0, theta2))
    cos_half = jnp.where(small, 1.0 - theta2 / 8.0 + theta2**2 / 384.0, jnp.cos(0.5 * theta))
    sin_half_over_theta = jnp.where(
        small, 0.5 - theta2 / 48.0 + theta2**2 / 3840.0, jnp.sin(0.5 * theta) / theta
    )
    return jnp.concatenate([cos_half, sin_half_over_theta * rotvec], axis=-1)


def quat_to_rotvec(q: Float[ArrayLike, "... 4"]) -> Float[Array, "... 3"]:
    """Rotation vector θ n of a unit quaternion, with angle θ in [0, π].

    Args:
        q: Unit quaternion, shape (..., 4); q and −q give the same result.

    Returns:
        Rotation vector, rad, shape (..., 3); finite gradients at the identity.
    """
    q = _canonical(_float(q))
    w, u = q[..., :1], q[..., 1:]
    s2 = jnp.sum(u * u, axis=-1, keepdims=True)
    w2 = w * w
    # θ/|u| = 2 atan2(|u|, w)/|u| is even in |u|; near the identity use its series in x = |u|²/w².
    small = s2 <= _eps(q) ** 0.5 * w2
    w_safe = jnp.where(small & (w > 0), w, 1.0)
    x = s2 / (w_safe * w_safe)
    series = 2.0 / w_safe * (1.0 - x / 3.0 + x * x / 5.0)
    s = jnp.sqrt(jnp.where(small, 1.0, s2))
    exact = 2.0 * jnp.arctan2(s, w) / s
    return jnp.where(small, series, exact) * u


# ------------------------------------------------------------------------------------------ Euler angles


def _axis_quat(angle: Array, axis: int) -> Array:
    half = 0.5 * angle
    zero = jnp.zeros_like(angle)
    parts = [jnp.cos(half), zero, zero, zero]
    parts[1 + axis] = jnp.sin(half)
    return jnp.stack(parts, axis=-1)


def quat_from_euler(
    roll: Float[ArrayLike, "..."], pitch: Float[ArrayLike, "..."], heading: Float[ArrayLike, "..."]
) -> Float[Array, "... 4"]:
    """Quaternion q_nb of Euler angles, R_nb = Rz(−heading) · Rx(pitch) · Ry(roll).

    Args:
        roll: Roll about the body forward axis, rad (right side down positive), shape (...).
        pitch: Pitch about the body right axis, rad (forward axis up positive), shape (...).
        heading: Heading of the forward axis from north, clockwise, rad, shape (...).
            The three shapes broadcast together; any angle values are accepted.

    Returns:
        Unit quaternion q_nb, shape (..., 4), canonical sign w ≥ 0.
    """
    roll, pitch, heading = jnp.broadcast_arrays(_float(roll), _float(pitch), _float(heading))
    q = quat_multiply(quat_multiply(_axis_quat(-heading, 2), _axis_quat(pitch, 0)), _axis_quat(roll, 1))
    return _canonical(q)


def quat_to_euler(
    q: Float[ArrayLike, "... 4"],
) -> tuple[Float[Array, "..."], Float[Array, "..."], Float[Array, "..."]]:
    """Euler angles (roll, pitch, heading) of a unit quaternion; inverse of :func:`quat_from_euler`.

    Derivation: with half angles a = −ψ/2, b = pitch/2, g = roll/2, the product Rz·Rx·Ry gives in complex
    form (w + i z) ± (x + i y) = (cos b ± sin b) e^{i(a ± g)}. So pitch follows from the two moduli and
    a ± g from the two arguments; this is well conditioned everywhere, and at gimbal lock one modulus
    vanishes and its argument drops out (see the module docstring for the choice roll = 0).

    Args:
        q: Unit quaternion q_nb, shape (..., 4); q and −q give the same angles.

    Returns:
        (roll, pitch, heading), rad, each shape (...): roll in [−π, π), pitch in [−π/2, π/2],
        heading in [−π, π).
    """
    q = _float(q)
    w, x, y, z = (q[..., i] for i in range(4))
    plus_re, plus_im = w + x, z + y
    minus_re, minus_im = w - x, z - y
    n_plus = _safe_sqrt(plus_re**2 + plus_im**2)
    n_minus = _safe_sqrt(minus_re**2 + minus_im**2)
    pitch = 2.0 * _safe_atan2(n_plus, n_minus) - 0.5 * jnp.pi
    a_plus_g = _safe_atan2(plus_im, plus_re)
    a_minus_g = _safe_atan2(minus_im, minus_re)
    tol = _LOCK_EPS * _eps(q)
    # Lock: give the undefined argument the value of the defined one, which makes roll = a+g − (a−g) = 0.
    a_minus_g = jnp.where(n_minus <= tol * n_plus, a_plus_g, a_minus_g)
    a_plus_g = jnp.where(n_plus <= tol * n_minus, a_minus_g, a_plus_g)
    roll = wrap_angle(a_plus_g - a_minus_g)
    heading = wrap_angle(-(a_plus_g + a_minus_g))
    return roll, pitch, heading


def matrix_from_euler(
    roll: Float[ArrayLike, "..."], pitch: Float[ArrayLike, "..."], heading: Float[ArrayLike, "..."]
) -> Float[Array, "... 3 3"]:
    """Rotation matrix R_nb = Rz(−heading) · Rx(pitch) · Ry(roll).

    Args:
        roll: Roll, rad, shape (...).
        pitch: Pitch, rad, shape (...).
        heading: Heading (from north, clockwise), rad, shape (...).

    Returns:
        Body-to-nav rotation matrix, shape (..., 3, 3).
    """
    return quat_to_matrix(quat_from_euler(roll, pitch, heading))


def euler_from_matrix(
    R: Float[ArrayLike, "... 3 3"],
) -> tuple[Float[Array, "..."], Float[Array, "..."], Float[Array, "..."]]:
    """Euler angles (roll, pitch, heading) of a body-to-nav rotation matrix; see :func:`quat_to_euler`.

    Args:
        R: Body-to-nav rotation matrix, shape (..., 3, 3).

    Returns:
        (roll, pitch, heading), rad, each shape (...), with the ranges and gimbal-lock rule of the module.
    """
    return quat_to_euler(quat_from_matrix(R))


def heading_from_quat(q: Float[ArrayLike, "... 4"]) -> Float[Array, "..."]:
    """Heading ψ of the body forward axis: atan2(east, north) of its nav-frame direction R[:, 1].

    Equals the heading of :func:`quat_to_euler` whenever the forward axis is not vertical. When it is
    exactly vertical (pitch = ±π/2) the horizontal projection is zero and 0 is returned, with gradient 0.

    Args:
        q: Unit quaternion q_nb, shape (..., 4).

    Returns:
        Heading, rad, clockwise from north, in [−π, π), shape (...).
    """
    q = _float(q)
    forward = quat_rotate(q, jnp.array([0.0, 1.0, 0.0], dtype=q.dtype))
    return wrap_angle(_safe_atan2(forward[..., 0], forward[..., 1]))


# ------------------------------------------------------------------------------------------- kinematics


def rate_matrix(omega: Float[ArrayLike, "... 3"]) -> Float[Array, "... 4 4"]:
    """Matrix Ω(ω) of the quaternion kinematics q̇ = ½ Ω(ω) q, i.e. Ω(ω) q = q ⊗ [0, ω].

    For q = [w, x, y, z], Ω = [[0, −ωx, −ωy, −ωz], [ωx, 0, ωz, −ωy], [ωy, −ωz, 0, ωx], [ωz, ωy, −ωx, 0]].

    Args:
        omega: Body angular rate ω_b (of the body relative to nav, in body axes), rad/s, shape (..., 3).

    Returns:
        Ω(ω), shape (..., 4, 4), in rad/s. It is skew-symmetric, with Ω² = −|ω|² I.
    """
    omega = _float(omega)
    pure = jnp.concatenate([jnp.zeros_like(omega[..., :1]), omega], axis=-1)
    # Column j is e_j ⊗ [0, ω]; deriving it from the product keeps a single Hamilton formula.
    columns = quat_multiply(jnp.eye(4, dtype=omega.dtype), pure[..., None, :])
    return jnp.swapaxes(columns, -1, -2)


def quat_propagate(
    q: Float[ArrayLike, "... 4"], omega: Float[ArrayLike, "... 3"], dt: Float[ArrayLike, "..."]
) -> Float[Array, "... 4"]:
    """Exact attitude update over dt for a constant body rate: q ⊗ exp([0, ½ ω dt]), renormalised.

    This is the closed-form solution exp(½ Ω(ω) dt) q of q̇ = ½ Ω(ω) q, so it has no discretisation
    error for constant ω.

    Args:
        q: Unit quaternion q_nb at the start of the interval, shape (..., 4).
        omega: Body angular rate, rad/s, shape (..., 3), constant over the interval.
        dt: Interval length, s, scalar or shape (...) broadcastable with the batch of omega; cast to
            omega's dtype.

    Returns:
        q_nb at the end of the interval, unit norm, shape (broadcast batch, 4); the sign follows q.
    """
    omega = _float(omega)
    dt = jnp.asarray(dt, dtype=omega.dtype)
    omega, dt = _broadcast_batch(omega, dt, 1, 0)
    return quat_normalize(quat_multiply(q, quat_from_rotvec(omega * dt[..., None])))


def fit_rotation(
    source: Float[ArrayLike, "... N 3"],
    target: Float[ArrayLike, "... N 3"],
    weights: Float[ArrayLike, "... N"] | None = None,
) -> Float[Array, "... 3 3"]:
    """The rotation R minimising Σ w_i |target_i − R source_i|² (Wahba's problem; the Kabsch/SVD solution).

    With ``H = Σ w_i target_i source_iᵀ = U S Vᵀ``, ``R = U diag(1, 1, d) Vᵀ`` where ``d = det(U Vᵀ)``
    keeps R a proper rotation (never a reflection). R is unique when the vectors span at least two
    directions; for vectors along one line (or none) any rotation about that line fits and the one
    returned is arbitrary. Unlike the rest of the module its gradient is not finite everywhere: the SVD's
    is undefined where two singular values of H coincide.

    Args:
        source: vectors in the frame R maps from, ``(..., N, 3)``, any unit.
        target: the same vectors measured in the frame R maps to, ``(..., N, 3)``, same unit; batch
            dimensions broadcast with those of source.
        weights: non-negative weights ``(..., N)`` (cast to source's dtype); None for equal weights.
            A zero weight excludes a pair, but its vectors must still be finite.

    Returns:
        R, ``(..., 3, 3)``, with ``target ≈ R @ source``.
    """
    source, target = _broadcast_batch(_float(source), _float(target), 2, 2)
    if weights is None:
        weights = jnp.ones(source.shape[:-1], dtype=source.dtype)
    weights = jnp.broadcast_to(jnp.asarray(weights, dtype=source.dtype), source.shape[:-1])
    H = jnp.einsum("...ni,...nj->...ij", target * weights[..., None], source)
    U, _, Vt = jnp.linalg.svd(H)
    # det(U Vᵀ) = ±1; a reflection is turned into the nearest rotation by flipping the weakest axis.
    det = jnp.linalg.det(U @ Vt)
    ones = jnp.ones_like(det)
    flip = jnp.stack([ones, ones, jnp.where(det < 0, -ones, ones)], axis=-1)
    return (U * flip[..., None, :]) @ Vt


# ---------------------------------------------------------------------------------------------- angles


def wrap_angle(a: Float[ArrayLike, "..."]) -> Float[Array, "..."]:
    """Wrap angles to [−π, π); π maps to −π.

    Args:
        a: Angle(s), rad, any shape.

    Returns:
        Wrapped angle(s), rad, same shape; the gradient is 1 everywhere.
    """
    a = _float(a)
    r = jnp.remainder(a + jnp.pi, 2.0 * jnp.pi) - jnp.pi
    # remainder() can round a tiny negative input up to the full period, landing on +π.
    return jnp.where(r >= jnp.pi, r - 2.0 * jnp.pi, r)


def angle_diff(a: Float[ArrayLike, "..."], b: Float[ArrayLike, "..."]) -> Float[Array, "..."]:
    """Signed shortest angular difference a − b, wrapped to [−π, π).

    Args:
        a: Angle(s), rad.
        b: Angle(s), rad, same rank as a (or a scalar).

    Returns:
        wrap(a − b), rad.
    """
    return wrap_angle(_float(a) - _float(b))


def circular_mean(
    angles: Float[ArrayLike, "..."], weights: Float[ArrayLike, "..."] | None = None, axis: int = -1
) -> Float[Array, "..."]:
    """Weighted circular mean atan2(Σ w sin a, Σ w cos a), wrapped to [−π, π).

    The mean is undefined when the resultant Σ w [cos a, sin a] is zero (e.g. two opposite angles with
    equal weights); 0 is returned there, with a zero (not NaN) gradient. Near that point the result is
    ill-conditioned.

    Args:
        angles: Angles, rad, shape (...).
        weights: Non-negative weights, same shape as angles (cast to its dtype); None for equal weights.
        axis: Axis to average over.

    Returns:
        Mean angle, rad, with ``axis`` removed.
    """
    angles = _float(angles)
    weights = jnp.ones_like(angles) if weights is None else jnp.asarray(weights, dtype=angles.dtype)
    s = jnp.sum(weights * jnp.sin(angles), axis=axis)
    c = jnp.sum(weights * jnp.cos(angles), axis=axis)
    return wrap_angle(_safe_atan2(s, c))


# ---------------------------------------------------------------------------------------------- random


def quat_slerp(
    q0: Float[ArrayLike, "... 4"], q1: Float[ArrayLike, "... 4"], u: Float[ArrayLike, " N"]
) -> Float[Array, "N 4"]:
    """Geodesic interpolation between unit quaternions at fractions ``u`` in [0, 1], ``(N, 4)``.

    ``q0 ⊗ exp(u · log(q0* ⊗ q1))``: constant angular rate from ``q0`` (u = 0) to ``q1`` (u = 1) along the
    shorter arc. ``q0``, ``q1`` are ``(4,)`` or ``(N, 4)``.
    """
    u = _float(u)
    q0 = jnp.broadcast_to(jnp.asarray(q0, u.dtype), (*u.shape, 4))
    q1 = jnp.broadcast_to(jnp.asarray(q1, u.dtype), (*u.shape, 4))
    delta = quat_to_rotvec(quat_multiply(quat_conjugate(q0), q1))
    return quat_multiply(q0, quat_from_rotvec(u[:, None] * delta))


def random_quaternion(*, key: PRNGKeyArray, shape: Sequence[int] = ()) -> Float[Array, "*shape 4"]:
    """Rotations drawn uniformly (Haar measure) on SO(3).

    A normalised 4-D standard Gaussian is uniform on the unit 3-sphere, which covers SO(3) twice and
    evenly; folding to w ≥ 0 keeps it uniform.

    Args:
        key: JAX PRNG key.
        shape: Batch shape.

    Returns:
        Unit quaternions, shape (*shape, 4), canonical sign w ≥ 0, default float dtype.
    """
    return _canonical(quat_normalize(jr.normal(key, (*shape, 4))))
