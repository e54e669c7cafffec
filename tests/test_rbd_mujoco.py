"""jaxmpc.rbd against C MuJoCo on the simulator's Solo12 (sims.solo12): the same robot.

MuJoCo's free-joint velocity is ``v_mj = T v`` with ``T = diag(R, I, I)``
(linear velocity in world axes), so ``M_mj = T^-T M T^-1``, site Jacobians are
``J T^-1`` and forces map as ``tau_mj = T^-T tau``. MuJoCo diagonalises the
URDF inertias (principal axes), so agreement is to the rounding of that
eigendecomposition.
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from jaxmpc import params, rbd
from sims import solo12

N = 50
TOL = 1e-10


@pytest.fixture(scope="module")
def mj_model():
    return solo12.build_model()


@pytest.fixture(scope="module")
def model():
    return rbd.build_model()


@pytest.fixture(scope="module")
def states():
    rng = np.random.default_rng(2)
    quat = rng.normal(size=(N, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    q = np.concatenate([rng.uniform(-2, 2, (N, 3)), quat, rng.uniform(-np.pi, np.pi, (N, 12))], 1)
    return q, rng.normal(size=(N, 18))


def _ours(model, q, v):
    R = rbd.frame_placement(model, q, "base_link")[0]
    # Base acceleration in jaxmpc's coordinates at zero MuJoCo acceleration:
    # d/dt (R^T v_world) = -w x v_base.
    a0 = jnp.zeros(18).at[:3].set(-jnp.cross(v[3:6], v[:3]))
    return dict(
        R=R,
        feet=rbd.frame_placement(model, q, params.FOOT_FRAMES),
        feet_jacobian=rbd.frame_jacobian(model, q, params.FOOT_FRAMES),
        feet_velocity=rbd.frame_velocity(model, q, v, params.FOOT_FRAMES),
        com=rbd.center_of_mass(model, q),
        com_jacobian=rbd.com_jacobian(model, q),
        crba=rbd.crba(model, q),
        bias=rbd.rnea(model, q, v, a0),
        centroidal_inertia=rbd.centroidal_inertia(model, q),
    )


def _mujoco(mj_model, qpos, qvel):
    data = mujoco.MjData(mj_model)
    out = {k: [] for k in ("M", "bias", "site_R", "site_p", "jacp", "jacr", "site_vel", "com", "com_jac", "Ic")}
    out.update(base_local=[], base_world=[])
    sites = [mj_model.site(name).id for name in params.FOOT_FRAMES]
    for qp, qv in zip(qpos, qvel):
        data.qpos[:], data.qvel[:] = qp, qv
        mujoco.mj_forward(mj_model, data)
        M = np.zeros((mj_model.nv, mj_model.nv))
        mujoco.mj_fullM(mj_model, data, M)
        out["M"].append(M - np.diag(mj_model.dof_armature))
        out["bias"].append(data.qfrc_bias.copy())
        out["site_R"].append(data.site_xmat[sites].reshape(-1, 3, 3).copy())
        out["site_p"].append(data.site_xpos[sites].copy())
        jac = []
        for s in sites:
            jacp, jacr = np.zeros((3, mj_model.nv)), np.zeros((3, mj_model.nv))
            mujoco.mj_jacSite(mj_model, data, jacp, jacr, s)
            jac.append((jacp, jacr))
        out["jacp"].append([j[0] for j in jac])
        out["jacr"].append([j[1] for j in jac])
        vel = np.zeros(6)
        site_vel = []
        for s in sites:
            mujoco.mj_objectVelocity(mj_model, data, mujoco.mjtObj.mjOBJ_SITE, s, vel, 0)
            site_vel.append(np.concatenate([vel[3:], vel[:3]]))
        out["site_vel"].append(site_vel)
        base = mj_model.body("base_link").id
        for key, local in (("base_local", 1), ("base_world", 0)):
            mujoco.mj_objectVelocity(mj_model, data, mujoco.mjtObj.mjOBJ_XBODY, base, vel, local)
            out[key].append(np.concatenate([vel[3:], vel[:3]]))
        out["com"].append(data.subtree_com[base].copy())
        jacc = np.zeros((3, mj_model.nv))
        mujoco.mj_jacSubtreeCom(mj_model, data, jacc, base)
        out["com_jac"].append(jacc)
        # Composite inertia about the CoM from MuJoCo's principal inertias.
        c = data.subtree_com[base]
        Ic = np.zeros((3, 3))
        for b in range(1, mj_model.nbody):
            Rb = data.ximat[b].reshape(3, 3)
            d = data.xipos[b] - c
            Ic += Rb @ np.diag(mj_model.body_inertia[b]) @ Rb.T
            Ic += mj_model.body_mass[b] * (d @ d * np.eye(3) - np.outer(d, d))
        out["Ic"].append(Ic)
    return {k: np.asarray(x) for k, x in out.items()}


@pytest.fixture(scope="module")
def results(mj_model, model, states):
    q, v = states
    qpos, qvel = (np.asarray(x) for x in rbd.to_mujoco(q, v))
    mine = jax.tree_util.tree_map(np.asarray, jax.jit(jax.vmap(lambda q, v: _ours(model, q, v)))(q, v))
    T_inv = np.tile(np.eye(18), (N, 1, 1))
    T_inv[:, :3, :3] = np.swapaxes(mine["R"], 1, 2)
    return mine, _mujoco(mj_model, qpos, qvel), T_inv


def test_same_structure(mj_model, model):
    assert (mj_model.nq, mj_model.nv) == (model.nq, model.nv)
    names = [mj_model.joint(j).name for j in range(1, mj_model.njnt)]
    assert tuple(names) == model.joint_names[1:]
    np.testing.assert_allclose(mj_model.body_mass.sum(), rbd.total_mass(model), atol=1e-12)


def test_velocity_convention(results, states):
    """MuJoCo's qvel: linear velocity of the base origin in world axes, angular in base axes."""
    mine, mj, _ = results
    q, v = states
    np.testing.assert_allclose(mj["base_local"], v[:, :6], atol=1e-12)
    np.testing.assert_allclose(mj["base_world"], np.einsum("bij,bkj->bki", mine["R"], v[:, :6].reshape(N, 2, 3)).reshape(N, 6), atol=1e-12)
    _, qvel = rbd.to_mujoco(q, v)
    np.testing.assert_allclose(mj["base_world"][:, :3], qvel[:, :3], atol=1e-12)
    np.testing.assert_allclose(mj["base_local"][:, 3:], qvel[:, 3:6], atol=1e-12)
    np.testing.assert_allclose(mj["site_vel"], mine["feet_velocity"], atol=1e-10)


def test_site_placements(results):
    mine, mj, _ = results
    np.testing.assert_allclose(mj["site_R"], mine["feet"][0], atol=TOL)
    np.testing.assert_allclose(mj["site_p"], mine["feet"][1], atol=TOL)


def test_site_jacobians(results):
    mine, mj, T_inv = results
    J = np.einsum("bfij,bjk->bfik", mine["feet_jacobian"], T_inv)
    np.testing.assert_allclose(mj["jacp"], J[:, :, :3], atol=TOL)
    np.testing.assert_allclose(mj["jacr"], J[:, :, 3:], atol=TOL)


def test_mass_matrix(results):
    mine, mj, T_inv = results
    M = np.einsum("bji,bjk,bkl->bil", T_inv, mine["crba"], T_inv)
    np.testing.assert_allclose(mj["M"], M, atol=TOL)


def test_bias_forces(results):
    mine, mj, T_inv = results
    np.testing.assert_allclose(mj["bias"], np.einsum("bji,bj->bi", T_inv, mine["bias"]), atol=TOL)


def test_center_of_mass_and_inertia(results):
    mine, mj, T_inv = results
    np.testing.assert_allclose(mj["com"], mine["com"], atol=TOL)
    np.testing.assert_allclose(mj["com_jac"], np.einsum("bij,bjk->bik", mine["com_jacobian"], T_inv), atol=TOL)
    np.testing.assert_allclose(mj["Ic"], mine["centroidal_inertia"], atol=TOL)


def test_standing_keyframe_feet_height(mj_model, model):
    """The simulator's standing keyframe, read through from_mujoco, puts the feet one radius up."""
    key = mj_model.key("standing")
    q, _ = rbd.from_mujoco(key.qpos, np.zeros(mj_model.nv))
    feet = rbd.frame_placement(model, q, params.FOOT_FRAMES)[1]
    np.testing.assert_allclose(feet[:, 2].min(), solo12.foot_radius(), atol=1e-12)
