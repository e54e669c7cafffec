"""Tests of jaxmpc.reference against eqs. 32-47 of the seed."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpc import reference as R
from jaxmpc.params import Timing

TIMING = Timing()
DT = TIMING.dt_mpc
N = TIMING.horizon
RNG = np.random.default_rng(4)


@pytest.fixture(scope="module")
def fns():
    return dict(
        state=jax.jit(lambda c, v, h: R.reference_state(c, v, h, TIMING)),
        trajectory=jax.jit(lambda q, v: R.reference_trajectory(q, v, TIMING)),
    )


def eq47(c, v, h):
    """X*_k of eq. 47 written out for k = 1..N (omega_z* != 0)."""
    w = v[5]
    out = []
    for k in range(1, N + 1):
        t = k * DT
        s, co = np.sin(w * t), np.cos(w * t)
        out.append([
            c[0] + (v[0] * s + v[1] * (co - 1)) / w,
            c[1] + (-v[0] * (co - 1) + v[1] * s) / w,
            h, 0.0, 0.0, t * w,
            v[0] * co - v[1] * s, v[0] * s + v[1] * co, 0.0,
            0.0, 0.0, w,
        ])
    return np.array(out)


def eqs35_43(q0, v):
    """X*_k with velocity control of every component, eqs. 35 and 37-42 (omega_z* != 0)."""
    w = v[5]
    out = []
    for k in range(1, N + 1):
        t = k * DT
        s, co = np.sin(w * t), np.cos(w * t)
        rz = np.array([[co, -s, 0], [s, co, 0], [0, 0, 1]])
        pos = [
            q0[0] + (v[0] * s + v[1] * (co - 1)) / w,  # eq. 37
            q0[1] + (-v[0] * (co - 1) + v[1] * s) / w,  # eq. 38
            q0[2] + t * v[2],  # eq. 39
            q0[3] + (v[3] * s + v[4] * (co - 1)) / w,  # eq. 40
            q0[4] + (-v[3] * (co - 1) + v[4] * s) / w,  # eq. 41
            q0[5] + t * w,  # eq. 42
        ]
        out.append(np.concatenate([pos, rz @ v[:3], rz @ v[3:]]))  # eq. 35
    return np.array(out)


def test_reference_state_is_eq47(fns):
    for _ in range(10):
        c = RNG.normal(scale=0.05, size=3)
        v = RNG.normal(scale=0.5, size=6)
        v[5] = RNG.choice([-1, 1]) * RNG.uniform(0.05, 2.0)
        h = RNG.uniform(0.15, 0.3)
        out = fns["state"](c, v, h)
        assert out.shape == (N, 12)
        np.testing.assert_allclose(out, eq47(c, v, h), rtol=1e-12, atol=1e-12)


def test_reference_trajectory_is_eqs35_to_43(fns):
    for _ in range(10):
        q0 = RNG.normal(scale=0.1, size=6)
        v = RNG.normal(scale=0.5, size=6)
        v[5] = RNG.choice([-1, 1]) * RNG.uniform(0.05, 2.0)
        np.testing.assert_allclose(fns["trajectory"](q0, v), eqs35_43(q0, v), rtol=1e-12, atol=1e-12)


def test_zero_yaw_rate_limit_is_eq36_and_differentiable(fns):
    q0 = RNG.normal(scale=0.1, size=6)
    v = RNG.normal(scale=0.5, size=6)
    k = np.arange(1, N + 1)[:, None]
    eq36 = q0 + k * DT * np.concatenate([v[:5], [0.0]])
    for w in (0.0, 1e-9):
        out = fns["trajectory"](q0, np.concatenate([v[:5], [w]]))
        np.testing.assert_allclose(out[:, :6], eq36 + np.array([0, 0, 0, 0, 0, 1]) * k * DT * w, atol=1e-9)
        np.testing.assert_allclose(out[:, 6:11], np.broadcast_to(v[:5], (N, 5)), atol=1e-9)
    grad = jax.jit(jax.jacobian(lambda w: R.reference_trajectory(q0, jnp.concatenate([v[:5], w[None]]), TIMING)))(
        jnp.zeros(()))
    assert np.all(np.isfinite(grad))
    eps = 1e-6
    fd = (fns["trajectory"](q0, np.concatenate([v[:5], [eps]]))
          - fns["trajectory"](q0, np.concatenate([v[:5], [-eps]]))) / (2 * eps)
    np.testing.assert_allclose(grad, fd, atol=1e-8)
    c = np.array([0.01, -0.02, 0.2])
    out = fns["state"](c, np.concatenate([v[:5], [1e-9]]), 0.2)
    np.testing.assert_allclose(out[:, :2], c[:2] + k * DT * v[:2], atol=1e-9)


def test_initial_state_is_eqs32_33():
    c, rpy, lv, lw = (RNG.normal(size=3) for _ in range(4))
    x0 = R.initial_state(c, rpy, lv, lw)
    np.testing.assert_array_equal(x0, np.concatenate([c, rpy[:2], [0.0], lv, lw]))


def test_reference_state_vmap_matches_loop(fns):
    c = RNG.normal(scale=0.05, size=(64, 3))
    v = RNG.normal(scale=0.5, size=(64, 6))
    v[::4, 5] = 0.0
    h = RNG.uniform(0.15, 0.3, size=64)
    batched = jax.jit(jax.vmap(lambda a, b, hh: R.reference_state(a, b, hh, TIMING)))(c, v, h)
    for i in range(64):
        np.testing.assert_allclose(batched[i], fns["state"](c[i], v[i], h[i]), rtol=0, atol=1e-15)


def test_wrong_shapes_are_refused():
    with pytest.raises(ValueError, match="velocity_ref"):
        R.reference_state(np.zeros(3), np.zeros(3), 0.2, TIMING)
    with pytest.raises(ValueError, match="com_local"):
        R.reference_state(np.zeros(2), np.zeros(6), 0.2, TIMING)
    with pytest.raises(ValueError, match="q0"):
        R.reference_trajectory(np.zeros(12), np.zeros(6), TIMING)
