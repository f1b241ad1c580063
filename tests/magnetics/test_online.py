import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest
import scipy.stats
from _motion import FIELD_NAV, FIELD_UT, tumbling_field

from pdrjax import geometry
from pdrjax.filters import CubatureSigmaPoints, JulierSigmaPoints, MerweSigmaPoints
from pdrjax.magnetics import ResidualBiasFilter, track_residual_bias
from pdrjax.magnetics import online as online_module

NOISE_UT = 0.5


def yaw_only_field(num_steps, turns=3.0):
    """Body-frame field of a level sensor that only turns about the vertical (a walk on flat ground)."""
    heading = jnp.linspace(0.0, 2 * jnp.pi * turns, num_steps)
    zeros = jnp.zeros(num_steps)
    quats = geometry.quat_from_euler(zeros, zeros, heading)
    return geometry.quat_rotate(geometry.quat_conjugate(quats), jnp.broadcast_to(FIELD_NAV, (num_steps, 3)))


def drifting_walk(key, num_steps, *, process_std, initial_std):
    """Samples with a random-walk bias drawn exactly from the filter's model (w₀ ~ N(0, σ₀² I))."""
    k_field, k_w0, k_walk, k_noise = jr.split(key, 4)
    bias = initial_std * jr.normal(k_w0, (1, 3)) + jnp.cumsum(
        process_std * jr.normal(k_walk, (num_steps, 3)), axis=0
    )
    samples = tumbling_field(k_field, num_steps) + bias + NOISE_UT * jr.normal(k_noise, (num_steps, 3))
    return samples, bias


def test_nees_is_consistent_over_a_monte_carlo():
    """Average NEES over N walks at fixed instants lies inside χ² bounds.

    With a correct model, e_kᵀ P_k⁻¹ e_k ~ χ²(3) per walk, and the sum over N independent walks ~ χ²(3N).
    We test 8 well-separated instants, each against its two-sided 99.9 % interval, so that the family of
    tests is at the 99 % level (Bonferroni: 8 × 0.1 % < 1 %).

    The prior σ₀ = 1 µT keeps the second-order term |e_⊥|² ≈ 2σ₀² of |B − e|² well below the measurement
    noise 2Fσ_m = 50 µT²; see `pdrjax.magnetics.online` for what happens with a 5 µT prior.
    """
    num_walks, num_steps = 200, 1500
    process_std, initial_std = 0.02, 1.0
    keys = jr.split(jr.PRNGKey(0), num_walks)
    samples, bias = jax.vmap(
        lambda k: drifting_walk(k, num_steps, process_std=process_std, initial_std=initial_std)
    )(keys)
    tracks = jax.vmap(
        lambda m: track_residual_bias(
            m,
            reference_field=FIELD_UT,
            process_std_uT=process_std,
            measurement_std_uT=NOISE_UT,
            initial_std_uT=initial_std,
        )
    )(samples)
    error = tracks.bias_uT - bias
    nees = jnp.einsum("wti,wtij,wtj->wt", error, jnp.linalg.inv(tracks.bias_cov), error)
    low, high = scipy.stats.chi2.ppf([0.0005, 0.9995], 3 * num_walks)
    for k in np.linspace(100, num_steps - 1, 8).astype(int):
        total = float(jnp.sum(nees[:, k]))
        assert low < total < high, (k, total / num_walks)


@pytest.mark.parametrize("residual", ["squared", "magnitude"])
def test_converges_from_a_wrong_initial_bias(residual):
    true_bias = jnp.array([[6.0, -4.0, 3.0]])
    samples = tumbling_field(jr.PRNGKey(1), 3000) + true_bias + NOISE_UT * jr.normal(jr.PRNGKey(2), (3000, 3))
    # A constant bias: the slow random walk this test was written for (0.01 µT per sample, stated here
    # since the library's default is now the simulated environment's faster drift, 0.04).
    track = track_residual_bias(
        samples, reference_field=FIELD_UT, residual=residual, measurement_std_uT=NOISE_UT, process_std_uT=0.01
    )
    error = np.asarray(track.bias_uT[-1] - true_bias[0])
    std = np.asarray(track.bias_std_uT[-1])
    assert np.all(np.abs(error) < 4 * std), (error, std)
    assert np.all(std < 0.2)  # a 3000-sample tumbling walk pins the bias to a fraction of a µT
    np.testing.assert_allclose(track.corrected_uT, samples - track.bias_uT, atol=0)
    # NIS is χ²(1) on average once converged: 2500 samples, mean within ±4·sqrt(2/2500) = ±0.11.
    assert abs(float(jnp.mean(track.nis[500:])) - 1.0) < 0.12


def test_mask_skips_updates_and_only_adds_process_noise():
    samples = tumbling_field(jr.PRNGKey(3), 400) + NOISE_UT * jr.normal(jr.PRNGKey(4), (400, 3))
    mask = (jnp.arange(400) < 100) | (jnp.arange(400) >= 200)
    process_std = 0.05
    track = track_residual_bias(samples, reference_field=FIELD_UT, mask=mask, process_std_uT=process_std)
    np.testing.assert_array_equal(track.used, mask)
    # Over masked steps the mean holds and each step adds exactly Q = σ² I.
    np.testing.assert_allclose(
        track.bias_uT[100:200], jnp.broadcast_to(track.bias_uT[99], (100, 3)), atol=1e-12
    )
    growth = jnp.trace(track.bias_cov[199]) - jnp.trace(track.bias_cov[99])
    np.testing.assert_allclose(growth, 100 * 3 * process_std**2, rtol=1e-10)


def test_nonfinite_samples_are_skipped():
    samples = tumbling_field(jr.PRNGKey(5), 300) + NOISE_UT * jr.normal(jr.PRNGKey(6), (300, 3))
    bad = samples.at[50].set(jnp.nan).at[51, 2].set(jnp.inf)
    track = track_residual_bias(bad, reference_field=FIELD_UT)
    assert not bool(track.used[50]) and not bool(track.used[51])
    assert np.all(np.isfinite(track.bias_uT)) and np.all(np.isfinite(track.bias_cov))


def test_gate_rejects_a_transient_disturbance_and_counts_it():
    num_steps = 2000
    true_bias = jnp.array([[2.0, -1.0, 1.5]])
    samples = (
        tumbling_field(jr.PRNGKey(7), num_steps)
        + true_bias
        + NOISE_UT * jr.normal(jr.PRNGKey(8), (num_steps, 3))
    )
    disturbed = samples.at[1500:1550].add(jnp.array([[25.0, 0.0, -15.0]]))  # e.g. passing a steel pillar
    kwargs = dict(reference_field=FIELD_UT, measurement_std_uT=NOISE_UT)
    gated = track_residual_bias(disturbed, gate_probability=0.9999, **kwargs)
    plain = track_residual_bias(disturbed, **kwargs)
    clean = track_residual_bias(samples, **kwargs)
    assert int(gated.num_gated) >= 40  # most of the 50 disturbed samples are rejected
    assert not np.any(np.asarray(gated.gated[:1400]))  # clean samples essentially never (P = 1e-4 each)...
    drift_gated = float(jnp.linalg.norm(gated.bias_uT[1560] - clean.bias_uT[1560]))
    drift_plain = float(jnp.linalg.norm(plain.bias_uT[1560] - clean.bias_uT[1560]))
    assert drift_gated < 0.2 < drift_plain


def test_gradient_of_log_likelihood_wrt_log_noise_matches_finite_differences():
    samples = tumbling_field(jr.PRNGKey(9), 400) + jnp.array([[1.0, 2.0, -1.0]])
    samples = samples + NOISE_UT * jr.normal(jr.PRNGKey(10), (400, 3))

    def log_likelihood(log_q, log_r):
        return track_residual_bias(
            samples,
            reference_field=FIELD_UT,
            process_std_uT=jnp.exp(log_q),
            measurement_std_uT=jnp.exp(log_r),
        ).log_likelihood

    point = (jnp.log(0.03), jnp.log(0.6))
    grad = jax.grad(log_likelihood, argnums=(0, 1))(*point)
    h = 1e-5
    for i in range(2):
        plus = [p + (h if j == i else 0.0) for j, p in enumerate(point)]
        minus = [p - (h if j == i else 0.0) for j, p in enumerate(point)]
        fd = (log_likelihood(*plus) - log_likelihood(*minus)) / (2 * h)
        # Central differences: truncation O(h²)·f''' and round-off O(ε·|f|/h) ≈ 1e-11·|f| ≈ 1e-8 here.
        np.testing.assert_allclose(grad[i], fd, rtol=1e-6, atol=1e-6)


def test_vmap_matches_loop_and_compiles_once(monkeypatch):
    traced = eqx.filter_jit(eqx.debug.assert_max_traces(online_module._track, max_traces=1))
    monkeypatch.setattr(online_module, "_track_jit", traced)
    keys = jr.split(jr.PRNGKey(11), 4)
    samples = jax.vmap(lambda k: tumbling_field(k, 300))(keys) + 1.0
    batched = jax.vmap(lambda m: track_residual_bias(m, reference_field=FIELD_UT))(samples)
    for i in range(4):
        single = track_residual_bias(samples[i], reference_field=FIELD_UT)
        np.testing.assert_allclose(batched.bias_uT[i], single.bias_uT, atol=1e-12)
        np.testing.assert_allclose(batched.bias_cov[i], single.bias_cov, atol=1e-12)
    # New noise values are traced: no retrace.
    track_residual_bias(samples[0], reference_field=48.0, process_std_uT=0.1, measurement_std_uT=0.9)


def test_yaw_only_observability():
    """A level walker turning about the vertical: what the magnitude measurement can and cannot tell.

    In the body frame the horizontal field rotates while B_z stays constant. The information per sample
    about the bias is ∝ (M − w)(M − w)ᵀ: ~B_h²/2 for each horizontal component (seen half the time) and
    B_z² for the vertical one (seen always), so w_z's posterior is not wider. But w_z is identified only
    by the absolute magnitude: a 1 % error in the reference field moves ŵ_z by ≈ δF·F/B_z and leaves
    ŵ_x, ŵ_y alone. And without turning (a straight walk) only the component along the field is seen.
    """
    num_steps = 3000
    true_bias = jnp.array([[3.0, -2.0, 4.0]])
    noise = NOISE_UT * jr.normal(jr.PRNGKey(12), (num_steps, 3))
    samples = yaw_only_field(num_steps) + true_bias + noise
    kwargs = dict(measurement_std_uT=NOISE_UT, process_std_uT=1e-4)
    track = track_residual_bias(samples, reference_field=FIELD_UT, **kwargs)
    std = np.asarray(track.bias_std_uT[-1])
    b_h, b_z = float(FIELD_NAV[1]), float(abs(FIELD_NAV[2]))
    np.testing.assert_allclose(std[0], std[1], rtol=0.05)
    np.testing.assert_allclose(std[2] / std[0], (b_h / np.sqrt(2)) / b_z, rtol=0.1)

    shifted = track_residual_bias(samples, reference_field=1.01 * FIELD_UT, **kwargs)
    shift = np.asarray(shifted.bias_uT[-1] - track.bias_uT[-1])
    assert np.all(np.abs(shift[:2]) < 0.05)
    # |B − e|² ≈ F² − 2 B·e with e = ŵ − w: matching F² + 2 F δF needs e_z = −F δF / B_z.
    np.testing.assert_allclose(shift[2], -0.01 * FIELD_UT * FIELD_UT / float(FIELD_NAV[2]), rtol=0.05)

    straight_samples = yaw_only_field(num_steps, turns=0.0) + true_bias + noise
    straight = track_residual_bias(straight_samples, reference_field=FIELD_UT, **kwargs)
    eigenvalues, eigenvectors = np.linalg.eigh(np.asarray(straight.bias_cov[-1]))
    # The filter observes along M − ŵ, the field direction as it currently believes it.
    seen = np.asarray(jnp.mean(straight_samples, axis=0) - straight.bias_uT[-1])
    assert abs(eigenvectors[:, 0] @ seen) / np.linalg.norm(seen) > 0.999  # the only well-observed direction
    assert eigenvalues[1] > 100 * eigenvalues[0]


def test_the_pipeline_stage_passes_its_sigma_point_choice_on():
    samples = tumbling_field(jr.PRNGKey(16), 400) + jnp.array([[5.0, -3.0, 2.0]])
    for redraw in (True, False):
        stage = ResidualBiasFilter(redraw=redraw).track(samples, reference_field_uT=FIELD_UT)
        direct = track_residual_bias(samples, reference_field=FIELD_UT, redraw=redraw)
        np.testing.assert_array_equal(stage.bias_uT, direct.bias_uT)
    reused = ResidualBiasFilter(redraw=False).track(samples, reference_field_uT=FIELD_UT)
    redrawn = ResidualBiasFilter().track(samples, reference_field_uT=FIELD_UT)
    assert not np.array_equal(reused.bias_uT, redrawn.bias_uT)  # the choice reaches the filter


@pytest.mark.parametrize(
    "options",
    [
        {},
        {"residual": "magnitude"},
        {"redraw": False},
        {"scheme": MerweSigmaPoints(alpha=0.7, beta=2.0, kappa=0.5)},
        {"scheme": CubatureSigmaPoints()},
        {"gate_probability": 0.999},
    ],
    ids=["paper", "magnitude", "reuse-points", "merwe", "cubature", "gated"],
)
def test_closed_form_path_equals_the_generic_filter(options):
    """The specialised elementwise path and `pdrjax.filters.ukf_filter` run the same model."""
    samples = tumbling_field(jr.PRNGKey(14), 1200) + jnp.array([[5.0, -3.0, 2.0]])
    samples = samples + NOISE_UT * jr.normal(jr.PRNGKey(15), samples.shape)
    samples = samples.at[600:650].add(jnp.array([[25.0, 0.0, -15.0]]))
    mask = jnp.arange(1200) % 5 != 0
    fast = track_residual_bias(samples, reference_field=FIELD_UT, mask=mask, **options)
    generic = track_residual_bias(
        samples, reference_field=FIELD_UT, mask=mask, implementation="generic", **options
    )
    # float64 round-off through 1200 recursive updates: both paths sum the same terms in other orders.
    np.testing.assert_allclose(fast.bias_uT, generic.bias_uT, atol=1e-10)
    np.testing.assert_allclose(fast.bias_cov, generic.bias_cov, atol=1e-10)
    np.testing.assert_allclose(fast.nis, generic.nis, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(fast.log_likelihood, generic.log_likelihood, rtol=1e-12)
    for flag in ["used", "gated", "repaired"]:
        np.testing.assert_array_equal(getattr(fast, flag), getattr(generic, flag))


@pytest.mark.parametrize("num_samples", [0, 1, 2])
def test_closed_form_path_handles_the_shortest_tracks(num_samples):
    """The closed form carries each step's sample in the loop; tracks of 0, 1 and 2 samples still agree."""
    samples = tumbling_field(jr.PRNGKey(18), 2)[:num_samples] + 2.0
    fast = track_residual_bias(samples, reference_field=FIELD_UT)
    generic = track_residual_bias(samples, reference_field=FIELD_UT, implementation="generic")
    assert fast.bias_uT.shape == (num_samples, 3)
    np.testing.assert_allclose(fast.bias_uT, generic.bias_uT, atol=1e-10)
    np.testing.assert_allclose(fast.bias_cov, generic.bias_cov, atol=1e-10)


def test_closed_form_path_with_a_traced_sigma_point_scheme():
    """Offsets and weights that are only known at run time (a traced κ) take the general sums."""
    samples = tumbling_field(jr.PRNGKey(19), 400) + jnp.array([[3.0, 1.0, -2.0]])

    def bias(kappa, implementation):
        return track_residual_bias(
            samples,
            reference_field=FIELD_UT,
            scheme=JulierSigmaPoints(kappa=kappa),
            implementation=implementation,
        ).bias_uT

    traced = jax.jit(bias, static_argnums=1)(jnp.asarray(0.5), "closed_form")
    static = bias(0.5, "closed_form")
    generic = bias(0.5, "generic")
    np.testing.assert_allclose(traced, generic, atol=1e-10)
    np.testing.assert_allclose(static, generic, atol=1e-10)


def test_closed_form_gradient_equals_generic_gradient():
    samples = tumbling_field(jr.PRNGKey(16), 300) + 1.0
    samples = samples + NOISE_UT * jr.normal(jr.PRNGKey(17), samples.shape)

    def log_likelihood(log_r, implementation):
        return track_residual_bias(
            samples,
            reference_field=FIELD_UT,
            measurement_std_uT=jnp.exp(log_r),
            implementation=implementation,
        ).log_likelihood

    fast = jax.grad(log_likelihood)(jnp.log(0.5), "closed_form")
    generic = jax.grad(log_likelihood)(jnp.log(0.5), "generic")
    np.testing.assert_allclose(fast, generic, rtol=1e-9)


def test_float32():
    samples = (tumbling_field(jr.PRNGKey(13), 500) + 2.0).astype(jnp.float32)
    track = track_residual_bias(samples, reference_field=FIELD_UT)
    reference = track_residual_bias(samples.astype(jnp.float64), reference_field=FIELD_UT)
    assert track.bias_uT.dtype == jnp.float32 and not np.any(track.repaired)
    # float32 round-off on F² = 2500 µT² is ~3e-4 µT² per sample, far below R = (2Fσ)² = 4900 µT².
    np.testing.assert_allclose(track.bias_uT, reference.bias_uT, atol=1e-3)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(corrected_mag=jnp.ones((10, 2))), r"shape \(T, 3\)"),
        (dict(residual="cubed"), "residual must be"),
        (dict(reference_field=-50.0), "reference_field must be finite and positive"),
        (dict(reference_field=float("nan")), "reference_field must be finite and positive"),
        (dict(measurement_std_uT=0.0), "measurement_std_uT must be finite and positive"),
        (dict(process_std_uT=jnp.ones(3)), "process_std_uT must be a scalar"),
        (dict(mask=jnp.ones(3, bool)), "mask must have shape"),
        (dict(initial_bias_uT=jnp.ones(2)), "initial_bias_uT must have shape"),
        (dict(gate_probability=1.5), "gate_probability"),
        (dict(implementation="fast"), "implementation must be"),
    ],
)
def test_bad_input_raises(kwargs, message):
    arguments = dict(corrected_mag=jnp.ones((10, 3)), reference_field=FIELD_UT) | kwargs
    with pytest.raises(ValueError, match=message):
        track_residual_bias(arguments.pop("corrected_mag"), **arguments)


def _resampled_walks(num_50hz: int = 1500):
    """One tumbling walk at 50 Hz with a field 10 % stronger than the reference (a building's field,
    which the filter takes for a bias), and the same walk put on a 100 Hz clock by interpolation."""
    field = tumbling_field(jr.PRNGKey(1), num_50hz) * 1.1 + NOISE_UT * jr.normal(jr.PRNGKey(2), (num_50hz, 3))
    t50, t100 = np.arange(num_50hz) / 50.0, np.arange(2 * num_50hz - 1) / 100.0
    field_100 = np.stack([np.interp(t100, t50, np.asarray(field[:, i])) for i in range(3)], axis=1)
    return field, jnp.asarray(field_100, field.dtype)


def test_noise_rate_keeps_the_filter_the_same_in_seconds_on_any_clock():
    field_50, field_100 = _resampled_walks()

    def std_in_time(rate):
        bias_filter = ResidualBiasFilter(measurement_std_uT=NOISE_UT, noise_rate_hz=rate)
        at_50 = bias_filter.track(field_50, reference_field_uT=FIELD_UT, fs=50.0).bias_std_uT
        at_100 = bias_filter.track(field_100, reference_field_uT=FIELD_UT, fs=100.0).bias_std_uT[::2]
        return np.asarray(at_50)[50:], np.asarray(at_100)[50:]  # from 1 s on, at the same instants

    # Quoted at 50 Hz, the levels at 100 Hz are σ_ρ/√2 and σ_m·√2: the same random walk and the same
    # information per second, so the posterior σ follows the same course in time on both clocks.
    # (Within 11 % while it converges, 1-5 s: the interpolated clock's samples arrive in another pattern.)
    scaled_50, scaled_100 = std_in_time(50.0)
    assert np.max(np.abs(scaled_100 / scaled_50 - 1.0)[200:]) < 0.02
    assert np.max(np.abs(scaled_100 / scaled_50 - 1.0)) < 0.11
    # Per sample (the paper's reading) the 100 Hz clock doubles both the drift and the information
    # per second: another filter.
    plain_50, plain_100 = std_in_time(None)
    assert np.median(plain_100 / plain_50) > 1.2
    np.testing.assert_array_equal(plain_50, scaled_50)  # at the quoted rate nothing is scaled


def test_noise_rate_scales_the_levels_and_needs_the_rate():
    bias_filter = ResidualBiasFilter(process_std_uT=0.04, measurement_std_uT=0.7, noise_rate_hz=50.0)
    process, measurement = bias_filter.noise_at(200.0)
    assert float(process) == pytest.approx(0.02) and float(measurement) == pytest.approx(1.4)
    assert [float(v) for v in bias_filter.noise_at(50.0)] == [0.04, 0.7]
    per_sample = ResidualBiasFilter(process_std_uT=0.04, measurement_std_uT=0.7).noise_at(None)
    assert [float(v) for v in per_sample] == [0.04, 0.7]  # no rate quoted: per sample at any rate
    with pytest.raises(ValueError, match=r"track needs the recording's sample rate fs"):
        bias_filter.track(jnp.ones((10, 3)), reference_field_uT=FIELD_UT)
    for bad in (0.0, -50.0, float("nan"), "50"):
        with pytest.raises(ValueError, match=r"noise_rate_hz must be a positive rate in Hz"):
            ResidualBiasFilter(noise_rate_hz=bad)
