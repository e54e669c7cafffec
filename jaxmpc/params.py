"""The one place that holds jaxmpc's defaults, with their units.

Defaults follow the 2020 Python version of the LAAS reactive-walking
controller that the seed describes (``shared/REFERENCE.md``, section 2).
Gains and physical quantities are pytree leaves (``vmap`` and ``grad`` over
them); sizes and time steps are static. Robot quantities (mass, inertia,
shoulders, reference height, standing pose) are computed from the robot's URDF
through :mod:`jaxmpc.rbd`, never typed in. The defaults are Solo12's; another
robot's (:data:`jaxmpc.catalog.ROBOTS`) are Solo12's scaled by the rule of
:func:`scale_gains` from its mass and standing height, with its own torque,
speed and joint limits.
"""

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxmpc import assets, catalog, rbd, robots
from jaxmpc import gait as gaits
from jaxmpc.pytree import pytree_dataclass, static_field

__all__ = [
    "FOOT_FRAMES",
    "STANDING_JOINTS",
    "IMU_POSITION",
    "Timing",
    "FootstepParams",
    "SwingParams",
    "MPCParams",
    "WBCParams",
    "JointPDParams",
    "EstimatorParams",
    "RobotConstants",
    "Params",
    "default_state_weights",
    "later_state_weights",
    "STATE_WEIGHTS",
    "with_state_weights",
    "robot_constants",
    "scale_gains",
    "joint_pd_params",
    "as_dtype",
    "default_params",
    "with_payload",
]

FOOT_FRAMES = robots.ROBOTS["solo12"].feet
"""Solo12's foot frames in the seed's order: front-left, front-right, hind-left, hind-right."""

STANDING_JOINTS = robots.ROBOTS["solo12"].standing
"""Solo12's standing joint pose q0 [rad], (HAA, HFE, KFE) per leg in FL, FR, HL, HR order."""

IMU_POSITION = robots.imu_position(robots.get("solo12"))
"""Position of Solo12's IMU in the base frame [m], its axes those of the base:
where the original's estimator (quadruped-reactive-walking) places it."""


@pytree_dataclass
class Timing:
    """Time steps and horizon (all static).

    Attributes:
      dt: control (whole-body controller and physics) period [s].
      dt_mpc: MPC time step [s].
      horizon: MPC horizon [MPC steps]; one gait period of the default gaits.
      gait_rows: rows of the gait matrix (eq. 18 uses 6).
    """

    dt: float = static_field(0.001)
    dt_mpc: float = static_field(0.02)
    horizon: int = static_field(16)
    gait_rows: int = static_field(6)

    @property
    def k_mpc(self) -> int:
        """Control steps per MPC step (20 at the defaults: the MPC runs at 50 Hz)."""
        return int(round(self.dt_mpc / self.dt))


@pytree_dataclass
class FootstepParams:
    """Footstep planner gains (seed section 3).

    Attributes:
      k_feedback: feedback gain k of eq. 22 [s] (MIT's 0.03).
      max_deviation: largest horizontal distance of a footstep from its
        shoulder [m].
    """

    k_feedback: jnp.ndarray = 0.03
    max_deviation: jnp.ndarray = 0.12


@pytree_dataclass
class SwingParams:
    """Foot trajectory generator settings (seed section 4).

    Attributes:
      apex_height: swing apex height h [m].
      t_lock: the target is frozen this long before touch-down [s].
    """

    apex_height: jnp.ndarray = 0.05
    t_lock: jnp.ndarray = 0.05


def default_state_weights():
    """State weights of eq. 83 in the order of eq. 47 [dimensionless].

    Position weights ``[x y z roll pitch yaw] = [0.1 0.1 1 0.11 0.11 0.11]``;
    linear-velocity weights ``2 sqrt(w_pos)``; angular-velocity weights
    ``0.05 sqrt(w_angle)`` (the 2020 version).
    """
    pos = np.array([0.1, 0.1, 1.0, 0.11, 0.11, 0.11])
    vel = np.concatenate([2.0 * np.sqrt(pos[:3]), 0.05 * np.sqrt(pos[3:])])
    return np.concatenate([pos, vel])


def later_state_weights():
    """The original's later state weights of eq. 83, in the order of eq. 47.

    ``[x y z roll pitch yaw] = [2 2 10 0.25 0.25 10]``, linear velocities
    ``[0.2 0.2 0.2]``, angular velocities ``[0 0 0.3]`` (REFERENCE.md
    section 2): ten times the height weight of :func:`default_state_weights`
    and a tenth of its vertical-velocity weight, so the force plan holds the
    height far more stiffly (first vertical force per metre of height error,
    four feet down: 690 N/m against 18 N/m). With the 2020 weights the height loop is soft
    enough that a few percent of model error in the vertical forces drifts
    the height by centimetres: at 1 m/s the walking trot sinks about 7 mm/s
    and falls after 8-10 s, the pacing gait climbs 3-4 cm/s; with these
    weights both hold their height within a few millimetres.
    """
    return np.array([2.0, 2.0, 10.0, 0.25, 0.25, 10.0, 0.2, 0.2, 0.2, 0.0, 0.0, 0.3])


STATE_WEIGHTS = dict(zip(catalog.STATE_WEIGHT_SETS, (default_state_weights, later_state_weights)))
"""Named state-weight sets of the MPC: the seed's (2020) and the original's later ones."""


def check_state_weights(name: str) -> str:
    """``name`` if it names MPC state weights (a key of :data:`STATE_WEIGHTS`).

    Raises:
      ValueError: if it does not.
    """
    if name not in STATE_WEIGHTS:
        raise ValueError(f"unknown MPC state weights {name!r}; choose one of {', '.join(STATE_WEIGHTS)}")
    return name


def with_state_weights(params: "Params", name: str) -> "Params":
    """``params`` with the MPC state weights named ``name`` (a key of :data:`STATE_WEIGHTS`).

    Raises:
      ValueError: if ``name`` is not a key of :data:`STATE_WEIGHTS`.
    """
    check_state_weights(name)
    weights = jnp.asarray(STATE_WEIGHTS[name](), params.mpc.state_weights.dtype)
    return params.replace(mpc=params.mpc.replace(state_weights=weights))


@pytree_dataclass
class MPCParams:
    """Centroidal MPC weights and limits (seed sections 6-8).

    Attributes:
      state_weights: diagonal of c_X of eqs. 80-83, shape (12,).
      force_weight: w_f of eq. 83 (c_f = w_f I_12) [1/N^2].
      mu: friction coefficient of the linearised cone, eqs. 64 and 78.
      f_max: upper bound on each normal force, eq. 65 [N].
      eps: tolerance ``eps_abs = eps_rel`` of the controller's MPC solve
        (static), the original's OSQP 1e-5. The state feedback in f_0 is a
        few tenths of a newton on forces of 10-25 N: at the QP solver's
        default 1e-3 the ADMM stops before resolving it (25 iterations
        instead of 75 from a cold start) and the force plan's vertical
        stiffness falls from 18 N/m (the optimum, four feet in stance) to
        5 N/m, so that even a robot whose heavier mass the MPC knows sinks
        by 8 mm/s.
      max_iter: ADMM iteration budget of the controller's MPC solve (static,
        a multiple of the solver's ``check_every``, 25), OSQP's default 4000 as
        in the original. A batch's solves run until its slowest member stops,
        so a GPU's loop costs about this budget times an iteration's latency
        where a few robots of the batch need it (experiments/RESULTS.md,
        2026-12-22: 1000 moved the push-recovery task's held-out score by
        -1.1 % +- 1.0 % on 32 robots, the same ones fallen).
      stall_checks: checks (of 25 iterations) without the ADMM's worst
        residual ratio halving after which a solve within ten times its
        tolerances stops as SOLVED_INACCURATE (static; ``qp.Settings``; 0:
        OSQP's rule, run to ``max_iter``). In float32 the seed's 1e-5
        tolerances lie below the rounding floor of the QP's hardest 1 %
        (the 1e-5 force weight makes it ill-conditioned): they ran to 4000
        iterations, getting no closer to the float64 optimum after some 500,
        which 8 checks stop at 750 at most; float64 solves rarely stall
        (experiments/RESULTS.md, 2026-12-22).
    """

    state_weights: jnp.ndarray = dataclasses.field(default_factory=lambda: jnp.asarray(default_state_weights()))
    force_weight: jnp.ndarray = 1e-5
    mu: jnp.ndarray = 0.9
    f_max: jnp.ndarray = 25.0
    eps: float = static_field(1e-5)
    max_iter: int = static_field(4000)
    stall_checks: int = static_field(8)


@pytree_dataclass
class WBCParams:
    """Whole-body (inverse-dynamics) controller gains (seed section 10, TSID 2020).

    Attributes:
      posture_kp: posture task stiffness [1/s^2]; posture_kd its damping [1/s].
      posture_weight: posture task weight.
      contact_kp: contact task stiffness [1/s^2]; contact_kd its damping [1/s].
      mu: friction coefficient of the contact cones.
      f_min: smallest normal force of a stance foot [N].
      f_max: largest normal force of a stance foot [N].
      force_weight: weight of the force-reference tasks. The later value of
        the original (1000, REFERENCE.md section 2) rather than the 2020 value
        (50): with 50 and no base task the inverse dynamics trades the MPC's
        forces for posture and a trotting Solo12 rises by 1-2 cm per step;
        with 1000 the forces follow the MPC and the height stays within 2 mm.
      foot_kp: swing-foot tracking stiffness [1/s^2]; foot_kd its damping [1/s].
      foot_weight: swing-foot tracking weight.
      torque_limit: joint torque bound [N m], one for all joints or (12,)
        (Solo12's: the real robot's 2.5 N m; another robot's: its URDF's efforts).
      safety_q_limit: |q| bound per joint of a leg (HAA, HFE, KFE) [rad] past
        which the safety layer takes over.
      safety_v_limit: joint speed bound of the safety layer [rad/s], one or (12,).
      safety_damping: joint damping of the safety controller [N m s/rad].
      admm_fallback: run the ADMM solver when the active-set solve from the
        previous step's solution fails (static; :mod:`jaxmpc.wbc`). False
        leaves such a step's QP unsolved (``qp_status`` UNSOLVED, the safety
        controller acts), for a loop that redoes those rare steps with the
        fallback, outside the step it runs every period
        (:mod:`sims.mujoco_cpu`).
      lapack: factor the active-set solves' matrices (the QP's 24 x 24
        Hessian, the 44 x 44 Schur complement) with LAPACK's potrf and trsm
        instead of the pure-JAX column loops (static). For one robot outside
        ``vmap`` only: batched LAPACK kernels can deadlock on a 2-core CPU
        under ``vmap`` with jax 0.10.2 (:mod:`jaxmpc.qp.linalg`). A step
        whose matrix is not definite (the loops floor its pivots) then fails
        its checks, as one the active set does not solve. The loop of
        :mod:`sims.mujoco_cpu` turns it on in the step it runs every period.
    """

    posture_kp: jnp.ndarray = 10.0
    posture_kd: jnp.ndarray = 2.0 * math.sqrt(10.0)
    posture_weight: jnp.ndarray = 1.0
    contact_kp: jnp.ndarray = 100.0
    contact_kd: jnp.ndarray = 2.0 * math.sqrt(100.0)
    mu: jnp.ndarray = 0.9
    f_min: jnp.ndarray = 1.0
    f_max: jnp.ndarray = 25.0
    force_weight: jnp.ndarray = 1000.0
    foot_kp: jnp.ndarray = 100.0
    foot_kd: jnp.ndarray = 2.0 * math.sqrt(100.0)
    foot_weight: jnp.ndarray = 500.0
    torque_limit: jnp.ndarray = 2.5
    safety_q_limit: jnp.ndarray = dataclasses.field(default_factory=lambda: jnp.asarray([1.2, 2.1, 3.14]))
    safety_v_limit: jnp.ndarray = 100.0
    safety_damping: jnp.ndarray = 0.1
    admm_fallback: bool = static_field(True)
    lapack: bool = static_field(False)


@pytree_dataclass
class JointPDParams:
    """Joint-space PD towards a fixed pose, the baseline controller of the
    standing scenario and of the bare-physics benchmarks (no gravity
    compensation; :func:`jaxmpc.controller.joint_pd`).

    Attributes:
      kp: stiffness [N m/rad]; 20 keeps the sag of a standing Solo12 under 1 cm.
      kd: damping [N m s/rad].
      q_ref: (12,) target joint positions [rad] (the standing pose q0).
      torque_limit: joint torque bound [N m], one or (12,) (Solo12's 2.5 N m;
        :func:`joint_pd_params` for another robot's).
      timing: the control period and the recording period (static), as for
        the reactive-walking controller.
      robot_name: the robot, a name of :data:`jaxmpc.catalog.ROBOTS` (static;
        :func:`joint_pd_params` sets the rest to match).
    """

    kp: jnp.ndarray = 20.0
    kd: jnp.ndarray = 0.5
    q_ref: jnp.ndarray = dataclasses.field(default_factory=lambda: jnp.asarray(STANDING_JOINTS))
    torque_limit: jnp.ndarray = 2.5
    timing: Timing = dataclasses.field(default_factory=Timing)
    robot_name: str = static_field("solo12")


@pytree_dataclass
class EstimatorParams:
    """State estimator from the IMU and the joint encoders (seed section 1 on
    a robot; :mod:`jaxmpc.estimator`), after the original's later estimator.

    Attributes:
      velocity_time_constant: time constant T_v of the complementary filter
        of the base velocity [s]: leg odometry is trusted below about
        ``1 / (2 pi T_v)`` Hz, the integrated accelerometer above. 0.03 s is
        the original's filter gain at mid-stance (0.97 per 1 ms step, ``T =
        dt a / (1 - a)``).
      height_time_constant: the same for the base height, between the
        integrated vertical velocity and the height above the stance feet
        [s]; 0.009 s is the original's 0.9 per 1 ms step.
      settle_time: a stance foot enters the leg odometry this long after its
        planned touch-down [s] (the original's 16 control steps of 1 ms):
        the impact and the contact settling are left out.
      foot_radius: radius of the foot spheres [m] (from the foot mesh,
        :func:`jaxmpc.assets.foot_radius`): a stance foot rolls on its lowest
        point, which is what stands still.
      imu_position: (3,) IMU position in the base frame [m]
        (:data:`IMU_POSITION`).
    """

    velocity_time_constant: jnp.ndarray = 0.03
    height_time_constant: jnp.ndarray = 0.009
    settle_time: jnp.ndarray = 0.016
    foot_radius: jnp.ndarray = dataclasses.field(default_factory=assets.foot_radius)
    imu_position: jnp.ndarray = dataclasses.field(default_factory=lambda: jnp.asarray(IMU_POSITION))


@pytree_dataclass
class RobotConstants:
    """Robot quantities derived from the URDF at the standing pose.

    Attributes:
      mass: total mass m [kg].
      inertia: composite rotational inertia about the CoM in base axes, bI of
        eq. 52 [kg m^2], shape (3, 3).
      shoulders: horizontal foot positions at the standing pose in the base
        frame, l_shoulders of eqs. 15 and 20 [m], shape (3, 4) with z = 0.
      height: reference CoM height h above the foot centres, eq. 44 [m].
      q0: standing configuration in jaxmpc's convention (position, quaternion
        x y z w, 12 joints), shape (19,), base at the origin.
      name: the robot, a name of :data:`jaxmpc.catalog.ROBOTS` (static).
      feet: its foot frames, FL, FR, HL, HR (static).
    """

    mass: jnp.ndarray
    inertia: jnp.ndarray
    shoulders: jnp.ndarray
    height: jnp.ndarray
    q0: jnp.ndarray
    name: str = static_field("solo12")
    feet: tuple = static_field(FOOT_FRAMES)


def _derived_constants(model, q0, feet=FOOT_FRAMES):
    """mass, inertia, shoulders and height of :class:`RobotConstants` from a model at the standing pose q0."""
    feet = rbd.frame_placement(model, q0, feet)[1].T
    com = rbd.center_of_mass(model, q0)
    return dict(
        mass=rbd.total_mass(model),
        inertia=rbd.centroidal_inertia(model, q0),
        shoulders=feet.at[2].set(0.0),
        height=com[2] - feet[2].mean(),
    )


@functools.lru_cache(maxsize=None)
def _constants(name: str, x64: bool):
    # Computed at the precision JAX runs in (float64 with jax_enable_x64, float32 otherwise): switching
    # JAX's 64-bit mode inside a library call would change global state under the caller.
    robot = robots.get(name)
    model = rbd.build_model(robots.urdf_path(robot))
    q0 = np.concatenate([[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], robots.standing_joints(robot)])
    derived = _derived_constants(model, jnp.asarray(q0, model.mass.dtype), robot.feet)
    return dict({k: np.asarray(v) for k, v in derived.items()}, q0=q0)


def robot_constants(dtype=None, robot: str = "solo12"):
    """The :class:`RobotConstants` of ``robot`` (a name of :data:`jaxmpc.catalog.ROBOTS`), computed from
    its URDF at JAX's current precision (cached).

    Raises:
      ValueError: if ``robot`` is not a known robot.
    """
    c = _constants(robots.get(robot).name, bool(jax.config.jax_enable_x64))
    return RobotConstants(**{k: jnp.asarray(v, dtype=dtype) for k, v in c.items()}, name=robot,
                          feet=robots.get(robot).feet)


@pytree_dataclass
class Params:
    """Every parameter of the controller, as one pytree.

    ``model`` is the rigid-body model (:class:`jaxmpc.rbd.Model`) the
    controller computes kinematics and dynamics with; its inertial leaves are
    parameters too (model error is a perturbation of them). ``gait`` is the
    gait the controller starts with (:class:`jaxmpc.gait.Gait`, integer
    leaves: eq. 18's matrix). ``estimator`` serves a loop that estimates the
    state from the robot's sensors (:mod:`jaxmpc.estimator`); the controller
    itself takes the estimate.
    """

    timing: Timing
    footsteps: FootstepParams
    swing: SwingParams
    mpc: MPCParams
    wbc: WBCParams
    robot: RobotConstants
    model: object
    gait: object
    estimator: EstimatorParams = dataclasses.field(default_factory=EstimatorParams)

    @property
    def robot_name(self) -> str:
        """The robot's name (:data:`jaxmpc.catalog.ROBOTS`), as :attr:`JointPDParams.robot_name`."""
        return self.robot.name


def as_dtype(tree, dtype=None):
    """``tree`` with every floating leaf as a ``dtype`` array (``None``: JAX's default float);
    integer leaves (a gait's matrix) keep their integer type."""
    def cast(x):
        x = jnp.asarray(x)
        return jnp.asarray(x, dtype=dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x

    return jax.tree_util.tree_map(cast, tree)


def _scales(robot: str):
    """(mass ratio s_m, length ratio s_l) of ``robot`` to Solo12: total masses, standing CoM heights h."""
    ref, own = robot_constants(robot="solo12"), robot_constants(robot=robot)
    return float(own.mass / ref.mass), float(own.height / ref.height)


def _limits(robot: str):
    """Torque bound [N m], speed bound [rad/s] and |q| bound per leg joint (3,) [rad] of
    :func:`jaxmpc.robots.limits`; a bound the same for every joint (Solo12's) as one number."""
    lim = robots.limits(robots.get(robot))
    one = [x[0] if np.all(x == x[0]) else x for x in (lim["torque"], lim["velocity"])]
    return jnp.asarray(one[0]), jnp.asarray(one[1]), jnp.asarray(lim["q_range"])


def scale_gains(params: Params, mass_ratio, length_ratio) -> Params:
    """Solo12's gains carried to a robot ``mass_ratio`` times as heavy and ``length_ratio`` times as tall.

    The rule keeps what each gain does rather than its value. Times are kept
    (the control period, the gait's timing, ``k_feedback``, ``t_lock``), so a
    commanded velocity means the same walk and every gain given per unit of
    acceleration (the whole-body tasks' ``kp`` [1/s^2] and ``kd`` [1/s], the
    posture and foot weights, the MPC's state weights) is kept. Then:

    * forces are in proportion to the weight: ``f_min`` and ``f_max`` of the
      MPC and of the whole-body controller times ``mass_ratio``;
    * a force error counts as the acceleration error it causes: the force
      weights of the MPC (eq. 83) and of the whole-body controller divided
      by ``mass_ratio**2``;
    * lengths are in proportion to the standing height: the swing apex and
      the largest footstep deviation times ``length_ratio``;
    * the safety damping [N m s/rad] keeps its damping ratio on a leg whose
      inertia grows as ``m l^2`` and whose stiffness as ``m l``: times
      ``mass_ratio * length_ratio**1.5`` (:func:`joint_pd_params` for the
      joint PD).

    Torque, speed and joint limits are the robot's own, not scaled
    (:func:`default_params`).

    Raises:
      ValueError: if a ratio is not a finite positive number.
    """
    for name, ratio in (("mass_ratio", mass_ratio), ("length_ratio", length_ratio)):
        if not (np.isfinite(ratio) and ratio > 0):
            raise ValueError(f"{name} must be a finite positive number, got {ratio}")
    sm, sl = mass_ratio, length_ratio
    mpc, wbc = params.mpc, params.wbc
    return params.replace(
        footsteps=params.footsteps.replace(max_deviation=params.footsteps.max_deviation * sl),
        swing=params.swing.replace(apex_height=params.swing.apex_height * sl),
        mpc=mpc.replace(f_max=mpc.f_max * sm, force_weight=mpc.force_weight / sm**2),
        wbc=wbc.replace(f_min=wbc.f_min * sm, f_max=wbc.f_max * sm, force_weight=wbc.force_weight / sm**2,
                        safety_damping=wbc.safety_damping * sm * sl**1.5),
    )


def default_params(dtype=None, gait: str = "walking_trot", robot: str = "solo12") -> Params:
    """The defaults of this module for ``robot``: its model and constants from its URDF, the gains
    Solo12's scaled by :func:`scale_gains`, its own torque, speed and joint limits.

    Args:
      dtype: floating dtype of every leaf (``None``: JAX's default).
      gait: the gait the controller starts with, a name of
        :data:`jaxmpc.gait.GAIT_NAMES`.
      robot: a name of :data:`jaxmpc.catalog.ROBOTS`.

    Raises:
      ValueError: if ``robot`` is not a known robot.
    """
    timing = Timing()
    torque, speed, q_range = _limits(robots.get(robot).name)
    p = Params(
        timing=timing,
        footsteps=FootstepParams(),
        swing=SwingParams(),
        mpc=MPCParams(),
        wbc=WBCParams(torque_limit=torque, safety_v_limit=speed, safety_q_limit=q_range),
        robot=robot_constants(robot=robot),
        model=rbd.build_model(robots.urdf_path(robots.get(robot))),
        gait=gaits.library_gait(gait, timing),
        estimator=EstimatorParams(foot_radius=assets.foot_radius(robots.get(robot).foot_mesh),
                                  imu_position=jnp.asarray(robots.imu_position(robots.get(robot)))),
    )
    if robot != "solo12":
        p = scale_gains(p, *_scales(robot))
    return as_dtype(p, dtype)


def joint_pd_params(dtype=None, robot: str = "solo12") -> JointPDParams:
    """The joint PD of :class:`JointPDParams` for ``robot``: Solo12's gains with the same sag angle
    (``kp`` times ``m l``, the weight's torque) and damping ratio (``kd`` times ``m l^1.5``,
    :func:`scale_gains`), towards the robot's standing pose, within its torque limits.

    Raises:
      ValueError: if ``robot`` is not a known robot.
    """
    torque, _, _ = _limits(robots.get(robot).name)
    pd = JointPDParams(q_ref=jnp.asarray(robots.standing_joints(robots.get(robot))), torque_limit=torque,
                       robot_name=robot)
    if robot != "solo12":
        sm, sl = _scales(robot)
        pd = pd.replace(kp=pd.kp * sm * sl, kd=pd.kd * sm * sl**1.5)
    return as_dtype(pd, dtype)


def with_payload(params: Params, payload, com_offset=None) -> Params:
    """The parameters of the robot carrying ``payload`` [kg] at its base's centre of mass,
    that centre moved by ``com_offset`` (3,) [m, base frame]: the controller told its model error.

    The same change as the simulator's (:func:`sims.disturbances.model_error`) made to the
    controller's own model: the base's mass and centre of mass in ``params.model`` (the
    whole-body controller's dynamics, section 10), its rotational inertia about its centre
    kept; the robot constants that follow from the model are derived again at the standing
    pose, as for the nominal robot: the MPC's mass m and inertia bI (eqs. 52, 60-63) and the
    reference height h (eq. 44), whose posture then stays the standing one. The shoulders
    (foot positions) do not depend on the masses. Pure and traceable: ``vmap`` it over
    payloads for a batch of robots, each told its own.
    """
    dtype = params.model.mass.dtype
    # The root (the base) is the first body of the model's level order.
    model = params.model.replace(mass=params.model.mass.at[0].add(jnp.asarray(payload, dtype)))
    if com_offset is not None:
        model = model.replace(com=model.com.at[0].add(jnp.asarray(com_offset, dtype)))
    derived = _derived_constants(model, params.robot.q0.astype(dtype), params.robot.feet)
    robot = params.robot.replace(**{k: derived[k].astype(getattr(params.robot, k).dtype)
                                    for k in ("mass", "inertia", "height")})
    return params.replace(model=model, robot=robot)
