"""Synthetic motion shared by the tests: body-frame field of a sensor tumbling in a fixed field, and the
short simulated session of the pipeline tests."""

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np

from pdrjax import geometry
from pdrjax.sim import Scenario

FIELD_UT = 50.0
# Chongqing-like field direction (inclination ~46°) in ENU: (east, north, up) components.
FIELD_NAV = jnp.array([0.0, 34.7, -36.0]) * FIELD_UT / float(np.hypot(34.7, 36.0))


def tumbling_field(key, num_steps, field_nav=FIELD_NAV):
    """Body-frame field (T, 3) µT of a sensor tumbling about a wandering axis at 50 Hz.

    The rotation rate is a random walk around ~1 rad/s, so the field direction sweeps the whole sphere
    in a few seconds and every component of a bias is observable.
    """
    k_rate, k_q = jr.split(key)
    rates = jnp.cumsum(0.05 * jr.normal(k_rate, (num_steps, 3)), axis=0) + jnp.array([[0.6, -0.4, 0.8]])

    def step(q, omega):
        q = geometry.quat_propagate(q, omega, 0.02)
        return q, q

    _, quats = jax.lax.scan(step, geometry.random_quaternion(key=k_q), rates)
    return geometry.quat_rotate(geometry.quat_conjugate(quats), jnp.broadcast_to(field_nav, (num_steps, 3)))


def short_session():
    """The short simulated session the pipeline tests share (15 s calibration, 5 s still, 60 s walk).

    One shape for all of them: the simulator and every pipeline stage compile once per session shape
    and process, so tests on this shape reuse each other's compiled programs.
    """
    return Scenario(calibration_s=15.0, still_s=5.0, walk_s=60.0)
