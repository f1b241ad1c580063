"""fit_sphere: the hard-iron-only (sphere) magnetometer calibration."""

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest

from pdrjax.magnetics import SphereFit, fit_sphere

CENTER_UT = np.array([58.0, -74.0, 412.0])  # a Nexus 5's hard iron
RADIUS_UT = 47.0
NOISE_UT = 0.4


def readings(key, num=500, noise=NOISE_UT):
    k_dir, k_noise = jr.split(key)
    directions = jr.normal(k_dir, (num, 3))
    directions = directions / jnp.linalg.norm(directions, axis=1, keepdims=True)
    return CENTER_UT[None, :] + RADIUS_UT * directions + noise * jr.normal(k_noise, (num, 3))


def test_recovers_a_known_centre_and_radius():
    samples = readings(jr.PRNGKey(0))
    fit = fit_sphere(samples)
    assert isinstance(fit, SphereFit) and bool(fit.ok) and int(fit.num_samples) == 500
    # 500 samples with 0.4 µT noise: the centre to a few hundredths of a µT.
    np.testing.assert_allclose(fit.center_uT, CENTER_UT, atol=0.1)
    assert float(fit.radius_uT) == pytest.approx(RADIUS_UT, abs=0.1)
    assert float(fit.rms_uT) == pytest.approx(NOISE_UT, rel=0.2)
    corrected = fit.correct(samples)
    assert corrected.shape == samples.shape
    assert float(jnp.mean(jnp.linalg.norm(corrected, axis=1))) == pytest.approx(RADIUS_UT, abs=0.1)
    # correct() broadcasts over any leading shape.
    assert fit.correct(samples.reshape(5, 100, 3)).shape == (5, 100, 3)


def test_mask_is_honoured():
    samples = readings(jr.PRNGKey(1))
    outliers = samples.at[:50].add(300.0)
    mask = jnp.arange(samples.shape[0]) >= 50
    masked = fit_sphere(outliers, mask=mask)
    np.testing.assert_allclose(masked.center_uT, fit_sphere(samples[50:]).center_uT, atol=1e-9)
    assert int(masked.num_samples) == 450
    assert float(jnp.linalg.norm(fit_sphere(outliers).center_uT - CENTER_UT)) > 5.0


def test_jit_and_vmap_report_failures_as_data():
    batch = jnp.stack([readings(jr.PRNGKey(2)), jnp.zeros((500, 3))])
    fits = jax.vmap(fit_sphere)(batch)
    assert fits.ok.tolist() == [True, False]
    assert bool(jnp.all(jnp.isnan(fits.center_uT[1])))
    assert bool(jax.jit(fit_sphere)(batch[0]).ok)


def test_bad_input_raises_clear_errors():
    samples = readings(jr.PRNGKey(3), num=20)
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        fit_sphere(samples[:, :2])
    with pytest.raises(ValueError, match=r"mask must have shape \(20,\)"):
        fit_sphere(samples, mask=jnp.ones(19, bool))
    with pytest.raises(ValueError, match="3 valid sample"):
        fit_sphere(samples[:3])
    with pytest.raises(ValueError, match="NaN or inf"):
        fit_sphere(samples.at[4, 1].set(jnp.nan))
    # A sensor turned about z only: its readings lie on one circle, which many spheres contain.
    angle = jnp.linspace(0.0, 2 * jnp.pi, 50)
    circle = jnp.stack([jnp.cos(angle), jnp.sin(angle), jnp.zeros_like(angle)], axis=1) * RADIUS_UT
    with pytest.raises(ValueError, match="do not determine a sphere"):
        fit_sphere(circle)
