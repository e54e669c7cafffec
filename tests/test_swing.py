"""Tests of jaxmpc.swing: the foot trajectory generator of seed section 4."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpc import swing as S
from jaxmpc.params import SwingParams

RNG = np.random.default_rng(3)
DT = 0.001
PARAMS = SwingParams(apex_height=0.05, t_lock=0.05)


@pytest.fixture(scope="module")
def step_fn():
    return jax.jit(S.swing_step)


def quintic_by_linear_solve(x0, v0, a0, goal, t0, t1):
    """Coefficients of x(t) = sum c_n t^n in absolute time from the six conditions of section 4."""
    rows = []
    for t, order in [(t0, 0), (t0, 1), (t0, 2), (t1, 0), (t1, 1), (t1, 2)]:
        rows.append([np.prod(range(n - order + 1, n + 1)) * t ** (n - order) if n >= order else 0.0
                     for n in range(6)])
    return np.linalg.solve(np.array(rows), [x0, v0, a0, goal, 0.0, 0.0])


def evaluate(coeffs, t):
    p = np.polynomial.Polynomial(coeffs)
    return p(t), p.deriv(1)(t), p.deriv(2)(t)


def test_xy_polynomial_boundary_conditions_and_linear_solve():
    for _ in range(10):
        x0, v0, a0, goal = RNG.normal(size=4)
        t0 = RNG.uniform(0.0, 0.1)
        t1 = t0 + RNG.uniform(0.05, 0.3)
        coeffs = quintic_by_linear_solve(x0, v0, a0, goal, t0, t1)
        for tau in (0.0, 0.3 * (t1 - t0), t1 - t0):
            np.testing.assert_allclose(S.xy_polynomial(x0, v0, a0, goal, t1 - t0, tau), evaluate(coeffs, t0 + tau),
                                       rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(S.xy_polynomial(x0, v0, a0, goal, t1 - t0, 0.0), [x0, v0, a0], atol=1e-12)
        np.testing.assert_allclose(S.xy_polynomial(x0, v0, a0, goal, t1 - t0, t1 - t0), [goal, 0, 0], atol=1e-9)


def test_z_polynomial_boundary_conditions_and_linear_solve():
    h, t1 = 0.05, 0.16
    rows, rhs = [], []
    for t, order, value in [(0, 0, 0), (0, 1, 0), (0, 2, 0), (t1, 0, 0), (t1, 1, 0), (t1, 2, 0), (t1 / 2, 0, h)]:
        rows.append([np.prod(range(n - order + 1, n + 1)) * t ** (n - order) if n >= order else 0.0 for n in range(7)])
        rhs.append(value)
    coeffs = np.linalg.solve(np.array(rows, float), rhs)
    for t in np.linspace(0, t1, 7):
        np.testing.assert_allclose(S.z_polynomial(h, t1, t), evaluate(coeffs, t), rtol=1e-9, atol=1e-9)
    for t in (0.0, t1):
        np.testing.assert_allclose(S.z_polynomial(h, t1, t), [0, 0, 0], atol=1e-9)
    np.testing.assert_allclose(S.z_polynomial(h, t1, t1 / 2)[0], h, atol=1e-15)
    np.testing.assert_allclose(S.z_polynomial(h, t1, -0.01), [0, 0, 0], atol=0)
    np.testing.assert_allclose(S.z_polynomial(h, t1, t1 + 0.01), [0, 0, 0], atol=0)
    ts = jnp.linspace(0.01, t1 - 0.01, 5)
    dz = jax.vmap(jax.grad(lambda t: S.z_polynomial(h, t1, t)[0]))(ts)
    np.testing.assert_allclose(dz, S.z_polynomial(h, t1, ts)[1], atol=1e-12)


def run_swing(step_fn, feet, goals_at, t1, z_offset=0.0, params=PARAMS):
    """Steps the generators through one swing of all four feet; returns every command."""
    state = S.init_swing_state(feet)
    swing = jnp.ones(4, bool)
    commands = []
    n = int(round(t1 / DT))
    for i in range(n):
        t0 = i * DT
        state, cmd = step_fn(state, feet, goals_at(t0), swing, jnp.full(4, t0), jnp.full(4, t1), z_offset, params, DT)
        commands.append(cmd)
    return state, commands


def test_generator_fed_its_own_command_follows_one_polynomial(step_fn):
    feet = RNG.normal(scale=0.2, size=(4, 3))
    goals = feet[:, :2] + RNG.normal(scale=0.05, size=(4, 2))
    t1 = 0.16
    _, commands = run_swing(step_fn, feet, lambda t: goals, t1, z_offset=0.02)
    # Re-fitting from its own command gives back the polynomial fitted at take-off.
    for i in (0, 40, 80, 159):
        t = (i + 1) * DT
        expected = S.xy_polynomial(feet[:, :2], 0.0, 0.0, goals, t1, t)
        np.testing.assert_allclose(commands[i].position[:, :2], expected[0], atol=1e-9)
        np.testing.assert_allclose(commands[i].velocity[:, :2], expected[1], atol=1e-9)
        np.testing.assert_allclose(commands[i].acceleration[:, :2], expected[2], atol=1e-7)
        z = S.z_polynomial(PARAMS.apex_height, t1, t)
        np.testing.assert_allclose(commands[i].position[:, 2], z[0] + 0.02, atol=1e-12)
        np.testing.assert_allclose(commands[i].velocity[:, 2], z[1], atol=1e-12)
    last = commands[-1]
    np.testing.assert_allclose(last.position, np.concatenate([goals, np.full((4, 1), 0.02)], 1), atol=1e-9)
    np.testing.assert_allclose(last.velocity, 0.0, atol=1e-9)
    np.testing.assert_allclose(last.acceleration, 0.0, atol=1e-6)
    apex = max(float(c.position[0, 2]) for c in commands)
    np.testing.assert_allclose(apex, PARAMS.apex_height + 0.02, atol=1e-6)


def test_foot_does_not_move_when_start_is_goal(step_fn):
    feet = RNG.normal(scale=0.2, size=(4, 3))
    _, commands = run_swing(step_fn, feet, lambda t: feet[:, :2], 0.16)
    for c in commands:
        np.testing.assert_allclose(c.position[:, :2], feet[:, :2], atol=1e-15)
        np.testing.assert_allclose(c.velocity[:, :2], 0.0, atol=1e-15)


def test_goal_is_locked_before_touch_down(step_fn):
    feet = np.zeros((4, 3))
    t1 = 0.16
    early, late = np.full((4, 2), 0.1), np.full((4, 2), 0.3)
    # The goal moves from `early` to `late` before, or after, t1 - t_lock.
    state, before = run_swing(step_fn, feet, lambda t: early if t < 0.05 else late, t1)
    np.testing.assert_allclose(before[-1].position[:, :2], late, atol=1e-9)
    state, after = run_swing(step_fn, feet, lambda t: early if t < t1 - 0.04 else late, t1)
    np.testing.assert_allclose(after[-1].position[:, :2], early, atol=1e-9)
    np.testing.assert_allclose(state.goal, early, atol=0)


def test_stance_feet_and_restart(step_fn):
    feet = RNG.normal(scale=0.2, size=(4, 3))
    state = S.SwingState(position=jnp.ones((4, 2)), velocity=jnp.ones((4, 2)), acceleration=jnp.ones((4, 2)),
                         goal=jnp.ones((4, 2)))
    swing = jnp.array([True, False, False, True])
    goals = feet[:, :2] + 0.05
    t0 = jnp.array([0.0, 0.03, 0.0, 0.0])
    new, cmd = step_fn(state, feet, goals, swing, t0, jnp.full(4, 0.16), 0.0, PARAMS, DT)
    # Stance feet: measured position at rest; the state is reset to it.
    np.testing.assert_array_equal(cmd.position[1:3], feet[1:3])
    np.testing.assert_array_equal(cmd.velocity[1:3], 0.0)
    np.testing.assert_array_equal(new.position[1:3], feet[1:3, :2])
    # Swing feet at t0 = 0 restart from [x_ft 0 0 y_ft 0 0], not from the stale state.
    expected = S.xy_polynomial(feet[[0, 3], :2], 0.0, 0.0, goals[[0, 3]], 0.16, DT)
    np.testing.assert_allclose(cmd.position[[0, 3], :2], expected[0], atol=1e-15)


def test_swing_step_vmap_and_grad(step_fn):
    feet = jnp.asarray(RNG.normal(scale=0.2, size=(4, 3)))
    state = S.init_swing_state(feet)
    swing = jnp.array([True, False, True, False])

    def landing(goals, apex):
        params = SwingParams(apex_height=apex, t_lock=0.05)
        s, c = S.swing_step(state, feet, goals, swing, jnp.full(4, 0.08), jnp.full(4, 0.16), 0.0, params, DT)
        return c.position.sum()

    g = jax.jit(jax.grad(landing, argnums=(0, 1)))(feet[:, :2] + 0.1, 0.05)
    assert all(np.all(np.isfinite(x)) for x in g)
    np.testing.assert_allclose(g[1], 2 * float(S.z_polynomial(1.0, 0.16, 0.081)[0]), atol=1e-12)
    goals = jnp.asarray(RNG.normal(scale=0.2, size=(8, 4, 2)))
    batched = jax.vmap(lambda g: step_fn(state, feet, g, swing, jnp.full(4, 0.08), jnp.full(4, 0.16), 0.0, PARAMS,
                                         DT)[1].position)(goals)
    for i in range(8):
        single = step_fn(state, feet, goals[i], swing, jnp.full(4, 0.08), jnp.full(4, 0.16), 0.0, PARAMS, DT)
        np.testing.assert_allclose(batched[i], single[1].position, atol=1e-15)


def test_kinematic_walk_lands_feet_where_planned():
    """Gait timing, frames, footstep plan and generators together, on a base moving at the reference velocity.

    Swing commands are followed exactly and stance feet stay put; each foot must then touch down at
    shoulder + t_stance / 2 v from the base (eqs. 20-21; feedback and prediction cancel the base motion).
    """
    from jaxmpc import frames
    from jaxmpc import footsteps as F
    from jaxmpc import gait as G
    from jaxmpc.params import FootstepParams, Timing

    timing = Timing()
    shoulders = np.array([[0.2, 0.2, -0.2, -0.2], [0.12, -0.12, 0.12, -0.12], [0.0, 0.0, 0.0, 0.0]])
    height, v = 0.2, np.array([0.3, 0.1, 0.0])
    velocity = np.concatenate([v, np.zeros(3)])
    fparams = FootstepParams(k_feedback=0.03, max_deviation=0.12)

    @jax.jit
    def control_step(gait_state, swing_state, feet, t, time_in_step):
        base = jnp.array([v[0] * t, v[1] * t, height])
        iface = frames.mpc_interface(base, jnp.array([0.0, 0.0, 0.0, 1.0]), v, jnp.zeros(3), feet, base, v, shoulders)
        phase = G.phase_timing(gait_state, timing, time_in_step)
        plan = F.footstep_plan(gait_state.gait, iface.feet_local, shoulders, velocity, velocity, fparams, timing,
                               height, 9.81, time_in_step)
        goals = frames.transform_points(iface.oMl, F.next_footholds(plan, iface.feet_local))
        swing = phase.contact == 0
        z_offset = frames.lowest_foot_height(feet, phase.contact)
        swing_state, cmd = S.swing_step(swing_state, feet, goals, swing, phase.elapsed, phase.duration, z_offset,
                                        PARAMS, timing.dt)
        return swing_state, jnp.where(swing[:, None], cmd.position, feet), phase.contact, base

    roll = jax.jit(lambda s: G.roll(s, timing))
    gait_state = G.init_gait_state(G.library_gait("trot", timing), timing)
    feet = jnp.asarray(shoulders.T)
    swing_state = S.init_swing_state(feet)
    previous = np.ones(4)
    landings = []
    for m in range(2 * timing.horizon):
        for j in range(timing.k_mpc):
            t = (m * timing.k_mpc + j) * timing.dt
            new_state, new_feet, contact, base = control_step(gait_state, swing_state, feet, t, j * timing.dt)
            for foot in np.flatnonzero((np.asarray(contact) == 1) & (previous == 0)):
                landings.append(np.asarray(feet[foot]) - np.asarray(base) * np.array([1, 1, 0]) - shoulders[:, foot])
            previous = np.asarray(contact)
            swing_state, feet = new_state, new_feet
        gait_state = roll(gait_state)
    assert len(landings) == 6  # feet 1, 2 land at 0.16 s and 0.48 s, feet 0, 3 at 0.32 s
    t_stance = timing.horizon // 2 * timing.dt_mpc
    for offset in landings:
        np.testing.assert_allclose(offset, [t_stance / 2 * v[0], t_stance / 2 * v[1], 0.0], atol=1e-9)
