"""The platform work-arounds (`pdrjax._platform`): what they set, and a sentinel for the miscompile one of
them avoids."""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pdrjax import _platform


def _broadcast_dipoles(position, source, moment):
    # The dipole sum as it was written before jaxlib 0.10.2's YNNPACK fusions were found to miscompile
    # it in float32: (N, J, 3) arrays reduced over their two short axes.
    r = position[:, None, :] - source[None, :, :]
    distance = jnp.linalg.norm(r, axis=-1, keepdims=True)
    unit = r / distance
    along = jnp.sum(moment[None] * unit, axis=-1, keepdims=True)
    return 0.1 * jnp.sum((3.0 * along * unit - moment[None]) / distance**3, axis=1)


def test_jitted_float32_reductions_agree_with_a_float64_reference():
    source = np.array([[5.0, 10.0, 0.5], [-3.0, 30.0, 0.5], [4.0, 20.0, 0.5], [-4.0, 5.0, 0.5]])
    moment = np.array([[0.0, 400.0, 0.0], [0.0, -300.0, 200.0], [300.0, 0.0, 0.0], [-200.0, 200.0, 0.0]])
    position = np.stack([np.zeros(4000), np.linspace(0.0, 40.0, 4000), np.zeros(4000)], axis=-1)
    r = position[:, None, :] - source[None]
    distance = np.linalg.norm(r, axis=-1, keepdims=True)
    unit = r / distance
    along = np.sum(moment[None] * unit, axis=-1, keepdims=True)
    reference = 0.1 * np.sum((3.0 * along * unit - moment[None]) / distance**3, axis=1)
    as32 = [jnp.asarray(a, jnp.float32) for a in (position, source, moment)]
    jitted = np.asarray(jax.jit(_broadcast_dipoles)(*as32))
    # float32 round-off is ~1e-6 of the largest field; the miscompile was 3.3 times the largest field.
    assert np.abs(jitted - reference).max() < 1e-5 * np.abs(reference).max()


@pytest.mark.parametrize("version", [(0, 10, 2), (0, 11, 0)])
def test_the_ynn_fusions_are_turned_off_on_jaxlib_0_10_only_and_an_explicit_flag_wins(monkeypatch, version):
    monkeypatch.setattr(_platform, "_jaxlib_version", lambda: version)
    monkeypatch.setattr(_platform, "_backend_started", lambda: False)
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_use_fusion_emitters=false")
    set_flag = _platform.avoid_ynn_miscompile()
    if version < (0, 11, 0):
        assert set_flag == "--xla_cpu_experimental_ynn_fusion_type="
        assert os.environ["XLA_FLAGS"] == (
            "--xla_cpu_use_fusion_emitters=false --xla_cpu_experimental_ynn_fusion_type="
        )
    else:
        assert set_flag is None
        assert os.environ["XLA_FLAGS"] == "--xla_cpu_use_fusion_emitters=false"
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_experimental_ynn_fusion_type=reduce")
    assert _platform.avoid_ynn_miscompile() is None
    assert os.environ["XLA_FLAGS"] == "--xla_cpu_experimental_ynn_fusion_type=reduce"


def test_a_backend_started_before_pdrjax_is_warned_about_not_silently_left(monkeypatch):
    monkeypatch.setattr(_platform, "_jaxlib_version", lambda: (0, 10, 2))
    monkeypatch.setenv("XLA_FLAGS", "")
    jnp.zeros(1).block_until_ready()  # the backend has started
    assert _platform._backend_started()
    with pytest.warns(RuntimeWarning, match="YNNPACK fusions stay on"):
        assert _platform.avoid_ynn_miscompile() is None
    assert os.environ["XLA_FLAGS"] == ""


def test_carried_scan_equals_lax_scan_with_gradients_and_vmap():
    """The carried scan hands each input over in the carry; the recursion and its outputs are unchanged."""
    xs = {"u": jnp.linspace(-1.0, 1.0, 7), "v": jnp.arange(14.0).reshape(7, 2)}

    def step(state, x):
        state = 0.9 * state + x["u"] * jnp.sin(x["v"])
        return state, (state.sum(), x["u"])

    def total(scale, scan):
        final, (sums, inputs) = scan(step, scale * jnp.ones(2), xs)
        return final.sum() + sums.sum() + inputs.sum()

    expected = jax.lax.scan(step, jnp.ones(2), xs)
    carried = _platform.carried_scan(step, jnp.ones(2), xs)
    for got, want in zip(jax.tree.leaves(carried), jax.tree.leaves(expected), strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-6)
    np.testing.assert_allclose(
        jax.grad(total)(2.0, _platform.carried_scan), jax.grad(total)(2.0, jax.lax.scan), rtol=1e-6
    )
    batched = jax.vmap(lambda s: _platform.carried_scan(step, s * jnp.ones(2), xs)[0])(jnp.arange(3.0))
    looped = [jax.lax.scan(step, s * jnp.ones(2), xs)[0] for s in (0.0, 1.0, 2.0)]
    np.testing.assert_allclose(batched, np.stack(looped), rtol=1e-6)


def test_carried_scan_of_an_empty_sequence():
    final, outputs = _platform.carried_scan(lambda c, x: (c + x, 2 * x), jnp.zeros(()), jnp.zeros(0))
    assert float(final) == 0.0 and outputs.shape == (0,)


def test_stack_last_is_jnp_stack_on_the_last_axis_with_gradients_and_vmap():
    from pdrjax._platform import stack_last

    rng = np.random.default_rng(0)
    parts = [jnp.asarray(rng.normal(size=(5, 7))) for _ in range(3)]
    np.testing.assert_array_equal(np.asarray(stack_last(*parts)), np.asarray(jnp.stack(parts, axis=-1)))
    # Scalars and broadcasting components, as jnp.stack after broadcasting them.
    assert stack_last(jnp.ones(()), jnp.zeros(())).shape == (2,)
    np.testing.assert_array_equal(
        np.asarray(stack_last(parts[0], jnp.ones(()))), np.stack([np.asarray(parts[0]), np.ones((5, 7))], -1)
    )

    def weighted(a, b, c):
        return jnp.sum(stack_last(a, b, c) * jnp.arange(1.0, 4.0)[None, None, :])

    grads = jax.grad(weighted, argnums=(0, 1, 2))(*parts)
    for grad, expected in zip(grads, (1.0, 2.0, 3.0), strict=True):
        np.testing.assert_array_equal(np.asarray(grad), expected)
    batched = jax.vmap(lambda a, b: stack_last(a, b))(parts[0], parts[1])
    np.testing.assert_array_equal(np.asarray(batched), np.asarray(jnp.stack(parts[:2], -1)))
