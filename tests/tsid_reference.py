"""Reference whole-body controller: TSID's acceleration-force QP in NumPy.

This module restates, in float64 NumPy on Pinocchio's dynamics, the
inverse-dynamics problem that TSID's ``InverseDynamicsFormulationAccForce``
builds for the tasks of seed section 10, and solves it with ProxQP. It also
drives TSID itself (:func:`tsid_wbc`) where TSID can be imported: that works
in a separate environment (tsid 1.7.1 with pin 3.4.0, whose prebuilt
binaries agree; tsid 1.10.0 beside pin 4.1.0 aborts), so the module imports
only NumPy and Pinocchio at the top and runs as a script there::

    python3.11 -m venv /tmp/tsid171
    /tmp/tsid171/bin/pip install tsid==1.7.1 pin==3.4.0 cmeel-urdfdom==4.0.1 cmeel-tinyxml2==10.0.0
    /tmp/tsid171/bin/python tests/tsid_reference.py cases.npz results.npz

The problem, in TSID's terms (variables ``x = [dv, f]``, ``dv`` in
Pinocchio's tangent space, ``f`` the world-frame force of each foot):

* priority 0 (hard): the base rows of the dynamics
  ``M_u dv - J_u^T f = -h_u``; for each stance foot the contact
  (``ContactPoint``, world-aligned, no rotation) ``J_i dv = a_i - Jdot_i v``
  with ``a_i = kp_c (p_i* - p_i) - kd_c v_i``; its friction pyramid
  ``|f_x|, |f_y| <= mu f_z`` and ``f_min <= f_z <= f_max``; the torque bounds
  ``|M_a dv + h_a - J_a^T f| <= tau_max`` (``TaskActuationBounds``). A swing
  foot has no force variables in TSID (its contact is removed); here its
  force is held at zero by equality rows, which is the same problem.
* priority 1 (cost ``sum_k w_k |A_k x - b_k|^2 / 2`` plus TSID's Hessian
  regularisation ``eps |x|^2 / 2``): the joint posture task
  (``TaskJointPosture``) ``dv_j = kp_p (q0 - q_j) - kd_p v_j``; for each swing
  foot the 3D tracking task (``TaskSE3Equality`` masked to xyz, world-aligned)
  ``J_i dv = a_i* + kp_f (p_i* - p_i) + kd_f (v_i* - v_i) - Jdot_i v``; for
  each stance foot the force reference ``f_i = f_i*`` (the contact's force
  regularisation with weight vector ones and weight ``force_weight``).

``J_i`` is the linear part of the foot frame's LOCAL_WORLD_ALIGNED Jacobian,
``Jdot_i v`` the classical acceleration of the foot at ``dv = 0``, and the
torques follow as ``tau = M_a dv + h_a - J_a^T f`` (rows 6: of the dynamics).

TSID's SE3 task error is the log of the relative placement; with the reference
rotation taken equal to the frame's current rotation (as :func:`tsid_wbc`
does) it is exactly the world position error used above, i.e. the point task
of the seed's "3D tracking" and point contacts.
"""

import sys

import numpy as np
import pinocchio as pin

FOOT_FRAMES = ("FL_FOOT", "FR_FOOT", "HL_FOOT", "HR_FOOT")
TSID_HESSIAN_REGULARIZATION = 1e-8
"""Diagonal regularisation TSID's eiquadprog solver adds to the Hessian."""

GAIN_NAMES = (
    "posture_kp",
    "posture_kd",
    "posture_weight",
    "contact_kp",
    "contact_kd",
    "mu",
    "f_min",
    "f_max",
    "force_weight",
    "foot_kp",
    "foot_kd",
    "foot_weight",
    "torque_limit",
)


def solo12_model(urdf_path):
    """Pinocchio model of Solo12 with a free-flyer root."""
    return pin.buildModelFromUrdf(urdf_path, pin.JointModelFreeFlyer())


def _kinematics(model, data, q, v):
    pin.computeAllTerms(model, data, q, v)
    pin.forwardKinematics(model, data, q, v, np.zeros(model.nv))
    pin.updateFramePlacements(model, data)
    world = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    ids = [model.getFrameId(name) for name in FOOT_FRAMES]
    pos = np.stack([data.oMf[i].translation.copy() for i in ids])
    vel = np.stack([pin.getFrameVelocity(model, data, i, world).linear.copy() for i in ids])
    drift = np.stack([pin.getFrameClassicalAcceleration(model, data, i, world).linear.copy() for i in ids])
    jac = np.stack([pin.getFrameJacobian(model, data, i, world)[:3].copy() for i in ids])
    mass = data.M.copy()
    mass = np.triu(mass) + np.triu(mass, 1).T
    return dict(M=mass, h=data.nle.copy(), pos=pos, vel=vel, drift=drift, J=jac)


def problem_data(model, data, case, gains, hessian_regularization=TSID_HESSIAN_REGULARIZATION):
    """The QP ``min x^T H x / 2 + g^T x``, ``A x = b``, ``l <= C x <= u``.

    Args:
      model, data: Pinocchio model and data.
      case: dict with ``q`` (19,), ``v`` (18,), ``stance`` (4,) bools,
        ``f_ref`` (4, 3) [N], ``contact_pos`` (4, 3) [m] (anchors of the
        stance feet), ``foot_pos``, ``foot_vel``, ``foot_acc`` (4, 3) (swing
        references, world frame), ``q_posture`` (12,) [rad].
      gains: mapping with the keys of ``GAIN_NAMES`` (floats).
      hessian_regularization: ``eps`` added to the Hessian's diagonal.

    Returns:
      dict with ``H, g, A, b, C, l, u`` and the dynamics terms ``M, h, J``.
    """
    nv = model.nv
    nx = nv + 12
    kin = _kinematics(model, data, case["q"], case["v"])
    M, h, J = kin["M"], kin["h"], kin["J"]
    stance = np.asarray(case["stance"], dtype=bool)
    vj = case["v"][6:]
    qj = case["q"][7:]

    H = np.zeros((nx, nx))
    g = np.zeros(nx)

    def add_cost(weight, A, b):
        nonlocal H, g
        H += weight * A.T @ A
        g -= weight * A.T @ b

    A_post = np.zeros((12, nx))
    A_post[:, 6:nv] = np.eye(12)
    a_post = gains["posture_kp"] * (case["q_posture"] - qj) - gains["posture_kd"] * vj
    add_cost(gains["posture_weight"], A_post, a_post)

    eq_rows, eq_rhs = [], []
    base = np.zeros((6, nx))
    base[:, :nv] = M[:6]
    base[:, nv:] = -J.transpose(2, 0, 1).reshape(nv, 12)[:6]
    eq_rows.append(base)
    eq_rhs.append(-h[:6])

    in_rows, lower, upper = [], [], []
    mu = gains["mu"]
    cone = np.array(
        [[0.0, -1.0, -mu], [0.0, 1.0, -mu], [1.0, 0.0, -mu], [-1.0, 0.0, -mu], [0.0, 0.0, 1.0]]
    )
    for i in range(4):
        cols = slice(nv + 3 * i, nv + 3 * i + 3)
        if stance[i]:
            A_c = np.zeros((3, nx))
            A_c[:, :nv] = J[i]
            a_c = gains["contact_kp"] * (case["contact_pos"][i] - kin["pos"][i]) - gains["contact_kd"] * kin["vel"][i]
            eq_rows.append(A_c)
            eq_rhs.append(a_c - kin["drift"][i])
            C_i = np.zeros((5, nx))
            C_i[:, cols] = cone
            in_rows.append(C_i)
            lower.append(np.array([-np.inf] * 4 + [gains["f_min"]]))
            upper.append(np.array([0.0] * 4 + [gains["f_max"]]))
            A_f = np.zeros((3, nx))
            A_f[:, cols] = np.eye(3)
            add_cost(gains["force_weight"], A_f, case["f_ref"][i])
        else:
            A_z = np.zeros((3, nx))
            A_z[:, cols] = np.eye(3)
            eq_rows.append(A_z)
            eq_rhs.append(np.zeros(3))
            A_t = np.zeros((3, nx))
            A_t[:, :nv] = J[i]
            a_t = (
                case["foot_acc"][i]
                + gains["foot_kp"] * (case["foot_pos"][i] - kin["pos"][i])
                + gains["foot_kd"] * (case["foot_vel"][i] - kin["vel"][i])
            )
            add_cost(gains["foot_weight"], A_t, a_t - kin["drift"][i])

    tau_rows = np.zeros((12, nx))
    tau_rows[:, :nv] = M[6:]
    tau_rows[:, nv:] = -J.transpose(2, 0, 1).reshape(nv, 12)[6:]
    in_rows.append(tau_rows)
    lim = gains["torque_limit"]
    lower.append(-lim - h[6:])
    upper.append(lim - h[6:])

    H += hessian_regularization * np.eye(nx)
    return dict(
        H=H,
        g=g,
        A=np.concatenate(eq_rows),
        b=np.concatenate(eq_rhs),
        C=np.concatenate(in_rows),
        l=np.concatenate(lower),
        u=np.concatenate(upper),
        M=M,
        h=h,
        J=J,
    )


def torques(qp, x):
    """Joint torques ``tau = M_a dv + h_a - J_a^T f`` of a solution ``x = [dv, f]``."""
    nv = qp["M"].shape[0]
    jt = qp["J"].transpose(2, 0, 1).reshape(nv, 12)
    return qp["M"][6:] @ x[:nv] + qp["h"][6:] - jt[6:] @ x[nv:]


def solve_proxqp(qp, eps=1e-10):
    """Solve ``qp`` with ProxQP (dense), then refine on its active set.

    ProxQP identifies the active inequalities; the equality-constrained KKT
    system on that set is then solved exactly (float64 least squares), which
    is the QP's solution when the multipliers have the signs of their bounds
    and every row is feasible (checked: ``ok`` is False otherwise).

    Returns:
      (x, ok): the refined solution and whether it passed the checks (else
      ProxQP's point and False).
    """
    import proxsuite

    n = qp["H"].shape[0]
    n_eq = qp["A"].shape[0]
    n_in = qp["C"].shape[0]
    solver = proxsuite.proxqp.dense.QP(n, n_eq, n_in)
    solver.settings.eps_abs = eps
    solver.settings.eps_rel = 0.0
    solver.settings.max_iter = 100000
    solver.settings.verbose = False
    big = 1e20
    solver.init(
        qp["H"], qp["g"], qp["A"], qp["b"], qp["C"], np.maximum(qp["l"], -big), np.minimum(qp["u"], big)
    )
    solver.solve()
    x = np.array(solver.results.x)
    z = np.array(solver.results.z)
    r = qp["C"] @ x
    scale = 1e-7 * (1.0 + np.abs(r))
    active = (np.abs(z) > 1e-9) | (r - qp["l"] < scale) | (qp["u"] - r < scale)
    rows = np.concatenate([qp["A"], qp["C"][active]])
    rhs_bound = np.where(np.abs(r - qp["l"]) < np.abs(qp["u"] - r), qp["l"], qp["u"])[active]
    rhs = np.concatenate([qp["b"], rhs_bound])
    m = rows.shape[0]
    kkt = np.block([[qp["H"], rows.T], [rows, np.zeros((m, m))]])
    sol = np.linalg.lstsq(kkt, np.concatenate([-qp["g"], rhs]), rcond=None)[0]
    x_ref = sol[:n]
    y_in = sol[n + n_eq :]
    r_ref = qp["C"] @ x_ref
    at_lower = np.where(np.abs(r - qp["l"]) < np.abs(qp["u"] - r), True, False)[active]
    signs_ok = np.all(np.where(at_lower, y_in <= 1e-9, y_in >= -1e-9))
    feasible = np.all(r_ref >= qp["l"] - 1e-9) and np.all(r_ref <= qp["u"] + 1e-9)
    ok = bool(signs_ok and feasible)
    return (x_ref if ok else x), ok


def reference_wbc(model, data, case, gains, hessian_regularization=TSID_HESSIAN_REGULARIZATION):
    """Solve one case with the NumPy restatement: ``(tau, dv, f (4, 3), ok)``."""
    qp = problem_data(model, data, case, gains, hessian_regularization)
    x, ok = solve_proxqp(qp)
    nv = model.nv
    return torques(qp, x), x[:nv], x[nv:].reshape(4, 3), ok


def tsid_wbc(urdf_path, cases, gains):
    """Solve cases with TSID itself (tsid 1.7.1 bindings, eiquadprog-fast).

    Args:
      urdf_path: Solo12 URDF.
      cases: list of case dicts (see :func:`problem_data`).
      gains: mapping with the keys of ``GAIN_NAMES``.

    Returns:
      (tau (n, 12), dv (n, 18), f (n, 4, 3), status (n,)) with TSID's HQP
      status (0 = optimal).
    """
    import tsid

    if not hasattr(tsid, "RobotWrapper"):
        import tsid.tsid_pywrap as tsid  # the 1.7.1 wheel nests its module

    robot = tsid.RobotWrapper(urdf_path, [], pin.JointModelFreeFlyer(), False)
    model = robot.model()
    ids = [model.getFrameId(name) for name in FOOT_FRAMES]
    out_tau, out_dv, out_f, out_status = [], [], [], []
    for case in cases:
        q, v = case["q"], case["v"]
        stance = np.asarray(case["stance"], dtype=bool)
        form = tsid.InverseDynamicsFormulationAccForce("tsid", robot, False)
        form.computeProblemData(0.0, q, v)
        data = form.data()

        posture = tsid.TaskJointPosture("posture", robot)
        posture.setKp(gains["posture_kp"] * np.ones(12))
        posture.setKd(gains["posture_kd"] * np.ones(12))
        sample = tsid.TrajectorySample(12, 12)
        sample.value(np.asarray(case["q_posture"], dtype=float))
        sample.derivative(np.zeros(12))
        sample.second_derivative(np.zeros(12))
        posture.setReference(sample)
        form.addMotionTask(posture, gains["posture_weight"], 1, 0.0)

        bounds = tsid.TaskActuationBounds("torque-bounds", robot)
        lim = gains["torque_limit"] * np.ones(12)
        bounds.setBounds(-lim, lim)
        form.addActuationTask(bounds, 1.0, 0, 0.0)

        # The formulation holds C++ references to its tasks: keep them alive until it is solved.
        keep = [posture, bounds]
        for i, name in enumerate(FOOT_FRAMES):
            placement = robot.framePosition(data, ids[i])
            if stance[i]:
                contact = tsid.ContactPoint(
                    name, robot, name, np.array([0.0, 0.0, 1.0]), gains["mu"], gains["f_min"], gains["f_max"]
                )
                contact.setKp(gains["contact_kp"] * np.ones(3))
                contact.setKd(gains["contact_kd"] * np.ones(3))
                contact.useLocalFrame(False)
                ref = pin.SE3(placement.rotation.copy(), np.asarray(case["contact_pos"][i], dtype=float))
                contact.setReference(ref)
                contact.setRegularizationTaskWeightVector(np.ones(3))
                contact.setForceReference(np.asarray(case["f_ref"][i], dtype=float))
                form.addRigidContact(contact, gains["force_weight"], 1.0, 0)
                keep.append(contact)
            else:
                task = tsid.TaskSE3Equality("foot-" + name, robot, name)
                mask = np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0])
                task.setKp(gains["foot_kp"] * mask)
                task.setKd(gains["foot_kd"] * mask)
                task.setMask(mask)
                task.useLocalFrame(False)
                ref = tsid.TrajectorySample(12, 6)
                pos = np.concatenate([case["foot_pos"][i], placement.rotation.flatten(order="F")])
                ref.value(pos)
                ref.derivative(np.concatenate([case["foot_vel"][i], np.zeros(3)]))
                ref.second_derivative(np.concatenate([case["foot_acc"][i], np.zeros(3)]))
                task.setReference(ref)
                form.addMotionTask(task, gains["foot_weight"], 1, 0.0)
                keep.append(task)

        solver = tsid.SolverHQuadProgFast("qp")
        solver.resize(form.nVar, form.nEq, form.nIn)
        hqp = form.computeProblemData(0.0, q, v)
        sol = solver.solve(hqp)
        f = np.zeros((4, 3))
        if sol.status == 0:
            for i, name in enumerate(FOOT_FRAMES):
                if stance[i]:
                    f[i] = form.getContactForce(name, sol)
            out_tau.append(np.array(form.getActuatorForces(sol)))
            out_dv.append(np.array(form.getAccelerations(sol)))
        else:
            out_tau.append(np.full(12, np.nan))
            out_dv.append(np.full(model.nv, np.nan))
        out_f.append(f)
        out_status.append(sol.status)
        del keep
    return np.array(out_tau), np.array(out_dv), np.array(out_f), np.array(out_status)


def sample_case(rng, model, data, stance, q_posture):
    """A random state near standing with references around it.

    Base height 0.2-0.25 m, roll and pitch within 0.15 rad, any yaw, joints
    within 0.15 rad of ``q_posture``, base speeds up to ~0.3 m/s and 0.6
    rad/s, joint speeds ~1 rad/s; stance anchors within 5 mm of the feet,
    swing targets within 2 cm, force references around ``m g / n_stance``.
    """
    rpy = np.concatenate([rng.uniform(-0.15, 0.15, 2), rng.uniform(-np.pi, np.pi, 1)])
    quat = pin.Quaternion(pin.rpy.rpyToMatrix(rpy)).coeffs()
    q = np.concatenate([rng.uniform(-0.1, 0.1, 2), rng.uniform(0.2, 0.25, 1), quat])
    q = np.concatenate([q, q_posture + rng.uniform(-0.15, 0.15, 12)])
    v = np.concatenate([rng.normal(0.0, 0.15, 3), rng.normal(0.0, 0.3, 3), rng.normal(0.0, 1.0, 12)])
    kin = _kinematics(model, data, q, v)
    stance = np.asarray(stance, dtype=bool)
    weight = pin.computeTotalMass(model) * 9.81
    n = max(int(stance.sum()), 1)
    f_ref = np.zeros((4, 3))
    f_ref[:, 2] = weight / n * rng.uniform(0.8, 1.2, 4)
    f_ref[:, :2] = rng.normal(0.0, 0.5, (4, 2))
    f_ref[~stance] = 0.0
    return dict(
        q=q,
        v=v,
        stance=stance,
        f_ref=f_ref,
        contact_pos=kin["pos"] + rng.uniform(-0.005, 0.005, (4, 3)),
        foot_pos=kin["pos"] + rng.uniform(-0.02, 0.02, (4, 3)),
        foot_vel=rng.normal(0.0, 0.3, (4, 3)),
        foot_acc=rng.normal(0.0, 2.0, (4, 3)),
        q_posture=np.asarray(q_posture, dtype=float),
    )


CASE_KEYS = ("q", "v", "stance", "f_ref", "contact_pos", "foot_pos", "foot_vel", "foot_acc", "q_posture")


def save_cases(path, cases, gains, urdf_path):
    """Write cases and gains to an ``.npz`` file for :func:`main`."""
    arrays = {k: np.stack([np.asarray(c[k]) for c in cases]) for k in CASE_KEYS}
    arrays.update({"gain_" + k: np.asarray(float(gains[k])) for k in GAIN_NAMES})
    np.savez(path, urdf_path=np.asarray(urdf_path), **arrays)


def load_cases(path):
    """Read what :func:`save_cases` wrote: ``(cases, gains, urdf_path)``."""
    z = np.load(path)
    n = z["q"].shape[0]
    cases = [{k: z[k][i] for k in CASE_KEYS} for i in range(n)]
    gains = {k: float(z["gain_" + k]) for k in GAIN_NAMES}
    return cases, gains, str(z["urdf_path"])


def main(argv):
    """``tsid_reference.py CASES.npz RESULTS.npz``: solve the cases with TSID."""
    if len(argv) != 3:
        raise SystemExit("usage: tsid_reference.py CASES.npz RESULTS.npz")
    cases, gains, urdf_path = load_cases(argv[1])
    tau, dv, f, status = tsid_wbc(urdf_path, cases, gains)
    np.savez(argv[2], tau=tau, dv=dv, f=f, status=status)


if __name__ == "__main__":
    main(sys.argv)
