"""Velocity profiles of jaxmpc.joystick."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpc import joystick


def test_ramp_values():
    p = joystick.ramp((1.0, 0.0, 0.5), t_ramp=2.0, t_start=0.5)
    np.testing.assert_allclose(joystick.command(p, 0.25), [0, 0, 0])
    np.testing.assert_allclose(joystick.command(p, 1.5), [0.5, 0, 0.25])
    np.testing.assert_allclose(joystick.command(p, 10.0), [1.0, 0, 0.5])


def test_every_named_profile_evaluates_under_jit_and_vmap():
    for name in joystick.PROFILES:
        p = joystick.make_profile(name)
        t = jnp.linspace(0.0, 20.0, 7)
        out = jax.jit(jax.vmap(joystick.command, in_axes=(None, 0)))(p, t)
        assert out.shape == (7, 3) and np.all(np.isfinite(out))


def test_constant_and_batched_profiles():
    profiles = jax.tree_util.tree_map(lambda *x: jnp.stack(x), joystick.constant(0.1), joystick.constant(0.2))
    out = jax.vmap(joystick.command, in_axes=(0, None))(profiles, 3.0)
    np.testing.assert_allclose(out[:, 0], [0.1, 0.2])


def test_bad_profiles_are_refused():
    with pytest.raises(ValueError, match="unknown profile"):
        joystick.make_profile("moonwalk")
    with pytest.raises(ValueError):
        joystick.piecewise([1.0], [[0, 0, 0]])
    with pytest.raises(ValueError):
        joystick.piecewise([0.0, 2.0, 1.0], [[0, 0, 0]] * 3)
    with pytest.raises(ValueError):
        joystick.piecewise([0.0], [[0, 0]])
    with pytest.raises(ValueError):
        joystick.ramp((1, 0, 0), t_ramp=0.0)
