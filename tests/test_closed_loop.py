"""Closed-loop walking on CPU MJX (issue: Solo12 walks in MJX).

One compiled rollout serves every test: four robots run the walking trot for
10 s, each on its own command (in place, 0.5 m/s forward, 0.3 m/s sideways,
0.5 rad/s turning), in float64, through :func:`sims.scenarios.walk` (the
function behind ``jaxmpc walk``, whose test compiles the same program).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpc import controller, gait, joystick
from jaxmpc.params import default_params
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
    t = trace["t"]
    return (t > t0) & (t <= t1 + 1e-9)


def test_no_nan_no_fall_no_torque_above_the_limit(walk, params):
    _, trace = walk
    for key in ("q", "v", "tau", "forces"):
        assert np.all(np.isfinite(trace[key])), key
    assert not trace["fallen"].any()
    assert np.all(trace["tau_peak"] <= float(params.wbc.torque_limit) + 1e-9)
    assert np.all(trace["safety_steps"] == 0)


def test_trots_in_place_for_five_seconds(walk, params):
    index, trace = walk
    i = index["in_place"]
    sel = _window(trace, 0.0, 5.0)
    drift = np.linalg.norm(trace["q"][i, sel, :2] - trace["q"][i, :1, :2], axis=1)
    assert drift.max() < 0.1
    assert np.all(np.abs(trace["height"][i, sel] - float(params.robot.height)) < 0.02)
    swings = np.diff(trace["contact"][i, sel], axis=0) != 0
    assert swings.any(), "the feet must actually step"


def test_walks_forward_at_half_a_metre_per_second(walk, params):
    index, trace = walk
    i = index["forward"]
    sel = _window(trace, 5.0, 10.0)
    error = np.abs(trace["velocity"][i, sel, 0] - trace["command"][i, sel, 0]).mean()
    assert error < 0.05
    assert np.all(np.abs(trace["height"][i, sel] - float(params.robot.height)) < 0.02)
    distance = trace["q"][i, -1, 0] - trace["q"][i, 0, 0]
    assert distance > 0.5 * 0.5 * 8.0


@pytest.mark.parametrize("name, axis", [("sideways", 1), ("turn", 2)])
def test_sideways_and_turning_track_within_twenty_percent(walk, name, axis):
    index, trace = walk
    i = index[name]
    sel = _window(trace, 5.0, 10.0)
    cmd = trace["command"][i, sel, axis]
    measured = trace["velocity"][i, sel, axis]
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
