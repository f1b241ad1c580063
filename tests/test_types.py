"""pdrjax.types: batching recordings of different lengths (`stack_recordings`)."""

import jax.numpy as jnp
import numpy as np
import pytest

from pdrjax.types import Recording, stack_recordings


def _recording(length: int, fs: float = 50.0) -> Recording:
    t = jnp.arange(length, dtype=float) / fs
    signal = jnp.stack([jnp.sin(t), jnp.cos(t), t], axis=-1)
    flags = jnp.ones(length, bool)
    return Recording(
        t=t,
        acc=signal,
        gyr=0.1 * signal,
        mag=10.0 * signal,
        fs=jnp.asarray(fs),
        calibration=~flags,
        still=~flags,
        walk=flags,
        valid=flags,
    )


def test_stack_recordings_pads_with_invalid_samples():
    long, short = _recording(40), _recording(25, fs=100.0)
    batch = stack_recordings([long, short])
    assert batch.acc.shape == (2, 40, 3) and batch.fs.shape == (2,)
    np.testing.assert_array_equal(batch.fs, [50.0, 100.0])
    np.testing.assert_array_equal(batch.acc[1, :25], short.acc)
    # Masks are False on the padding, signals repeat their last sample.
    assert not bool(batch.valid[1, 25:].any()) and not bool(batch.walk[1, 25:].any())
    assert bool(batch.valid[0].all())
    np.testing.assert_array_equal(batch.mag[1, 25:], jnp.broadcast_to(short.mag[-1], (15, 3)))
    with pytest.raises(ValueError, match="no recordings"):
        stack_recordings([])
