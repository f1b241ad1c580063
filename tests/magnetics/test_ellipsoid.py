import subprocess
import sys
import textwrap
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest
import scipy.linalg
import scipy.stats
from _paths import DATA

from pdrjax.filters.linalg import unpack_symmetric3
from pdrjax.io import load_ipin
from pdrjax.magnetics import FitResult, SpherePrior, fit_ellipsoid, sample_errors, undistort
from pdrjax.magnetics import ellipsoid as ellipsoid_module

FIELD_UT = 50.0
NOISE_UT = 0.4


def unit_directions(key, num):
    """Directions uniform on the unit sphere, (num, 3)."""
    directions = jr.normal(key, (num, 3))
    directions = directions / jnp.linalg.norm(directions, axis=1, keepdims=True)
    return directions


def session(key, num=600, noise=NOISE_UT, errors_key=None):
    """Raw readings of a sensor rotated through all orientations, with its true errors."""
    k_dir, k_noise, k_err = jr.split(key, 3)
    errors = sample_errors(key=k_err if errors_key is None else errors_key)
    field = FIELD_UT * unit_directions(k_dir, num)
    readings = errors.distort(field) + noise * jr.normal(k_noise, (num, 3))
    return readings, errors


def true_A(errors, field=FIELD_UT, reference=FIELD_UT):
    """The documented gauge of D⁻¹: A = (D Dᵀ)^(-1/2), scaled so that |A (m - b)| = reference."""
    D = np.asarray(errors.D)
    return np.real(scipy.linalg.sqrtm(np.linalg.inv(D @ D.T))) * (reference / field)


def member(batch, i):
    """Member i of a vmapped pytree of results."""
    return jax.tree.map(lambda x: x[i], batch)


def sym_entries(A):
    return np.stack([A[..., 0, 0], A[..., 1, 1], A[..., 2, 2], A[..., 0, 1], A[..., 0, 2], A[..., 1, 2]], -1)


# ---------------------------------------------------------------------------------------------------------
# recovery of known parameters


def test_recovers_known_offset_and_matrix_within_their_standard_errors():
    readings, errors = session(jr.PRNGKey(0), num=2000)
    fit = fit_ellipsoid(readings, reference_field=FIELD_UT)
    assert fit.ok
    # Mahalanobis distance of the errors in (b, A) against the fitted covariance: χ²(9) if the standard
    # errors are right; P(χ²_9 > 27.9) = 0.001.
    error = np.concatenate([np.asarray(fit.b - errors.b), sym_entries(np.asarray(fit.A) - true_A(errors))])
    covariance = np.asarray(fit.covariance)[:9, :9]
    assert error @ np.linalg.solve(covariance, error) < scipy.stats.chi2.ppf(0.999, 9)
    # The residual RMS is the noise projected on the radial direction (1-D): σ, to within sampling error
    # (relative standard error of an RMS over 2000 samples: 1/sqrt(2 * 2000) ≈ 1.6 %) and the soft-iron
    # rescaling of the noise (|A| within 10 % of 1 for the sampled errors).
    assert 0.85 * NOISE_UT < fit.rms_uT < 1.15 * NOISE_UT
    np.testing.assert_allclose(fit.A, fit.A.T, atol=0)
    assert np.all(np.linalg.eigvalsh(fit.A) > 0)


def test_fit_is_a_stationary_point_of_its_least_squares_problem():
    # The Levenberg-Marquardt step is solved by its normal equations: the converged fit must still be the
    # minimum of Σ (|A (m − b)| − F)² over b and the six entries of the symmetric A (F given), i.e. the
    # gradient vanishes there while a 0.1 µT / 0.1 % step away makes it large.
    readings, _ = session(jr.PRNGKey(3), num=1500)
    fit = fit_ellipsoid(readings, reference_field=FIELD_UT)
    assert fit.ok

    def cost(b, entries):
        A = unpack_symmetric3(entries)
        return 0.5 * jnp.sum((jnp.linalg.norm((readings - b[None, :]) @ A.T, axis=-1) - FIELD_UT) ** 2)

    grad = jax.grad(cost, argnums=(0, 1))
    entries = jnp.asarray(sym_entries(np.asarray(fit.A)))
    at_fit = np.concatenate([np.asarray(g) for g in grad(fit.b, entries)])
    nearby = np.concatenate([np.asarray(g) for g in grad(fit.b + 0.1, entries * 1.001)])
    assert np.linalg.norm(at_fit) < 1e-6 * np.linalg.norm(nearby)


def test_standard_errors_are_calibrated_over_a_monte_carlo():
    """Over 200 sessions Σ (Mahalanobis distance) is χ²(200·k) when the covariance is right."""
    num_sessions = 200
    keys = jr.split(jr.PRNGKey(1), num_sessions)
    readings, errors = jax.vmap(lambda k: session(k, num=400))(keys)
    fits = jax.vmap(lambda r: fit_ellipsoid(r, reference_field=FIELD_UT))(readings)
    assert bool(jnp.all(fits.ok))
    A_true = np.stack([true_A(member(errors, i)) for i in range(num_sessions)])
    for block, err in [
        (slice(0, 3), np.asarray(fits.b - errors.b)),
        (slice(3, 9), sym_entries(np.asarray(fits.A) - A_true)),
    ]:
        cov = np.asarray(fits.covariance)[:, block, block]
        total = float(np.sum([e @ np.linalg.solve(c, e) for e, c in zip(err, cov, strict=True)]))
        dof = num_sessions * err.shape[1]
        # Two-sided 99.9 % interval of χ²(dof).
        low, high = scipy.stats.chi2.ppf([0.0005, 0.9995], dof)
        assert low < total < high, (block, total, dof)


def test_noise_free_fit_is_exact_up_to_the_rotation_gauge():
    readings, errors = session(jr.PRNGKey(2), noise=0.0)
    fit = fit_ellipsoid(readings, reference_field=FIELD_UT)
    np.testing.assert_allclose(fit.b, errors.b, atol=1e-8)
    np.testing.assert_allclose(fit.A, true_A(errors), atol=1e-10)
    np.testing.assert_allclose(jnp.linalg.norm(fit.correct(readings), axis=1), FIELD_UT, rtol=1e-10)
    # correct(distort(B)) = (A D) B, and A D is a rotation: the only freedom the magnitude leaves.
    rotation = np.asarray(fit.A @ errors.D)
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-10)
    assert np.linalg.det(rotation) > 0
    # With the rotation gauge matched, the calibration inverts the error model exactly.
    field = FIELD_UT * unit_directions(jr.PRNGKey(3), 50)
    np.testing.assert_allclose(fit.correct(errors.distort(field)), field @ rotation.T, atol=1e-8)
    np.testing.assert_allclose(undistort(errors.distort(field), errors.D, errors.b), field, atol=1e-10)


def test_gauges():
    readings, _ = session(jr.PRNGKey(4))
    free = fit_ellipsoid(readings)
    fixed = fit_ellipsoid(readings, reference_field=47.0)
    np.testing.assert_allclose(jnp.linalg.det(free.A), 1.0, atol=1e-12)
    np.testing.assert_allclose(fixed.field, 47.0)
    np.testing.assert_allclose(fixed.field_std, 0.0, atol=1e-12)
    assert free.field_std > 0
    # The reference only rescales: same centre, proportional matrix.
    np.testing.assert_allclose(fixed.b, free.b, atol=1e-9)
    np.testing.assert_allclose(fixed.A, free.A * 47.0 / free.field, rtol=1e-9)
    mean_magnitude = jnp.mean(jnp.linalg.norm(free.correct(readings), axis=1))
    np.testing.assert_allclose(mean_magnitude, free.field, rtol=1e-3)


def test_mask_equals_fitting_the_subset():
    readings, _ = session(jr.PRNGKey(5))
    mask = jr.bernoulli(jr.PRNGKey(6), 0.7, (readings.shape[0],))
    corrupted = jnp.where(mask[:, None], readings, 1e4)  # masked rows are wild outliers, and ignored
    masked = fit_ellipsoid(corrupted, mask=mask)
    subset = fit_ellipsoid(readings[np.asarray(mask)])
    for name in ["A", "b", "field", "b_std", "A_std", "rms_uT"]:
        np.testing.assert_allclose(getattr(masked, name), getattr(subset, name), rtol=1e-9, atol=1e-11)
    assert int(masked.num_samples) == int(mask.sum())


def test_coverage_and_eigenvalue_ratio_diagnostics():
    errors = sample_errors(key=jr.PRNGKey(7))
    directions = unit_directions(jr.PRNGKey(8), 2000)
    full = fit_ellipsoid(errors.distort(FIELD_UT * directions))
    upper = directions.at[:, 2].set(jnp.abs(directions[:, 2]))  # one hemisphere only
    half = fit_ellipsoid(errors.distort(FIELD_UT * upper))
    assert full.coverage == 1.0
    # The hemisphere holds half of the 100 cells; the corrected frame is rotated by A D, so cells that
    # straddle the rotated equator may be hit: between 40 % and 60 %.
    assert 0.4 <= half.coverage <= 0.6
    singular_values = np.linalg.svd(np.asarray(errors.D), compute_uv=False)
    np.testing.assert_allclose(full.eigenvalue_ratio, singular_values[0] / singular_values[-1], rtol=1e-9)


# ---------------------------------------------------------------------------------------------------------
# real data


def test_fxos8700_spread_no_larger_than_magneto():
    """FXOS8700 readings (michaelwro/mag-cal-example): spread of |A (m - b)| against the Magneto reference.

    Spread is the coefficient of variation (std / mean) so that the two calibrations' different scale
    gauges do not matter.
    """
    readings = np.loadtxt(DATA / "magcal_fxos8700" / "mag-readings.txt")
    magneto_b = np.array([28.557458, -39.981060, -27.428035])
    magneto_A = np.array(
        [[0.989575, -0.022220, 0.005152], [-0.022220, 0.989327, 0.022216], [0.005152, 0.022216, 1.045404]]
    )
    fit = fit_ellipsoid(readings)
    assert fit.ok
    ours = np.linalg.norm(np.asarray(fit.correct(readings)), axis=1)
    magneto = np.linalg.norm((readings - magneto_b) @ magneto_A.T, axis=1)
    assert ours.std() / ours.mean() <= magneto.std() / magneto.mean()
    # Same physical answer: the offsets agree within a few standard errors of ours.
    assert np.all(np.abs(np.asarray(fit.b) - magneto_b) < 4 * np.asarray(fit.b_std) + 0.05)


@pytest.mark.parametrize("day", ["d1", "d3", "d4"])
def test_tyrex_offset_agrees_with_android_hard_iron_estimate(day):
    """Nexus 5 raw magnetometer (Tyrex benchmark): Android's own running hard-iron estimate (cols 5-7).

    Android's estimate wanders during the recording; our offset must lie within the range it took
    (its own uncertainty), widened by three of our standard errors.
    """
    table = np.loadtxt(DATA / "tyrex_calib_mag" / f"calib_mag_Nexus5_{day}" / "magnetometer.txt")
    fit = fit_ellipsoid(table[:, 1:4])
    assert fit.ok
    android = table[:, 4:7]
    margin = 3 * np.asarray(fit.b_std)
    assert np.all(np.asarray(fit.b) >= android.min(axis=0) - margin)
    assert np.all(np.asarray(fit.b) <= android.max(axis=0) + margin)
    assert np.linalg.norm(np.asarray(fit.b) - android[-1]) < 5.0  # and within 5 µT of its final value


# ---------------------------------------------------------------------------------------------------------
# the sphere prior (MAP fit)


def _ipin_calibration(name):
    recording, _ = load_ipin(DATA / "ipin2023_track3" / f"IPIN2023_T3_TrainingTrial{name}.txt.gz")
    return np.asarray(recording.mag)[np.asarray(recording.calibration & recording.valid)]


def test_prior_keeps_a_hand_waved_phone_calibration_physical():
    """IPIN Trial01 rep. 3: a phone waved by hand, Android-calibrated output (hard iron removed), a field
    that drifts near the body. The plain fit iterates to its step limit; the MAP fit converges to a
    field on Earth's range and a corrected-magnitude spread no larger than Android's own correction."""
    readings = _ipin_calibration("01_repetition03")
    plain = fit_ellipsoid(readings, throw=False)
    assert plain.result_name == "not_converged"  # the case this prior exists for
    fit = fit_ellipsoid(readings, prior=SpherePrior())
    assert fit.ok
    assert 20.0 < float(fit.field) < 70.0  # Earth's field, anywhere on its surface (WMM: 22–67 µT)
    ours = np.linalg.norm(np.asarray(fit.correct(readings)), axis=1)
    android = np.linalg.norm(readings, axis=1)
    assert ours.std() <= android.std()
    assert float(fit.eigenvalue_ratio) < 1.3  # near the sphere Android's calibrated output lies on


def test_prior_barely_moves_a_well_covered_fit():
    """Thousands of independent samples over the whole sphere outweigh the prior: the MAP fit is within
    a small fraction of the plain fit's standard errors, soft iron included."""
    readings, _ = session(jr.PRNGKey(3), num=2000)
    plain = fit_ellipsoid(readings)
    fit = fit_ellipsoid(readings, prior=SpherePrior())
    assert fit.ok
    assert np.all(np.abs(np.asarray(fit.b - plain.b)) < 0.2 * np.asarray(plain.b_std))
    assert np.all(np.abs(np.asarray(fit.A - plain.A)) < 0.2 * np.asarray(plain.A_std) + 1e-12)


def test_a_vague_prior_gives_the_plain_fit_and_its_standard_errors():
    readings, _ = session(jr.PRNGKey(4), num=1000)
    plain = fit_ellipsoid(readings)
    vague = fit_ellipsoid(readings, prior=SpherePrior(shape_std=1e6, field_log_std=1e6))
    _assert_fits_close(vague, plain, rtol=0.05, atol=1e-6)


def test_prior_field_pulls_only_where_the_samples_do_not_decide():
    """A cap of directions (a quarter of the sphere) leaves the size weakly determined: the prior's
    field decides it; with full coverage the samples do."""
    directions = unit_directions(jr.PRNGKey(5), 4000)
    cap = directions[directions[:, 2] > 0.5][:500]
    readings = 40.0 * cap + 0.3 * jr.normal(jr.PRNGKey(6), cap.shape)
    low = fit_ellipsoid(readings, prior=SpherePrior(field_uT=35.0, field_log_std=0.01, shape_std=0.01))
    high = fit_ellipsoid(readings, prior=SpherePrior(field_uT=45.0, field_log_std=0.01, shape_std=0.01))
    assert float(low.field) < float(high.field)
    # An explicit prior field still decides with a reference field given (which then only sets the
    # gauge, |A (B̂ − b)| = reference): the fitted raw radius is reference / cbrt(det A).
    strict = dict(field_log_std=0.01, shape_std=0.01)
    radii = [
        50.0 / np.cbrt(np.linalg.det(fit_ellipsoid(readings, reference_field=50.0, prior=prior).A))
        for prior in (SpherePrior(field_uT=35.0, **strict), SpherePrior(field_uT=45.0, **strict))
    ]
    np.testing.assert_allclose(radii, [float(low.field), float(high.field)], rtol=1e-6)
    full = 40.0 * directions[:500] + 0.3 * jr.normal(jr.PRNGKey(6), (500, 3))
    full_low = fit_ellipsoid(full, prior=SpherePrior(field_uT=35.0))
    assert abs(float(full_low.field) - 40.0) < 0.5


def test_prior_under_vmap_matches_a_loop():
    keys = jr.split(jr.PRNGKey(7), 3)
    readings, _ = jax.vmap(lambda k: session(k, num=300))(keys)
    prior = SpherePrior()
    fits = jax.vmap(lambda r: fit_ellipsoid(r, prior=prior))(readings)
    for i in range(3):
        _assert_fits_close(member(fits, i), fit_ellipsoid(readings[i], prior=prior), rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"shape_std": 0.0}, "shape_std must be finite and positive"),
        ({"field_log_std": -1.0}, "field_log_std must be finite and positive"),
        ({"field_uT": -30.0}, "field_uT must be NaN or a positive"),
    ],
)
def test_bad_prior_values_raise(fields, message):
    with pytest.raises(ValueError, match=message):
        SpherePrior(**fields)


def test_prior_of_the_wrong_type_raises():
    readings, _ = session(jr.PRNGKey(0), num=100)
    with pytest.raises(TypeError, match="prior must be a SpherePrior"):
        fit_ellipsoid(readings, prior={"shape_std": 0.1})


# ---------------------------------------------------------------------------------------------------------
# transformations: jit, vmap, compile count, dtype


def _assert_fits_close(a, b, rtol=1e-9, atol=1e-10):
    for name in ["A", "b", "field", "rms_uT", "b_std", "A_std", "coverage", "eigenvalue_ratio"]:
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=rtol, atol=atol, err_msg=name)
    assert bool(jnp.all(a.result == b.result))


def test_jit_matches_no_jit():
    readings, _ = session(jr.PRNGKey(9), num=40)
    jitted = fit_ellipsoid(readings)
    with jax.disable_jit():
        eager = fit_ellipsoid(readings)
    _assert_fits_close(jitted, eager)


def test_vmap_matches_loop_and_bad_members_only_flag_themselves():
    keys = jr.split(jr.PRNGKey(10), 5)
    readings, _ = jax.vmap(session)(keys)
    masks = jnp.ones(readings.shape[:2], bool)
    readings = readings.at[1, 3].set(jnp.nan)  # member 1: NaN in a valid sample
    masks = masks.at[2, 8:].set(False)  # member 2: 8 valid samples
    planar = readings[3].at[:, 2].set(7.0)  # member 3: flat (a walk turning about z only)
    readings = readings.at[3].set(planar)
    fits = jax.vmap(lambda r, m: fit_ellipsoid(r, mask=m))(readings, masks)
    expected = [
        FitResult.successful,
        FitResult.nonfinite_input,
        FitResult.too_few_samples,
        FitResult.degenerate_geometry,
        FitResult.successful,
    ]
    for i, code in enumerate(expected):
        fit = member(fits, i)
        assert bool(fit.result == code), (i, FitResult[fit.result])
        if code == FitResult.successful:
            _assert_fits_close(fit, fit_ellipsoid(readings[i]))
        else:  # flagged, and the solution is NaN rather than plausible garbage
            assert np.all(np.isnan(fit.A)) and np.all(np.isnan(fit.b))


def test_compiles_once_for_calls_and_vmapped_batches(monkeypatch):
    traced = eqx.filter_jit(eqx.debug.assert_max_traces(ellipsoid_module._fit_core, max_traces=1))
    monkeypatch.setattr(ellipsoid_module, "_fit_jit", traced)
    keys = jr.split(jr.PRNGKey(11), 6)
    readings, _ = jax.vmap(session)(keys)
    for r in readings[:3]:
        fit_ellipsoid(r)
    jax.vmap(fit_ellipsoid)(readings)
    jax.vmap(fit_ellipsoid)(readings[::-1] + 1.0)


# Both float32 checks run in one fresh Python without x64, as a user without x64 would (the test session
# itself is float64): one interpreter start and one JAX import instead of two.
_FLOAT32_SCRIPT = textwrap.dedent(
    """
    import jax, jax.numpy as jnp, jax.random as jr, numpy as np, optimistix as optx
    import pdrjax.magnetics.ellipsoid as ellipsoid
    from pdrjax.io.tyrex import load_tyrex_magnetometer
    from pdrjax.magnetics import SpherePrior, fit_ellipsoid, sample_errors
    errors = sample_errors(key=jr.PRNGKey(0))
    d = jr.normal(jr.PRNGKey(1), (800, 3)); d = d / jnp.linalg.norm(d, axis=1, keepdims=True)
    readings = errors.distort(50.0 * d) + 0.4 * jr.normal(jr.PRNGKey(2), (800, 3))
    fit = fit_ellipsoid(readings, reference_field=50.0)
    assert readings.dtype == jnp.float32 and fit.A.dtype == jnp.float32
    assert bool(fit.ok), fit.result
    simulated = np.concatenate([np.asarray(fit.b), np.asarray(fit.A).ravel(), np.asarray(fit.b_std)]).tolist()
    _, mag, _ = load_tyrex_magnetometer("data/tyrex_calib_mag/calib_mag_Nexus5_d4")
    ours = fit_ellipsoid(mag, prior=SpherePrior(), throw=False)
    ellipsoid._LevenbergMarquardt = optx.LevenbergMarquardt
    jax.clear_caches()
    plain = fit_ellipsoid(mag, prior=SpherePrior(), throw=False)
    assert ours.b.dtype == np.float32
    stalled = [ours.result_name, plain.result_name, int(ours.num_steps), int(plain.num_steps),
               np.abs(np.asarray(ours.b) - np.asarray(plain.b)).tolist(), np.asarray(ours.b_std).tolist()]
    print(repr({"simulated": simulated, "stalled": stalled}))
    """
)


@pytest.fixture(scope="module")
def float32_without_x64():
    """What `_FLOAT32_SCRIPT` printed, run from the repository root without x64."""
    out = subprocess.run(
        [sys.executable, "-c", _FLOAT32_SCRIPT],
        capture_output=True,
        text=True,
        check=True,
        env={"JAX_PLATFORMS": "cpu"},
        cwd=Path(__file__).resolve().parents[2],
    )
    return eval(out.stdout.strip().splitlines()[-1])


def test_float32_without_x64(float32_without_x64):
    """The float32 path as a user without x64 runs it: a simulated session, compared with float64."""
    values = np.array(float32_without_x64["simulated"])
    b32, A32, b_std = values[:3], values[3:12].reshape(3, 3), values[12:]
    errors = sample_errors(key=jr.PRNGKey(0), dtype=jnp.float32)
    d = jr.normal(jr.PRNGKey(1), (800, 3), jnp.float32)
    d = d / jnp.linalg.norm(d, axis=1, keepdims=True)
    readings = (errors.distort(50.0 * d) + 0.4 * jr.normal(jr.PRNGKey(2), (800, 3), jnp.float32)).astype(
        jnp.float64
    )
    fit64 = fit_ellipsoid(readings, reference_field=50.0)
    # float32 round-off (eps 1.2e-7 on ~400 µT values) and the float32 solver tolerance sqrt(eps) ≈ 3.5e-4
    # on normalised parameters leave the float32 answer well inside one standard error of the float64 one.
    assert np.all(np.abs(b32 - np.asarray(fit64.b)) < np.asarray(fit64.b_std))
    assert np.all(np.abs(A32 - np.asarray(fit64.A)) < np.asarray(fit64.A_std))
    np.testing.assert_allclose(b_std, fit64.b_std, rtol=0.05)


def test_float32_fit_stops_when_stalled_at_round_off(float32_without_x64):
    """On the vendored Tyrex day-4 calibration in float32 (no x64, as a user runs it), optimistix's plain
    Levenberg–Marquardt idles at the optimum, rejecting steps until one too small to matter is accepted;
    pdrjax's stops at the first rejected proposal below the tolerance, at the same answer."""
    ours, plain, ours_steps, plain_steps, difference, b_std = float32_without_x64["stalled"]
    assert ours == plain == "successful"
    assert plain_steps >= ours_steps + 5, (ours_steps, plain_steps)
    assert max(difference) < 0.01 * min(b_std)


def test_float32_input_with_x64_on_returns_float32():
    readings, _ = session(jr.PRNGKey(12))
    fit = fit_ellipsoid(readings.astype(jnp.float32))
    assert fit.A.dtype == jnp.float32 and fit.b.dtype == jnp.float32 and fit.ok


# ---------------------------------------------------------------------------------------------------------
# bad input


@pytest.mark.parametrize("shape", [(100,), (100, 2), (2, 100, 3)])
def test_wrong_shape_raises(shape):
    with pytest.raises(ValueError, match=r"shape \(T, 3\)"):
        fit_ellipsoid(jnp.ones(shape))


def test_wrong_mask_shape_raises():
    readings, _ = session(jr.PRNGKey(13))
    with pytest.raises(ValueError, match="mask must have shape"):
        fit_ellipsoid(readings, mask=jnp.ones(5, bool))


def test_nonfinite_raises_and_names_the_fix():
    readings, _ = session(jr.PRNGKey(14))
    with pytest.raises(ValueError, match=r"NaN or inf \(first at row 17\).*mask="):
        fit_ellipsoid(readings.at[17, 1].set(jnp.inf))
    # ...and masking the bad rows is the fix.
    assert fit_ellipsoid(readings.at[17, 1].set(jnp.nan), mask=jnp.arange(readings.shape[0]) != 17).ok


def test_too_few_samples_raises():
    readings, _ = session(jr.PRNGKey(15))
    with pytest.raises(ValueError, match="8 valid sample"):
        fit_ellipsoid(readings[:8])
    with pytest.raises(ValueError, match="5 valid sample"):
        fit_ellipsoid(readings, mask=jnp.arange(readings.shape[0]) < 5)


def test_planar_samples_raise_degenerate_geometry():
    """A walk that only turns about the vertical: the field traces a circle (plus noise)."""
    errors = sample_errors(key=jr.PRNGKey(16))
    yaw = jnp.linspace(0, 4 * jnp.pi, 400)
    field = jnp.stack([30 * jnp.cos(yaw), 30 * jnp.sin(yaw), jnp.full_like(yaw, -40.0)], axis=1)
    readings = errors.distort(field) + NOISE_UT * jr.normal(jr.PRNGKey(17), field.shape)
    with pytest.raises(ValueError, match="collinear or nearly planar"):
        fit_ellipsoid(readings)
    fit = fit_ellipsoid(readings, throw=False)
    assert fit.result == FitResult.degenerate_geometry and fit.thickness < 0.05


def test_collinear_samples_raise_degenerate_geometry():
    t = jnp.linspace(-1, 1, 100)[:, None]
    with pytest.raises(ValueError, match="collinear"):
        fit_ellipsoid(jnp.array([[10.0, -20.0, 5.0]]) + t * jnp.array([[1.0, 2.0, 3.0]]))


@pytest.mark.parametrize("reference", [-1.0, 0.0, float("nan"), [50.0, 50.0]])
def test_bad_reference_field_raises(reference):
    readings, _ = session(jr.PRNGKey(18))
    with pytest.raises(ValueError, match="reference_field"):
        fit_ellipsoid(readings, reference_field=reference)


def test_bad_reference_field_under_vmap_is_a_result_code():
    readings, _ = jax.vmap(session)(jr.split(jr.PRNGKey(19), 2))
    fits = jax.vmap(lambda r, f: fit_ellipsoid(r, reference_field=f))(readings, jnp.array([50.0, -3.0]))
    assert bool(member(fits, 0).result == FitResult.successful)
    assert bool(member(fits, 1).result == FitResult.invalid_reference_field)
    assert [member(fits, i).result_name for i in (0, 1)] == ["successful", "invalid_reference_field"]


def test_complex_input_raises_type_error():
    with pytest.raises(TypeError, match="real numbers"):
        fit_ellipsoid(jnp.ones((20, 3), jnp.complex64))


def test_solver_failure_raises_runtime_error_or_returns_code():
    readings, _ = session(jr.PRNGKey(20))
    with pytest.raises(RuntimeError, match="did not converge"):
        fit_ellipsoid(readings, max_steps=1)
    fit = fit_ellipsoid(readings, max_steps=1, throw=False)
    assert fit.result == FitResult.not_converged
    assert np.all(np.isfinite(fit.A))  # the last iterate, kept for inspection


def test_jitted_call_never_raises():
    readings, _ = session(jr.PRNGKey(21))
    fit = jax.jit(fit_ellipsoid)(readings.at[0, 0].set(jnp.nan))
    assert fit.result == FitResult.nonfinite_input


def test_analytic_jacobian_matches_forward_mode_of_the_plain_residual():
    """The hand-written derivative of the radial residual (used by the solver) against autodiff."""
    u = jr.normal(jr.PRNGKey(22), (50, 3))
    weights = jr.uniform(jr.PRNGKey(23), (50,))
    params = jnp.array([0.1, -0.2, 0.05, 1.1, 0.9, 1.05, 0.03, -0.02, 0.04])

    def plain(p, u, w):
        shape = unpack_symmetric3(p[3:])
        return w * (jnp.linalg.norm((u - p[None, :3]) @ shape, axis=-1) - 1.0)

    for argnum in range(3):
        expected = jax.jacfwd(plain, argnums=argnum)(params, u, weights)
        actual = jax.jacfwd(ellipsoid_module._weighted_radial, argnums=argnum)(params, u, weights)
        np.testing.assert_allclose(actual, expected, atol=1e-13)
