import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest
from _motion import tumbling_field
from filterpy.kalman import JulierSigmaPoints as FilterpyJulier
from filterpy.kalman import MerweScaledSigmaPoints as FilterpyMerwe
from filterpy.kalman import UnscentedKalmanFilter

from pdrjax.filters import (
    AdditiveNoiseModel,
    CubatureSigmaPoints,
    JulierSigmaPoints,
    MerweSigmaPoints,
    safe_cholesky,
    sigma_points,
    ukf_filter,
)
from pdrjax.magnetics import residual_bias_model

SCHEMES = [
    JulierSigmaPoints(kappa=1.0),
    MerweSigmaPoints(alpha=0.5, beta=2.0, kappa=0.0),
    CubatureSigmaPoints(),
]


def random_spd(key, n):
    a = jr.normal(key, (n, n))
    return a @ a.T + 0.1 * jnp.eye(n)


# ---------------------------------------------------------------------------------------------------------
# sigma points and square roots


@pytest.mark.parametrize("scheme", SCHEMES, ids=lambda s: type(s).__name__)
def test_sigma_points_reproduce_mean_and_covariance(scheme):
    n = 4
    mean = jr.normal(jr.PRNGKey(0), (n,))
    cov = random_spd(jr.PRNGKey(1), n)
    points = sigma_points(scheme, mean, jnp.linalg.cholesky(cov))
    wm, wc = scheme.weights(n, mean.dtype)
    np.testing.assert_allclose(jnp.sum(wm), 1.0, atol=1e-14)
    np.testing.assert_allclose(wm @ points, mean, atol=1e-13)
    deviation = points - mean[None, :]
    # The covariance weights add (1 - α² + β) at the centre, whose deviation is zero: exact for all.
    np.testing.assert_allclose(deviation.T @ (wc[:, None] * deviation), cov, atol=1e-12)


def test_julier_is_merwe_with_unit_alpha_and_zero_beta():
    n, kappa = 3, 2.0
    julier, merwe = JulierSigmaPoints(kappa=kappa), MerweSigmaPoints(alpha=1.0, beta=0.0, kappa=kappa)
    for a, b in zip(julier.weights(n, jnp.float64), merwe.weights(n, jnp.float64), strict=True):
        np.testing.assert_allclose(a, b, atol=1e-15)
    np.testing.assert_allclose(julier.offsets(n, jnp.float64), merwe.offsets(n, jnp.float64), atol=1e-15)


def test_sigma_points_match_filterpy():
    n = 3
    mean = jnp.array([1.0, -2.0, 0.5])
    cov = random_spd(jr.PRNGKey(2), n)
    for ours, theirs in [
        (JulierSigmaPoints(kappa=2.0), FilterpyJulier(n, kappa=2.0)),
        (MerweSigmaPoints(alpha=0.3, beta=2.0, kappa=1.0), FilterpyMerwe(n, alpha=0.3, beta=2.0, kappa=1.0)),
    ]:
        points = sigma_points(ours, mean, jnp.linalg.cholesky(cov))
        np.testing.assert_allclose(points, theirs.sigma_points(np.asarray(mean), np.asarray(cov)), atol=1e-12)
        wm, wc = ours.weights(n, jnp.float64)
        np.testing.assert_allclose(wm, theirs.Wm, atol=1e-15)
        np.testing.assert_allclose(wc, theirs.Wc, atol=1e-15)


def test_safe_cholesky_is_plain_cholesky_for_positive_definite():
    cov = random_spd(jr.PRNGKey(3), 3)
    L, repaired = safe_cholesky(cov)
    np.testing.assert_allclose(L, np.linalg.cholesky(np.asarray(cov)), atol=1e-14)
    assert not repaired


@pytest.mark.parametrize(
    "cov",
    [
        np.diag([1.0, 1e-3, -1e-6]),  # slightly indefinite (round-off in a covariance update)
        np.diag([4.0, 0.0, 1.0]),  # singular
        np.array([[1.0, 2.0], [2.0, 1.0]]),  # clearly indefinite
    ],
)
def test_safe_cholesky_repairs_and_flags(cov):
    assert (
        np.any(np.isnan(np.asarray(jnp.linalg.cholesky(jnp.asarray(cov))))) or np.linalg.eigvalsh(cov)[0] == 0
    )
    L, repaired = safe_cholesky(jnp.asarray(cov))
    assert repaired and np.all(np.isfinite(L))
    rebuilt = np.asarray(L @ L.T)
    assert np.all(np.linalg.eigvalsh(rebuilt) > 0)
    # The repair only lifts the bad eigenvalues to the floor n·ε·max|λ|.
    n = cov.shape[0]
    floor = n * np.finfo(np.float64).eps * np.abs(np.linalg.eigvalsh(cov)).max()
    np.testing.assert_allclose(
        np.linalg.eigvalsh(rebuilt), np.maximum(np.linalg.eigvalsh(cov), floor), atol=1e-12
    )


def test_safe_cholesky_gradient_finite_for_isotropic_covariance():
    """eigh's derivative is singular for repeated eigenvalues; the repair must keep it out of gradients."""

    def f(scale):
        L, _ = safe_cholesky(scale * jnp.eye(3))
        return jnp.sum(L)

    np.testing.assert_allclose(jax.grad(f)(4.0), 3 * 0.5 / 2.0, rtol=1e-12)  # d/ds 3 sqrt(s) at s = 4


# ---------------------------------------------------------------------------------------------------------
# the filter against exact references


def linear_model(dtype=jnp.float64):
    F = jnp.array([[1.0, 0.1, 0.0], [0.0, 1.0, 0.1], [0.0, 0.0, 0.98]], dtype)
    H = jnp.array([[1.0, 0.0, 0.0], [0.0, 0.5, 1.0]], dtype)
    Q = jnp.diag(jnp.array([1e-3, 4e-3, 1e-2], dtype))
    R = jnp.array([[0.2, 0.05], [0.05, 0.1]], dtype)
    model = AdditiveNoiseModel(lambda x, u: F @ x + u, lambda x, u: H @ x, Q, R)
    return model, F, H, Q, R


def kalman_filter(F, H, Q, R, x, P, ys, us, mask):
    """The exact Kalman filter in numpy (predict, then update), as the reference."""
    means, covs, loglik = [], [], 0.0
    for y, u, observed in zip(ys, us, mask, strict=True):
        x, P = F @ x + u, F @ P @ F.T + Q
        if observed:
            S = H @ P @ H.T + R
            K = P @ H.T @ np.linalg.inv(S)
            v = y - H @ x
            loglik += -0.5 * (
                v @ np.linalg.solve(S, v) + np.log(np.linalg.det(S)) + len(y) * np.log(2 * np.pi)
            )
            x, P = x + K @ v, P - K @ S @ K.T
        means.append(x)
        covs.append(P)
    return np.array(means), np.array(covs), loglik


@pytest.mark.parametrize("scheme", SCHEMES, ids=lambda s: type(s).__name__)
def test_linear_gaussian_model_reproduces_the_kalman_filter(scheme):
    model, F, H, Q, R = linear_model()
    T = 60
    ys = jr.normal(jr.PRNGKey(4), (T, 2))
    us = 0.1 * jr.normal(jr.PRNGKey(5), (T, 3))
    mask = jnp.arange(T) % 7 != 3  # every seventh measurement missing
    x0, P0 = jnp.array([0.5, -0.2, 0.1]), jnp.diag(jnp.array([1.0, 2.0, 0.5]))
    result = jax.jit(lambda ys, us: ukf_filter(model, x0, P0, ys, us, mask=mask, scheme=scheme))(ys, us)
    means, covs, loglik = kalman_filter(*map(np.asarray, (F, H, Q, R, x0, P0, ys, us, mask)))
    np.testing.assert_allclose(result.means, means, atol=1e-10)
    np.testing.assert_allclose(result.covs, covs, atol=1e-10)
    np.testing.assert_allclose(result.log_likelihood, loglik, rtol=1e-10)
    np.testing.assert_array_equal(result.used, mask)


@pytest.mark.parametrize(
    "ours, theirs",
    [
        (JulierSigmaPoints(kappa=0.0), lambda: FilterpyJulier(3, kappa=0.0)),
        (
            MerweSigmaPoints(alpha=0.8, beta=2.0, kappa=0.0),
            lambda: FilterpyMerwe(3, alpha=0.8, beta=2.0, kappa=0.0),
        ),
    ],
    ids=["julier", "merwe"],
)
def test_paper_model_agrees_with_filterpy(ours, theirs):
    """The paper's residual-bias model against filterpy's UKF (an independent implementation).

    filterpy (2.0) redraws the sigma points from the predicted mean and covariance before the update, as
    pdrjax does by default (redraw=True).
    """
    num_steps, field = 300, 50.0
    true_bias = jnp.array([2.0, -1.5, 3.0])
    samples = tumbling_field(jr.PRNGKey(6), num_steps) + true_bias[None, :]
    samples = samples + 0.5 * jr.normal(jr.PRNGKey(7), samples.shape)
    model, observation = residual_bias_model(
        reference_field=field, process_std_uT=0.02, measurement_std_uT=0.5
    )
    P0 = 4.0 * jnp.eye(3)
    result = ukf_filter(
        model,
        jnp.zeros(3),
        P0,
        jnp.broadcast_to(observation, (num_steps, 1)),
        samples,
        scheme=ours,
        redraw=True,
    )

    ukf = UnscentedKalmanFilter(
        dim_x=3,
        dim_z=1,
        dt=1.0,
        fx=lambda x, dt: x,
        hx=lambda w, m: np.array([np.sum((m - w) ** 2)]),
        points=theirs(),
    )
    ukf.x, ukf.P = np.zeros(3), np.asarray(P0)
    ukf.Q, ukf.R = np.asarray(model.process_cov), np.asarray(model.measurement_cov)
    means, covs, loglik = [], [], 0.0
    for m in np.asarray(samples):
        ukf.predict()
        ukf.update(np.asarray(observation), m=m)
        means.append(ukf.x.copy())
        covs.append(ukf.P.copy())
        loglik += ukf.log_likelihood
    np.testing.assert_allclose(result.means, np.array(means), atol=1e-8)
    np.testing.assert_allclose(result.covs, np.array(covs), atol=1e-8)
    np.testing.assert_allclose(result.log_likelihood, loglik, rtol=1e-8)


def test_redraw_and_reuse_agree_for_identity_dynamics_without_process_noise():
    """With f = identity and Q = 0 the propagated points are the redrawn ones (the paper's model, Q -> 0)."""
    model, _, _, _, R = linear_model()
    model = AdditiveNoiseModel(lambda x, u: x, lambda x, u: jnp.sin(x[:2]) + x[2], jnp.zeros((3, 3)), R)
    ys = jr.normal(jr.PRNGKey(8), (30, 2))
    us = jnp.zeros((30, 3))
    a = ukf_filter(model, jnp.zeros(3), jnp.eye(3), ys, us, redraw=True)
    b = ukf_filter(model, jnp.zeros(3), jnp.eye(3), ys, us, redraw=False)
    np.testing.assert_allclose(a.means, b.means, atol=1e-10)


def test_nonpositive_covariance_is_repaired_and_flagged_not_nan():
    model, _, _, _, _ = linear_model()
    ys = jr.normal(jr.PRNGKey(9), (10, 2))
    bad_P0 = jnp.diag(jnp.array([1.0, -0.5, 1.0]))
    result = ukf_filter(model, jnp.zeros(3), bad_P0, ys, jnp.zeros((10, 3)))
    assert bool(result.repaired[0])
    assert np.all(np.isfinite(result.means)) and np.all(np.isfinite(result.covs))


def test_float32_filter_runs_and_matches_float64():
    model, *_ = linear_model()
    ys = jr.normal(jr.PRNGKey(10), (40, 2))
    us = jnp.zeros((40, 3))
    r64 = ukf_filter(model, jnp.zeros(3), jnp.eye(3), ys, us)
    model32, *_ = linear_model(jnp.float32)
    r32 = ukf_filter(
        model32,
        jnp.zeros(3, jnp.float32),
        jnp.eye(3, dtype=jnp.float32),
        ys.astype(jnp.float32),
        us.astype(jnp.float32),
    )
    assert r32.means.dtype == jnp.float32
    # float32 round-off (1.2e-7) amplified by the O(10) condition number of the innovation covariance.
    np.testing.assert_allclose(r32.means, r64.means, atol=1e-5)
    assert not np.any(r32.repaired)
