"""sims.disturbances and sims.robustness (tracker issue 13): specifications, the pure functions
against references (C MuJoCo, the push's definition, noise statistics), and a closed-loop batch in
which a robot pushed over leaves the others' trajectories as they are without it.

Compilations: the closed-loop chunk (3 robots, float64), shared by the batch tests and the
experiment test through sims.runner's compiled program; one mjx.forward; small observer and push
functions.
"""

import json
import math
import os
import re

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pandas as pd
import pinocchio as pin
import pytest

from jaxmpc import cli, controller, estimator, rbd, spatial
from jaxmpc.cli import bench as bench_cli
from jaxmpc import trace as traces
from jaxmpc import gait as gaits
from jaxmpc.params import FOOT_FRAMES, default_params, with_payload
from sims import closed_loop, robustness, runner, solo12, sweep
from sims import disturbances as dist
from sims.rollout import mjx

CONFIG = robustness.Config(duration=1.2, t_start=0.1, t_ramp=0.3, settings=dist.Settings(push_window=(0.5, 0.5)),
                           window=(0.9, 1.2), dtype="float64")
SEED = 3
MILD = {"lateral_push": 0.3}
HARD = {"lateral_push": 6.0}
MIXED = {"delay": 0.002}


@pytest.fixture(scope="module")
def params():
    return default_params(jnp.float64)


@pytest.fixture(scope="module")
def setup(params):
    return closed_loop.make_setup(params, steps=1)


@pytest.fixture(scope="module")
def flat(params):
    return closed_loop.make_setup(params)


# ---------------------------------------------------------------- specifications


@pytest.mark.parametrize(
    "spec, message",
    [
        ({"shove": 1.0}, "unknown disturbance 'shove'; allowed: push"),
        ({"lateral_push": -0.5}, "'lateral_push': the size must not be negative, got -0.5"),
        ({"payload": -1.0}, "'payload': the size must not be negative"),
        ({"friction": 0.0}, "mu must be positive"),
        ({"noise": float("nan")}, "must be finite"),
        ({"delay": "soon"}, "must be a number"),
        ({"push": 1.0, "lateral_push": 1.0}, "one push"),
    ],
)
def test_unknown_kinds_and_negative_sizes_are_refused(spec, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        dist.check_spec(spec)


def test_every_kind_has_a_unit_in_the_table():
    from sims import catalog

    rows = pd.DataFrame(dict(kind=list(catalog.DISTURBANCES), size=1.0, runs=1, survival=1.0, vx_error=0.0,
                             vy_error=0.0, wz_error=0.0, height_error=0.0, height_error_max=0.0))
    text = robustness.table_markdown(rows)
    assert all(f"| {kind}" in text for kind in catalog.DISTURBANCES)


def test_parse_spec():
    assert dist.parse_spec("lateral_push=0.5, payload=1") == {"lateral_push": 0.5, "payload": 1.0}
    assert dist.parse_spec("none") == {} and dist.parse_spec("") == {}
    for text, message in [("lateral_push", "KIND=SIZE"), ("noise=1,noise=2", "given twice"),
                          ("payload=heavy", "must be a number"), ("gust=1", "unknown disturbance 'gust'"),
                          ("friction=-0.5", "must not be negative")]:
        with pytest.raises(ValueError, match=re.escape(message)):
            dist.parse_spec(text)


def test_bad_batches_are_refused(setup, flat):
    with pytest.raises(ValueError, match="steps=N"):
        dist.make_disturbances(flat, [{"steps": 0.02}], [0])
    with pytest.raises(ValueError, match="one seed per specification"):
        dist.make_disturbances(setup, [{}, {}], [0])
    with pytest.raises(ValueError, match="non-negative integers"):
        dist.make_disturbances(setup, [{}], [-1])
    with pytest.raises(ValueError, match="exceeds max_delay"):
        dist.make_disturbances(setup, [{"delay": 0.005}], [0], max_delay=2)
    with pytest.raises(ValueError, match="push_duration"):
        dist.make_disturbances(setup, [{}], [0], dist.Settings(push_duration=0.0))
    with pytest.raises(ValueError, match="unknown disturbance"):
        robustness.make_runs({"shove": (1.0,)}, [0])
    with pytest.raises(ValueError, match="must not be negative"):
        robustness.make_runs({"payload": (0.5, -0.5)}, [0])
    parser = cli.build_parser()
    bench = ["bench", "robustness"]
    for bad in (["--disturbance", "shove=1"], ["--disturbance", "payload=-1"], ["--seeds", "0"]):
        with pytest.raises(SystemExit):
            parser.parse_args(bench + bad)
    args = parser.parse_args(bench + ["--disturbance", "payload=0,0.5", "--disturbance", "noise=lin:0:2:3"])
    assert args.disturbance == [("payload", (0.0, 0.5)), ("noise", (0.0, 1.0, 2.0))]
    twice = parser.parse_args(bench + ["--disturbance", "payload=0", "--disturbance", "payload=1"])
    with pytest.raises(ValueError, match="--disturbance payload is given twice"):
        bench_cli.check(twice)
    for option, name, allowed, chosen in (("--model-error", "model_error", "unknown, known", "known"),
                                          ("--mpc-weights", "mpc_weights", "seed, later", "later")):
        with pytest.raises(SystemExit):
            parser.parse_args(bench + [option, "guessed"])
        with pytest.raises(ValueError, match=f"{name} must be one of {allowed}"):
            robustness.Config(**{name: "guessed"}).check(default_params().timing)
        assert getattr(parser.parse_args(bench + [option, chosen]), name) == chosen


def test_draws_follow_the_seed_not_the_kind(setup):
    settings = dist.Settings(push_window=(2.0, 2.5))
    specs = [{"lateral_push": 0.5}, {"push": 1.0}, {"noise": 2.0, "delay": 0.0034}, {"lateral_push": 0.5}]
    w = dist.make_disturbances(setup, specs, [7, 7, 7, 8], settings)
    t = np.asarray(w.push_time)
    assert t[0] == t[1] == t[2] != t[3] and np.all((t >= 2.0) & (t <= 2.5))
    np.testing.assert_array_equal(w.key[0], w.key[2])
    np.testing.assert_array_equal(w.step_centers[0], w.step_centers[2])
    assert abs(abs(float(w.push_direction[0])) - math.pi / 2) < 1e-12
    np.testing.assert_allclose(w.push_impulse, [0.5, 1.0, 0.0, 0.5])
    np.testing.assert_allclose(w.noise_std[2], 2.0 * np.asarray(dist.NOISE_UNIT))
    np.testing.assert_array_equal(w.delay, [0, 0, 3, 0])
    assert w.max_delay == 3
    np.testing.assert_allclose(w.friction, 1.0)
    np.testing.assert_allclose(w.torque_scale, 1.0)
    feet_y = np.asarray(setup.data.site_xpos)[solo12.site_ids(setup.mjx_model, FOOT_FRAMES), 1]
    centers = np.asarray(w.step_centers).reshape(-1, 2)
    assert np.all(np.min(np.abs(centers[:, 1:2] - feet_y[None]), axis=1) < 1e-12)


# ---------------------------------------------------------------- push, torques


def test_push_impulse_direction_and_window(setup):
    w = dist.make_disturbances(setup, [{"push": 0.9}], [5], dist.Settings(push_window=(0.25, 0.35), push_duration=0.08))
    w = jax.tree_util.tree_map(lambda x: x[0], w)
    dt = setup.timestep
    yaw = 0.7
    q = jnp.asarray(np.concatenate([[0.0, 0.0, 0.25, 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)], np.zeros(12)]))
    ticks = jnp.arange(600)
    wrench = np.asarray(jax.jit(jax.vmap(lambda k: dist.push_wrench(w, q, k, dt)))(ticks))
    on = np.nonzero(np.linalg.norm(wrench, axis=1))[0]
    first = int(round(float(w.push_time) / dt))
    np.testing.assert_array_equal(on, np.arange(first, first + 80))
    np.testing.assert_allclose(wrench.sum(axis=0)[:2] * dt,
                               0.9 * np.array([math.cos(yaw + float(w.push_direction)), math.sin(yaw + float(w.push_direction))]),
                               atol=1e-12)
    assert np.all(wrench[:, 2:] == 0)
    tau = jnp.linspace(-2.0, 2.0, 12)
    scaled = dist.make_disturbances(setup, [{"torque_scale": 0.8}], [0])
    np.testing.assert_allclose(dist.scale_torque(jax.tree_util.tree_map(lambda x: x[0], scaled), tau), 0.8 * tau)


# ---------------------------------------------------------------- model error against C MuJoCo


def test_model_error_and_push_match_c_mujoco(params, setup):
    """Payload, CoM offset, friction, a step under the front-left foot and a push: MJX with
    the replaced fields against C MuJoCo with the same fields edited by hand."""
    spec = {"payload": 0.7, "com_offset": 0.02, "friction": 0.4, "steps": 0.03, "lateral_push": 1.0}
    w = dist.make_disturbances(setup, [spec], [11], dist.Settings(push_window=(0.0, 0.0)))
    fl = np.asarray(setup.data.site_xpos)[solo12.site_ids(setup.mjx_model, FOOT_FRAMES[:1])[0]]
    w = w.replace(step_centers=jnp.asarray([[[fl[0], fl[1]]]]))
    w1 = jax.tree_util.tree_map(lambda x: x[0], w)

    cm = solo12.build_model(timestep=params.timing.dt, steps=1)
    qpos = cm.key_qpos[0].copy()
    qpos[2] += 0.03 - 0.001
    qvel = np.zeros(cm.nv)
    qvel[0] = 0.3
    box = mujoco.mj_name2id(cm, mujoco.mjtObj.mjOBJ_GEOM, solo12.step_geom_name(0))
    cm.body_mass[1] += 0.7
    cm.body_subtreemass[[0, 1]] += 0.7
    cm.body_ipos[1] += np.asarray(w1.com_offset)
    cm.pair_friction[:, :2] = 0.4
    cm.geom_pos[box] = [fl[0], fl[1], 0.03 - solo12.STEP_HALF_DEPTH]
    cm.geom_size[box, :2] = np.asarray(dist.Settings().step_size) / 2
    cd = mujoco.MjData(cm)
    cd.qpos[:], cd.qvel[:] = qpos, qvel
    q_jaxmpc, _ = rbd.from_mujoco(qpos, qvel)
    force = np.asarray(dist.push_wrench(w1, q_jaxmpc, 0, setup.timestep))
    cd.xfrc_applied[1] = force
    mujoco.mj_forward(cm, cd)
    assert cd.ncon == 1 and box in cd.contact.geom[0]

    data = setup.data.replace(qpos=jnp.asarray(qpos), qvel=jnp.asarray(qvel))
    forward = jax.jit(lambda w, d, q: mjx.forward(dist.model_error(setup.mjx_model, w),
                                                  dist.apply_push(setup.mjx_model, w, d, q, 0, setup.timestep)))
    md = forward(w1, data, q_jaxmpc)
    np.testing.assert_allclose(md.qfrc_bias, cd.qfrc_bias, atol=1e-10)
    np.testing.assert_allclose(md.qacc_smooth, cd.qacc_smooth, atol=1e-8)
    contact = md._impl.contact
    geoms = np.asarray(contact.geom)
    on_box = np.nonzero((geoms == box).any(axis=1))[0]
    i = int(on_box[np.argmin(np.asarray(contact.dist)[on_box])])
    np.testing.assert_allclose(contact.dist[i], cd.contact.dist[0], atol=1e-10)
    np.testing.assert_allclose(contact.friction[i], cd.contact.friction[0], atol=1e-12)
    np.testing.assert_allclose(md.qacc, cd.qacc, rtol=1e-4, atol=1e-4)
    nominal = dist.model_error(setup.mjx_model, jax.tree_util.tree_map(lambda x: x[0], dist.neutral(setup, 1)))
    for name in ("body_mass", "body_ipos", "pair_friction", "geom_size"):
        np.testing.assert_array_equal(getattr(nominal, name)[: None if name != "geom_size" else 1],
                                      getattr(setup.mjx_model, name)[: None if name != "geom_size" else 1])
    assert float(nominal.geom_pos[box, 2]) == solo12.STEP_PARKED_Z


def test_with_payload_tells_the_controller_the_simulators_model(params, flat):
    """jaxmpc.params.with_payload is model_error made to the controller's model: total mass, CoM and
    bias forces (gravity and velocity terms) against MJX's at a tilted, moving state; the reference
    height is the CoM's at the standing pose; no payload gives the nominal parameters."""
    w = dist.make_disturbances(flat, [{"payload": 0.7, "com_offset": 0.02}], [11])
    w1 = jax.tree_util.tree_map(lambda x: x[0], w)
    told = with_payload(params, w1.payload, w1.com_offset)
    nominal = with_payload(params, 0.0)
    for a, b in zip(jax.tree_util.tree_leaves(nominal), jax.tree_util.tree_leaves(params)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-15)
    assert float(told.robot.mass) == pytest.approx(float(params.robot.mass) + 0.7, abs=1e-12)

    forward = jax.jit(lambda w, d: mjx.forward(dist.model_error(flat.mjx_model, w), d))
    base = dist.base_body(flat.mjx_model)
    quat = jnp.array([0.1, -0.05, 0.2, 1.0]) / jnp.linalg.norm(jnp.array([0.1, -0.05, 0.2, 1.0]))
    q = jnp.asarray(params.robot.q0).at[:3].set(jnp.array([0.1, -0.2, 0.25])).at[3:7].set(quat)
    v = jnp.linspace(-1.0, 1.0, 18)
    for q, v in ((q, v), (jnp.asarray(params.robot.q0), jnp.zeros(18))):
        qpos, qvel = rbd.to_mujoco(q, v)
        md = forward(w1, flat.data.replace(qpos=qpos, qvel=qvel))
        np.testing.assert_allclose(md.subtree_com[base], rbd.center_of_mass(told.model, q), atol=1e-12)
        rot = spatial.quaternion_to_rotation(q[3:7])
        # MuJoCo's zero acceleration in jaxmpc's coordinates: d/dt (R^T v_world) = -w x v_base.
        bias = rbd.rnea(told.model, q, v, jnp.zeros(18).at[:3].set(-jnp.cross(v[3:6], v[:3])))
        np.testing.assert_allclose(md.qfrc_bias, bias.at[:3].set(rot @ bias[:3]), atol=1e-10)
    feet = np.asarray(md.site_xpos)[solo12.site_ids(flat.mjx_model, FOOT_FRAMES), 2]
    assert float(told.robot.height) == pytest.approx(float(md.subtree_com[base, 2]) - feet.mean(), abs=1e-12)


# ---------------------------------------------------------------- measurement


def _one(w):
    return jax.tree_util.tree_map(lambda x: x[0], w)


def _measurement(params):
    q = jnp.asarray(params.robot.q0).at[:3].set(jnp.array([0.1, -0.2, 0.25]))
    q = q.at[3:7].set(jnp.array([0.1, -0.05, 0.2, 1.0]) / jnp.linalg.norm(jnp.array([0.1, -0.05, 0.2, 1.0])))
    v = jnp.linspace(-1.0, 1.0, 18)
    return controller.Measurement(q=q, v=v)


def test_noise_has_the_requested_statistics(params, setup):
    w = _one(dist.make_disturbances(setup, [{"noise": 10.0}], [2]))
    meas = _measurement(params)

    def step(state, _):
        seen, state = dist.observe(w, state, meas, params.model)
        return state, seen

    _, seen = jax.jit(lambda s: jax.lax.scan(step, s, None, length=4000))(dist.init_observer(w, meas))
    std = 10.0 * np.asarray(dist.NOISE_UNIT)
    dv = np.asarray(seen.v - meas.v)
    rot = np.asarray(spatial.quaternion_to_rotation(meas.q[3:7]))
    rot_seen = np.asarray(spatial.quaternion_to_rotation(seen.q[:, 3:7]))
    rel = np.einsum("ji,njk->nik", rot, rot_seen)
    dtheta = 0.5 * np.stack([rel[:, 2, 1] - rel[:, 1, 2], rel[:, 0, 2] - rel[:, 2, 0], rel[:, 1, 0] - rel[:, 0, 1]], -1)
    blocks = [
        (np.asarray(seen.q[:, :3] - meas.q[:3]), std[0]),
        (dtheta, std[1]),
        (np.asarray(seen.q[:, 7:] - meas.q[7:]), std[2]),
        (dv[:, :3], std[3]),
        (dv[:, 3:6], std[4]),
        (dv[:, 6:], std[5]),
    ]
    for x, s in blocks:
        assert abs(x.std() / s - 1) < 0.05, (x.std(), s)
        assert abs(x.mean()) < 4 * s / math.sqrt(x.size)
    np.testing.assert_allclose(np.linalg.norm(np.asarray(seen.q[:, 3:7]), axis=1), 1.0, atol=1e-12)
    state = dist.init_observer(w, meas)
    a, _ = dist.observe(w, state, meas, params.model)
    b, _ = dist.observe(w, state, meas, params.model)
    np.testing.assert_array_equal(a.q, b.q)


def test_delay_returns_the_sample_of_delay_steps_ago(params, setup):
    w = _one(dist.make_disturbances(setup, [{"delay": 0.003}], [0], max_delay=5))
    start = _measurement(params)

    def step(state, n):
        truth = controller.Measurement(q=start.q.at[7].add(0.01 * n), v=start.v.at[6].add(n))
        seen, state = dist.observe(w, state, truth, params.model)
        return state, seen

    _, seen = jax.jit(lambda s: jax.lax.scan(step, s, jnp.arange(1, 16)))(dist.init_observer(w, start))
    expected = np.concatenate([np.zeros(3), np.arange(1, 13)])
    np.testing.assert_allclose(np.asarray(seen.v[:, 6] - start.v[6]), expected, atol=1e-12)
    np.testing.assert_allclose(np.asarray(seen.q[:, 7] - start.q[7]), 0.01 * expected, atol=1e-12)


# ---------------------------------------------------------------- closed loop


@pytest.fixture(scope="module")
def loop_inputs(params):
    gait = gaits.library_gait(CONFIG.gait, params.timing)
    profiles = sweep.command_profiles([CONFIG.command] * 3, CONFIG.t_start, CONFIG.t_ramp, jnp.float64)
    return gait, profiles, CONFIG.n_mpc_steps(params.timing)


def _simulate(setup, params, loop_inputs, specs, model_error="unknown", park_fallen=False):
    gait, profiles, n = loop_inputs
    seeds = [SEED] * len(specs)
    w = dist.make_disturbances(setup, specs, seeds, CONFIG.settings, dtype=jnp.float64)
    velocity = robustness.initial_velocities(seeds, CONFIG.velocity_noise, jnp.float64)
    program = runner.Program(fn=closed_loop.run_batch, batched=(False, False, True, True, True),
                             out_batched=traces.batched_spec,
                             static=(("n_mpc_steps", n), ("told_payload", model_error == "known"),
                                     ("estimator", "perfect")) + ((("park_fallen", True),) if park_fallen else ()))
    args = program.place((setup, params.replace(gait=gait), profiles, velocity, w))
    exe, _ = program.compile(*args)
    return w, jax.device_get(exe(*args))


@pytest.fixture(scope="module")
def batches(setup, params, loop_inputs):
    """The same mild and mixed robots beside a robot pushed over, and beside a copy of the mild one."""
    return _simulate(setup, params, loop_inputs, [MILD, HARD, MIXED]), _simulate(setup, params, loop_inputs, [MILD, MILD, MIXED])


def test_a_robot_pushed_over_leaves_the_others_unchanged(batches, params):
    (_, with_fallen), (_, without) = batches
    m = closed_loop.metrics(with_fallen, float(params.robot.height), CONFIG.window)
    assert m["fallen"].tolist() == [False, True, False]
    assert m["fall_time"][1] > CONFIG.settings.push_window[0]
    assert not np.isfinite(closed_loop.metrics(without, float(params.robot.height), CONFIG.window)["fall_time"]).any()
    for i in (0, 2):
        for a, b in zip(jax.tree_util.tree_leaves(traces.select(with_fallen, [i])),
                        jax.tree_util.tree_leaves(traces.select(without, [i]))):
            np.testing.assert_array_equal(a, b, err_msg=f"robot {i}")


def test_a_parked_fallen_robot_falls_as_before_gets_no_torque_and_leaves_the_others_unchanged(
        setup, params, loop_inputs, batches):
    """``park_fallen``: the robot pushed over falls at the same period; from the next one its controller
    is handed the standing start where it lies (its MPC then solves) and its motors get nothing; its
    batch-mates' trajectories do not change."""
    (_, unparked), _ = batches
    _, parked = _simulate(setup, params, loop_inputs, [MILD, HARD, MIXED], park_fallen=True)
    np.testing.assert_array_equal(parked.fallen, unparked.fallen)
    for i in (0, 2):
        for a, b in zip(jax.tree_util.tree_leaves(traces.select(parked, [i])),
                        jax.tree_util.tree_leaves(traces.select(unparked, [i]))):
            np.testing.assert_array_equal(a, b, err_msg=f"robot {i}")
    fall = int(np.argmax(parked.fallen[1]))
    np.testing.assert_array_equal(parked.q[1, :fall + 1], unparked.q[1, :fall + 1])
    assert fall + 2 < parked.fallen.shape[1], "the robot falls too late to be parked"
    np.testing.assert_array_equal(parked.tau[1, fall + 1:], 0.0)
    assert not np.any(parked.diagnostics.mpc_fallback[1, fall + 2:])


def test_the_push_acts_in_its_window_and_direction(batches):
    (w, trace), _ = batches
    t = trace.t
    push = float(w.push_time[1])
    before = t <= push + 1e-9
    np.testing.assert_array_equal(trace.q[1][before], trace.q[0][before])
    assert np.abs(trace.v[1][~before][0] - trace.v[0][~before][0]).max() > 0.1
    soon = np.nonzero(t > push + 0.1)[0][0]
    side = math.sin(float(w.push_direction[1]))
    assert (trace.q[1, soon, 1] - trace.q[0, soon, 1]) * side > 0.02


def test_a_payload_told_to_the_controller_is_carried(setup, params, loop_inputs):
    """1 kg (40 % of the robot) sinks the base when the controller keeps its nominal model (the
    MPC's height feedback is too soft for the missing weight) and not when it is told; a robot
    told nothing (0 kg) runs as in the unknown case."""
    specs = [{"payload": 1.0}, {"payload": 0.0}, MILD]
    _, unknown = _simulate(setup, params, loop_inputs, specs)
    _, known = _simulate(setup, params, loop_inputs, specs, model_error="known")
    error = {k: closed_loop.metrics(t, float(params.robot.height), CONFIG.window)["height_error"]
             for k, t in (("unknown", unknown), ("known", known))}
    assert error["unknown"][0] > 0.03 and error["known"][0] < 0.01, error
    for key in ("q", "v", "tau_peak"):
        np.testing.assert_allclose(getattr(known, key)[1:], getattr(unknown, key)[1:], atol=1e-8, err_msg=key)


def test_experiment_rows_table_and_plot(batches, setup, params, tmp_path):
    sizes = {"lateral_push": (MILD["lateral_push"], HARD["lateral_push"]), "delay": (MIXED["delay"],)}
    figures = robustness.run_experiment(sizes, [SEED], tmp_path, CONFIG, chunk_size=3, setups={"flat": setup},
                                        progress=False)
    assert (figures["runs"], figures["computed"], figures["chunks"]) == (3, 3, 1)
    assert figures["compile_seconds"] == 0.0, "the chunk compiled for the batch tests is reused"
    results = runner.load_results(os.path.join(tmp_path, robustness.RESULTS_FILE))
    assert results.survived.tolist() == [True, False, True]
    record = json.loads((tmp_path / robustness.CONFIG_FILE).read_text())
    assert "model_error" not in record and "mpc_weights" not in record, \
        "settings at their default record as in folders written before they existed"
    (_, with_fallen), _ = batches
    mild = closed_loop.metrics(with_fallen, float(params.robot.height), CONFIG.window)
    assert results.vx_error[0] == pytest.approx(mild["vx_error"][0], abs=1e-12)
    again = robustness.run_experiment(sizes, [SEED], tmp_path, CONFIG, chunk_size=3, setups={"flat": setup},
                                      progress=False)
    assert (again["skipped"], again["computed"]) == (3, 0)
    with pytest.raises(ValueError, match="other shared settings"):
        robustness.run_experiment(sizes, [SEED], tmp_path, robustness.Config(dtype="float64"), chunk_size=3,
                                  setups={"flat": setup}, progress=False)

    figures_path = tmp_path / "figures.json"
    assert cli.main(["bench", "robustness", "--plots-only", "--out", str(tmp_path), "--json", str(figures_path)]) == 0
    out = json.loads(figures_path.read_text())
    table = pd.DataFrame(out["table"])
    assert table[["kind", "size", "runs"]].values.tolist() == [["lateral_push", 0.3, 1], ["lateral_push", 6.0, 1],
                                                               ["delay", 0.002, 1]]
    assert table.survival.tolist() == [1.0, 0.0, 1.0] and math.isnan(table.vx_error[1])
    assert out["targets"][0]["survival"] is None
    for path in out["files"]:
        assert os.path.getsize(path) > 0
    rows = [[c.strip() for c in line.strip().strip("|").split("|")] for line in open(out["files"][0])]
    assert rows[0][:4] == ["disturbance", "size", "runs", "survival [%]"]
    assert ["lateral_push", "6 N s", "1", "0.0"] in [r[:4] for r in rows[2:]]


def test_initial_velocities():
    v = np.asarray(robustness.initial_velocities(range(2001), (0.1, 0.3)))
    np.testing.assert_array_equal(v[0], 0.0)
    np.testing.assert_allclose(v[1:].std(axis=0), [0.1] * 3 + [0.3] * 3, rtol=0.08)
    np.testing.assert_array_equal(v[5], robustness.initial_velocities([5], (0.1, 0.3))[0])


def test_summarize_counts_survivors():
    rows = pd.DataFrame(dict(kind=["payload"] * 4, size=[0.5] * 4, survived=[True, True, False, True],
                             vx_error=[0.1, 0.3, 9.0, 0.2], vy_error=0.0, wz_error=0.0, height_error=0.01,
                             qp_failures=[0, 0, 4, 0]))
    table = robustness.summarize(rows)
    assert table.survival[0] == 0.75 and table.vx_error[0] == pytest.approx(0.2) and table.qp_failures[0] == 1.0


def test_gradients_match_finite_differences(params, setup):
    """Push and measurement noise are differentiable in their sizes (no NaN at zero noise)."""
    w = _one(dist.make_disturbances(setup, [{"push": 0.9, "noise": 0.0}], [4], dist.Settings(push_window=(0.1, 0.1))))
    meas = _measurement(params)
    tick = 120

    def push(impulse, direction):
        return jnp.sum(dist.push_wrench(w.replace(push_impulse=impulse, push_direction=direction), meas.q, tick,
                                        setup.timestep)[:2] * jnp.array([1.0, 2.0]))

    def seen(std):
        out, _ = dist.observe(w.replace(noise_std=std), dist.init_observer(w, meas), meas, params.model)
        return jnp.sum(out.q[7:] * jnp.arange(12.0)) + jnp.sum(out.v) + jnp.sum(out.q[:7])

    args = (w.push_impulse, w.push_direction)
    grads = jax.jit(jax.grad(push, argnums=(0, 1)))(*args)
    for i, g in enumerate(grads):
        e = 1e-6
        plus = list(args)
        minus = list(args)
        plus[i] = plus[i] + e
        minus[i] = minus[i] - e
        assert float(g) == pytest.approx(float((push(*plus) - push(*minus)) / (2 * e)), rel=1e-6)
    g = np.asarray(jax.jit(jax.grad(seen))(w.noise_std))
    assert np.all(np.isfinite(g))
    for i in range(6):
        e = np.zeros(6)
        e[i] = 1e-6
        fd = (seen(w.noise_std + e) - seen(w.noise_std - e)) / 2e-6
        assert g[i] == pytest.approx(float(fd), rel=1e-5, abs=1e-8)


# ---------------------------------------------------------------- sensor noise


def _sample(params):
    quat = jnp.array([0.1, -0.05, 0.2, 1.0]) / jnp.linalg.norm(jnp.array([0.1, -0.05, 0.2, 1.0]))
    return estimator.Sensors(orientation=quat, angular_velocity=jnp.array([0.2, -0.1, 0.3]),
                             linear_acceleration=jnp.array([0.5, 0.1, 9.7]),
                             joint_positions=jnp.asarray(params.robot.q0[7:]), joint_velocities=jnp.linspace(-1, 1, 12))


def test_sensor_biases_are_what_they_say(params):
    """Noise off: the gyro, accelerometer and encoders carry exactly their biases and the
    orientation is turned by its bias rotation, in the IMU frame."""
    noise = dist.make_sensor_noise([1.0], [3], noise_unit=(0.0,) * 5)
    one = _one(noise)
    exact = _sample(params)
    out = jax.jit(lambda s, k: dist.apply_sensor_noise(one, s, k, params.model))(exact, 17)
    np.testing.assert_allclose(out.angular_velocity - exact.angular_velocity, one.gyro_bias, atol=1e-15)
    np.testing.assert_allclose(out.linear_acceleration - exact.linear_acceleration, one.accelerometer_bias, atol=1e-15)
    np.testing.assert_allclose(out.joint_positions - exact.joint_positions, one.encoder_offset, atol=1e-15)
    np.testing.assert_allclose(out.joint_velocities, exact.joint_velocities, atol=0)
    turn = np.asarray(spatial.quaternion_to_rotation(exact.orientation)).T @ np.asarray(
        spatial.quaternion_to_rotation(out.orientation))
    expected = pin.exp3(np.asarray(one.orientation_bias))
    np.testing.assert_allclose(turn, expected, atol=1e-12)
    biases = np.concatenate([one.orientation_bias, one.gyro_bias, one.accelerometer_bias, one.encoder_offset])
    assert np.all(biases != 0)


def test_sensor_noise_has_its_standard_deviations(params):
    """Biases off: over 4000 samples each reading's error has mean ~0 and the unit's standard
    deviation (10 % on the spread, 4 sigma on the mean); the draws depend on key and tick only."""
    levels = 2.0
    noise = _one(dist.make_sensor_noise([levels], [5], bias_unit=(0.0,) * 4))
    exact = _sample(params)
    ticks = jnp.arange(4000)
    out = jax.jit(jax.vmap(lambda k: dist.apply_sensor_noise(noise, exact, k, params.model)))(ticks)
    rot0 = np.asarray(spatial.quaternion_to_rotation(exact.orientation))
    turns = np.array([pin.log3(rot0.T @ r) for r in np.asarray(spatial.quaternion_to_rotation(out.orientation))])
    errors = [turns, out.angular_velocity - exact.angular_velocity,
              out.linear_acceleration - exact.linear_acceleration, out.joint_positions - exact.joint_positions,
              out.joint_velocities - exact.joint_velocities]
    for err, unit in zip(errors, dist.SENSOR_NOISE_UNIT):
        err = np.asarray(err)
        std = levels * unit
        np.testing.assert_allclose(err.std(axis=0), std, rtol=0.1)
        assert np.all(np.abs(err.mean(axis=0)) < 4 * std / np.sqrt(len(ticks)))
    again = dist.apply_sensor_noise(noise, exact, 7, params.model)
    np.testing.assert_array_equal(again.joint_velocities, out.joint_velocities[7])


def test_sensor_noise_batches_and_refuses_bad_levels(params):
    noise = dist.make_sensor_noise([0.0, 1.0, 2.0], [4, 4, 9])
    np.testing.assert_allclose(noise.noise_std[1], dist.SENSOR_NOISE_UNIT)
    np.testing.assert_allclose(noise.noise_std[0], 0.0)
    np.testing.assert_allclose(noise.encoder_offset[0], 0.0)
    np.testing.assert_array_equal(noise.key[0], noise.key[1])
    scaled = dist.make_sensor_noise([1.0, 2.0], [4, 4])
    np.testing.assert_allclose(scaled.gyro_bias[1], 2.0 * scaled.gyro_bias[0], rtol=1e-12)
    exact = _sample(params)
    out = jax.vmap(lambda n: dist.apply_sensor_noise(n, exact, 3, params.model))(noise)
    np.testing.assert_allclose(out.joint_velocities[0], exact.joint_velocities, atol=0)
    for levels, seeds, message in [([-1.0], [0], "non-negative"), ([1.0], [0, 1], "one seed per level"),
                                   ([1.0], [-2], "seeds must be")]:
        with pytest.raises(ValueError, match=message):
            dist.make_sensor_noise(levels, seeds)
