"""Tests of the centroidal MPC QP (seed sections 6-9).

References: the seed's equations written out again here with numpy, Pinocchio
for the robot's mass and inertia, and OSQP on the seed's own matrices.
"""

import functools

import numpy as np
import osqp
import pinocchio as pin
import pytest
import scipy.sparse as sp

import jax
import jax.numpy as jnp

from jaxmpc import assets
from jaxmpc import centroidal as C
from jaxmpc.params import FOOT_FRAMES, STANDING_JOINTS, FootstepParams, MPCParams, Params, RobotConstants, Timing
from jaxmpc.benchmarks.problems import sample_problems
from jaxmpc.rbd.model import STANDARD_GRAVITY

DT = 0.02
N = 16

seed_qp = jax.jit(C.seed_qp)
condensed_qp = jax.jit(C.condensed_qp)
rollout = jax.jit(C.rollout)


@pytest.fixture(scope="module")
def robot():
    """Mass, inertia, feet and CoM height of Solo12 at the standing pose, from Pinocchio."""
    model = pin.buildModelFromUrdf(assets.solo12_urdf_path(), pin.JointModelFreeFlyer())
    data = model.createData()
    q = np.concatenate([[0, 0, 0, 0, 0, 0, 1.0], STANDING_JOINTS])
    pin.ccrba(model, data, q, np.zeros(model.nv))
    pin.framesForwardKinematics(model, data, q)
    feet = np.stack([data.oMf[model.getFrameId(name)].translation for name in FOOT_FRAMES])
    com = pin.centerOfMass(model, data, q)
    ground = feet[:, 2].mean()
    feet_local = feet - np.array([com[0], com[1], ground])
    return dict(
        mass=float(data.Ig.mass),
        inertia=np.array(data.Ig.inertia),
        feet=feet_local,
        height=float(com[2] - ground),
    )


def np_skew(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def np_rz(yaw):
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def walking_problem(robot, n, rng, wz=0.3, vx=0.5, contacts=None):
    """A walking-trot-like problem with the reference of eq. 47 and perturbed state."""
    h = robot["height"]
    k = np.arange(1, n + 1) * DT
    yaw = wz * k
    x_ref = np.zeros((n, 12))
    x_ref[:, 0] = vx * np.sin(yaw) / wz
    x_ref[:, 1] = -vx * (np.cos(yaw) - 1) / wz
    x_ref[:, 2] = h
    x_ref[:, 5] = yaw
    x_ref[:, 6] = vx * np.cos(yaw)
    x_ref[:, 7] = vx * np.sin(yaw)
    x_ref[:, 11] = wz
    x0 = np.zeros(12)
    x0[:5] = [0.01, -0.005, h - 0.004, 0.02, -0.01]
    x0[6:] = [vx - 0.05, 0.02, -0.01, 0.1, -0.05, wz - 0.05]
    if contacts is None:
        half = n // 2
        phase = np.array([[1, 0, 0, 1]] * (half - 1) + [[1, 1, 1, 1]] + [[0, 1, 1, 0]] * (half - 1) + [[1, 1, 1, 1]])
        contacts = phase[:n]
    footholds = np.tile(robot["feet"], (n, 1, 1)) + rng.normal(scale=0.02, size=(n, 4, 3)) * [1, 1, 0]
    return C.make_problem(x0, x_ref, footholds, contacts, robot["mass"], robot["inertia"], DT)


def osqp_solve(P, q, A, l, u, eps=1e-10):
    solver = osqp.OSQP()
    solver.setup(
        sp.csc_matrix(np.asarray(P)),
        np.asarray(q),
        sp.csc_matrix(np.asarray(A)),
        np.asarray(l),
        np.asarray(u),
        eps_abs=eps,
        eps_rel=eps,
        max_iter=500000,
        polishing=True,
        verbose=False,
    )
    res = solver.solve(raise_error=False)
    assert res.info.status == "solved"
    return res.x


def test_seed_matrices_three_step_layout(robot):
    """The seed's 3-step example: the block layout of eqs. 71, 72, 77 and the
    blocks of eqs. 73, 75, 76, 78, 81, written out again here."""
    rng = np.random.default_rng(0)
    n = 3
    contacts = np.array([[1, 0, 0, 1], [1, 1, 1, 1], [0, 1, 1, 0]])
    prob = walking_problem(robot, n, rng, contacts=contacts)
    params = MPCParams(mu=0.7, f_max=30.0, force_weight=2e-5)
    seed = seed_qp(prob, params)
    P, Q, M, N, L, K = (np.asarray(v) for v in (seed.P, seed.Q, seed.M, seed.N, seed.L, seed.K))
    assert P.shape == (72, 72) and Q.shape == (72,)
    assert M.shape == (72, 72) and N.shape == (72,)
    assert L.shape == (60, 72) and K.shape == (60,)

    x0, x_ref = np.asarray(prob.x0), np.asarray(prob.x_ref)
    feet = np.asarray(prob.footholds)
    A = np.eye(12)
    A[:6, 6:] = DT * np.eye(6)
    g = np.zeros(12)
    g[8] = -9.81 * DT
    centres = [x0[:3], x_ref[0, :3], x_ref[1, :3]]
    yaws = [x0[5], x_ref[0, 5], x_ref[1, 5]]
    B, E = [], []
    for k in range(n):
        inertia = np_rz(yaws[k]) @ robot["inertia"] @ np_rz(yaws[k]).T
        b = np.zeros((12, 12))
        for i in range(4):
            b[6:9, 3 * i : 3 * i + 3] = DT * np.eye(3) / robot["mass"]
            b[9:, 3 * i : 3 * i + 3] = DT * np.linalg.solve(inertia, np_skew(feet[k, i] - centres[k]))
        B.append(b)
        E.append(np.kron(np.diag(1.0 - contacts[k]), np.eye(3)))

    def block(mat, r, c, rows=12):
        return mat[rows * r : rows * (r + 1), 12 * c : 12 * (c + 1)]

    zero = np.zeros((12, 12))
    expected_m = [
        [-np.eye(12), zero, zero, B[0], zero, zero],
        [A, -np.eye(12), zero, zero, B[1], zero],
        [zero, A, -np.eye(12), zero, zero, B[2]],
        [zero, zero, zero, E[0], zero, zero],
        [zero, zero, zero, zero, E[1], zero],
        [zero, zero, zero, zero, zero, E[2]],
    ]
    for r in range(6):
        for c in range(6):
            np.testing.assert_allclose(block(M, r, c), expected_m[r][c], atol=1e-13, err_msg=f"M block {r},{c}")

    D = np.kron(np.eye(3), np.eye(12)) - np.kron(np.eye(3, k=-1), A)
    expected_n = np.concatenate([np.tile(-g, 3), np.zeros(36)])
    expected_n[:12] += -A @ x0
    expected_n[:36] += D @ x_ref.reshape(-1)
    np.testing.assert_allclose(N, expected_n, atol=1e-13)

    G = np.array([[1, 0, -0.7], [-1, 0, -0.7], [0, 1, -0.7], [0, -1, -0.7], [0, 0, -1]])
    F_mu = np.kron(np.eye(4), G)
    for r in range(3):
        for c in range(6):
            expected = F_mu if c == 3 + r else np.zeros((20, 12))
            np.testing.assert_allclose(block(L, r, c, rows=20), expected, atol=0, err_msg=f"L block {r},{c}")
    np.testing.assert_array_equal(K, 0.0)
    expected_lower = np.full(60, -np.inf)
    expected_lower[4::5] = -30.0
    np.testing.assert_array_equal(np.asarray(seed.K_lower), expected_lower)

    w = np.asarray(params.state_weights)
    np.testing.assert_allclose(P, np.diag(np.concatenate([np.tile(w, 3), np.full(36, 2e-5)])), atol=0)
    np.testing.assert_array_equal(Q, 0.0)


def test_rollout_satisfies_seed_equalities(robot):
    """States from eq. 67 under forces that are zero on swing feet satisfy M x = N."""
    rng = np.random.default_rng(1)
    n = N
    prob = walking_problem(robot, n, rng)
    seed = seed_qp(prob, MPCParams())
    forces = rng.normal(size=(n, 4, 3)) * np.asarray(prob.contacts)[..., None]
    states = np.asarray(rollout(prob, jnp.asarray(forces)))
    x = np.concatenate([(states - np.asarray(prob.x_ref)).reshape(-1), forces.reshape(-1)])
    np.testing.assert_allclose(np.asarray(seed.M) @ x, np.asarray(seed.N), atol=1e-12)


def test_condensed_objective_equals_seed_objective(robot):
    rng = np.random.default_rng(2)
    n = N
    prob = walking_problem(robot, n, rng)
    params = MPCParams()
    seed = seed_qp(prob, params)
    cond = condensed_qp(prob, params)
    for _ in range(3):
        forces = rng.normal(scale=5.0, size=(n, 4, 3)) * np.asarray(prob.contacts)[..., None]
        states = np.asarray(rollout(prob, jnp.asarray(forces))) - np.asarray(prob.x_ref)
        x = np.concatenate([states.reshape(-1), forces.reshape(-1)])
        f = forces.reshape(-1)
        seed_cost = 0.5 * x @ np.asarray(seed.P) @ x + np.asarray(seed.Q) @ x
        cond_cost = 0.5 * f @ np.asarray(cond.H) @ f + np.asarray(cond.q) @ f + float(cond.constant)
        np.testing.assert_allclose(cond_cost, seed_cost, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(cond.H), np.asarray(cond.H).T, atol=1e-15)


def test_condensed_solution_equals_seed_solution(robot):
    """OSQP on the seed's matrices and on the condensed form: same forces (float64)."""
    rng = np.random.default_rng(3)
    n = N
    prob = walking_problem(robot, n, rng)
    params = MPCParams()
    x_seed = osqp_solve(*C.seed_qp_stacked(seed_qp(prob, params)))
    cond = condensed_qp(prob, params)
    f_cond = osqp_solve(cond.H, cond.q, cond.A, cond.l, cond.u)
    f_seed = x_seed[12 * n :]
    assert np.linalg.norm(f_cond - f_seed) <= 1e-6 * np.linalg.norm(f_seed)
    states = np.asarray(rollout(prob, jnp.asarray(f_cond.reshape(n, 4, 3))))
    np.testing.assert_allclose(states - np.asarray(prob.x_ref), x_seed[: 12 * n].reshape(n, 12), atol=1e-7)


def test_builders_are_differentiable(robot):
    """grad of the condensed QP data through weights, mu and state: finite and
    equal to central finite differences."""
    rng = np.random.default_rng(4)
    n = N
    prob = walking_problem(robot, n, rng)
    direction = rng.normal(size=(n * 12,))

    def scalar(weights, x0):
        cond = condensed_qp(prob.replace(x0=x0), MPCParams(state_weights=weights))
        return direction @ cond.H @ direction + cond.q @ direction + cond.constant

    scalar = jax.jit(scalar)
    weights = MPCParams().state_weights
    grads = jax.jit(jax.grad(scalar, argnums=(0, 1)))(weights, prob.x0)
    eps = 1e-6
    for arg, grad in zip((0, 1), grads):
        base = (weights, prob.x0)
        assert np.all(np.isfinite(np.asarray(grad)))
        for i in range(12):
            plus = [*base]
            minus = [*base]
            plus[arg] = base[arg].at[i].add(eps)
            minus[arg] = base[arg].at[i].add(-eps)
            fd = (scalar(*plus) - scalar(*minus)) / (2 * eps)
            np.testing.assert_allclose(grad[i], fd, rtol=1e-5, atol=1e-8)


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(x0=np.zeros(11)), "x0"),
        (dict(x_ref=np.zeros((4, 11))), "x_ref"),
        (dict(footholds=np.zeros((4, 4, 2))), "footholds"),
        (dict(contacts=np.ones((3, 4))), "contacts"),
        (dict(inertia=np.eye(2)), "inertia"),
        (dict(dt=0.0), "dt"),
    ],
)
def test_make_problem_rejects_bad_input(change, match):
    args = dict(
        x0=np.zeros(12),
        x_ref=np.zeros((4, 12)),
        footholds=np.zeros((4, 4, 3)),
        contacts=np.ones((4, 4)),
        mass=2.5,
        inertia=np.eye(3),
        dt=DT,
    )
    args.update(change)
    with pytest.raises(ValueError, match=match):
        C.make_problem(**args)


def test_skew_and_friction_pyramid():
    rng = np.random.default_rng(9)
    v, w = rng.normal(size=(2, 5, 3))
    np.testing.assert_allclose(np.einsum("kij,kj->ki", np.asarray(C.skew(jnp.asarray(v))), w), np.cross(v, w))
    G = np.asarray(C.friction_pyramid(0.6))
    f = rng.normal(size=(200, 3))
    inside = (np.abs(f[:, 0]) <= 0.6 * f[:, 2]) & (np.abs(f[:, 1]) <= 0.6 * f[:, 2])
    np.testing.assert_array_equal(np.all(f @ G.T <= 0, axis=1), inside)


def test_initial_solution_carries_the_weight(robot):
    rng = np.random.default_rng(5)
    prob = walking_problem(robot, N, rng)
    sol = C.initial_solution(prob)
    forces = np.asarray(sol.x).reshape(N, 4, 3)
    np.testing.assert_allclose(forces[..., 2].sum(-1), robot["mass"] * STANDARD_GRAVITY, rtol=1e-12)
    np.testing.assert_array_equal(forces[..., 2][np.asarray(prob.contacts) == 0], 0.0)
    np.testing.assert_array_equal(forces[..., :2], 0.0)
    np.testing.assert_array_equal(np.asarray(sol.y), 0.0)


def test_shift_solution_moves_one_step():
    x = jnp.arange(N * 12.0)
    y = -jnp.arange(N * 20.0)
    shifted = C.shift_solution(C.Solution(x=x, y=y), N)
    xs, ys = np.asarray(shifted.x).reshape(N, 12), np.asarray(shifted.y).reshape(N, 20)
    np.testing.assert_array_equal(xs[:-1], np.asarray(x).reshape(N, 12)[1:])
    np.testing.assert_array_equal(xs[-1], np.asarray(x).reshape(N, 12)[-1])
    np.testing.assert_array_equal(ys[:-1], np.asarray(y).reshape(N, 20)[1:])
    np.testing.assert_array_equal(ys[-1], np.asarray(y).reshape(N, 20)[-1])



def test_the_warm_start_hands_on_the_solvers_rho(robot):
    """A call starts from the warm start's rho and hands on the one it ended with: the same
    iterates as the solver started at that rho; the shift keeps it; the first warm start has
    the solver's default."""
    from jaxmpc import qp
    from jaxmpc.qp.settings import RHO_MAX, RHO_MIN

    rng = np.random.default_rng(8)
    prob = walking_problem(robot, N, rng)
    params = MPCParams()
    first = C.initial_solution(prob)
    assert float(first.rho) == float(qp.Settings().rho)
    result = C.solve(prob, params, first)
    rho = float(result.solution.rho)
    assert RHO_MIN <= rho <= RHO_MAX and rho != float(first.rho)
    assert float(C.shift_solution(result.solution, N).rho) == rho
    for start in (1e-3, 3.0):
        warm = first.replace(rho=jnp.asarray(start))
        ours = C.solve(prob, params, warm)
        given = C.solve(prob, params, first.replace(rho=None), rho=start)
        np.testing.assert_array_equal(np.asarray(ours.forces), np.asarray(given.forces))
        assert int(ours.iterations) == int(given.iterations)
        np.testing.assert_allclose(float(ours.solution.rho), float(given.solution.rho))


# ---- the solve path: one compiled batch of eight problems ---------------------------------------

EPS = 1e-9
BATCH = 8


@jax.jit
def solve8(problems, params, warm):
    return C.solve_batch(problems, params, warm, eps_abs=EPS, eps_rel=EPS, max_iter=4000)


def batched_params(mu, f_max, state_weights=None, force_weight=None):
    weights = np.tile(np.asarray(MPCParams().state_weights), (BATCH, 1)) if state_weights is None else state_weights
    force_weight = np.full(BATCH, MPCParams().force_weight) if force_weight is None else force_weight
    return MPCParams(
        state_weights=jnp.asarray(weights),
        force_weight=jnp.asarray(force_weight, jnp.float64),
        mu=jnp.asarray(mu, jnp.float64),
        f_max=jnp.asarray(f_max, jnp.float64),
    )


def member(params, i):
    return jax.tree_util.tree_map(lambda a: a[i], params)


def _stack(problems):
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *problems)


def standing_problem(robot, contacts, x0=None):
    h = robot["height"]
    if x0 is None:
        x0 = np.zeros(12)
        x0[2] = h
    x_ref = np.zeros((N, 12))
    x_ref[:, 2] = h
    return C.make_problem(
        x0, x_ref, np.tile(robot["feet"], (N, 1, 1)), np.tile(contacts, (N, 1)), robot["mass"], robot["inertia"], DT
    )


@pytest.fixture(scope="module")
def batch(robot):
    """Eight problems solved in one batch; members:

    0 four feet, motionless; 1 trot phase FL+HR for the whole horizon, base on
    the diagonal; 2-4 walking trots turning at random yaw rates (mu 0.9, 0.5,
    0.7; member 4 with the later weights of the original, REFERENCE.md
    section 2) in a yawed local frame; 5 four feet with f_max below m g / 4; 6 a
    negative f_max; 7 a NaN in the measured state.
    """
    rng = np.random.default_rng(7)
    weight = robot["mass"] * STANDARD_GRAVITY
    x_nan = np.zeros(12)
    x_nan[2] = robot["height"]
    x_nan[6] = np.nan
    walking = [
        walking_problem(robot, N, rng, wz=w).replace(rotation=jnp.asarray(np_rz(rng.uniform(-np.pi, np.pi))))
        for w in rng.uniform(-0.5, 0.5, 3)
    ]
    problems = [
        standing_problem(robot, [1, 1, 1, 1]),
        standing_problem(robot, [1, 0, 0, 1]),
        *walking,
        standing_problem(robot, [1, 1, 1, 1]),
        standing_problem(robot, [1, 1, 1, 1]),
        standing_problem(robot, [1, 1, 1, 1], x0=x_nan),
    ]
    mu = np.array([0.9, 0.9, 0.9, 0.5, 0.7, 0.9, 0.9, 0.9])
    f_max = np.array([25.0, 25.0, 25.0, 25.0, 25.0, 0.9 * weight / 4, -1.0, 25.0])
    weights = np.tile(np.asarray(MPCParams().state_weights), (BATCH, 1))
    weights[4] = [2, 2, 10, 0.25, 0.25, 10, 0.2, 0.2, 0.2, 0, 0, 0.3]
    force_weight = np.full(BATCH, 1e-5)
    force_weight[4] = 1e-4
    params = batched_params(mu, f_max, weights, force_weight)
    problems = _stack(problems)
    warm = jax.vmap(C.initial_solution)(problems)
    result = solve8(problems, params, warm)
    return dict(problems=problems, params=params, mu=mu, f_max=f_max, warm=warm, result=result, weight=weight)


def test_four_stance_motionless_carries_a_quarter_of_the_weight_each(batch):
    r = batch["result"]
    assert int(r.status[0]) == C.qp.SOLVED and not bool(r.fallback[0])
    f0 = np.asarray(r.f0_local[0])
    np.testing.assert_allclose(f0[:, 2], batch["weight"] / 4, atol=1e-3)
    np.testing.assert_allclose(f0[:, :2], 0.0, atol=1e-6)


def test_trot_phase_keeps_the_height(batch, robot):
    r = batch["result"]
    assert int(r.status[1]) == C.qp.SOLVED and not bool(r.fallback[1])
    z = np.asarray(r.trajectory[1, :, 2])
    assert np.max(np.abs(z - robot["height"])) < 1e-3
    np.testing.assert_allclose(np.asarray(r.f0_local[1])[[0, 3], 2].sum(), batch["weight"], rtol=1e-3)


def test_swing_feet_get_exactly_zero_force(batch):
    forces = np.asarray(batch["result"].forces)
    swing = np.asarray(batch["problems"].contacts) == 0
    assert swing.any()
    assert np.all(forces[swing] == 0.0)


def test_forces_within_friction_pyramid_and_bounds(batch):
    """Every member, fallbacks included: |fx|, |fy| <= mu fz, 0 <= fz <= f_max."""
    forces = np.asarray(batch["result"].forces)
    assert np.all(np.isfinite(forces))
    mu = batch["mu"][:, None, None]
    f_max = np.maximum(batch["f_max"], 0.0)[:, None, None]
    tol = 1e-6
    fz = forces[..., 2]
    assert np.all(fz >= -tol) and np.all(fz <= f_max + tol)
    assert np.all(np.abs(forces[..., 0]) <= mu * fz + tol)
    assert np.all(np.abs(forces[..., 1]) <= mu * fz + tol)


def test_solutions_match_osqp_on_the_seed_matrices(batch):
    """Members 0-5 against OSQP on the seed's M, N, L, K, P, Q (float64)."""
    r = batch["result"]
    for i in range(6):
        prob = jax.tree_util.tree_map(lambda a: a[i], batch["problems"])
        params = member(batch["params"], i)
        x = osqp_solve(*C.seed_qp_stacked(seed_qp(prob, params)))
        f_ref = x[12 * N :]
        f = np.asarray(r.forces[i]).reshape(-1)
        assert np.linalg.norm(f - f_ref) <= 1e-4 * np.linalg.norm(f_ref), i
        states = x[: 12 * N].reshape(N, 12) + np.asarray(prob.x_ref)
        np.testing.assert_allclose(np.asarray(r.trajectory[i]), states, atol=1e-5)
        np.testing.assert_allclose(np.asarray(r.x1[i]), states[0], atol=1e-5)


def test_world_forces_are_the_local_forces_turned(batch):
    r = batch["result"]
    rot = np.asarray(batch["problems"].rotation)
    np.testing.assert_allclose(np.asarray(r.f0_world), np.einsum("bij,bfj->bfi", rot, np.asarray(r.f0_local)))
    assert not np.allclose(rot[2], np.eye(3))


def test_impossible_requests_are_flagged_and_forces_stay_finite(batch):
    r = batch["result"]
    status, valid, supported = np.asarray(r.status), np.asarray(r.valid), np.asarray(r.supported)
    assert status[5] == C.qp.SOLVED and not supported[5] and not bool(r.fallback[5])
    np.testing.assert_allclose(np.asarray(r.f0_local[5])[:, 2], batch["f_max"][5], rtol=1e-4)
    assert not valid[6] and bool(r.fallback[6])
    assert status[7] == C.qp.NON_FINITE and valid[7] and bool(r.fallback[7])
    np.testing.assert_array_equal(np.asarray(r.forces[7]), np.asarray(batch["warm"].x[7]).reshape(N, 4, 3))
    assert np.all(np.isfinite(np.asarray(r.forces))) and np.all(np.isfinite(np.asarray(r.solution.y)))
    assert np.all(status[:5] == C.qp.SOLVED) and np.all(valid[:6]) and np.all(supported[:5])
    assert not np.any(np.asarray(r.fallback[:6]))


def test_batch_members_do_not_depend_on_each_other(batch):
    perm = np.array([3, 7, 0, 5, 1, 6, 2, 4])
    take = lambda tree: jax.tree_util.tree_map(lambda a: a[perm], tree)
    r = batch["result"]
    again = solve8(take(batch["problems"]), take(batch["params"]), take(batch["warm"]))
    np.testing.assert_allclose(np.asarray(again.forces), np.asarray(r.forces)[perm], rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(np.asarray(again.status), np.asarray(r.status)[perm])


def test_warm_start_from_the_solution_converges_at_once(batch):
    """Restarted from its own solution (and rho), a solve stops at its first or second check
    (25 or 50 iterations; the z iterate is not part of a solution, and at eps 1e-9 one block may
    not restore it), never later than the first solve, at the same forces to the accuracy the
    residuals allow: at eps 1e-9 the seed's w_f = 1e-5 leaves the forces of the walking members
    about 1e-4 N from OSQP's eps 1e-12 optimum along the Hessian's flat directions (member 3:
    1.2e-4 N the first solve, 7.7e-5 N the restart)."""
    r = batch["result"]
    again = solve8(batch["problems"], batch["params"], r.solution)
    solved = np.asarray(r.status) == C.qp.SOLVED
    first, restart = np.asarray(r.iterations)[solved], np.asarray(again.iterations)[solved]
    assert np.all(restart <= np.minimum(first, 2 * C.qp.Settings().check_every))
    assert np.mean(restart < first) > 0.5
    np.testing.assert_allclose(np.asarray(again.forces)[solved], np.asarray(r.forces)[solved], atol=2e-4)


def test_a_solved_inaccurate_iterate_is_kept(batch):
    """At max_iter the solver's iterate can meet ten times the tolerances
    (SOLVED_INACCURATE): its forces are handed on, not the fallback. The
    budget is the iteration count of the same solve at ten times the
    tolerance, so the capped solve ends on the loose solve's iterate."""
    prob = jax.tree_util.tree_map(lambda a: a[2], batch["problems"])
    warm = jax.tree_util.tree_map(lambda a: a[2], batch["warm"])
    params = member(batch["params"], 2)
    loose = jax.jit(lambda p: C.solve(p, params, warm, eps_abs=1e-6, eps_rel=1e-6))(prob)
    assert int(loose.status) == C.qp.SOLVED
    budget = int(loose.iterations)
    capped = jax.jit(lambda p: C.solve(p, params, warm, eps_abs=1e-7, eps_rel=1e-7, max_iter=budget))(prob)
    assert int(capped.status) == C.qp.SOLVED_INACCURATE and int(capped.iterations) == budget
    assert not bool(capped.fallback)
    np.testing.assert_array_equal(np.asarray(capped.forces), np.asarray(loose.forces))
    fallback = np.asarray(warm.x).reshape(N, 4, 3)
    assert np.max(np.abs(np.asarray(capped.forces) - fallback)) > 1.0
    ref = np.asarray(batch["result"].forces[2])
    assert np.linalg.norm(np.asarray(capped.forces) - ref) <= 1e-2 * np.linalg.norm(ref)


def test_sample_problems_are_walking_trots_the_solver_handles(robot):
    shoulders = robot["feet"].T.copy()
    shoulders[2] = 0.0
    constants = RobotConstants(
        mass=jnp.asarray(robot["mass"]),
        inertia=jnp.asarray(robot["inertia"]),
        shoulders=jnp.asarray(shoulders),
        height=jnp.asarray(robot["height"]),
        q0=jnp.zeros(19),
    )
    params = Params(
        timing=Timing(), footsteps=FootstepParams(), swing=None, mpc=None, wbc=None, robot=constants, model=None,
        gait=None
    )
    problems = sample_problems(jax.random.PRNGKey(0), BATCH, params)
    assert problems.x_ref.shape == (BATCH, N, 12) and problems.footholds.shape == (BATCH, N, 4, 3)
    n_stance = np.asarray(problems.contacts).sum(-1)
    assert set(np.unique(n_stance)) == {2.0, 4.0}
    assert len({tuple(c) for c in np.asarray(problems.contacts)[:, 0]}) > 1
    yaw_rates = np.asarray(problems.x_ref[:, 0, 11])
    assert np.all(np.abs(yaw_rates) <= 0.5) and np.ptp(yaw_rates) > 0.1
    np.testing.assert_allclose(np.linalg.norm(np.asarray(problems.x_ref[..., 6:8]), axis=-1), 0.5, rtol=1e-12)
    r = solve8(problems, batched_params(np.full(BATCH, 0.9), np.full(BATCH, 25.0)), jax.vmap(C.initial_solution)(problems))
    assert np.all(np.asarray(r.status) == C.qp.SOLVED) and not np.any(np.asarray(r.fallback))
    assert np.max(np.abs(np.asarray(r.trajectory[..., 2]) - robot["height"])) < 0.02


def test_gradient_through_solve_matches_finite_differences(batch):
    """d(w . f_0)/d(x0, mass) through the solver against central differences of
    the batched solve (walking member 2)."""
    prob = jax.tree_util.tree_map(lambda a: a[2], batch["problems"])
    warm = jax.tree_util.tree_map(lambda a: a[2], batch["warm"])
    weights = jnp.asarray(np.random.default_rng(8).normal(size=(4, 3)))
    params = member(batch["params"], 2)

    def scalar(x0, mass):
        r = C.solve(prob.replace(x0=x0, mass=mass), params, warm, eps_abs=EPS, eps_rel=EPS)
        return jnp.sum(weights * r.f0_local)

    g_x0, g_mass = jax.jit(jax.grad(scalar, argnums=(0, 1)))(prob.x0, prob.mass)
    assert np.all(np.isfinite(np.asarray(g_x0))) and np.isfinite(float(g_mass))
    h = 1e-5
    members = []
    for sign in (1.0, -1.0):
        for i in (2, 6, 9):
            members.append(prob.replace(x0=prob.x0.at[i].add(sign * h)))
        members.append(prob.replace(mass=prob.mass + sign * h))
    r = solve8(_stack(members), _stack([params] * BATCH), _stack([warm] * BATCH))
    values = np.asarray(jnp.sum(weights * r.f0_local, axis=(1, 2)))
    fd = (values[:4] - values[4:]) / (2 * h)
    analytic = np.array([g_x0[2], g_x0[6], g_x0[9], g_mass])
    np.testing.assert_allclose(analytic, fd, rtol=1e-3, atol=1e-3 * np.abs(fd).max())


@functools.partial(jax.jit, static_argnums=3)
def _f0_gradient(prob, params, warm, eps, weights):
    """d(w . f_0)/d(x0, mass) through :func:`C.solve` at tolerance ``eps``."""

    def scalar(x0, mass):
        r = C.solve(prob.replace(x0=x0, mass=mass), params, warm, eps_abs=eps, eps_rel=eps)
        return jnp.sum(weights * r.f0_local)

    return jax.grad(scalar, argnums=(0, 1))(prob.x0, prob.mass)


def test_float32_gradient_through_solve_agrees_with_float64(batch):
    """The walking members' derivatives of the previous test in float32 (the
    tuning loop's precision) at the controller's tolerance 1e-5
    (``MPCParams.eps``) against float64 at 1e-9: finite and within 1e-3,
    relative (measured: 1e-5 to 1e-4). With the dual block of the implicit
    derivative's active-set KKT solve regularised by 1e-6 in float32 it was
    90 % off (member 2, d/dx0)."""
    weights = np.random.default_rng(8).normal(size=(4, 3))
    cast = lambda tree: jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), tree)
    for i in (2, 3, 4):
        prob, warm = (jax.tree_util.tree_map(lambda a: a[i], batch[k]) for k in ("problems", "warm"))
        params = member(batch["params"], i)
        ref = _f0_gradient(prob, params, warm, EPS, jnp.asarray(weights))
        got = _f0_gradient(cast(prob), cast(params), cast(warm), 1e-5, jnp.asarray(weights, jnp.float32))
        for g32, g64 in zip(got, ref):
            assert g32.dtype == jnp.float32 and np.all(np.isfinite(np.asarray(g32)))
            err = np.linalg.norm(np.asarray(g32, np.float64) - np.asarray(g64)) / np.linalg.norm(np.asarray(g64))
            assert err < 1e-3, i


@jax.jit
def solve8_f32(problems, params):
    return C.solve_batch(problems, params, eps_abs=1e-4, eps_rel=1e-4)


def test_float32_batch_agrees_with_float64(batch):
    cast = lambda tree: jax.tree_util.tree_map(lambda a: a.astype(jnp.float32), tree)
    problems = cast(batch["problems"])
    r = solve8_f32(problems, cast(batch["params"]))
    assert r.forces.dtype == jnp.float32 and r.trajectory.dtype == jnp.float32
    assert np.all(np.isfinite(np.asarray(r.forces)))
    np.testing.assert_array_equal(np.asarray(r.status), np.asarray(batch["result"].status))
    ref = batch["result"]
    np.testing.assert_allclose(np.asarray(r.f0_local[:6], np.float64), np.asarray(ref.f0_local[:6]), atol=2e-2)
    for i in range(6):
        prob = jax.tree_util.tree_map(lambda a: a[i], batch["problems"])
        cond = condensed_qp(prob, member(batch["params"], i))
        H, q, c = np.asarray(cond.H), np.asarray(cond.q), float(cond.constant)
        cost = lambda f: 0.5 * f @ H @ f + q @ f + c
        optimum = cost(np.asarray(ref.forces[i]).reshape(-1))
        assert abs(cost(np.asarray(r.forces[i], np.float64).reshape(-1)) - optimum) <= 5e-3 * optimum, i


def test_later_state_weights_are_the_originals_and_hold_the_height_more_stiffly(robot):
    """The named weight sets of jaxmpc.params against REFERENCE.md section 2, and the claim of
    ``later_state_weights``: 1 cm above the reference height, four feet down, the optimum's first
    vertical force (OSQP on the seed matrices) falls below m g more than ten times as much with the
    later weights (6.9 N) as with the seed's (0.18 N)."""
    from jaxmpc import params as P

    np.testing.assert_array_equal(P.STATE_WEIGHTS["later"](), [2, 2, 10, 0.25, 0.25, 10, 0.2, 0.2, 0.2, 0, 0, 0.3])
    np.testing.assert_array_equal(P.STATE_WEIGHTS["seed"](), P.default_state_weights())
    later = P.with_state_weights(P.default_params(dtype=jnp.float64), "later")
    np.testing.assert_array_equal(later.mpc.state_weights, P.later_state_weights())
    with pytest.raises(ValueError, match="unknown MPC state weights 'stiff'; choose one of"):
        P.with_state_weights(later, "stiff")
    assert [P.check_state_weights(name) for name in P.STATE_WEIGHTS] == ["seed", "later"]
    with pytest.raises(ValueError, match="unknown MPC state weights 'stiff'; choose one of seed, later"):
        P.check_state_weights("stiff")
    x0 = np.zeros(12)
    x0[2] = robot["height"] + 0.01
    prob = standing_problem(robot, [1, 1, 1, 1], x0=x0)
    deficit = {}
    for name in ("seed", "later"):
        mpc = MPCParams(state_weights=jnp.asarray(P.STATE_WEIGHTS[name]()), force_weight=1e-5)
        x = osqp_solve(*C.seed_qp_stacked(seed_qp(prob, mpc)))
        deficit[name] = robot["mass"] * STANDARD_GRAVITY - x[12 * N :].reshape(N, 4, 3)[0, :, 2].sum()
    assert deficit["seed"] > 0
    assert deficit["later"] > 10 * deficit["seed"], deficit


def test_the_model_s_gravity_reaches_the_footstep_plan_and_the_mpc():
    """A robot model built with another gravity (``rbd.build_model(gravity=...)``) is what the
    controller's MPC holds up: standing on four feet, the forces carry m g of that model."""
    from jaxmpc import controller, rbd
    from jaxmpc.params import default_params
    from sims import closed_loop

    params = default_params(jnp.float64, gait="static")
    setup = closed_loop.make_setup(params)
    meas = closed_loop.measure(setup.data)
    step = jax.jit(lambda p: controller.mpc_update(p, controller.init_state(p, meas), meas, jnp.zeros(3)).forces)
    for g in (STANDARD_GRAVITY, 3.7):
        p = params.replace(model=rbd.build_model(dtype=jnp.float64, gravity=g))
        forces = np.asarray(step(p))
        np.testing.assert_allclose(forces[:, 2].sum(), float(params.robot.mass) * g, rtol=2e-3)


def test_the_mpc_s_iteration_budget_reaches_its_solve():
    """``MPCParams.max_iter`` caps the controller's ADMM: a cold start that takes more than 25 iterations
    at the default budget stops at 25 with it."""
    from jaxmpc import controller, qp
    from jaxmpc.params import default_params
    from sims import closed_loop

    params = default_params(jnp.float64)
    meas = closed_loop.measure(closed_loop.make_setup(params).data)

    def solve(p):
        state = controller.mpc_update(p, controller.init_state(p, meas), meas, jnp.array([0.3, 0.0, 0.0]))
        return int(state.mpc_iterations), int(state.mpc_status)

    default, _ = solve(params)
    capped, status = solve(params.replace(mpc=params.mpc.replace(max_iter=25)))
    assert default > 25 and capped == 25, (default, capped)
    assert status != qp.status.SOLVED


def test_the_mpc_s_stall_rule_reaches_its_solve(monkeypatch):
    """``MPCParams.stall_checks`` (default 8) is the controller's MPC solve's ``qp.Settings.stall_checks``
    (its effect is tested on float32 problems in tests/test_qp.py)."""
    from jaxmpc import controller
    from jaxmpc.params import default_params
    from sims import closed_loop

    params = default_params(jnp.float64)
    meas = closed_loop.measure(closed_loop.make_setup(params).data)
    seen = []
    solve = C.solve

    def recording(*args, settings=None, **kwargs):
        seen.append((settings.stall_checks, settings.max_iter))
        return solve(*args, settings=settings, **kwargs)

    monkeypatch.setattr(C, "solve", recording)
    for p in (params, params.replace(mpc=params.mpc.replace(stall_checks=0, max_iter=1000))):
        controller.mpc_update(p, controller.init_state(p, meas), meas, jnp.array([0.3, 0.0, 0.0]))
    assert seen == [(8, 4000), (0, 1000)]
