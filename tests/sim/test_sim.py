import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest
import scipy.stats

from pdrjax import geometry
from pdrjax.magnetics import FitResult, fit_ellipsoid
from pdrjax.sim import IDEAL, Gait, Scenario, SensorSpec, polyline, rectangle, simulate
from pdrjax.sim import scenario as scenario_module
from pdrjax.sim.walker import GRAVITY_MPS2

# A shorter session keeps the tests quick; the default (paper) scenario is exercised too.
SHORT = dict(calibration_s=20.0, still_s=5.0, walk_s=80.0, max_steps=200)


def short_scenario(**kwargs):
    return Scenario(route=rectangle(20.0, 10.0, corner_radius_m=1.5), **(SHORT | kwargs))


def test_strapdown_integration_of_clean_signals_reproduces_the_truth():
    """Perfect sensors: integrating the gyro (exact quaternion propagation) and the accelerometer
    (leapfrog, the scheme the signals are the exact derivatives of) gives back attitude and position.

    Round-off only: the attitude error grows like T·ε (3e-12 here), the doubly integrated position
    error like T²·ε·dt²·|a| (< 1e-8 m).
    """
    recording, truth = simulate(short_scenario(sensors=IDEAL), key=jr.PRNGKey(0))
    dt = 1.0 / float(recording.fs)

    def rotate(q, omega):
        q_next = geometry.quat_propagate(q, omega, dt)
        return q_next, q_next

    _, attitude = jax.lax.scan(rotate, truth.attitude[0], recording.gyr[:-1])
    # q and −q are the same rotation (the truth uses the canonical sign): compare rotation matrices.
    np.testing.assert_allclose(
        geometry.quat_to_matrix(attitude), geometry.quat_to_matrix(truth.attitude[1:]), atol=1e-9
    )

    accel = geometry.quat_rotate(truth.attitude, recording.acc) + jnp.array([[0.0, 0.0, -GRAVITY_MPS2]])

    def leapfrog(carry, a):
        p, v = carry
        v = v + a * dt
        p = p + v * dt
        return (p, v), p

    p0, v_half = truth.position_m[1], (truth.position_m[1] - truth.position_m[0]) / dt
    _, position = jax.lax.scan(leapfrog, (p0, v_half), accel[1:-1])
    np.testing.assert_allclose(position, truth.position_m[2:], atol=1e-6)


def test_paper_scenario_walks_the_closed_350_m_lap():
    recording, truth = simulate(key=jr.PRNGKey(1))
    start = truth.position_m[0]
    # The walker slows down over the last step and stops a few mm short of the end (measured 6 mm).
    assert float(jnp.linalg.norm(truth.position_m[-1, :2] - start[:2])) < 0.05
    np.testing.assert_allclose(truth.distance_m, 350.0, atol=0.05)
    steps = int(truth.step_mask.sum())
    lengths = np.asarray(truth.step_length_m)[:steps]
    # Steps cover the distance up to the part of the last step after its event (< one step).
    assert 0.0 <= float(truth.distance_m) - lengths.sum() < 1.0
    # 0.7 m mean steps (5 % spread); ramps at both ends shorten a few: 350/0.7 = 500 steps, +-5 %.
    assert 475 <= steps <= 540
    assert not bool(jnp.any(truth.step_index[1:steps] <= truth.step_index[: steps - 1]))
    assert bool(jnp.all(recording.walk[truth.step_index[:steps]]))


def test_phases_partition_the_session():
    recording, truth = simulate(short_scenario(), key=jr.PRNGKey(2))
    phases = np.stack([recording.calibration, recording.still, recording.walk]).astype(int)
    np.testing.assert_array_equal(phases.sum(axis=0), 1)
    assert np.asarray(recording.calibration)[0] and np.asarray(recording.walk).any()
    # At rest the accelerometer reads +g along the vertical and the gyro nothing (up to noise).
    still = np.asarray(recording.still)
    ideal_rec, ideal_truth = simulate(short_scenario(sensors=IDEAL), key=jr.PRNGKey(2))
    f_nav = geometry.quat_rotate(ideal_truth.attitude, ideal_rec.acc)
    np.testing.assert_allclose(
        np.asarray(f_nav)[still], np.tile([0.0, 0.0, GRAVITY_MPS2], (still.sum(), 1)), atol=1e-9
    )
    np.testing.assert_allclose(np.asarray(ideal_rec.gyr)[still], 0.0, atol=1e-9)
    # No residual bias before the walk.
    first_walk = int(np.argmax(np.asarray(recording.walk)))
    np.testing.assert_array_equal(np.asarray(truth.residual_bias_uT)[:first_walk], 0.0)


def test_field_magnitude_is_constant_without_disturbances_and_not_with_them():
    _, clean = simulate(short_scenario(disturbance_scale=0.0), key=jr.PRNGKey(3))
    np.testing.assert_allclose(jnp.linalg.norm(clean.field_nav_uT, axis=1), 50.20, rtol=1e-12)
    np.testing.assert_allclose(jnp.linalg.norm(clean.field_body_uT, axis=1), 50.20, rtol=1e-12)
    _, disturbed = simulate(key=jr.PRNGKey(3))
    magnitude = np.linalg.norm(np.asarray(disturbed.field_nav_uT), axis=1)
    assert magnitude.max() - magnitude.min() > 1.0  # the dipoles beside the track change |B| by µT


def test_measured_field_follows_the_error_model():
    recording, truth = simulate(short_scenario(sensors=IDEAL), key=jr.PRNGKey(4))
    expected = truth.mag_errors.distort(truth.field_body_uT) + truth.residual_bias_uT
    np.testing.assert_allclose(recording.mag, expected, atol=1e-10)


def test_calibration_phase_supports_an_ellipsoid_fit():
    """The in-air rotations cover the sphere; a thin band of tilts does not (degenerate for the fit)."""
    recording, truth = simulate(short_scenario(), key=jr.PRNGKey(5))
    fit = fit_ellipsoid(recording.mag, mask=recording.calibration)
    assert fit.ok and float(fit.coverage) > 0.7
    error = np.asarray(fit.b - truth.mag_errors.b)
    assert np.all(np.abs(error) < 4 * np.asarray(fit.b_std) + 1e-3)
    banded, _ = simulate(short_scenario(calibration_tilt_rad=0.0), key=jr.PRNGKey(5))
    flat = fit_ellipsoid(banded.mag, mask=banded.calibration, throw=False)
    assert flat.result == FitResult.degenerate_geometry


@pytest.mark.parametrize("sensor", ["gyro", "acc"])
def test_white_noise_has_the_configured_density(sensor):
    """At rest the measurement minus its mean is the white noise: its variance per axis is density²·fs.

    With N still samples per axis, (N − 1) s² / σ² ~ χ²(N − 1); each of the three axes is checked against
    its two-sided 99.9 % interval.
    """
    density = 0.02 if sensor == "gyro" else 0.05
    spec = SensorSpec(**{f"{sensor}_noise_density": density})
    recording, _ = simulate(short_scenario(sensors=spec, still_s=30.0), key=jr.PRNGKey(6))
    still = np.asarray(recording.still) & (
        np.arange(recording.t.shape[0]) < np.argmax(np.asarray(recording.walk))
    )
    values = np.asarray(recording.gyr if sensor == "gyro" else recording.acc)[still]
    n = values.shape[0]
    sigma2 = density**2 * float(recording.fs)
    statistic = (n - 1) * values.var(axis=0, ddof=1) / sigma2
    low, high = scipy.stats.chi2.ppf([0.0005, 0.9995], n - 1)
    assert np.all((low < statistic) & (statistic < high)), statistic / (n - 1)


def test_vmap_matches_loop_and_compiles_once(monkeypatch):
    traced = eqx.filter_jit(eqx.debug.assert_max_traces(scenario_module._simulate, max_traces=1))
    monkeypatch.setattr(scenario_module, "_simulate_jit", traced)
    scenario = short_scenario()
    keys = jr.split(jr.PRNGKey(7), 3)
    batch, batch_truth = jax.vmap(lambda k: simulate(scenario, key=k))(keys)
    for i in range(3):
        single, single_truth = simulate(scenario, key=keys[i])
        np.testing.assert_allclose(batch.mag[i], single.mag, atol=1e-9)
        np.testing.assert_allclose(batch_truth.position_m[i], single_truth.position_m, atol=1e-9)
    # A different continuous setting is traced, not static: no new trace.
    simulate(short_scenario(drift_std_uT=5.0, gait=Gait(cadence_hz=2.0)), key=keys[0])


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: short_scenario(gait=Gait(cadence_hz=-1.0)), "cadence_hz must be positive"),
        (lambda: short_scenario(drift_tau_s=0.0), "drift_tau_s must be positive"),
        (lambda: short_scenario(drift_std_uT=-1.0), "drift_std_uT must be non-negative"),
        (lambda: Scenario(route=polyline([(0, 0), (0.5, 0)]), **SHORT), "shorter than one step"),
        (lambda: short_scenario(fs=25.0, gait=Gait(cadence_hz=8.0)), "too low for a cadence"),
    ],
)
def test_impossible_scenarios_raise(make, message):
    with pytest.raises(ValueError, match=message):
        simulate(make(), key=jr.PRNGKey(0))


def test_sample_rate_too_low_for_the_gait_raises_at_construction():
    with pytest.raises(ValueError, match="too low for the gait"):
        Scenario(fs=10.0)


def test_few_orientations_calibration_is_sparse():
    """Holding the unit in 4 orientations gives a poor calibration set: few covered cells."""
    recording, _ = simulate(short_scenario(calibration_orientations=4), key=jr.PRNGKey(8))
    fit = fit_ellipsoid(recording.mag, mask=recording.calibration, throw=False)
    tumbled, _ = simulate(short_scenario(), key=jr.PRNGKey(8))
    full = fit_ellipsoid(tumbled.mag, mask=tumbled.calibration)
    # 4 poses joined by 4 geodesic turns trace a few arcs on the sphere.
    assert float(fit.coverage) < 0.5 * float(full.coverage)


def test_cadence_varies_between_walks():
    keys = jr.split(jr.PRNGKey(9), 2)
    _, truth = jax.vmap(lambda k: simulate(short_scenario(), key=k))(keys)
    counts = np.asarray(truth.step_mask.sum(axis=1))
    first_steps = np.asarray(truth.step_index[:, 5] - truth.step_index[:, 4])
    assert first_steps[0] != first_steps[1] or counts[0] != counts[1]


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_the_dipole_field_matches_the_formula_in_float64_along_a_whole_walk(dtype):
    from pdrjax.sim.environment import dipole_field

    # A walk's worth of positions past the default sources (jitted float32 over (N, J, 3) arrays was
    # miscompiled on jaxlib 0.10.2 from ~4000 positions on; see pdrjax._platform.avoid_ynn_miscompile).
    scenario = Scenario()
    source = np.asarray(scenario.source_m, float)
    moment = np.asarray(scenario.moment_Am2, float)
    t = np.linspace(0.0, 1.0, 20_000)
    position = np.stack([30.0 * np.cos(2 * np.pi * t), 60.0 * np.sin(2 * np.pi * t), 0.0 * t], axis=-1)
    field = jax.jit(dipole_field)(*(jnp.asarray(a, dtype) for a in (position, source, moment)))
    r = position[:, None, :] - source[None]
    distance = np.linalg.norm(r, axis=-1, keepdims=True)
    unit = r / distance
    along = np.sum(moment[None] * unit, axis=-1, keepdims=True)
    expected = 0.1 * np.sum((3.0 * along * unit - moment[None]) / distance**3, axis=1)  # μ0/4π, µT·m³/(A·m²)
    tolerance = (1e-5 if dtype == jnp.float32 else 1e-12) * np.abs(expected).max()
    np.testing.assert_allclose(np.asarray(field, float), expected, rtol=0, atol=tolerance)
