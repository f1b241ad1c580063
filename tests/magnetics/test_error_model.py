import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest

from pdrjax.magnetics import (
    ErrorRanges,
    MagneticErrors,
    distort,
    non_orthogonality_matrix,
    sample_errors,
    undistort,
)

# float64 round-off on O(500 µT) numbers through a 3x3 inverse: ~1e-13 relative; 1e-10 absolute is safe.
ATOL_UT = 1e-10


def test_identity_errors_change_nothing():
    errors = MagneticErrors.identity()
    np.testing.assert_array_equal(errors.D, np.eye(3))
    np.testing.assert_array_equal(errors.b, np.zeros(3))
    field = jr.normal(jr.PRNGKey(0), (10, 3))
    np.testing.assert_array_equal(errors.distort(field), field)


def test_combined_model_equals_the_five_terms_applied_in_order():
    """Eq. 6 applied term by term equals Eq. 9 with D, b from Eq. 7-8."""
    errors = sample_errors(key=jr.PRNGKey(1))
    field = 48.0 * jr.normal(jr.PRNGKey(2), (20, 3))
    K1 = np.diag(np.asarray(errors.scale_factors))
    K2, K3 = np.asarray(errors.non_orthogonality), np.asarray(errors.soft_iron)
    step_by_step = (
        K1 @ K2 @ (K3 @ np.asarray(field).T + np.asarray(errors.hard_iron_uT)[:, None])
    ).T + np.asarray(errors.sensor_bias_uT)
    np.testing.assert_allclose(errors.distort(field), step_by_step, atol=ATOL_UT)
    np.testing.assert_allclose(errors.D, K1 @ K2 @ K3, atol=1e-14)


def test_undistort_inverts_distort_exactly():
    errors = sample_errors(key=jr.PRNGKey(3))
    field = 50.0 * jr.normal(jr.PRNGKey(4), (4, 7, 3))  # any leading shape
    round_trip = undistort(distort(field, errors.D, errors.b), errors.D, errors.b)
    np.testing.assert_allclose(round_trip, field, atol=ATOL_UT)


def test_non_orthogonality_matrix_geometry():
    np.testing.assert_allclose(non_orthogonality_matrix(jnp.zeros(3)), np.eye(3), atol=0)
    angles = jnp.array([0.01, -0.02, 0.015])
    K2 = non_orthogonality_matrix(angles)
    np.testing.assert_allclose(jnp.linalg.norm(K2, axis=1), np.ones(3), atol=1e-15)
    # The x and y sensing axes are 90° - ρ apart.
    np.testing.assert_allclose(jnp.arccos(K2[0] @ K2[1]), np.pi / 2 - 0.01, atol=1e-14)


def test_sampler_is_deterministic_and_respects_documented_ranges():
    ranges = ErrorRanges()
    keys = jr.split(jr.PRNGKey(5), 4000)
    errors = jax.vmap(lambda k: sample_errors(key=k))(keys)
    again = sample_errors(key=keys[0])
    np.testing.assert_array_equal(again.D, errors.D[0])
    assert not np.allclose(errors.D[0], errors.D[1])

    assert np.all(np.abs(errors.scale_factors - 1.0) <= ranges.scale_factor)
    diag = np.diagonal(errors.soft_iron, axis1=1, axis2=2)
    assert np.all(np.abs(diag - 1.0) <= ranges.soft_iron_diagonal)
    off = np.asarray(errors.soft_iron) * (1 - np.eye(3))
    assert np.all(np.abs(off) <= ranges.soft_iron_coupling)
    assert np.all(np.abs(errors.sensor_bias_uT) <= ranges.sensor_bias_uT)
    magnitude = np.linalg.norm(errors.hard_iron_uT, axis=1)
    assert magnitude.min() >= ranges.hard_iron_min_uT * (1 - 1e-12)
    assert magnitude.max() <= ranges.hard_iron_max_uT * (1 + 1e-12)
    # log-uniform: the median of log|b2| is the midpoint of the log range; with 4000 draws the sample
    # median's standard error is about 1.25 * range / sqrt(12 * 4000) ≈ 0.035 (range = ln 250 ≈ 5.5).
    midpoint = 0.5 * (np.log(ranges.hard_iron_min_uT) + np.log(ranges.hard_iron_max_uT))
    assert abs(np.median(np.log(magnitude)) - midpoint) < 4 * 0.035
    # K2 angles within ±1°: each row of K2 deviates from its nominal axis by at most ~sqrt(2)·1°.
    deviation = np.arccos(np.clip(np.diagonal(errors.non_orthogonality, axis1=1, axis2=2), -1, 1))
    assert np.all(deviation <= np.sqrt(2) * ranges.non_orthogonality_rad + 1e-12)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_sampler_dtype(dtype):
    errors = sample_errors(key=jr.PRNGKey(0), dtype=dtype)
    assert errors.D.dtype == dtype and errors.b.dtype == dtype
