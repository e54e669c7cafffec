"""Tests of the whole-body controller (jaxmpc.wbc, seed section 10).

The reference for the torques is ``tests/tsid_reference.py``: an independent
float64 restatement of TSID's ``InverseDynamicsFormulationAccForce`` in
NumPy, on Pinocchio's M, nle, LOCAL_WORLD_ALIGNED Jacobians and classical
drifts, with TSID's task definitions, solved by ProxQP (full 30-variable
problem, no elimination). TSID itself cannot be imported beside pin 4.1.0
(tsid 1.10.0 aborts with "double free or corruption"); in a separate
environment with tsid 1.7.1 and pin 3.4.0 that reference agreed with TSID to
1e-12 N m on random states, stance sets and active torque bounds. Set
``JAXMPC_TSID_PYTHON`` to such an environment's python to also compare with
TSID here (:func:`test_torques_match_tsid_itself`).
"""

import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpc import rbd, wbc
from jaxmpc.params import FOOT_FRAMES, STANDING_JOINTS, WBCParams

sys.path.insert(0, os.path.dirname(__file__))
import tsid_reference as ref  # noqa: E402

BATCH = 64
Q_POSTURE = np.array(STANDING_JOINTS)


def to_command(case, dtype=jnp.float64):
    return wbc.Command(
        contacts=jnp.asarray(case["stance"], dtype),
        forces=jnp.asarray(case["f_ref"], dtype),
        contact_positions=jnp.asarray(case["contact_pos"], dtype),
        foot_positions=jnp.asarray(case["foot_pos"], dtype),
        foot_velocities=jnp.asarray(case["foot_vel"], dtype),
        foot_accelerations=jnp.asarray(case["foot_acc"], dtype),
    )


def stack(trees):
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *trees)


@pytest.fixture(scope="module")
def params():
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), WBCParams())


@pytest.fixture(scope="module")
def gains(params):
    return {k: float(getattr(params, k)) for k in ref.GAIN_NAMES}


@pytest.fixture(scope="module")
def pin_model():
    model = ref.solo12_model(rbd.solo12_urdf_path())
    return model, model.createData()


@pytest.fixture(scope="module")
def model():
    return rbd.build_model(dtype=jnp.float64)


@pytest.fixture(scope="module")
def cases(pin_model):
    model, data = pin_model
    rng = np.random.default_rng(2024)
    stances = [rng.integers(0, 2, 4).astype(bool) for _ in range(BATCH)]
    stances[:16] = [np.array([(k >> i) & 1 for i in range(4)], bool) for k in range(16)]
    cases = [ref.sample_case(rng, model, data, s, Q_POSTURE) for s in stances]
    for case in cases[BATCH // 2 :]:
        case["v"] = 4.0 * case["v"]
        case["f_ref"][:, :2] *= 12.0
    return cases


@pytest.fixture(scope="module")
def batched_control(model, params):
    def one(q, v, command):
        return wbc.control(model, params, q, v, command, jnp.asarray(Q_POSTURE))

    return jax.jit(jax.vmap(one))


@pytest.fixture(scope="module")
def build(model):
    def one(params, q, v, command):
        return wbc.build_problem(model, params, q, v, command, jnp.asarray(Q_POSTURE))

    return jax.jit(one)


@pytest.fixture(scope="module")
def polish():
    return jax.jit(wbc.polish)


@pytest.fixture(scope="module")
def batch_inputs(cases):
    q = jnp.stack([jnp.asarray(c["q"]) for c in cases])
    v = jnp.stack([jnp.asarray(c["v"]) for c in cases])
    return q, v, stack([to_command(c) for c in cases])


@pytest.fixture(scope="module")
def batch_output(batched_control, batch_inputs):
    return jax.block_until_ready(batched_control(*batch_inputs))


def test_friction_pyramid_is_the_linearised_cone():
    mu = 0.7
    B = np.asarray(wbc.friction_pyramid(mu))
    rng = np.random.default_rng(0)
    f = rng.normal(size=(2000, 3)) * [1.0, 1.0, 0.5] + [0.0, 0.0, 1.0]
    inside = (np.abs(f[:, 0]) <= mu * f[:, 2]) & (np.abs(f[:, 1]) <= mu * f[:, 2])
    np.testing.assert_array_equal(np.all(f @ B[:4].T <= 0, axis=1), inside)
    np.testing.assert_allclose(f @ B[4], f[:, 2])


def test_problem_solution_matches_reference(build, polish, params, gains, pin_model, cases):
    """The reduced QP of :func:`wbc.build_problem`, solved by ProxQP, gives
    the reference's torques (the formulation alone, without the ADMM solver);
    :func:`wbc.polish` returns the same solution from ProxQP's point and from
    one perturbed by 1 %."""
    import proxsuite

    rng = np.random.default_rng(1)
    pm, pd = pin_model
    for case in cases[:6]:
        problem = build(params, jnp.asarray(case["q"]), jnp.asarray(case["v"]), to_command(case))
        P, c, A, l, u = (np.asarray(x) for x in (problem.P, problem.c, problem.A, problem.l, problem.u))
        solver = proxsuite.proxqp.dense.QP(wbc.N_VARIABLES, 0, wbc.N_ROWS)
        solver.settings.eps_abs = 1e-11
        solver.settings.eps_rel = 0.0
        solver.init(P, c, None, None, A, np.maximum(l, -1e20), np.minimum(u, 1e20))
        solver.solve()
        tau_ref, dv_ref, f_ref, ok_ref = ref.reference_wbc(pm, pd, case, gains, hessian_regularization=0.0)
        assert ok_ref
        x, y = solver.results.x, solver.results.z
        rough = (x * (1 + 1e-2 * rng.normal(size=x.shape)), y * (1 + 1e-2 * rng.normal(size=y.shape)))
        for start in [(x, y), rough]:
            z, _, ok = polish(problem, jnp.asarray(start[0]), jnp.asarray(start[1]))
            assert bool(ok)
            dv, f, tau = wbc.decode(problem, z)
            np.testing.assert_allclose(np.asarray(tau), tau_ref, rtol=0, atol=1e-9)
            np.testing.assert_allclose(np.asarray(f), f_ref, rtol=0, atol=1e-8)
            np.testing.assert_allclose(np.asarray(dv), dv_ref, rtol=0, atol=1e-7)


def test_build_problem_rejects_bad_shapes(model, params, cases):
    command = to_command(cases[0])
    with pytest.raises(ValueError, match="q must have shape"):
        wbc.build_problem(model, params, jnp.zeros(18), jnp.zeros(18), command, jnp.asarray(Q_POSTURE))
    bad = command.replace(forces=jnp.zeros((3, 4)))
    with pytest.raises(ValueError, match="command.forces"):
        wbc.build_problem(model, params, jnp.asarray(cases[0]["q"]), jnp.zeros(18), bad, jnp.asarray(Q_POSTURE))


def test_torques_match_tsid_reference(batch_output, cases, gains, pin_model):
    """64 random states (all 16 stance sets, then random ones; the issue asks
    for 50): torques agree with the TSID restatement within 1e-6 N m. Half
    the states move four times faster and ask for large tangential forces, so
    that torque bounds, friction pyramids and force bounds are active."""
    pm, pd = pin_model
    out = batch_output
    assert np.all(np.asarray(out.polished))
    assert not np.any(np.asarray(out.safety_reasons) & wbc.SAFETY_QP_FAILED)
    errors, with_active_bounds = [], 0
    for i, case in enumerate(cases):
        tau_ref, dv_ref, f_ref, ok = ref.reference_wbc(pm, pd, case, gains, hessian_regularization=0.0)
        assert ok
        qp = ref.problem_data(pm, pd, case, gains, hessian_regularization=0.0)
        rows = qp["C"] @ np.concatenate([dv_ref, f_ref.reshape(-1)])
        with_active_bounds += np.any((rows - qp["l"] < 1e-9) | (qp["u"] - rows < 1e-9))
        errors.append(np.abs(np.asarray(out.qp_torques[i]) - tau_ref).max())
        np.testing.assert_allclose(np.asarray(out.forces[i]), f_ref, rtol=0, atol=1e-6)
        np.testing.assert_allclose(np.asarray(out.accelerations[i]), dv_ref, rtol=0, atol=1e-5)
    assert max(errors) < 1e-6, max(errors)
    assert with_active_bounds >= 16, with_active_bounds


def test_float32_torques(params, cases, gains, pin_model):
    """In float32 (the GPU's precision) the polished torques of 16 states stay
    within 1e-4 N m of the float64 reference (measured: about 1.5e-6)."""
    pm, pd = pin_model
    f32 = jnp.float32
    model32 = rbd.build_model(dtype=f32)
    params32 = jax.tree_util.tree_map(lambda x: jnp.asarray(x, f32), params)
    subset = cases[:8] + cases[BATCH // 2 : BATCH // 2 + 8]
    control = jax.jit(jax.vmap(lambda q, v, c: wbc.control(model32, params32, q, v, c, jnp.asarray(Q_POSTURE, f32))))
    out = control(
        jnp.stack([jnp.asarray(c["q"], f32) for c in subset]),
        jnp.stack([jnp.asarray(c["v"], f32) for c in subset]),
        stack([to_command(c, f32) for c in subset]),
    )
    assert out.qp_torques.dtype == f32
    assert np.all(np.asarray(out.polished))
    for i, case in enumerate(subset):
        tau_ref = ref.reference_wbc(pm, pd, case, gains, hessian_regularization=0.0)[0]
        np.testing.assert_allclose(np.asarray(out.qp_torques[i], np.float64), tau_ref, rtol=0, atol=1e-4)


def _standing_inputs(dtype):
    """Two states of the closed loop's first control step: standing on four
    feet with the base drifting (0.05-0.07 m/s, 0.03 rad/s), force
    references from the first MPC call (two feet at their friction-cone
    edge, as that call hands them on)."""
    from sims import solo12

    q = np.asarray(rbd.from_mujoco(solo12.build_model().key_qpos[0], np.zeros(18))[0])
    v = np.zeros((2, 18))
    v[0, [0, 1, 5]] = [0.065, 0.047, -0.035]
    v[1, [0, 1, 5]] = [-0.063, -0.031, 0.002]
    forces = np.array([
        [[1.706, -1.706, 1.896], [0.0, 0.0, 0.0], [18.88, -8.217, 20.98], [3.752, -3.752, 4.169]],
        [[0.174, 0.174, 0.193], [3.358, 7.572, 8.413], [1.079, 1.950, 2.167], [3.358, 5.743, 14.44]],
    ])
    model = rbd.build_model(dtype=dtype)
    feet = rbd.frame_placement(model, jnp.asarray(q, dtype), FOOT_FRAMES)[1]
    zeros = jnp.zeros((2, 4, 3), dtype)
    command = wbc.Command(
        contacts=jnp.ones((2, 4), dtype),
        forces=jnp.asarray(forces, dtype),
        contact_positions=jnp.broadcast_to(feet, (2, 4, 3)),
        foot_positions=jnp.broadcast_to(feet, (2, 4, 3)),
        foot_velocities=zeros,
        foot_accelerations=zeros,
    )
    return model, jnp.asarray(np.stack([q, q]), dtype), jnp.asarray(v, dtype), command


def test_float32_torque_gradient_agrees_with_float64(params):
    """Reverse mode through the controller in float32 (the tuning loop's
    precision) at two states of the closed loop's first step: the gradient
    of a weighted sum of the torques with respect to the state and the
    references is finite and equals the float64 one. The polished point is
    kept, so the ADMM solution's cotangent is zero; its implicit
    derivative's active-set KKT solve had NaN coefficients in float32 (dual
    block regularised by 1e-6, see ``jaxmpc.qp.kkt.active_factor``), and
    0 * NaN reached the gradient."""
    weights = np.linspace(-1.0, 1.0, 12)

    def gradient(dtype):
        model, q, v, command = _standing_inputs(dtype)
        params_d = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), params)

        def loss(q, v, command):
            out = wbc.control(model, params_d, q, v, command, jnp.asarray(Q_POSTURE, dtype))
            return jnp.dot(jnp.asarray(weights, dtype), out.torques), out.polished

        return jax.jit(jax.vmap(jax.grad(loss, argnums=(0, 1, 2), has_aux=True)))(q, v, command)

    g32, polished = gradient(jnp.float32)
    g64, _ = gradient(jnp.float64)
    assert np.all(np.asarray(polished))
    for a, b in zip(jax.tree_util.tree_leaves(g32), jax.tree_util.tree_leaves(g64)):
        a, b = np.asarray(a, np.float64).reshape(2, -1), np.asarray(b).reshape(2, -1)
        assert np.all(np.isfinite(a))
        scale = np.linalg.norm(b, axis=1) + 1e-3
        np.testing.assert_array_less(np.linalg.norm(a - b, axis=1), 1e-3 * scale)


@pytest.mark.skipif("JAXMPC_TSID_PYTHON" not in os.environ, reason="set JAXMPC_TSID_PYTHON to a python with tsid")
def test_torques_match_tsid_itself(batch_output, cases, gains, tmp_path):
    """The same cases solved by TSID (run in its own environment)."""
    path_in, path_out = tmp_path / "cases.npz", tmp_path / "tsid.npz"
    ref.save_cases(path_in, cases, gains, rbd.solo12_urdf_path())
    script = os.path.join(os.path.dirname(__file__), "tsid_reference.py")
    subprocess.run([os.environ["JAXMPC_TSID_PYTHON"], script, str(path_in), str(path_out)], check=True)
    tsid_out = np.load(path_out)
    assert np.all(tsid_out["status"] == 0)
    np.testing.assert_allclose(np.asarray(batch_output.qp_torques), tsid_out["tau"], rtol=0, atol=1e-6)


def test_polish_rejects_an_infeasible_problem(build, polish, params, cases):
    """With 1 mN m of torque the legs cannot carry the robot: no polished point
    passes the checks."""
    case = next(c for c in cases if c["stance"].all())
    weak = params.replace(torque_limit=jnp.asarray(1e-3, jnp.float64))
    problem = build(weak, jnp.asarray(case["q"]), jnp.asarray(case["v"]), to_command(case))
    _, _, ok = polish(problem, jnp.zeros(wbc.N_VARIABLES), jnp.zeros(wbc.N_ROWS))
    assert not bool(ok)


def test_polish_gradient_matches_finite_differences(build, params, cases, batch_output):
    """Reverse-mode derivative of the polished torques with respect to the
    QP's cost and bounds (what the force references, states and gains feed)
    equals central differences; the active set is that of the start point
    (the controller's solution of a case with active inequality rows)."""
    multipliers = np.abs(np.asarray(batch_output.qp_y)[:, wbc.FRICTION_ROWS.start :])
    k = int(np.argmax(np.any(multipliers > 1e-9, axis=1)))
    assert np.any(multipliers[k] > 1e-9)
    case = cases[k]
    problem = build(params, jnp.asarray(case["q"]), jnp.asarray(case["v"]), to_command(case))
    start, y_start = batch_output.qp_x[k], batch_output.qp_y[k]
    weights = jnp.linspace(-1.0, 1.0, 12)

    def loss(c, l, u):
        p = problem.replace(c=c, l=l, u=u)
        z, _, _ = wbc.polish(p, start, y_start)
        return weights @ wbc.decode(p, z)[2]

    grads = jax.jit(jax.grad(loss, argnums=(0, 1, 2)))(problem.c, problem.l, problem.u)
    assert all(np.all(np.isfinite(np.asarray(g))) for g in grads)
    value = jax.jit(loss)
    rng = np.random.default_rng(3)
    finite_rows = np.isfinite(np.asarray(problem.l)) & np.isfinite(np.asarray(problem.u))
    data = (problem.c, problem.l, problem.u)
    eps = 1e-6
    for i, (x, g) in enumerate(zip(data, grads)):
        d = jnp.asarray(rng.normal(size=x.shape) * (finite_rows if i else 1.0))
        plus = [x + eps * d if j == i else y for j, y in enumerate(data)]
        minus = [x - eps * d if j == i else y for j, y in enumerate(data)]
        fd = (value(*plus) - value(*minus)) / (2 * eps)
        np.testing.assert_allclose(float(jnp.vdot(g, d)), float(fd), rtol=1e-6, atol=1e-8)


def test_damping_torques(params):
    v = jnp.concatenate([jnp.zeros(6), jnp.array([1.0, -2.0, 1e3, -1e3, jnp.nan, jnp.inf] + [0.5] * 6)])
    tau = np.asarray(wbc.damping_torques(params, v))
    kd, lim = float(params.safety_damping), float(params.torque_limit)
    expected = np.clip(-kd * np.array([1.0, -2.0, 1e3, -1e3, 0.0, 0.0] + [0.5] * 6), -lim, lim)
    np.testing.assert_array_equal(tau, expected)


def test_safety_reasons(params):
    q = jnp.concatenate([jnp.zeros(6), jnp.ones(1), jnp.asarray(Q_POSTURE)])
    v = jnp.zeros(18)
    tau = jnp.zeros(12)
    none = jnp.zeros(12, bool)

    def reasons(q=q, v=v, finite=True, tau=tau, saturated=none, solved=True):
        return int(wbc.safety_reasons(params, q, v, jnp.asarray(finite), tau, saturated, jnp.asarray(solved)))

    assert reasons() == 0
    assert reasons(finite=False) == wbc.SAFETY_NONFINITE
    assert reasons(tau=tau.at[3].set(jnp.nan)) == wbc.SAFETY_NONFINITE
    limits = np.tile(np.asarray(params.safety_q_limit), 4)
    for j in range(12):
        assert reasons(q=q.at[7 + j].set(limits[j] + 1e-3)) == wbc.SAFETY_Q_LIMIT
        assert reasons(q=q.at[7 + j].set(-limits[j] + 1e-3)) == 0
    assert reasons(v=v.at[6 + 5].set(-100.5)) == wbc.SAFETY_V_LIMIT
    assert reasons(v=v.at[2].set(500.0)) == 0
    assert reasons(saturated=none.at[4].set(True)) == 0
    assert reasons(saturated=none.at[4].set(True).at[9].set(True)) == wbc.SAFETY_SATURATION
    assert reasons(solved=False) == wbc.SAFETY_QP_FAILED
    both = reasons(v=v.at[6].set(101.0), saturated=none.at[0].set(True).at[1].set(True))
    assert both == wbc.SAFETY_V_LIMIT | wbc.SAFETY_SATURATION


def test_nan_robot_is_flagged_and_isolated(batched_control, batch_inputs, batch_output, params):
    """A NaN state for one robot of 64 flags it (damping torques) and leaves
    the other 63 outputs bit-identical."""
    q, v, command = batch_inputs
    k = 17
    out = jax.block_until_ready(batched_control(q.at[k, 9].set(jnp.nan), v.at[k, 2].set(jnp.nan), command))
    assert bool(out.safety[k])
    assert int(out.safety_reasons[k]) & wbc.SAFETY_NONFINITE
    np.testing.assert_array_equal(np.asarray(out.torques[k]), np.asarray(wbc.damping_torques(params, v[k])))
    others = np.arange(BATCH) != k
    for name in ("torques", "qp_torques", "accelerations", "forces", "qp_status", "polished", "safety_reasons"):
        got, expected = np.asarray(getattr(out, name)), np.asarray(getattr(batch_output, name))
        np.testing.assert_array_equal(got[others], expected[others])


def test_limits_switch_to_damping(batched_control, batch_inputs, batch_output, params):
    """A knee beyond its 3.14 rad bound or a joint speed beyond 100 rad/s
    flags that robot, which gets the damping torques; the others are unchanged."""
    q, v, command = batch_inputs
    q = q.at[5, 7 + 8].set(3.2)
    v = v.at[6, 6 + 1].set(-150.0)
    out = jax.block_until_ready(batched_control(q, v, command))
    assert int(out.safety_reasons[5]) & wbc.SAFETY_Q_LIMIT
    assert int(out.safety_reasons[6]) & wbc.SAFETY_V_LIMIT
    for k in (5, 6):
        np.testing.assert_array_equal(np.asarray(out.torques[k]), np.asarray(wbc.damping_torques(params, v[k])))
    others = np.ones(BATCH, bool)
    others[[5, 6]] = False
    np.testing.assert_array_equal(np.asarray(out.torques)[others], np.asarray(batch_output.torques)[others])


def test_standing_still_in_mujoco(model, params):
    """Four feet down, f_ref = m g / 4 each: the robot stays put for 2 s of
    CPU MuJoCo (1 ms steps), base drift under 1 mm.

    MuJoCo's soft contacts let the feet sink about 3 mm below the keyframe's
    touching pose, so the robot is first brought to rest (1.5 s) by the same
    controller with the force weight lowered to the posture weight, feet
    anchored where they are. The hold then uses the default weights with the
    feet anchored at their positions at its start. (With constant force
    references and no MPC, the default 50:1 force/posture weighting leaves a
    slowly unstable pitch/surge mode, growth about e^{2.4 t} in a rigid-contact
    simulation of the same model; from rest it stays far below 1 mm in 2 s.)
    Each step warm-starts the ADMM from the previous one.
    """
    import mujoco

    from sims import solo12

    mj = solo12.build_model()
    data = mujoco.MjData(mj)
    mujoco.mj_resetDataKeyframe(mj, data, mj.key("standing").id)
    mujoco.mj_forward(mj, data)
    weight = rbd.total_mass(model) * 9.81
    zeros = jnp.zeros((4, 3))

    @jax.jit
    def step(p, qpos, qvel, anchors, hold, warm):
        q, v = rbd.from_mujoco(qpos, qvel)
        feet = jnp.where(hold, anchors, rbd.frame_placement(model, q, FOOT_FRAMES)[1])
        command = wbc.Command(
            contacts=jnp.ones(4),
            forces=zeros.at[:, 2].set(weight / 4),
            contact_positions=feet,
            foot_positions=feet,
            foot_velocities=zeros,
            foot_accelerations=zeros,
        )
        return wbc.control(model, p, q, v, command, jnp.asarray(Q_POSTURE), warm_start=warm), feet

    settle = params.replace(force_weight=params.posture_weight)
    warm = (jnp.zeros(wbc.N_VARIABLES), jnp.zeros(wbc.N_ROWS))
    anchors = zeros
    drift = 0.0
    for k in range(3500):
        hold = k > 1500
        out, feet = step(params if k >= 1500 else settle, data.qpos, data.qvel, anchors, hold, warm)
        assert not bool(out.safety), int(out.safety_reasons)
        if k == 1500:
            anchors, base0 = feet, data.qpos[:3].copy()
        warm = (out.qp_x, out.qp_y)
        data.ctrl[:] = np.asarray(out.torques)
        mujoco.mj_step(mj, data)
        if hold:
            drift = max(drift, float(np.linalg.norm(data.qpos[:3] - base0)))
    assert drift < 1e-3, drift


def test_control_gradient_matches_finite_differences(model, params, cases, batch_output):
    """Reverse-mode derivative of the controller's torques with respect to the force
    references and a gain, through the active-set solve (warm-started from the solution, so no
    ADMM) and through a cold start that needs the ADMM, equals central differences."""
    multipliers = np.abs(np.asarray(batch_output.qp_y)[:, wbc.FRICTION_ROWS.start :])
    iterations = np.asarray(batch_output.qp_iterations)
    active = int(np.argmax(np.any(multipliers > 1e-9, axis=1)))
    cold = int(np.argmax(iterations > 0))
    assert np.any(multipliers[active] > 1e-9) and iterations[cold] > 0
    weights = jnp.linspace(-1.0, 1.0, 12)
    for k, warm in ((active, (batch_output.qp_x[active], batch_output.qp_y[active])), (cold, None)):
        case = cases[k]
        q, v, command = jnp.asarray(case["q"]), jnp.asarray(case["v"]), to_command(case)

        def loss(forces, kp):
            p = params.replace(posture_kp=kp)
            out = wbc.control(model, p, q, v, command.replace(forces=forces), jnp.asarray(Q_POSTURE), warm_start=warm)
            return weights @ out.qp_torques

        out = wbc.control(model, params, q, v, command, jnp.asarray(Q_POSTURE), warm_start=warm)
        assert (int(out.qp_iterations) == 0) == (warm is not None) and bool(out.polished)
        g_f, g_kp = jax.jit(jax.grad(loss, argnums=(0, 1)))(command.forces, params.posture_kp)
        assert np.all(np.isfinite(np.asarray(g_f))) and np.isfinite(float(g_kp))
        value = jax.jit(loss)
        d = jnp.asarray(np.random.default_rng(k).normal(size=(4, 3)))
        eps = 1e-6
        fd = (value(command.forces + eps * d, params.posture_kp) - value(command.forces - eps * d, params.posture_kp))
        np.testing.assert_allclose(float(jnp.vdot(g_f, d)), float(fd) / (2 * eps), rtol=1e-6, atol=1e-8)
        fd = (value(command.forces, params.posture_kp + eps) - value(command.forces, params.posture_kp - eps))
        np.testing.assert_allclose(float(g_kp), float(fd) / (2 * eps), rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("name, failed", [("SOLVED_INACCURATE", False), ("MAX_ITER", True)])
def test_an_inaccurate_admm_solution_is_used_and_max_iter_is_not(params, monkeypatch, name, failed):
    """The ADMM fallback's status decides when the polish fails: SOLVED_INACCURATE (within ten
    times the tolerances) keeps the QP's torques, as the MPC keeps its forces; MAX_ITER hands
    over to the damping controller."""
    from jaxmpc import qp
    from jaxmpc.qp import status

    code = getattr(status, name)
    solve = qp.solve
    monkeypatch.setattr(wbc, "WARM_ROUNDS", 0)
    monkeypatch.setattr(wbc, "polish", lambda problem, z, y: (z, y, jnp.zeros((), bool)))
    monkeypatch.setattr(qp, "solve", lambda *a, **k: solve(*a, **k).replace(status=jnp.asarray(code, jnp.int32)))
    model, q, v, command = _standing_inputs(jnp.float64)
    one = jax.tree_util.tree_map(lambda x: x[0], command)
    out = wbc.control(model, params, q[0], v[0], one, jnp.asarray(Q_POSTURE))
    assert int(out.qp_status) == code and not bool(out.polished)
    assert bool(out.safety_reasons & wbc.SAFETY_QP_FAILED) == failed


def test_run_if_keeps_its_branch_inside_the_loop():
    """The fallback's one-trip loop must not be emptied by XLA's loop-invariant code motion: a branch
    hoisted out of the loop runs at every control step (the ADMM fallback did under ``vmap``, 898
    against 340 us a step in the one-robot MJX loop). The branch's products and factorisation stay out
    of the entry computation, and the result is the branch's where the predicate holds."""

    def branch(a, b):
        return jnp.linalg.solve(a @ a.T + jnp.eye(a.shape[-1]), b)

    def f(pred, a, b):
        return wbc._run_if(pred, branch, (a, b), jnp.zeros_like(b))

    a = jnp.arange(16.0).reshape(4, 4) / 16
    for fn, args in ((f, (jnp.asarray(True), a, jnp.ones(4))),
                     (jax.vmap(f), (jnp.asarray([False, True]), jnp.stack([a, a.T]), jnp.ones((2, 4))))):
        compiled = jax.jit(fn).lower(*args).compile()
        text = compiled.as_text()
        entry = text[text.index("ENTRY"):]
        entry = entry[: entry.index("\n}")]
        assert " dot(" in text and " dot(" not in entry and "custom-call(" not in entry
        expected = jnp.where(args[0][..., None], jnp.vectorize(branch, signature="(n,n),(n)->(n)")(*args[1:]), 0.0)
        np.testing.assert_allclose(compiled(*args), expected, rtol=1e-6)


def test_lapack_active_set_solves_match_the_loops(model, params, cases, batch_output):
    """WBCParams.lapack (one robot, no vmap) gives the loops' torques, status and gradient; a cold start
    that needs the ADMM is UNSOLVED with either when the fallback is off."""
    weights = jnp.linspace(-1.0, 1.0, 12)
    for k in range(3):
        case = cases[k]
        q, v, command = jnp.asarray(case["q"]), jnp.asarray(case["v"]), to_command(case)
        warm = (batch_output.qp_x[k], batch_output.qp_y[k])

        def loss(forces, lapack, warm):
            p = params.replace(admm_fallback=False, lapack=lapack)
            out = wbc.control(model, p, q, v, command.replace(forces=forces), jnp.asarray(Q_POSTURE), warm_start=warm)
            return weights @ out.qp_torques, out

        run = jax.jit(jax.value_and_grad(loss, has_aux=True), static_argnums=1)
        (_, loops), g_loops = run(command.forces, False, warm)
        (_, lapack), g_lapack = run(command.forces, True, warm)
        assert int(lapack.qp_status) == int(loops.qp_status) == wbc.qp_status.SOLVED
        np.testing.assert_allclose(lapack.torques, loops.torques, rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(g_lapack, g_loops, rtol=1e-7, atol=1e-9)
    cold = int(np.argmax(np.asarray(batch_output.qp_iterations) > 0))
    case = cases[cold]
    for lapack in (False, True):
        out = wbc.control(model, params.replace(admm_fallback=False, lapack=lapack), jnp.asarray(case["q"]),
                          jnp.asarray(case["v"]), to_command(case), jnp.asarray(Q_POSTURE))
        assert int(out.qp_status) == wbc.qp_status.UNSOLVED
