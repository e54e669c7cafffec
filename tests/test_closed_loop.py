"""Closed-loop walking on CPU MJX (issue: Solo12 walks in MJX), and the loop's per-step records.

One compiled rollout serves every test: four robots run the walking trot for
10 s, each on its own command (in place, 0.5 m/s forward, 0.3 m/s sideways,
0.5 rad/s turning), in float64, through :func:`sims.scenarios.walk` (the
function behind ``jaxmpc walk``, whose test compiles the same program).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pinocchio as pin
import pytest

from jaxmpc import controller, gait, joystick, rbd
from jaxmpc.params import FOOT_FRAMES, default_params
from sims import closed_loop, rollout, scenarios

DURATION = 10.0
COMMANDS = {
    "in_place": (0.0, 0.0, 0.0),
    "forward": (0.5, 0.0, 0.0),
    "sideways": (0.0, 0.3, 0.0),
    "turn": (0.0, 0.0, 0.5),
}


@pytest.fixture(scope="module")
def params():
    return default_params(dtype=jnp.float64)


@pytest.fixture(scope="module")
def walk(params):
    profiles = [joystick.ramp(c, t_ramp=1.0, t_start=0.5) for c in COMMANDS.values()]
    profiles = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *profiles)
    result = scenarios.walk(n_robots=len(COMMANDS), duration=DURATION, params=params, profiles=profiles,
                            progress=False)
    return dict(zip(COMMANDS, range(len(COMMANDS)))), result["trace"]


def _window(trace, t0, t1):
    t = trace.t
    return (t > t0) & (t <= t1 + 1e-9)


def test_no_nan_no_fall_no_torque_above_the_limit(walk, params):
    _, trace = walk
    for values in (trace.q, trace.v, trace.tau, trace.diagnostics.forces):
        assert np.all(np.isfinite(values))
    assert not trace.fallen.any()
    assert np.all(trace.tau_peak <= float(params.wbc.torque_limit) + 1e-9)
    assert np.all(trace.safety_steps == 0)
    # The active set from the previous step's solution solves the WBC's QP: a batched loop runs the ADMM
    # fallback for every robot at a step where one needs it, so on a nominal walk it should not run.
    assert not np.any(trace.diagnostics.wbc_qp_iterations > 0)


def test_trots_in_place_for_five_seconds(walk, params):
    index, trace = walk
    i = index["in_place"]
    sel = _window(trace, 0.0, 5.0)
    drift = np.linalg.norm(trace.q[i, sel, :2] - trace.q[i, :1, :2], axis=1)
    assert drift.max() < 0.1
    assert np.all(np.abs(trace.height[i, sel] - float(params.robot.height)) < 0.02)
    swings = np.diff(trace.diagnostics.contacts[i, sel], axis=0) != 0
    assert swings.any(), "the feet must actually step"


def test_walks_forward_at_half_a_metre_per_second(walk, params):
    index, trace = walk
    i = index["forward"]
    sel = _window(trace, 5.0, 10.0)
    error = np.abs(trace.velocity[i, sel, 0] - trace.command[i, sel, 0]).mean()
    assert error < 0.05
    assert np.all(np.abs(trace.height[i, sel] - float(params.robot.height)) < 0.02)
    distance = trace.q[i, -1, 0] - trace.q[i, 0, 0]
    assert distance > 0.5 * 0.5 * 8.0


@pytest.mark.parametrize("name, axis", [("sideways", 1), ("turn", 2)])
def test_sideways_and_turning_track_within_twenty_percent(walk, name, axis):
    index, trace = walk
    i = index[name]
    sel = _window(trace, 5.0, 10.0)
    cmd = trace.command[i, sel, axis]
    measured = trace.velocity[i, sel, axis]
    assert abs(measured.mean() - cmd.mean()) < 0.2 * abs(cmd.mean())


def test_controller_step_runs_the_mpc_every_k_mpc_steps(params):
    """The single-robot controller_step: MPC forces change only at ticks 0, k_mpc, 2 k_mpc, ..."""
    setup = closed_loop.make_setup(params)
    meas = closed_loop.measure(setup.data)
    state = controller.init_state(params, meas, gait.library_gait("trot", params.timing))
    step = jax.jit(lambda s, m, c: controller.controller_step(params, s, m, c))
    k = params.timing.k_mpc
    forces = []
    for i in range(k + 1):
        # A different command every step: only an MPC step may turn it into new forces.
        tau, state, diag = step(state, meas, jnp.array([0.3 * i / k, 0.0, 0.1]))
        assert np.all(np.isfinite(tau)) and int(state.tick) == i + 1
        forces.append(np.asarray(state.forces))
    for i in range(1, k):
        np.testing.assert_array_equal(forces[i], forces[0])
    assert not np.array_equal(forces[k], forces[0])


def test_bad_rollout_arguments_are_refused(params):
    setup = closed_loop.make_setup(params)
    g = gait.library_gait("trot", params.timing)
    with pytest.raises(ValueError):
        closed_loop.init(setup, params, g, 0)
    profiles = rollout.stack(joystick.constant(), 1)
    state = closed_loop.init(setup, params, g, 1)
    with pytest.raises(ValueError):
        closed_loop.run(setup, params, profiles, state, 0)


def _q(xyz, rpy, joints):
    quat = pin.Quaternion(pin.rpy.rpyToMatrix(np.asarray(rpy, float)))
    return np.concatenate([xyz, [quat.x, quat.y, quat.z, quat.w], joints])


def test_has_fallen_flags_low_tilted_and_non_finite_states():
    joints = np.zeros(12)
    upright = _q([0, 0, 0.24], [0.1, -0.2, 2.0], joints)
    assert not bool(closed_loop.has_fallen(jnp.asarray(upright)))
    low = _q([0, 0, closed_loop.FALL_HEIGHT - 1e-3], [0, 0, 0], joints)
    rolled = _q([0, 0, 0.24], [closed_loop.FALL_TILT + 0.05, 0, 0], joints)
    pitched = _q([0, 0, 0.24], [0, -(closed_loop.FALL_TILT + 0.05), 0], joints)
    nan = upright.copy()
    nan[9] = np.nan
    for q in (low, rolled, pitched, nan):
        assert bool(closed_loop.has_fallen(jnp.asarray(q)))


def test_a_parked_robot_stands_at_rest_where_it_lies_with_finite_derivatives():
    stand = _q([0, 0, 0.235], [0, 0, 0], np.linspace(-0.5, 0.5, 12))
    lying = _q([0.7, -0.4, 0.05], [1.4, 0.3, 2.5], np.ones(12))
    seen = closed_loop.parked(jnp.asarray(stand), jnp.asarray(lying))
    # Pinocchio's rpy of the lying base keeps its yaw only: roll and pitch are the standing start's.
    expected = _q([0.7, -0.4, 0.235], [0, 0, pin.rpy.matrixToRpy(pin.rpy.rpyToMatrix(1.4, 0.3, 2.5))[2]],
                  stand[7:])
    np.testing.assert_allclose(seen.q, expected, atol=1e-12)
    np.testing.assert_array_equal(seen.v, np.zeros(18))
    broken = lying.copy()
    broken[[0, 4]] = np.nan
    seen = closed_loop.parked(jnp.asarray(stand), jnp.asarray(broken))
    np.testing.assert_allclose(seen.q, np.concatenate([[0.0, -0.4, 0.235, 0, 0, 0, 1], stand[7:]]), atol=1e-12)
    grad = jax.grad(lambda q: jnp.sum(closed_loop.parked(jnp.asarray(stand), q).q))(jnp.asarray(broken))
    assert np.all(np.isfinite(grad)) and grad[0] == 0.0 and grad[1] == 1.0


def test_local_velocity_is_the_base_velocity_in_the_yaw_frame():
    rng = np.random.default_rng(3)
    for _ in range(5):
        rpy = rng.uniform(-0.5, 0.5, 3) * np.array([1, 1, 6])
        q = _q(rng.normal(size=3), rpy, rng.normal(size=12))
        v = rng.normal(size=18)
        world_lin = pin.rpy.rpyToMatrix(rpy) @ v[:3]
        world_ang = pin.rpy.rpyToMatrix(rpy) @ v[3:6]
        yaw = pin.rpy.rpyToMatrix(0.0, 0.0, rpy[2])
        expected = np.r_[(yaw.T @ world_lin)[:2], world_ang[2]]
        np.testing.assert_allclose(closed_loop.local_velocity(jnp.asarray(q), jnp.asarray(v)), expected, atol=1e-12)


def test_add_control_step_reduces_one_mpc_step():
    rng = np.random.default_rng(4)
    k_mpc, dt = 4, 1e-3
    sums = closed_loop.zero_sums(jnp.float64)
    steps = []
    for i in range(k_mpc):
        q = _q([0, 0, 0.24], [0, 0, 0.3 * i], np.zeros(12))
        v, tau, applied = rng.normal(size=18), rng.normal(size=12), rng.normal(size=12)
        steps.append((q, v, tau, applied, i == 2))
        sums = closed_loop.add_control_step(sums, controller.Measurement(q=jnp.asarray(q), v=jnp.asarray(v)),
                                            jnp.asarray(tau), jnp.asarray(applied), jnp.asarray(i == 2), dt, k_mpc)
    velocity = np.mean([closed_loop.local_velocity(jnp.asarray(q), jnp.asarray(v)) for q, v, *_ in steps], axis=0)
    np.testing.assert_allclose(sums["velocity"], velocity, atol=1e-12)
    np.testing.assert_allclose(sums["tau_peak"], max(np.abs(t).max() for _, _, t, _, _ in steps))
    np.testing.assert_allclose(sums["energy"], sum(np.abs(a * v[6:]).sum() * dt for _, v, _, a, _ in steps))
    assert int(sums["safety_steps"]) == 1


def test_com_height_is_the_com_above_the_lowest_foot(params):
    pm = pin.buildModelFromUrdf(rbd.solo12_urdf_path(), pin.JointModelFreeFlyer())
    pd = pm.createData()
    rng = np.random.default_rng(5)
    for _ in range(3):
        q = _q(rng.normal(size=3) * 0.1 + [0, 0, 0.25], rng.uniform(-0.3, 0.3, 3), rng.uniform(-1, 1, 12))
        com = pin.centerOfMass(pm, pd, q)
        pin.framesForwardKinematics(pm, pd, q)
        lowest = min(pd.oMf[pm.getFrameId(f)].translation[2] for f in FOOT_FRAMES)
        np.testing.assert_allclose(closed_loop.com_height(params.model, jnp.asarray(q)), com[2] - lowest, atol=1e-12)
