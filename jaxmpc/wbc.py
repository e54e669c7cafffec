"""Whole-body controller: the inverse dynamics of seed section 10, in JAX.

The controller turns the MPC's contact forces ``f0`` (section 9, brought from
the local to the world frame) and the foot trajectory generator's swing
references (section 4) into joint torques, as the original did with TSID's
``InverseDynamicsFormulationAccForce``. The tasks are those of section 10:

* a **contact** task per stance foot: a hard point contact, the foot's
  world acceleration ``J_i dv + Jdot_i v = kp_c (p_i* - p_i) - kd_c v_i``
  towards its anchor ``p_i*``, with the force in the friction pyramid of
  eq. 64 (``|f_x|, |f_y| <= mu f_z``) and ``f_min <= f_z <= f_max`` (eqs.
  65-66 with TSID's ``f_min > 0``);
* a **force** task per stance foot: ``w_f |f_i - f0_i|^2``;
* a **3D tracking** task per swing foot: ``w_foot |J_i dv + Jdot_i v -
  a_i*|^2`` with ``a_i* = acc* + kp (pos* - p_i) + kd (vel* - v_i)``, and zero
  force;
* a **posture** task on the joints: ``w_p |dv_j - kp_p (q0 - q_j) + kd_p
  v_j|^2``;

under the dynamics ``M dv + h = S^T tau + J^T f`` and the torque bounds
``|tau| <= tau_max``. ``J_i`` is the linear part of the foot frame's
LOCAL_WORLD_ALIGNED Jacobian and ``Jdot_i v`` the foot's classical
acceleration at ``dv = 0`` (:func:`jaxmpc.rbd.frame_classical_jdot_v`), as
in TSID's point contact and xyz-masked ``TaskSE3Equality`` with
``useLocalFrame(False)``. TSID removes a swing foot's force variables; here
every foot keeps three (shapes never change), and the stance mask decides
which tasks and rows act, so the controller batches with ``vmap``.

The six base rows of the dynamics are eliminated: ``dv_b = Muu^{-1}(J_u^T f
- Muj dv_j - h_u)``, leaving ``z = [dv_j, f~]`` (24 variables) with
``f = diag(stance) f~``. A swing foot's ``f~_i`` then enters nothing but its
force task, whose reference is zero there, so it solves to zero. The QP
``min z^T P z / 2 + c^T z`` s.t. ``l <= A z <= u`` (44 rows: 12 contact, 20
friction, 12 torque) is solved on an active set: the equality-constrained
KKT system of a guessed set of rows at their bounds is solved directly
(pure-JAX Cholesky); rows whose multiplier has the wrong sign leave the set
and violated rows join it (a primal-dual active-set step), until the point is
primal feasible and complementary, i.e. satisfies the QP's KKT conditions.
The first guess is the active set (OSQP's polish rule) of the previous
control step's solution (``warm_start``), which between two 1 ms steps is
almost always right or one correction away; only when ``WARM_ROUNDS`` solves
do not reach an accepted point (a cold start, an abrupt change) does the ADMM
solver :func:`jaxmpc.qp.solve` run, its result polished (:func:`polish`). The result is
the QP's exact solution to float64 rounding, which is what lets the torques
match an independent TSID restatement to 1e-6 N m. Derivatives are those of
the solution on its active set (implicit differentiation of the KKT system,
as :mod:`jaxmpc.qp.diff`), whichever way it was found.

A joint-space safety layer (as the original's) replaces the torques by a
joint damping controller ``tau = -kd v_j`` when the state, the references or
the torques are not finite, when ``|q_j|`` exceeds ``safety_q_limit`` (per
leg joint) or ``|v_j|`` exceeds ``safety_v_limit``, when two or more torques
saturate (exceed the torque bound, which the QP itself enforces: a torque at
the bound is not saturation), or when the QP was not solved;
``Output.safety`` says so and ``Output.safety_reasons`` says why
(``SAFETY_*`` bits). Non-finite inputs are
replaced (double ``where``) before the QP, so that robot's QP is well posed
and no NaN reaches the other robots of a batch or any gradient.

Without the MPC's feedback (constant force references), the default
weighting (force 50, posture 1) leaves a slowly unstable pitch/surge mode of
a standing robot (growth about ``e^{2.4 t}`` in a rigid-contact simulation of
the same model); with the force weight at or below the posture weight the
posture task stabilises it. The MPC closes that loop in the full controller.
"""

import functools

import jax
import jax.numpy as jnp
from jax import lax

from jaxmpc import qp as qp_solver
from jaxmpc import rbd
from jaxmpc.params import FOOT_FRAMES, WBCParams
from jaxmpc.pytree import pytree_dataclass
from jaxmpc.qp import linalg
from jaxmpc.qp import status as qp_status

__all__ = [
    "SATURATION_TOLERANCE",
    "N_VARIABLES",
    "N_ROWS",
    "CONTACT_ROWS",
    "FRICTION_ROWS",
    "TORQUE_ROWS",
    "SAFETY_NONFINITE",
    "SAFETY_Q_LIMIT",
    "SAFETY_V_LIMIT",
    "SAFETY_SATURATION",
    "SAFETY_QP_FAILED",
    "Command",
    "Problem",
    "Output",
    "friction_pyramid",
    "build_problem",
    "decode",
    "polish",
    "damping_torques",
    "safety_reasons",
    "control",
]

N_FEET = 4
N_JOINTS = 12
N_VARIABLES = 24
"""QP variables ``z = [dv_j (12), f~ (12)]``."""
N_ROWS = 44
"""QP constraint rows: contact (12), friction (20), torque (12)."""
CONTACT_ROWS = slice(0, 12)
FRICTION_ROWS = slice(12, 32)
TORQUE_ROWS = slice(32, 44)

SAFETY_NONFINITE = 1
"""State, references or QP torques were not finite."""
SAFETY_Q_LIMIT = 2
"""A joint angle exceeded ``WBCParams.safety_q_limit``."""
SAFETY_V_LIMIT = 4
"""A joint speed exceeded ``WBCParams.safety_v_limit``."""
SAFETY_SATURATION = 8
"""Two or more QP torques were beyond ``WBCParams.torque_limit``."""
SAFETY_QP_FAILED = 16
"""Neither the ADMM solver nor the polish step solved the QP."""

POLISH_ROUNDS = 2
"""Active-set solves of :func:`polish`: the ADMM's set, then one correction."""

WARM_ROUNDS = 4
"""Most active-set solves from the previous step's solution before the ADMM runs."""

SATURATION_TOLERANCE = 1e-3
"""Relative excess over the torque limit that counts a torque as saturated."""


@pytree_dataclass
class Command:
    """References of one control step, world frame, feet in FL, FR, HL, HR order.

    Attributes:
      contacts: (4,) stance flags (1 = stance, 0 = swing; read as ``> 0.5``).
      forces: (4, 3) force references ``f0`` of the stance feet [N] (the
        MPC's first forces, section 9, in the world frame).
      contact_positions: (4, 3) anchors ``p*`` of the stance feet [m].
      foot_positions, foot_velocities, foot_accelerations: (4, 3) swing
        references from the foot trajectory generator [m, m/s, m/s^2].
    """

    contacts: jnp.ndarray
    forces: jnp.ndarray
    contact_positions: jnp.ndarray
    foot_positions: jnp.ndarray
    foot_velocities: jnp.ndarray
    foot_accelerations: jnp.ndarray


@pytree_dataclass
class Problem:
    """The reduced QP of one robot and the maps back to ``dv`` and ``tau``.

    Attributes:
      P, c: (24, 24) Hessian and (24,) linear cost of ``z^T P z / 2 + c^T z``.
      A, l, u: (44, 24) rows and (44,) bounds (``+-inf`` where a row is off).
      equality: (44,) rows that are equalities (stance contact rows).
      dv_map, dv_offset: ``dv = dv_map z + dv_offset``, (18, 24) and (18,).
      tau_map, tau_offset: ``tau = tau_map z + tau_offset``, (12, 24), (12,).
      contacts: (4,) stance flags as 0/1 floats (``Command.contacts > 0.5``).
    """

    P: jnp.ndarray
    c: jnp.ndarray
    A: jnp.ndarray
    l: jnp.ndarray
    u: jnp.ndarray
    equality: jnp.ndarray
    dv_map: jnp.ndarray
    dv_offset: jnp.ndarray
    tau_map: jnp.ndarray
    tau_offset: jnp.ndarray
    contacts: jnp.ndarray


@pytree_dataclass
class Output:
    """What :func:`control` returns for one robot.

    Attributes:
      torques: (12,) joint torques to apply [N m]: the QP's torques (clipped
        to the torque limit), or the damping controller's when ``safety``.
      qp_torques: (12,) the QP's torques ``tau = M_a dv + h_a - J_a^T f``.
      accelerations: (18,) the QP's ``dv`` (Pinocchio's tangent space).
      forces: (4, 3) the QP's contact forces, world frame [N] (zero for swing
        feet).
      qp_status: the solver's status code (:mod:`jaxmpc.qp`): SOLVED when an
        active-set solution was accepted, else the ADMM's; SOLVED and
        SOLVED_INACCURATE count as solved (the safety controller's
        ``SAFETY_QP_FAILED`` otherwise, unless the polish succeeded).
      qp_iterations: ADMM iterations run (0 when the previous step's active
        set led to the solution).
      polished: whether an exact active-set solution was kept.
      qp_x, qp_y: (24,), (44,) the QP's primal and dual solution, the warm
        start of the next step (``control(..., warm_start=(qp_x, qp_y))``).
      saturated: (12,) QP torques beyond the torque limit (by more than
        ``SATURATION_TOLERANCE``, relative).
      safety: whether the damping controller took over.
      safety_reasons: OR of the ``SAFETY_*`` bits that triggered it.
    """

    torques: jnp.ndarray
    qp_torques: jnp.ndarray
    accelerations: jnp.ndarray
    forces: jnp.ndarray
    qp_status: jnp.ndarray
    qp_iterations: jnp.ndarray
    polished: jnp.ndarray
    qp_x: jnp.ndarray
    qp_y: jnp.ndarray
    saturated: jnp.ndarray
    safety: jnp.ndarray
    safety_reasons: jnp.ndarray


def friction_pyramid(mu):
    """Rows ``B`` (5, 3) of TSID's point-contact cone for the normal ``z`` (eq. 64).

    ``B f <= 0`` for the first four rows is ``|f_y| <= mu f_z`` and
    ``|f_x| <= mu f_z`` (TSID's tangents ``t1 = z x x = y``, ``t2 = z x t1 =
    -x``); the fifth row is ``f_z``, bounded by ``[f_min, f_max]``.
    """
    mu = jnp.asarray(mu)
    o, one = jnp.zeros_like(mu), jnp.ones_like(mu)
    return jnp.stack(
        [
            jnp.stack([o, -one, -mu]),
            jnp.stack([o, one, -mu]),
            jnp.stack([one, o, -mu]),
            jnp.stack([-one, o, -mu]),
            jnp.stack([o, o, one]),
        ]
    )


def _spd_inverse(a, lapack=False):
    """Inverse of a small symmetric positive definite matrix (``lapack``: see :func:`_inverse_factor`)."""
    inv = _inverse_factor(a, lapack=lapack)
    return inv.T @ inv


def _inverse_factor(a, active=None, lapack=False):
    """``L^{-1}`` of the Cholesky factor of an SPD matrix, ``a^{-1} = L^{-T} L^{-1}``.

    By default the pure-JAX loops of :mod:`jaxmpc.qp.linalg` (``active``: see
    :func:`jaxmpc.qp.linalg.chol_small`), which floor the pivots of a
    semidefinite matrix. ``lapack``: LAPACK's potrf and trsm on the whole
    matrix, for one robot outside ``vmap`` (:attr:`WBCParams.lapack`); a
    matrix that is not definite gives NaNs, which the callers' checks reject.
    """
    if lapack:
        low = lax.linalg.cholesky(a, symmetrize_input=False)
        return lax.linalg.triangular_solve(low, jnp.eye(a.shape[-1], dtype=a.dtype), left_side=True, lower=True)
    low, _ = linalg.chol_small(a, active=active)
    return linalg.tri_inv_small(low, active=active)


def _check_inputs(model, q, v, command, q_posture):
    shapes = [("q", q, (model.nq,)), ("v", v, (model.nv,)), ("q_posture", q_posture, (N_JOINTS,))]
    shapes += [("command.contacts", command.contacts, (N_FEET,))]
    for name in ("forces", "contact_positions", "foot_positions", "foot_velocities", "foot_accelerations"):
        shapes.append(("command." + name, getattr(command, name), (N_FEET, 3)))
    for name, x, shape in shapes:
        if jnp.shape(x) != shape:
            raise ValueError(f"{name} must have shape {shape} (one robot; vmap for batches), got {jnp.shape(x)}")
    if model.nv != 6 + N_JOINTS:
        raise ValueError(f"the model must be Solo12's (nv = 18), got nv = {model.nv}")


def build_problem(model, params: WBCParams, q, v, command: Command, q_posture, feet=FOOT_FRAMES) -> Problem:
    """The reduced inverse-dynamics QP of one robot (see the module docstring).

    Args:
      model: :class:`jaxmpc.rbd.Model` of the robot.
      params: gains, weights and limits.
      q, v: state (19,), (18,) in :mod:`jaxmpc.rbd`'s convention.
      command: the step's references.
      q_posture: (12,) posture target ``q0`` [rad].
      feet: the four foot frames, FL, FR, HL, HR (default Solo12's).

    Raises:
      ValueError: if a shape is wrong.
    """
    _check_inputs(model, q, v, command, q_posture)
    dtype = jnp.result_type(q, v)
    M = rbd.crba(model, q)
    h = rbd.nonlinear_effects(model, q, v)
    _, pos = rbd.frame_placement(model, q, feet)
    vel = rbd.frame_velocity(model, q, v, feet)[:, :3]
    drift = rbd.frame_classical_jdot_v(model, q, v, feet)[:, :3]
    J = rbd.frame_jacobian(model, q, feet)[:, :3]
    Jc = J.reshape(3 * N_FEET, model.nv)

    s = jnp.where(command.contacts > 0.5, 1, 0).astype(dtype)
    s3 = jnp.repeat(s, 3)
    eye = jnp.eye(N_JOINTS, dtype=dtype)
    zeros = jnp.zeros((N_JOINTS, N_JOINTS), dtype)

    # dv_b = Muu^{-1} (J_u^T S f~ - Muj dv_j - h_u): the base rows of M dv + h = S^T tau + J^T f.
    base_cols = jnp.concatenate([-M[:6, 6:], Jc[:, :6].T * s3], axis=1)
    base_map = _spd_inverse(M[:6, :6]) @ jnp.concatenate([base_cols, -h[:6, None]], axis=1)
    dv_map = jnp.concatenate([base_map[:, :-1], jnp.concatenate([eye, zeros], axis=1)])
    dv_offset = jnp.concatenate([base_map[:, -1], jnp.zeros(N_JOINTS, dtype)])
    tau_map = M[6:] @ dv_map + jnp.concatenate([zeros, -(Jc[:, 6:].T * s3)], axis=1)
    tau_offset = M[6:] @ dv_offset + h[6:]

    foot_map = jnp.einsum("fin,nz->fiz", J, dv_map)
    foot_offset = J @ dv_offset + drift

    p = params
    qj, vj = q[7:], v[6:]
    select_dv = jnp.concatenate([eye, zeros], axis=1)
    select_f = jnp.concatenate([zeros, eye], axis=1)
    posture_target = p.posture_kp * (q_posture - qj) - p.posture_kd * vj
    foot_target = (
        command.foot_accelerations
        + p.foot_kp * (command.foot_positions - pos)
        + p.foot_kd * (command.foot_velocities - vel)
        - foot_offset
    )
    force_target = command.forces * s[:, None]
    swing_weight = p.foot_weight * (1 - s)
    foot_rows = foot_map.reshape(3 * N_FEET, N_VARIABLES)

    P = (
        p.posture_weight * select_dv.T @ select_dv
        + foot_rows.T @ (jnp.repeat(swing_weight, 3)[:, None] * foot_rows)
        + p.force_weight * select_f.T @ select_f
    )
    c = -(
        p.posture_weight * select_dv.T @ posture_target
        + foot_rows.T @ (jnp.repeat(swing_weight, 3) * foot_target.reshape(-1))
        + p.force_weight * select_f.T @ force_target.reshape(-1)
    )

    contact_target = p.contact_kp * (command.contact_positions - pos) - p.contact_kd * vel - foot_offset
    cone = friction_pyramid(p.mu).astype(dtype)
    friction = jnp.zeros((N_FEET, 5, N_VARIABLES), dtype)
    for i in range(N_FEET):
        friction = friction.at[i, :, N_JOINTS + 3 * i : N_JOINTS + 3 * i + 3].set(cone)
    f_min = jnp.broadcast_to(p.f_min, (N_FEET, 1)).astype(dtype)
    f_max = jnp.broadcast_to(p.f_max, (N_FEET, 1)).astype(dtype)
    cone_lower = jnp.concatenate([jnp.full((N_FEET, 4), -jnp.inf, dtype), f_min], axis=1)
    cone_upper = jnp.concatenate([jnp.zeros((N_FEET, 4), dtype), f_max], axis=1)
    stance5 = s[:, None] > 0
    stance3 = s3 > 0

    A = jnp.concatenate([foot_rows, friction.reshape(5 * N_FEET, N_VARIABLES), tau_map])
    l = jnp.concatenate(
        [
            jnp.where(stance3, contact_target.reshape(-1), -jnp.inf),
            jnp.where(stance5, cone_lower, -jnp.inf).reshape(-1),
            -p.torque_limit - tau_offset,
        ]
    )
    u = jnp.concatenate(
        [
            jnp.where(stance3, contact_target.reshape(-1), jnp.inf),
            jnp.where(stance5, cone_upper, jnp.inf).reshape(-1),
            p.torque_limit - tau_offset,
        ]
    )
    equality = jnp.concatenate([stance3, jnp.zeros(5 * N_FEET + N_JOINTS, bool)])
    return Problem(
        P=P,
        c=c,
        A=A,
        l=l,
        u=u,
        equality=equality,
        dv_map=dv_map,
        dv_offset=dv_offset,
        tau_map=tau_map,
        tau_offset=tau_offset,
        contacts=s,
    )


def decode(problem: Problem, z):
    """``(dv (18,), f (4, 3), tau (12,))`` of a QP point ``z``."""
    dv = problem.dv_map @ z + problem.dv_offset
    f = z[N_JOINTS:].reshape(N_FEET, 3) * problem.contacts[:, None]
    tau = problem.tau_map @ z + problem.tau_offset
    return dv, f, tau


def _active_set(problem: Problem, z, y):
    """OSQP's polish rule: a row is at its lower bound if ``A z - l < -y``, at its upper if ``u - A z < y``."""
    r = problem.A @ z
    lower = problem.equality | ((r - problem.l < -y) & jnp.isfinite(problem.l))
    upper = ~lower & (problem.u - r < y) & jnp.isfinite(problem.u)
    return lower, upper


def _kkt_system(problem: Problem, p_inv, active, masked=False, lapack=False):
    """``solve(r_z, r_y)``: the solution of ``[P, A_s^T; A_s, -D] [z; y] = [r_z; r_y]``
    with ``A_s`` the rows ``active`` (``D = 1`` and ``y = 0`` on the others),
    through the Schur complement ``S = A_s P^{-1} A_s^T + D``; with ``As`` and
    ``d``. ``masked``: factor ``S`` over its active rows only (a loop as long
    as the active set, not reverse-differentiable) instead of all 44;
    ``lapack``: with LAPACK (:func:`_inverse_factor`)."""
    As = jnp.where(active[:, None], problem.A, 0)
    d = jnp.where(active, 0, 1).astype(problem.A.dtype)
    pinv_at = p_inv @ As.T
    s_factor = _inverse_factor(As @ pinv_at + jnp.diag(d), active if masked else None, lapack)

    def solve(r_z, r_y):
        pinv_r = p_inv @ r_z
        y = s_factor.T @ (s_factor @ (As @ pinv_r - r_y))
        return pinv_r - pinv_at @ y, y

    return solve, As, d


def _kkt_solve(problem: Problem, p_inv, lower, upper, masked=False, lapack=False):
    """Minimiser of the QP with the rows ``lower | upper`` held at those bounds.

    Solves ``[P, A_s^T; A_s, -D] [z; y] = [-c; b_s]`` (:func:`_kkt_system`),
    plus one step of iterative refinement.
    """
    solve, As, d = _kkt_system(problem, p_inv, lower | upper, masked, lapack)
    bs = jnp.where(lower, problem.l, jnp.where(upper, problem.u, 0))
    z, y = solve(-problem.c, bs)
    dz, dy = solve(-problem.c - problem.P @ z - As.T @ y, bs - As @ z + d * y)
    return z + dz, y + dy


def _tolerances(problem: Problem, y):
    """``sqrt(eps)`` relative tolerances on the rows (44,) and on the multipliers ()."""
    tol = jnp.sqrt(jnp.finfo(problem.A.dtype).eps)
    return tol, tol * (1 + jnp.max(jnp.abs(y)))


def _accepted(problem: Problem, z, y):
    """Whether ``(z, y)``, a stationary point ``P z + c + A^T y = 0`` (a KKT solve's),
    is the QP's solution: finite, primal feasible, and complementary -- a row's
    multiplier is positive only at its upper bound and negative only at its
    lower one (tolerance ``sqrt(eps)``, relative)."""
    tol, y_tol = _tolerances(problem, y)
    r = problem.A @ z
    above = r >= problem.l - tol * (1 + jnp.abs(problem.l))
    below = r <= problem.u + tol * (1 + jnp.abs(problem.u))
    at_upper = r >= problem.u - tol * (1 + jnp.abs(problem.u))
    at_lower = r <= problem.l + tol * (1 + jnp.abs(problem.l))
    complementary = jnp.all((y <= y_tol) | at_upper) & jnp.all((y >= -y_tol) | at_lower)
    finite = jnp.all(jnp.isfinite(z)) & jnp.all(jnp.isfinite(y))
    return jnp.all(above & below) & complementary & finite


def _corrected(problem: Problem, z, y, lower, upper):
    """The active set after a KKT solve on ``(lower, upper)``: rows whose multiplier
    has the wrong sign for the bound they were held at leave it, violated rows
    join at the bound they cross (a primal-dual active-set step; equality rows
    stay)."""
    tol, y_tol = _tolerances(problem, y)
    r = problem.A @ z
    free = ~(lower | upper)
    lower = (lower & (problem.equality | (y <= y_tol))) | (free & (r < problem.l - tol * (1 + jnp.abs(problem.l))))
    upper = (upper & (y >= -y_tol)) | (free & (r > problem.u + tol * (1 + jnp.abs(problem.u))))
    return lower, upper


def polish(problem: Problem, z, y):
    """Exact solution of the QP on the active set of an approximate ``(z, y)``.

    ``POLISH_ROUNDS`` active-set solves, each from the active set of the
    previous point (OSQP's rule, which also adds violated rows and drops rows
    whose multiplier has the wrong sign). The result is accepted only if it is
    finite, primal feasible and complementary: a multiplier is positive only
    at its row's upper bound and negative only at its lower one (tolerance
    ``sqrt(eps)``, relative).

    Args:
      problem: the QP.
      z, y: (24,), (44,) approximate primal and dual solutions (``y > 0`` at
        an upper bound, ``y < 0`` at a lower bound, as OSQP and
        :mod:`jaxmpc.qp`).

    Returns:
      ``(z, y, ok)``: the polished point and whether it passed the checks.
    """
    p_inv = _spd_inverse(problem.P)

    def round_(_, zy):
        return _kkt_solve(problem, p_inv, *_active_set(problem, *zy))

    z, y = lax.fori_loop(0, POLISH_ROUNDS, round_, (z, y))
    return z, y, _accepted(problem, z, y)


def _run_if(pred, fn, operands, default):
    """``fn(*operands)`` where ``pred``, ``default`` elsewhere, ``fn`` evaluated only if some
    robot needs it: a ``while_loop`` of at most one trip, which ``vmap`` runs
    while any member's predicate holds and freezes the others (a ``lax.cond``
    under ``vmap`` would evaluate ``fn`` for every robot at every step). The
    operands enter the body through an optimisation barrier with the loop's
    predicate: a body computed from loop-invariant values alone is hoisted out
    of the loop by XLA and runs at every step."""

    def body(c):
        _, ops = lax.optimization_barrier((c[0], operands))
        return jnp.zeros_like(c[0]), fn(*ops)

    return lax.while_loop(lambda c: c[0], body, (pred, default))[1]


@functools.partial(jax.custom_jvp, nondiff_argnums=(3, 4, 5))
def _solve(problem: Problem, x0, y0, qp_settings, fallback=True, lapack=False):
    """``(z, y, status, iterations, polished)`` of the QP (module docstring);
    without ``fallback`` the ADMM is not run (status UNSOLVED where the active
    set fails); ``lapack``: the active-set solves factor with LAPACK
    (:func:`_inverse_factor`; the ADMM and its polish keep the loops)."""
    p_inv = _spd_inverse(problem.P, lapack)

    def round_(carry):
        _, _, lower, upper, _, k = carry
        z, y = _kkt_solve(problem, p_inv, lower, upper, masked=True, lapack=lapack)
        return (z, y, *_corrected(problem, z, y, lower, upper), _accepted(problem, z, y), k + 1)

    start = (x0, y0, *_active_set(problem, x0, y0), jnp.zeros((), bool), jnp.zeros((), jnp.int32))
    z, y, _, _, warm, _ = lax.while_loop(lambda c: ~c[4] & (c[5] < WARM_ROUNDS), round_, start)

    def admm(problem, x0, y0):
        result = qp_solver.solve(problem.P, problem.c, problem.A, problem.l, problem.u, x0=x0, y0=y0,
                                 **dict(qp_settings))
        z_pol, y_pol, polished = polish(problem, result.x, result.y)
        return (jnp.where(polished, z_pol, result.x), jnp.where(polished, y_pol, result.y), result.status,
                result.iterations, polished)

    solved = (z, y, jnp.asarray(qp_status.SOLVED, jnp.int32), jnp.zeros((), jnp.int32), jnp.ones((), bool))
    if not fallback:
        code = jnp.where(warm, qp_status.SOLVED, qp_status.UNSOLVED).astype(jnp.int32)
        return z, y, code, jnp.zeros((), jnp.int32), warm
    return _run_if(~warm, admm, (problem, x0, y0), solved)


@_solve.defjvp
def _solve_jvp(qp_settings, fallback, lapack, primals, tangents):
    problem, x0, y0 = primals
    dp = tangents[0]
    out = _solve(problem, x0, y0, qp_settings, fallback, lapack)
    z, y = out[0], out[1]
    lower, upper = _active_set(problem, z, y)
    active = lower | upper
    solve, _, _ = _kkt_system(problem, _spd_inverse(problem.P, lapack), active, masked=True, lapack=lapack)
    # Differentiating P z + c + A_s^T y = 0 and A_s z = b_s on the solution's active set.
    db = jnp.where(lower, dp.l, jnp.where(upper, dp.u, 0))
    dz, dy = solve(-(dp.P @ z + dp.c + dp.A.T @ y), jnp.where(active, db - dp.A @ z, 0))
    zero = [jnp.zeros(jnp.shape(x), jax.dtypes.float0) for x in out[2:]]
    return out, (dz, dy, *zero)


def damping_torques(params: WBCParams, v):
    """The safety controller's torques ``clip(-kd v_j, +-tau_max)`` (12,).

    Non-finite joint speeds count as zero (no torque from them).
    """
    vj = v[6:]
    vj = jnp.where(jnp.isfinite(vj), vj, 0)
    return jnp.clip(-params.safety_damping * vj, -params.torque_limit, params.torque_limit)


def safety_reasons(params: WBCParams, q, v, finite_inputs, tau, saturated, solved):
    """The ``SAFETY_*`` bits of one robot (int32; 0 = keep the QP's torques).

    Args:
      params: limits.
      q, v: state.
      finite_inputs: whether the state and references were all finite.
      tau: (12,) the QP's torques.
      saturated: (12,) torques beyond the limit.
      solved: whether the QP was solved (ADMM or polish).
    """
    qj, vj = q[7:], v[6:]
    q_limit = jnp.tile(params.safety_q_limit, N_FEET)
    finite = finite_inputs & jnp.all(jnp.isfinite(tau))
    q_bad = jnp.any(jnp.abs(jnp.where(jnp.isfinite(qj), qj, 0)) > q_limit)
    v_bad = jnp.any(jnp.abs(jnp.where(jnp.isfinite(vj), vj, 0)) > params.safety_v_limit)
    sat = jnp.sum(saturated) >= 2
    bits = (
        jnp.where(finite, 0, SAFETY_NONFINITE)
        | jnp.where(q_bad, SAFETY_Q_LIMIT, 0)
        | jnp.where(v_bad, SAFETY_V_LIMIT, 0)
        | jnp.where(sat, SAFETY_SATURATION, 0)
        | jnp.where(solved, 0, SAFETY_QP_FAILED)
    )
    return bits.astype(jnp.int32)


def _all_finite(tree):
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves(tree)]))


def control(model, params: WBCParams, q, v, command: Command, q_posture, warm_start=None, feet=FOOT_FRAMES,
            **qp_settings) -> Output:
    """One step of the whole-body controller for one robot (``vmap`` for batches).

    Args:
      model: :class:`jaxmpc.rbd.Model` of the robot.
      params: gains, weights and limits (:class:`jaxmpc.params.WBCParams`).
      q, v: state (19,), (18,) in :mod:`jaxmpc.rbd`'s convention.
      command: the step's references (:class:`Command`).
      q_posture: (12,) posture target ``q0`` [rad].
      warm_start: ``(qp_x, qp_y)`` of an earlier :class:`Output` (the previous
        control step): its active set is the first guess, and the ADMM's
        start if it comes to that; None starts from zero. The result is the
        QP's solution whichever way it is reached.
      feet: the four foot frames, FL, FR, HL, HR (default Solo12's).
      **qp_settings: passed to :func:`jaxmpc.qp.solve` (hashable values).

    Returns:
      An :class:`Output`.

    Raises:
      ValueError: if a shape is wrong (inputs or warm start).
    """
    _check_inputs(model, q, v, command, q_posture)
    dtype = jnp.result_type(q, v)
    finite = _all_finite((q, v, command))
    standing = jnp.concatenate([jnp.zeros(6, dtype), jnp.ones(1, dtype), jnp.asarray(q_posture, dtype)])
    q_safe = jnp.where(finite, q, standing)
    v_safe = jnp.where(finite, v, 0)
    command_safe = jax.tree_util.tree_map(lambda x: jnp.where(finite, x, 0), command)

    problem = build_problem(model, params, q_safe, v_safe, command_safe, q_posture, feet)
    x0, y0 = jnp.zeros(N_VARIABLES, dtype), jnp.zeros(N_ROWS, dtype)
    if warm_start is not None:
        x0, y0 = warm_start
        if jnp.shape(x0) != (N_VARIABLES,) or jnp.shape(y0) != (N_ROWS,):
            raise ValueError(
                f"warm_start must be (qp_x (24,), qp_y (44,)) of an earlier Output, got shapes "
                f"{jnp.shape(x0)} and {jnp.shape(y0)}"
            )
        usable = finite & jnp.all(jnp.isfinite(x0)) & jnp.all(jnp.isfinite(y0))
        x0, y0 = jnp.where(usable, x0, 0).astype(dtype), jnp.where(usable, y0, 0).astype(dtype)
    z, y, status, iterations, polished = _solve(problem, lax.stop_gradient(x0), lax.stop_gradient(y0),
                                                tuple(sorted(qp_settings.items())), params.admm_fallback, params.lapack)
    dv, f, tau = decode(problem, z)

    # A torque at its bound is an active constraint the QP respects; what the
    # original's saturation check guarded against (torques the motors cannot
    # give) shows here as the QP's torques beyond the bound.
    saturated = jnp.abs(tau) > params.torque_limit * (1.0 + SATURATION_TOLERANCE)
    # A SOLVED_INACCURATE iterate (max_iter reached within ten times the
    # tolerances) is usable, as the MPC counts it (centroidal.solve_mpc): the
    # damping controller would throw away a nearly right torque.
    solved = polished | (status == qp_status.SOLVED) | (status == qp_status.SOLVED_INACCURATE)
    reasons = safety_reasons(params, q, v, finite, tau, saturated, solved)
    safety = reasons != 0
    torques = jnp.where(safety, damping_torques(params, v), jnp.clip(tau, -params.torque_limit, params.torque_limit))
    return Output(
        torques=torques,
        qp_torques=tau,
        accelerations=dv,
        forces=f,
        qp_status=status,
        qp_iterations=iterations,
        polished=polished,
        qp_x=z,
        qp_y=y,
        saturated=saturated,
        safety=safety,
        safety_reasons=reasons,
    )
