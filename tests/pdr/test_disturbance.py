"""Magnetic disturbance detection and the disturbance-aware heading filter (pdrjax.pdr.disturbance,
pdrjax.pdr.robust_heading), on synthetic signals with known disturbed spans and on a short simulated
walk past a strong dipole."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pdrjax import geometry
from pdrjax.pdr import (
    REASONS,
    Alignment,
    DisturbanceTests,
    FactoryCalibrated,
    HeadingFilterParams,
    Robust,
    detect_disturbance,
    fit_calibration,
    heading_filter,
    robust_heading,
)
from pdrjax.pdr.disturbance import inclination

FS = 50.0
DIP = np.deg2rad(60.0)
STRENGTH = 48.0


def _turning_body(num: int = 1000, rate_rad_s: float = 0.3):
    """A body turning at a constant rate, pitched 20° (a phone held for texting), and the Earth's field
    it measures; returns (heading (T,), attitude (T, 4), field_nav (T, 3))."""
    t = np.arange(num) / FS
    heading = geometry.wrap_angle(jnp.asarray(rate_rad_s * t))
    attitude = geometry.quat_from_euler(jnp.zeros(num), jnp.full(num, 0.35), heading)
    north = jnp.array([0.0, STRENGTH * np.cos(DIP), -STRENGTH * np.sin(DIP)])
    return heading, attitude, jnp.broadcast_to(north, (num, 3))


def _to_body(attitude, field_nav):
    return geometry.quat_rotate(geometry.quat_conjugate(attitude), field_nav)


def _detect(field_nav, attitude, **kwargs):
    return detect_disturbance(
        _to_body(attitude, field_nav),
        attitude,
        FS,
        reference_field_uT=STRENGTH,
        reference_dip_rad=DIP,
        **kwargs,
    )


SPAN = slice(400, 500)


def _has(result, reason):
    return (np.asarray(result.reasons) & REASONS[reason]) != 0


def test_clean_field_is_trusted_everywhere():
    _, attitude, field = _turning_body()
    result = _detect(field, attitude)
    assert not np.asarray(result.disturbed).any()
    assert result.counts() == {name: 0 for name in REASONS} | {"disturbed": 0, "tested": 1000}
    assert np.allclose(np.asarray(result.dip_error_rad), 0.0, atol=1e-9)
    assert result.explain(10) == []


def test_magnitude_test_flags_a_stronger_field_in_its_span_only():
    _, attitude, field = _turning_body()
    # +12 µT along the Earth field's own direction: stronger, same direction (dip and heading unchanged).
    field = field.at[SPAN].multiply(1.25)
    result = _detect(field, attitude)
    magnitude = _has(result, "magnitude")
    assert magnitude[SPAN].all() and magnitude.sum() == 100
    assert not _has(result, "dip").any() and not _has(result, "heading_rate").any()
    assert result.explain(450) == ["magnitude"]


def test_dip_test_flags_a_tilted_field_of_unchanged_strength():
    _, attitude, field = _turning_body()
    tilted_dip = DIP - np.deg2rad(12.0)
    tilted = jnp.array([0.0, STRENGTH * np.cos(tilted_dip), -STRENGTH * np.sin(tilted_dip)])
    field = field.at[SPAN].set(tilted)
    result = _detect(field, attitude, tests=DisturbanceTests(heading_rate_tol_rad=10.0))
    dip = _has(result, "dip")
    assert dip[SPAN].all() and dip.sum() == 100
    assert not _has(result, "magnitude").any()
    assert np.allclose(np.asarray(result.dip_error_rad)[SPAN], -np.deg2rad(12.0), atol=1e-9)


def test_heading_rate_test_flags_a_field_turning_against_the_gyro():
    _, attitude, field = _turning_body()
    # The horizontal field turns by 30° over 0.4 s and back: strength and dip are unchanged.
    angle = np.zeros(1000)
    angle[400:420] = np.linspace(0.0, np.deg2rad(30.0), 20)
    angle[420:480] = np.deg2rad(30.0)
    angle[480:500] = np.linspace(np.deg2rad(30.0), 0.0, 20)
    turn = geometry.quat_from_euler(jnp.zeros(1000), jnp.zeros(1000), jnp.asarray(angle))
    field = geometry.quat_rotate(turn, field)
    result = _detect(field, attitude)
    rate = _has(result, "heading_rate")
    assert rate[405:420].all() and rate[485:500].all()
    assert not rate[:400].any() and not rate[560:].any()  # clean again once the window has passed
    assert not _has(result, "magnitude").any() and not _has(result, "dip").any()


def test_nis_flags_pass_through_and_hold_keeps_the_decision_for_hold_s():
    _, attitude, field = _turning_body()
    rejected = jnp.zeros(1000, bool).at[SPAN].set(True)
    result = _detect(field, attitude, nis_rejected=rejected, tests=DisturbanceTests(hold_s=0.5))
    disturbed, hold = np.asarray(result.disturbed), _has(result, "hold")
    assert _has(result, "nis")[SPAN].all()
    assert hold[500:525].all() and not hold[:500].any()  # 0.5 s at 50 Hz after the last failure
    assert disturbed[400:525].all() and not disturbed[525:].any() and not disturbed[:400].any()
    assert result.explain(510) == ["hold"] and result.explain(450) == ["nis"]
    counts = result.counts()
    assert counts["nis"] == 100 and counts["hold"] == 25 and counts["disturbed"] == 125


def test_debounce_drops_isolated_alarms_and_flags_persistent_failures_after_the_fraction_fills():
    """Single-sample alarms (every 10th sample of 100–300) flag every sample after them for ``hold_s``
    without a debounce; with one (0.2 s = 10 samples, half of them failing) they flag nothing, while a
    persistent failure (400–500) is flagged once it fills half the window, then held."""
    _, attitude, field = _turning_body()
    rejected = jnp.zeros(1000, bool).at[100:300:10].set(True).at[SPAN].set(True)
    plain = _detect(field, attitude, nis_rejected=rejected, tests=DisturbanceTests(hold_s=0.5))
    assert np.asarray(plain.disturbed)[100:316].all()  # the hold (25 samples) fills the gaps of 9
    tests = DisturbanceTests(hold_s=0.5, debounce_s=0.2, debounce_fraction=0.5)
    result = _detect(field, attitude, nis_rejected=rejected, tests=tests)
    disturbed = np.asarray(result.disturbed)
    assert not disturbed[:404].any()  # isolated alarms, and the span's first 4 samples: not yet 5 of 10
    assert _has(result, "nis")[404:500].all() and _has(result, "hold")[500:525].all()
    assert disturbed[404:525].all() and not disturbed[525:].any()
    assert result.counts()["disturbed"] == 121
    # The default (no debounce) is the plain detector.
    default = _detect(
        field, attitude, nis_rejected=rejected, tests=DisturbanceTests(hold_s=0.5, debounce_s=0.0)
    )
    np.testing.assert_array_equal(np.asarray(default.reasons), np.asarray(plain.reasons))


@pytest.mark.parametrize(
    "bad", [{"debounce_s": -0.1}, {"debounce_fraction": 0.0}, {"debounce_fraction": 1.5}, {"hold_s": -1.0}]
)
def test_disturbance_tests_reject_bad_durations_and_fractions(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        DisturbanceTests(**bad)


def test_mask_limits_testing_and_counts():
    _, attitude, field = _turning_body()
    field = field.at[SPAN].multiply(1.25)
    mask = jnp.arange(1000) < 450
    result = _detect(field, attitude, mask=mask)
    assert not np.asarray(result.disturbed)[450:].any()
    assert result.counts()["tested"] == 450 and result.counts()["magnitude"] == 50


def test_inclination_sign_and_bad_shapes():
    up = jnp.array([0.0, 0.0, 1.0])
    assert float(inclination(jnp.array([0.0, 1.0, -1.0]), up)) == pytest.approx(np.pi / 4)
    with pytest.raises(ValueError, match="attitude"):
        detect_disturbance(
            jnp.zeros((10, 3)), jnp.zeros((9, 4)), FS, reference_field_uT=1.0, reference_dip_rad=0.0
        )


def _filter_inputs(num: int = 3000, bias_deg_s: float = 0.3):
    t = np.arange(num) / FS
    truth = geometry.wrap_angle(jnp.asarray(0.5 * np.sin(0.2 * t)))
    gyro = geometry.wrap_angle(truth + np.deg2rad(bias_deg_s) * t)  # a gyro whose heading drifts
    noise = np.deg2rad(2.0) * jax.random.normal(jax.random.PRNGKey(0), (num,))
    return truth, gyro, geometry.wrap_angle(truth + noise)


def test_heading_filter_learns_the_gyro_bias_while_trusted_and_holds_it_while_disturbed():
    truth, gyro, mag = _filter_inputs(num=6000)
    index = jnp.arange(6000)
    disturbed = (index >= 4000) & (index < 5000)
    mag = jnp.where(disturbed, geometry.wrap_angle(mag + 0.7), mag)  # 40° off while disturbed
    # The synthetic magnetic heading's error is white: tell the filter (default 5 s is for indoor fields).
    params = HeadingFilterParams(mag_correlation_s=1.0)
    track = heading_filter(gyro, mag, ~disturbed, FS, initial_heading=truth[0], params=params)
    error = np.degrees(np.abs(np.asarray(geometry.angle_diff(track.heading_rad, truth))))
    assert error[2000:4000].max() < 2.0
    # After 80 s of trusted field the bias (0.3°/s) is known to ~0.03°/s (σ of a 5°, 1-s-correlated
    # heading over 80 s), so 20 s on the gyro alone drift by ~1° instead of 6°.
    assert np.degrees(float(track.bias_rad_s[3999])) == pytest.approx(0.3, abs=0.08)
    assert error[4000:5000].max() < 3.0
    assert not np.asarray(track.used)[4000:5000].any()
    std = np.asarray(track.heading_std_rad)
    assert std[4999] > std[3999]  # the variance grows while only predicting


def test_heading_filter_innovation_based_mag_std_follows_the_fields_error():
    """``mag_std_window_s`` > 0: σ_m is estimated from the trusted innovations (their running mean square
    less the heading's variance), so a field better or worse than the nominal 5° is weighted by its own
    error; 0 keeps the nominal σ_m (the Tyrex task's table is unchanged by the option to 2e-12°)."""
    num = 15000  # 300 s at 50 Hz
    truth, gyro, _ = _filter_inputs(num=num)
    trusted = jnp.ones(num, bool)
    white = HeadingFilterParams(mag_correlation_s=1.0 / FS)  # the synthetic errors are white
    for true_std_deg in (3.5, 12.0):
        noise = np.deg2rad(true_std_deg) * jax.random.normal(jax.random.PRNGKey(1), (num,))
        mag = geometry.wrap_angle(truth + noise)
        fixed = heading_filter(gyro, mag, trusted, FS, initial_heading=truth[0], params=white)
        adaptive = heading_filter(
            gyro,
            mag,
            trusted,
            FS,
            initial_heading=truth[0],
            params=eqx.tree_at(lambda p: p.mag_std_window_s, white, 20.0),
        )
        np.testing.assert_array_equal(np.asarray(fixed.mag_std_rad), np.deg2rad(5.0))
        estimate = np.degrees(np.mean(np.asarray(adaptive.mag_std_rad)[num // 2 :]))
        # (The gate clips the mean square at 3σ: a much worse field is estimated a little low.)
        assert estimate == pytest.approx(true_std_deg, rel=0.05)
        if true_std_deg > 5.0:  # over-trusted at the nominal σ_m: the estimate weights it right
            late = slice(num // 2, None)
            rms = [
                float(np.sqrt(np.mean(np.asarray(geometry.angle_diff(t.heading_rad, truth))[late] ** 2)))
                for t in (adaptive, fixed)
            ]
            assert rms[0] < 0.6 * rms[1]  # measured 0.54° against 1.26°
    with pytest.raises(ValueError, match="mag_std_window_s must be ≥ 0"):
        HeadingFilterParams(mag_std_window_s=-1.0)


def test_heading_filter_recovers_without_a_jump_beyond_the_bound():
    truth, gyro, mag = _filter_inputs(num=6000, bias_deg_s=0.0)
    # The gyro heading jumps by 20° during the disturbed span (e.g. a turn the gyro mis-scaled).
    index = jnp.arange(6000)
    gyro = jnp.where(index >= 1000, geometry.wrap_angle(gyro + np.deg2rad(20.0)), gyro)
    trusted = (index < 900) | (index >= 1500)
    params = HeadingFilterParams(max_correction_rad_s=np.deg2rad(3.0), reacquire_s=2.0, mag_correlation_s=1.0)
    track = heading_filter(gyro, mag, trusted, FS, initial_heading=truth[0], params=params)
    bound = np.deg2rad(3.0) / FS
    correction = np.abs(np.asarray(track.correction_rad))
    assert correction.max() <= bound * (1 + 1e-9)
    # The heading change per sample is the gyro's (bias-corrected) plus at most the bound: no jump.
    excess = np.asarray(geometry.angle_diff(jnp.diff(track.heading_rad), jnp.diff(gyro)))
    bias_term = np.asarray(track.bias_rad_s)[1:] / FS
    assert np.max(np.abs(excess + bias_term)) <= bound * (1 + 1e-6)
    # The gate first rejects most of the 20° disagreement (~3.5σ), then the field's word is taken.
    rejected = np.asarray(track.innovation_rejected)
    assert rejected[1500:1600].mean() > 0.5 and not rejected[1700:].any()
    # It slews back at ≤ 3°/s (≥ 6.7 s for 20°, ±2° of noise) and settles.
    error = np.degrees(np.abs(np.asarray(geometry.angle_diff(track.heading_rad, truth))))
    assert error[1600 + 150] > 20.0 - 3.0 * 3.0 - 2.0
    assert error[-500:].max() < 2.0


def _batch_smoothed(turn, mag, fs, initial_heading, initial_std, params):
    """The smoother's answer by brute force: the weighted least-squares states ``x_{-1} … x_{T-1}``
    (heading, bias) of the linear model heading_filter runs (no gate, no cap), solved densely."""
    n, dt = turn.size, 1.0 / fs
    q = np.array([params.gyro_noise_rad_sqrt_s**2 * dt, params.bias_walk_rad_s_sqrt_s**2 * dt])
    r = params.mag_heading_std_rad**2 * params.mag_correlation_s / dt
    rows, rhs, weights = [], [], []

    def row(entries):
        out = np.zeros(2 * (n + 1))
        for index, value in entries:
            out[index] = value
        return out

    rows += [row([(0, 1.0)]), row([(1, 1.0)])]  # prior on x_{-1}
    rhs += [initial_heading, 0.0]
    weights += [1 / initial_std**2, 1 / params.initial_bias_std_rad_s**2]
    for k in range(n):
        h0, b0, h1, b1 = 2 * k, 2 * k + 1, 2 * k + 2, 2 * k + 3
        rows += [row([(h1, 1.0), (h0, -1.0), (b0, dt)]), row([(b1, 1.0), (b0, -1.0)])]
        rhs += [turn[k], 0.0]
        weights += [1 / q[0], 1 / q[1]]
        rows.append(row([(h1, 1.0)]))
        rhs.append(mag[k])
        weights.append(1 / r)
    a, y, w = np.array(rows), np.array(rhs), np.sqrt(np.array(weights))
    solution, *_ = np.linalg.lstsq(a * w[:, None], y * w, rcond=None)
    return solution[2::2], solution[3::2]


def test_smoothed_heading_filter_is_the_least_squares_solution_of_its_model():
    num, fs = 150, 10.0
    key_turn, key_mag = jax.random.split(jax.random.PRNGKey(3))
    truth = np.cumsum(0.02 * np.asarray(jax.random.normal(key_turn, (num,))))
    gyro = truth + np.deg2rad(0.5) * np.arange(num) / fs  # drifting at 0.5°/s
    mag = truth + np.deg2rad(3.0) * np.asarray(jax.random.normal(key_mag, (num,)))
    params = HeadingFilterParams(mag_correlation_s=0.5, innovation_gate=1e12, bias_walk_rad_s_sqrt_s=0.01)
    track = heading_filter(
        jnp.asarray(gyro),
        jnp.asarray(mag),
        jnp.ones(num, bool),
        fs,
        initial_heading=0.1,
        params=params,
        rts=True,
    )
    turn = np.concatenate([[0.0], np.diff(gyro)])
    plain = jax.tree_util.tree_map(float, params)
    heading, bias = _batch_smoothed(turn, mag, fs, 0.1, float(np.deg2rad(10.0)), plain)
    np.testing.assert_allclose(np.asarray(track.heading_rad), heading, atol=1e-9)
    np.testing.assert_allclose(np.asarray(track.bias_rad_s), bias, atol=1e-9)


def test_smoothing_carries_a_bias_the_end_reveals_back_to_the_start():
    truth, gyro, mag = _filter_inputs(num=6000, bias_deg_s=0.3)
    trusted = jnp.arange(6000) >= 4000  # the field is trusted only in the last 40 s
    # Uncapped, the causal filter is the smoother's forward pass (its σ at the last sample is the same).
    params = HeadingFilterParams(mag_correlation_s=1.0, max_correction_rad_s=1e3)
    causal = heading_filter(gyro, mag, trusted, FS, initial_heading=truth[0], params=params)
    smoothed = heading_filter(gyro, mag, trusted, FS, initial_heading=truth[0], params=params, rts=True)

    def error(track):
        return np.degrees(np.abs(np.asarray(geometry.angle_diff(track.heading_rad, truth))))

    # Causally the first 80 s are the gyro's (24° of drift by the end); smoothed, the bias learned at
    # the end (0.3°/s) and the heading there carry back, so the start is as good as the end.
    assert error(causal)[3000:4000].mean() > 15.0
    assert error(smoothed)[:4000].max() < 3.0
    assert np.degrees(float(smoothed.bias_rad_s[0])) == pytest.approx(0.3, abs=0.05)
    # The smoother knows more than the filter everywhere before the end, never less.
    std_causal, std_smoothed = np.asarray(causal.heading_std_rad), np.asarray(smoothed.heading_std_rad)
    assert np.all(std_smoothed <= std_causal * (1 + 1e-6))
    assert std_smoothed[-1] == pytest.approx(std_causal[-1])


def _padded_filter(gyro, mag, trusted, extra: int, **kwargs):
    """`heading_filter` on the inputs padded with ``extra`` masked-out samples."""
    num = gyro.shape[0]
    return heading_filter(
        jnp.concatenate([gyro, jnp.zeros(extra)]),
        jnp.concatenate([mag, jnp.zeros(extra)]),
        jnp.concatenate([trusted, jnp.ones(extra, bool)]),
        FS,
        mask=jnp.arange(num + extra) < num,
        **kwargs,
    )


def test_smoothed_heading_filter_ignores_padding_and_is_differentiable():
    truth, gyro, mag = _filter_inputs(num=1000)
    trusted = jnp.ones(1000, bool)
    full = heading_filter(gyro, mag, trusted, FS, initial_heading=truth[0], rts=True)
    padded = _padded_filter(gyro, mag, trusted, 200, initial_heading=truth[0], rts=True)
    np.testing.assert_allclose(np.asarray(padded.heading_rad[:1000]), np.asarray(full.heading_rad), atol=1e-9)
    np.testing.assert_allclose(np.asarray(padded.heading_rad[1000:]), float(full.heading_rad[-1]))

    def loss(scale):
        track = heading_filter(gyro * scale, mag, trusted, FS, initial_heading=truth[0], rts=True)
        return jnp.mean(geometry.angle_diff(track.heading_rad, truth) ** 2)

    gradient = jax.grad(loss)(1.0)
    assert np.isfinite(float(gradient)) and float(gradient) != 0.0
    # A bias held at zero (no prior σ, no random walk): the smoother leaves it there, finite.
    fixed = HeadingFilterParams(initial_bias_std_rad_s=0.0, bias_walk_rad_s_sqrt_s=0.0)
    held = heading_filter(gyro, mag, trusted, FS, initial_heading=truth[0], params=fixed, rts=True)
    assert np.isfinite(np.asarray(held.heading_rad)).all() and not np.asarray(held.bias_rad_s).any()


def test_fixed_lag_smoother_is_the_rts_smoother_of_the_data_up_to_the_lag():
    """``lag_s``: each heading is the RTS smoother's over the walk cut ``lag_s`` after its sample (the
    forward pass is causal, so a cut walk's filter is the whole walk's up to the cut); a lag longer than
    the walk is the whole-walk smoother; padding is still ignored."""
    num, lag_s = 600, 0.4  # 20 samples of lag
    truth, gyro, mag = _filter_inputs(num=num)
    trusted = (jnp.arange(num) % 150) < 100  # stretches without field, so the lag matters
    lagged = heading_filter(gyro, mag, trusted, FS, initial_heading=truth[0], rts=True, lag_s=lag_s)
    lag = round(lag_s * FS)
    for k in (0, 37, 120, 333, num - lag - 1, num - 5):
        cut = min(k + lag + 1, num)
        whole_until = heading_filter(
            gyro[:cut], mag[:cut], trusted[:cut], FS, initial_heading=truth[0], rts=True
        )
        np.testing.assert_allclose(float(lagged.heading_rad[k]), float(whole_until.heading_rad[k]), atol=1e-9)
        np.testing.assert_allclose(float(lagged.bias_rad_s[k]), float(whole_until.bias_rad_s[k]), atol=1e-12)
    whole = heading_filter(gyro, mag, trusted, FS, initial_heading=truth[0], rts=True)
    longer = heading_filter(gyro, mag, trusted, FS, initial_heading=truth[0], rts=True, lag_s=2 * num / FS)
    np.testing.assert_allclose(np.asarray(longer.heading_rad), np.asarray(whole.heading_rad), atol=1e-9)
    padded = _padded_filter(gyro, mag, trusted, 50, initial_heading=truth[0], rts=True, lag_s=lag_s)
    np.testing.assert_allclose(
        np.asarray(padded.heading_rad[:num]), np.asarray(lagged.heading_rad), atol=1e-9
    )
    with pytest.raises(ValueError, match="give rts=True"):
        heading_filter(gyro, mag, trusted, FS, initial_heading=truth[0], lag_s=1.0)
    with pytest.raises(ValueError, match="lag_s must be a positive"):
        heading_filter(gyro, mag, trusted, FS, initial_heading=truth[0], rts=True, lag_s=0.0)


@pytest.fixture(scope="module")
def disturbed_walk():
    from pdrjax.sim import Scenario, field_disturbance, simulate
    from pdrjax.sim.routes import rectangle
    from pdrjax.sim.sensors import MPU9250

    # A phone's gyro: the driver has removed most of the bias, ~0.15°/s remains (as on the Tyrex walk
    # with disturbances), and the pipeline trusts it as delivered (FactoryCalibrated).
    sensors = eqx.tree_at(lambda s: s.gyro_bias_std, MPU9250, float(np.deg2rad(0.15)))
    scenario = Scenario(
        route=rectangle(20.0, 10.0),
        sensors=sensors,
        fs=FS,
        calibration_s=20.0,
        still_s=5.0,
        walk_s=150.0,
        max_steps=320,
        source_m=jnp.array([[10.0, -1.5, 0.5], [21.5, 5.0, 0.5]]),
        moment_Am2=jnp.array([[0.0, 3000.0, 0.0], [-3000.0, 0.0, 0.0]]),
    )
    recording, truth = simulate(scenario, key=jax.random.PRNGKey(3))
    turned, _ = field_disturbance(scenario, truth)
    alignment = Alignment(
        gyro_bias=FactoryCalibrated(), tilt_gain=0.05, declination_rad=scenario.field_declination_rad
    )
    out = robust_heading(recording, fit_calibration(recording), alignment=alignment)
    return recording, truth, out, np.degrees(np.asarray(turned))


def _rmse_deg(heading, truth, mask):
    error = np.asarray(geometry.angle_diff(heading, truth.heading_rad))[mask]
    return float(np.degrees(np.sqrt(np.mean(error**2))))


def test_simulated_dipoles_are_detected_and_the_robust_heading_beats_both_sources(disturbed_walk):
    recording, truth, out, turned_deg = disturbed_walk
    walk = np.asarray(recording.walk)
    disturbed = np.asarray(out.disturbance.disturbed)
    truly = walk & (turned_deg > 5.0)
    assert truly.sum() > 100  # the dipoles turn the field by > 5° on part of the walk
    assert disturbed[truly].mean() > 0.9  # recall
    robust = _rmse_deg(out.heading_rad, truth, walk)
    magnetic = _rmse_deg(out.mag_heading_rad, truth, walk)
    gyro = _rmse_deg(out.gyro_heading_rad, truth, walk)
    assert robust < magnetic and robust < gyro
    counts = out.disturbance.counts()
    assert counts["tested"] == walk.sum() and counts["disturbed"] == disturbed[walk].sum()


def test_robust_heading_attitude_keeps_tilt_and_takes_the_filter_heading(disturbed_walk):
    recording, truth, out, _ = disturbed_walk
    walk = np.asarray(recording.walk)
    heading = np.asarray(geometry.heading_from_quat(out.attitude))
    np.testing.assert_allclose(
        np.asarray(geometry.angle_diff(heading, out.heading_rad))[walk], 0.0, atol=1e-9
    )
    # The tilt is the gravity-aided gyro's: the up direction in the body frame matches the truth's.
    up = jnp.array([0.0, 0.0, 1.0])
    estimated = geometry.quat_rotate(geometry.quat_conjugate(out.attitude), up)
    true = geometry.quat_rotate(geometry.quat_conjugate(truth.attitude), up)
    tilt_error = np.degrees(np.arccos(np.clip(np.sum(np.asarray(estimated * true), axis=-1), -1.0, 1.0)))
    assert np.percentile(tilt_error[walk], 95) < 3.0


def test_robust_heading_defaults_are_the_recordings_preset(disturbed_walk, monkeypatch):
    """Without options, `robust_heading` runs the recording's preset (as `run` does): its fusion when
    that is a `Robust`, its alignment and its residual-bias filter; the paper preset's Eq. 33 falls back
    to `Robust()`."""
    import dataclasses

    from pdrjax.magnetics import ResidualBiasFilter
    from pdrjax.pdr import phone_params, pipeline

    recording, _, _, _ = disturbed_walk
    fit = fit_calibration(recording)
    # A phone preset whose filter and detector differ from the defaults, so that taking them shows.
    preset = phone_params()
    preset = eqx.tree_at(
        lambda p: (p.bias_filter, p.fusion),
        preset,
        (ResidualBiasFilter(noise_rate_hz=200.0), Robust(tests=DisturbanceTests(magnitude_tol_uT=4.0))),
    )
    monkeypatch.setitem(pipeline.PRESETS, "phone", lambda: preset)
    phone = dataclasses.replace(recording, pdr_preset="phone")
    by_default = robust_heading(phone, fit).heading_rad
    explicit = dict(fusion=preset.fusion, alignment=preset.alignment, bias_filter=preset.bias_filter)
    np.testing.assert_array_equal(by_default, robust_heading(phone, fit, **explicit).heading_rad)
    plain_filter = robust_heading(phone, fit, **{**explicit, "bias_filter": ResidualBiasFilter()})
    assert float(jnp.max(jnp.abs(by_default - plain_filter.heading_rad))) > 1e-6
    # The paper preset (Eq. 33): Robust() and the paper's filter.
    paper = robust_heading(recording, fit, alignment=preset.alignment).heading_rad
    fallback = robust_heading(
        recording, fit, alignment=preset.alignment, fusion=Robust(), bias_filter=ResidualBiasFilter()
    )
    np.testing.assert_array_equal(paper, fallback.heading_rad)


def test_robust_heading_rejects_bad_options(disturbed_walk):
    recording, _, _, _ = disturbed_walk
    with pytest.raises(TypeError, match="gyro_bias must be a GyroBiasSource"):
        Alignment(gyro_bias="mean")
    with pytest.raises(ValueError, match="no sample"):
        robust_heading(recording, mask=np.zeros(recording.t.shape[0], bool))


def test_pipeline_robust_fusion_reads_the_filter_at_the_steps(disturbed_walk):
    from pdrjax.pdr import PdrParams, run

    recording, truth, _, _ = disturbed_walk
    params = PdrParams(
        alignment=Alignment(gyro_bias=FactoryCalibrated(), declination_rad=float(np.radians(-2.76)))
    )
    kwargs = {"scheme": "online", "max_steps": 320}
    robust = run(recording, eqx.tree_at(lambda p: p.fusion, params, Robust()), **kwargs)
    paper = run(recording, params, **kwargs)
    mask = np.asarray(robust.steps.mask)
    np.testing.assert_array_equal(np.asarray(robust.steps.index), np.asarray(paper.steps.index))
    true_heading = np.asarray(truth.heading_rad)[np.asarray(robust.steps.index)]

    def rmse(result):
        error = np.asarray(geometry.angle_diff(result.heading_rad, true_heading))[mask]
        return float(np.degrees(np.sqrt(np.mean(error**2))))

    # Past the dipoles Eq. 33 follows the disturbed field on some steps; the robust heading does not.
    assert rmse(robust) < rmse(paper)
    fused = np.asarray(robust.fused)
    assert 0 < fused[mask].sum() < mask.sum() and not fused[~mask].any()
    # Smoothed (offline), the same filter is read at the same steps: the gyro's residual bias (~0.15°/s,
    # trusted as delivered) learned over the whole walk corrects its start too.
    smoothed = run(recording, eqx.tree_at(lambda p: p.fusion, params, Robust(rts=True)), **kwargs)
    np.testing.assert_array_equal(np.asarray(smoothed.steps.index), np.asarray(robust.steps.index))
    assert rmse(smoothed) < rmse(robust)
    with pytest.raises(TypeError, match="fusion must be a HeadingFusion"):
        PdrParams(fusion="robust")


def test_detection_vmaps_over_sample_rates():
    # Window and hold lengths follow a traced fs (the pipeline under vmap over walks, as in
    # pdrjax.study.monte_carlo, whose robust-fusion batch is tested in tests/study/test_study.py).
    _, attitude, field = _turning_body()
    body = _to_body(attitude, field.at[SPAN].multiply(1.25))

    def detect(fs):
        return detect_disturbance(body, attitude, fs, reference_field_uT=STRENGTH, reference_dip_rad=DIP)

    batched = jax.vmap(detect)(jnp.array([50.0, 100.0]))
    for i, fs in enumerate((50.0, 100.0)):
        np.testing.assert_array_equal(batched.reasons[i], detect(fs).reasons)
    # The same 1-s hold is 50 samples at 50 Hz and 100 at 100 Hz.
    held = np.asarray((batched.reasons & REASONS["hold"]) != 0).sum(axis=1)
    np.testing.assert_array_equal(held, [50, 100])
