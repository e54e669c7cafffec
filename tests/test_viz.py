"""Rerun visualisation: a short MJX rollout logged to a .rrd and read back with rerun's reader.

References: the recording is read with rerun's own reader
(``rerun.chunk.RrdReader``: chunks as Arrow record batches); link and visual
poses are checked against Pinocchio's forward kinematics and its URDF visual
model. The rollout is the joint PD through the closed loop (cheap to compile);
the reactive-walking controller's diagnostics (contacts, forces, footholds,
swing targets, MPC prediction, iterations and status) are TEST DATA made up
here to exercise their logging paths; ``jaxmpc walk --rrd``'s test
(tests/test_commands.py) records the real ones.
"""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pinocchio as pin
import pytest
from rerun.chunk import RrdReader

from jaxmpc import assets, controller, joystick, rbd, robots, viz
from jaxmpc.params import JointPDParams
from jaxmpc.trace import Trace
from sims import closed_loop
from sims import rollout as ro

N_PERIODS = 30
HORIZON = 4
FRAME = 17
"""Recorded frame whose values are compared one by one."""
HEIGHT_REF = 0.2


@pytest.fixture(scope="module")
def rollout():
    """Two robots under the standing joint PD (robot 1 dropped from 2 cm higher, turning), one frame per period."""
    pd = JointPDParams()
    setup = closed_loop.make_setup(pd)
    pd_controller = controller.joint_pd()
    velocity = np.zeros((2, 6))
    velocity[1, 0], velocity[1, 5] = 0.2, 0.5

    def simulate(p, profiles, v0):
        state = closed_loop.init(setup, p, None, 2, controller=pd_controller, base_velocity=v0)
        state = state.replace(data=state.data.replace(qpos=state.data.qpos.at[1, 2].add(0.02)))
        return closed_loop.run(setup, p, profiles, state, N_PERIODS, controller=pd_controller)[1]

    trace = jax.jit(simulate)(pd, ro.stack(joystick.constant(0.3, 0.0, 0.1), 2), jnp.asarray(velocity))
    return jax.tree_util.tree_map(np.asarray, trace)


def synthetic_diagnostics(trace):
    """TEST DATA standing in for the reactive-walking controller's diagnostics (trot-like contact
    switching every 4 frames; the feet are placed under the base)."""
    n, T = trace.q.shape[:2]
    rng = np.random.default_rng(0)
    phase = (np.arange(T) // 4) % 3
    pattern = np.array([[1, 1, 1, 1], [1, 0, 0, 1], [0, 1, 1, 0]], float)
    contact = np.broadcast_to(pattern[phase], (n, T, 4)).copy()
    base = trace.q[..., None, :3]
    feet = base + np.array([[0.19, 0.15, -0.2], [0.19, -0.15, -0.2], [-0.19, 0.15, -0.2], [-0.19, -0.15, -0.2]])
    zeros = np.zeros((n, T))
    return controller.Diagnostics(
        contacts=contact,
        forces=contact[..., None] * np.array([0.5, -0.2, 6.0]),
        wbc_forces=contact[..., None] * np.array([0.4, -0.2, 6.1]),
        footholds=feet + np.array([0.05, 0.0, 0.0]),
        swing_target=feet + np.array([0.0, 0.0, 0.03]),
        feet=feet,
        prediction_world=trace.q[..., None, :3] + np.arange(HORIZON)[:, None] * np.array([0.006, 0.0, 0.0]),
        mpc_status=rng.integers(0, 3, (n, T)),
        mpc_fallback=zeros.astype(bool),
        mpc_iterations=rng.integers(5, 60, (n, T)).astype(float),
        wbc_qp_status=zeros,
        wbc_qp_iterations=zeros,
        safety=zeros.astype(bool),
        safety_reasons=zeros,
    )


def read_recording(path):
    """Entity -> {"static": {component: value}, "times": (rows,) [s], component: [per-row values]}."""
    store = RrdReader(path).stream().collect()
    out = {}
    for chunk in store.stream().to_chunks():
        batch = chunk.to_record_batch().to_pydict()
        entry = out.setdefault(chunk.entity_path, {"static": {}, "times": [], "rows": []})
        comps = {k: v for k, v in batch.items() if ":" in k}
        if chunk.is_static:
            entry["static"].update({k: v[-1] for k, v in comps.items()})
            continue
        times = [td.total_seconds() for td in batch[viz.TIMELINE]]
        entry["times"] += times
        entry["rows"] += [{k: v[r] for k, v in comps.items()} for r in range(len(times))]
    for entry in out.values():
        order = np.argsort(entry["times"], kind="stable")
        entry["times"] = np.asarray(entry["times"])[order]
        rows = [entry["rows"][r] for r in order]
        entry.update({k: [row.get(k) for row in rows] for k in {k for row in rows for k in row}})
        del entry["rows"]
    return out


def rerun_matrix(flat):
    """rerun stores ``Mat3x3`` column-major."""
    return np.asarray(flat, float).reshape(3, 3).T


@pytest.fixture(scope="module")
def full(rollout, tmp_path_factory):
    trace = rollout.replace(diagnostics=synthetic_diagnostics(rollout))
    path = str(tmp_path_factory.mktemp("viz") / "out.rrd")
    assert viz.log_rollout(trace, path, height_ref=HEIGHT_REF) == path
    return trace, read_recording(path)


@pytest.fixture(scope="module")
def pinocchio_solo():
    path = assets.solo12_urdf_path()
    model = pin.buildModelFromUrdf(path, pin.JointModelFreeFlyer())
    share = os.path.dirname(assets.example_robot_data_dir())
    geom = pin.buildGeomFromUrdf(model, path, pin.GeometryType.VISUAL, package_dirs=[share])
    return model, geom


PER_FRAME = ("feet", "footsteps", "swing/target", "forces", "mpc_prediction")
STATIC_3D = ("base_trajectory", "touchdowns", "swing/commanded", "swing/actual")
SERIES = (
    "velocity/{}/commanded",
    "velocity/{}/measured",
    "base_height/{}",
    "com_height/{}",
    "torques/{}",
    "qp_iterations/{}",
    "qp_status/{}",
)


def expected_entities(links, robots, per_frame=PER_FRAME, static=STATIC_3D, series=SERIES):
    out = {"/world"}
    for i in robots:
        base = f"/world/robot_{i}"
        out |= {base} | {f"{base}/{e}" for e in per_frame + static}
        out |= {f"{base}/links/{link}" for link in links} | {f"{base}/links/{link}/visual_0" for link in links}
        out |= {"/plots/" + s.format(f"robot_{i}") for s in series}
    return out


def test_recording_has_the_entities_and_frames_of_the_rollout(full, pinocchio_solo):
    trace, got = full
    links = [f.name for f in pinocchio_solo[0].frames if f.type == pin.FrameType.BODY]
    assert set(got) - {"/__properties"} == expected_entities(links, range(2))
    T = len(trace.t)
    timed = [e for e, entry in got.items() if len(entry["times"])]
    assert len(timed) == 2 * (len(links) + len(PER_FRAME) + len(SERIES))
    for e in timed:
        np.testing.assert_allclose(got[e]["times"], trace.t, atol=1e-9, err_msg=e)
        assert len(got[e]["times"]) == T


def test_time_series_values_match_the_rollout(full):
    trace, got = full
    i, k = 1, FRAME
    plot = lambda name: np.asarray(got[f"/plots/{name}"]["Scalars:scalars"][k])
    np.testing.assert_allclose(plot(f"base_height/robot_{i}"), [trace.q[i, k, 2]])
    np.testing.assert_allclose(plot(f"com_height/robot_{i}"), [trace.height[i, k], HEIGHT_REF])
    np.testing.assert_allclose(plot(f"torques/robot_{i}"), trace.tau[i, k])
    np.testing.assert_allclose(plot(f"velocity/robot_{i}/commanded"), trace.command[i, k])
    np.testing.assert_allclose(plot(f"velocity/robot_{i}/measured"), trace.velocity[i, k])
    assert abs(trace.velocity[i, 2, 2]) > 1e-3 and abs(trace.velocity[i, 2, 0]) > 1e-3, "robot 1 moves and turns"
    np.testing.assert_allclose(plot(f"qp_iterations/robot_{i}"), [trace.diagnostics.mpc_iterations[i, k]])
    np.testing.assert_allclose(plot(f"qp_status/robot_{i}"), [trace.diagnostics.mpc_status[i, k]])
    names = got[f"/plots/torques/robot_{i}"]["static"]["SeriesLines:names"]
    assert names == list(rbd.build_model().joint_names[1:])


def test_3d_streams_match_the_rollout(full):
    trace, got = full
    d = trace.diagnostics
    i, k = 1, FRAME
    base = f"/world/robot_{i}"
    contact = d.contacts[i, k] > 0.5
    assert 0 < contact.sum() < 4
    f32 = dict(rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(got[f"{base}/feet"]["Points3D:positions"][k], d.feet[i, k], **f32)
    np.testing.assert_allclose(got[f"{base}/footsteps"]["Points3D:positions"][k], d.footholds[i, k], **f32)
    target = got[f"{base}/swing/target"]["Points3D:positions"][k]
    np.testing.assert_allclose(target, d.swing_target[i, k][~contact], **f32)
    forces = got[f"{base}/forces"]
    np.testing.assert_allclose(forces["Arrows3D:origins"][k], d.feet[i, k][contact], **f32)
    np.testing.assert_allclose(forces["Arrows3D:vectors"][k], 0.01 * d.forces[i, k][contact], **f32)
    (strip,) = got[f"{base}/mpc_prediction"]["LineStrips3D:strips"][k]
    np.testing.assert_allclose(strip, d.prediction_world[i, k], **f32)
    (path,) = got[f"{base}/base_trajectory"]["static"]["LineStrips3D:strips"]
    np.testing.assert_allclose(path, trace.q[i, :, :3], **f32)
    # Touch-downs: every swing -> stance switch, at the foot's position of that frame.
    c = d.contacts[i] > 0.5
    frame, foot = np.nonzero(c[1:] & ~c[:-1])
    expected = d.feet[i][frame + 1, foot]
    np.testing.assert_allclose(got[f"{base}/touchdowns"]["static"]["Points3D:positions"], expected, **f32)
    n_swings = sum(len(np.flatnonzero(np.diff(np.r_[0, ~c[:, f], 0].astype(int)) == 1)) for f in range(4))
    assert len(got[f"{base}/swing/commanded"]["static"]["LineStrips3D:strips"]) == n_swings > 0
    np.testing.assert_allclose(got[f"/world/robot_{i}"]["static"]["Transform3D:translation"], [[0.0, 0.6, 0.0]], **f32)


def test_every_link_has_its_mesh_posed_as_pinocchio_poses_it(full, pinocchio_solo):
    trace, got = full
    model, geom = pinocchio_solo
    data = model.createData()
    i, k = 1, FRAME
    pin.forwardKinematics(model, data, trace.q[i, k])
    pin.updateFramePlacements(model, data)
    links = {f.name for f in model.frames if f.type == pin.FrameType.BODY}
    assert {g.name.rsplit("_", 1)[0] for g in geom.geometryObjects} == links
    for g in geom.geometryObjects:
        link = model.frames[g.parentFrame].name
        entity = f"/world/robot_{i}/links/{link}"
        static = got[f"{entity}/visual_0"]["static"]
        with open(g.meshPath, "rb") as f:
            assert bytes(static["Asset3D:blob"][0]) == f.read(), link
        assert static["Asset3D:media_type"] == ["model/stl"]
        pose = got[entity]
        R_link = rerun_matrix(pose["Transform3D:mat3x3"][k][0])
        p_link = np.asarray(pose["Transform3D:translation"][k][0])
        np.testing.assert_allclose(R_link, data.oMf[model.getFrameId(link)].rotation, atol=1e-6)
        np.testing.assert_allclose(p_link, data.oMf[model.getFrameId(link)].translation, atol=1e-6)
        R_vis = rerun_matrix(static["Transform3D:mat3x3"][0])
        p_vis = np.asarray(static["Transform3D:translation"][0])
        world = data.oMi[g.parentJoint] * g.placement
        np.testing.assert_allclose(R_link @ R_vis, world.rotation, atol=1e-6)
        np.testing.assert_allclose(R_link @ p_vis + p_link, world.translation, atol=1e-6)
        np.testing.assert_allclose(static["Transform3D:scale"][0], g.meshScale)
        rgba = np.round(np.asarray(g.meshColor) * 255)
        assert static["Asset3D:albedo_factor"][0] == int(sum(int(c) << s for c, s in zip(rgba, (24, 16, 8, 0)))), link


def test_a_joint_pd_trace_logs_only_what_it_has_for_the_chosen_robots(rollout, pinocchio_solo, tmp_path):
    path = str(tmp_path / "sub" / "standing.rrd")
    viz.log_rollout(rollout, path, robots=[1])
    got = read_recording(path)
    links = [f.name for f in pinocchio_solo[0].frames if f.type == pin.FrameType.BODY]
    series = ("velocity/{}/commanded", "velocity/{}/measured", "base_height/{}", "com_height/{}", "torques/{}")
    assert set(got) - {"/__properties"} == expected_entities(links, [1], (), ("base_trajectory",), series)
    np.testing.assert_allclose(got["/world/robot_1"]["static"]["Transform3D:translation"], [[0.0, 0.0, 0.0]])


def test_link_placements_match_pinocchio(pinocchio_solo):
    model, _ = pinocchio_solo
    data = model.createData()
    q = np.stack([pin.randomConfiguration(model, -np.ones(19), np.ones(19)) for _ in range(6)]).reshape(2, 3, 19)
    names = tuple(f.name for f in model.frames if f.type == pin.FrameType.BODY)
    R, p = viz.link_placements(q, names)
    assert R.shape == (2, 3, len(names), 3, 3) and p.shape == (2, 3, len(names), 3)
    for a, b in np.ndindex(2, 3):
        pin.framesForwardKinematics(model, data, q[a, b])
        for j, name in enumerate(names):
            oMf = data.oMf[model.getFrameId(name)]
            np.testing.assert_allclose(R[a, b, j], oMf.rotation, atol=1e-12)
            np.testing.assert_allclose(p[a, b, j], oMf.translation, atol=1e-12)
    with pytest.raises(ValueError, match="unknown frame"):
        viz.link_placements(q, ("no_such_link",))
    with pytest.raises(ValueError, match="last axis"):
        viz.link_placements(q[..., :18], names)


def test_link_visuals_match_pinocchio_visual_model(pinocchio_solo):
    model, geom = pinocchio_solo
    visuals = viz.link_visuals()
    assert len(visuals) == len(geom.geometryObjects)
    for vis, g in zip(visuals, geom.geometryObjects):
        frame = model.frames[g.parentFrame]
        assert vis.link == frame.name and os.path.samefile(vis.mesh, g.meshPath)
        # Pinocchio places the visual in its joint's frame: joint -> link frame -> visual.
        link_to_visual = frame.placement.inverse() * g.placement
        np.testing.assert_allclose(vis.rotation, link_to_visual.rotation, atol=1e-12)
        np.testing.assert_allclose(vis.translation, link_to_visual.translation, atol=1e-12)
        np.testing.assert_allclose(vis.scale, g.meshScale)
        np.testing.assert_allclose(vis.color, g.meshColor, atol=1e-7)
    with pytest.raises(ValueError, match="does not exist"):
        viz.link_visuals("/nonexistent/robot.urdf")


@pytest.mark.parametrize(
    "geometry, message",
    [('<box size="1 1 1"/>', "not a mesh"), ('<mesh filename="missing.stl"/>', "not found")],
)
def test_link_visuals_refuse_what_cannot_be_drawn(geometry, message, tmp_path):
    urdf = tmp_path / "robot.urdf"
    urdf.write_text(f'<robot name="r"><link name="a"><visual><geometry>{geometry}</geometry></visual></link></robot>')
    with pytest.raises(ValueError, match=message):
        viz.link_visuals(urdf)


def test_link_visuals_resolve_relative_meshes_and_named_materials(tmp_path):
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "a.stl").write_bytes(b"solid a\nendsolid a\n")
    urdf = tmp_path / "robot.urdf"
    urdf.write_text(
        '<robot name="r"><material name="blue"><color rgba="0 0 1 1"/></material>'
        '<link name="a"><visual><origin xyz="1 2 3" rpy="0 0 1.5707963267948966"/>'
        '<geometry><mesh filename="meshes/a.stl" scale="2 2 2"/></geometry><material name="blue"/></visual></link>'
        "</robot>"
    )
    (vis,) = viz.link_visuals(urdf)
    assert vis.mesh == str(tmp_path / "meshes" / "a.stl") and vis.color == (0.0, 0.0, 1.0, 1.0)
    np.testing.assert_allclose(vis.rotation, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(vis.translation, [1, 2, 3])
    np.testing.assert_allclose(vis.scale, [2, 2, 2])
    assert not vis.rotation.flags.writeable


def test_touchdowns_and_swing_phases_of_a_contact_sequence():
    contact = np.array([[0, 1, 1, 1], [0, 0, 1, 1], [1, 0, 1, 0], [1, 1, 1, 0], [1, 1, 0, 0]])
    feet = np.arange(5 * 4 * 3, dtype=float).reshape(5, 4, 3)
    frame, foot, pos = viz.touchdowns(contact, feet)
    np.testing.assert_array_equal(frame, [2, 3])
    np.testing.assert_array_equal(foot, [0, 1])
    np.testing.assert_array_equal(pos, feet[[2, 3], [0, 1]])
    assert viz.swing_phases(contact) == [(0, 0, 2), (1, 1, 3), (2, 4, 5), (3, 2, 5)]
    with pytest.raises(ValueError):
        viz.touchdowns(contact, feet[:, :3])
    with pytest.raises(ValueError):
        viz.swing_phases(contact[:, :3])


def _trace(T, n=2, **fields):
    """A Trace of ``n`` robots standing still for ``T`` frames, with ``fields`` replaced."""
    q = np.zeros((n, T, 19))
    q[..., 6] = 1.0
    zeros = np.zeros((n, T))
    trace = Trace(t=np.arange(T) * 0.02, q=q, v=np.zeros((n, T, 18)), command=np.zeros((n, T, 3)),
                  tau=np.zeros((n, T, 12)), diagnostics=None, height=zeros, fallen=zeros.astype(bool),
                  velocity=np.zeros((n, T, 3)), tau_peak=zeros, energy=zeros, safety_steps=zeros)
    return trace.replace(**fields)


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(path=None), "nowhere to log"),
        (dict(path="out.txt"), ".rrd"),
        (dict(robots=[2]), "robots"),
        (dict(robots=[0, 0]), "robots"),
        (dict(spacing=-1.0), "spacing"),
        (dict(force_scale=0.0), "force_scale"),
        (dict(trace=dict(t=np.zeros(3))), "must be a jaxmpc.trace.Trace"),
        (dict(trace=_trace(3, q=np.zeros((2, 3, 18)))), "trace.q"),
        (dict(trace=_trace(3, t=np.zeros(4))), "frames"),
        (dict(trace=_trace(0)), "at least one"),
        (dict(trace=_trace(3, tau=np.zeros((2, 3, 8)))), "'tau'"),
    ],
)
def test_log_rollout_refuses_bad_arguments(change, message, tmp_path):
    kwargs = dict(trace=_trace(3), path=str(tmp_path / "x.rrd"))
    kwargs.update(change)
    with pytest.raises(ValueError, match=message):
        viz.log_rollout(**kwargs)


@pytest.fixture
def no_display(monkeypatch):
    for key in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"):
        monkeypatch.delenv(key, raising=False)
    monkeypatch.setattr(viz.sys, "platform", "linux")

    def launched(*args, **kwargs):
        raise AssertionError("no viewer may be launched without a display")

    monkeypatch.setattr(viz.subprocess, "call", launched)
    monkeypatch.setattr(viz.rr, "spawn", launched)


def test_view_without_a_display_fails_clearly(no_display, tmp_path):
    path = tmp_path / "r.rrd"
    path.write_bytes(b"")
    with pytest.raises(RuntimeError, match="no display"):
        viz.view(path)
    with pytest.raises(ValueError, match="does not exist"):
        viz.view(tmp_path / "missing.rrd")


def test_spawn_without_a_display_fails_before_writing(no_display, tmp_path):
    path = tmp_path / "s.rrd"
    with pytest.raises(RuntimeError, match="no display"):
        viz.log_rollout(_trace(2, n=1), str(path), spawn=True)
    assert not path.exists()


def test_the_viewer_binary_ships_with_rerun_sdk():
    exe = viz.viewer_executable()
    assert os.path.isfile(exe) and os.access(exe, os.X_OK)


def test_a_go2_recording_shows_its_collision_meshes_where_its_visuals_are_collada(tmp_path):
    urdf = robots.urdf_path(robots.get("go2"))
    visuals = viz.link_visuals(urdf)
    assert visuals and all(v.mesh.endswith(".stl") and "/collisions/" in v.mesh for v in visuals)
    parsed = rbd.urdf.parse_urdf(urdf)
    with_meshes = {name for name, link in parsed.links.items() if any(c.geometry == "mesh" for c in link.collisions)}
    assert {v.link for v in visuals} == with_meshes and "FL_hip" not in with_meshes
    path = str(tmp_path / "go2.rrd")
    viz.log_rollout(_trace(3, n=1), path, robot="go2")
    got = read_recording(path)
    for link in ("base", "FL_calf", "RR_foot"):
        assert got[f"/world/robot_0/links/{link}/visual_0"]["static"]["Asset3D:media_type"][0].endswith("stl")
