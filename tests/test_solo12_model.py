"""The Solo12 MuJoCo model of sims/solo12.py, checked against its URDF."""

import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pytest

from jaxmpc import assets
from jaxmpc.params import FOOT_FRAMES, STANDING_JOINTS
from sims import solo12


@pytest.fixture(scope="module")
def model():
    return solo12.build_model()


def test_total_mass_equals_urdf(model):
    root = ET.parse(assets.solo12_urdf_path()).getroot()
    urdf_mass = sum(float(m.get("value")) for m in root.iter("mass"))
    assert abs(urdf_mass - 2.50000279) < 1e-6
    assert abs(model.body_mass.sum() - urdf_mass) < 1e-6


def test_sizes_and_names(model):
    assert (model.nq, model.nv, model.nu) == (19, 18, 12)
    for name in FOOT_FRAMES:
        assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name) >= 0
        assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name) >= 0
    assert tuple(model.joint(i + 1).name for i in range(12)) == solo12.JOINT_NAMES
    assert tuple(model.actuator(i).name for i in range(12)) == solo12.JOINT_NAMES


def test_only_feet_collide_with_the_ground(model):
    assert model.npair == 4
    sphere = mujoco.mjtGeom.mjGEOM_SPHERE
    for i in range(model.npair):
        g1, g2 = model.pair_geom1[i], model.pair_geom2[i]
        assert model.geom(g1).name == "floor"
        assert model.geom_type[g2] == sphere
    assert np.all(model.geom_contype == 0) and np.all(model.geom_conaffinity == 0)


def test_torque_limits_and_timestep(model):
    np.testing.assert_allclose(model.actuator_ctrlrange, [[-solo12.TORQUE_LIMIT, solo12.TORQUE_LIMIT]] * 12)
    assert model.opt.timestep == 0.001


def test_friction_is_configurable():
    m = solo12.build_model(friction=0.4)
    np.testing.assert_allclose(m.pair_friction[:, :2], 0.4)


def test_foot_radius_from_mesh():
    assert 0.01 < solo12.foot_radius() < 0.03


def test_standing_keyframe_feet_on_ground(model):
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("standing").id)
    np.testing.assert_allclose(data.qpos[7:], STANDING_JOINTS)
    mujoco.mj_forward(model, data)
    feet_z = np.array([data.site(n).xpos[2] for n in FOOT_FRAMES])
    np.testing.assert_allclose(feet_z.min(), solo12.foot_radius(), atol=1e-9)


def test_visual_model_keeps_meshes_without_collisions():
    m = solo12.build_model(visual=True)
    assert m.nmesh > 0
    assert abs(m.body_mass.sum() - 2.50000279) < 1e-6


@pytest.mark.parametrize("kwargs", [dict(friction=0.0), dict(timestep=-1.0), dict(torque_limit=0.0)])
def test_bad_arguments_are_refused(kwargs):
    with pytest.raises(ValueError):
        solo12.build_spec(**kwargs)
