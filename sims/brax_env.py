"""A brax environment around the reactive-walking controller: Solo12 walking in MJX (tracker issue 22).

:class:`Solo12MPC` is a ``brax.envs.base.Env``, registered as :data:`ENV_NAME`
(``brax.envs.get_environment("solo12_mpc", **kwargs)`` builds it once this
module is imported), so brax's training wrappers
(``brax.envs.wrappers.training.wrap``) and trainers (``ppo.train``,
``apg.train``) drive it as any of theirs. Its step is the project's closed
loop, differentiable end to end: the MPC's and the whole-body controller's
QPs implicitly, MJX in reverse mode when the model is built with
``solver_iterations=1``. Importing this module also makes brax 0.14.2's
trainers run on jax 0.10.2 (:func:`sims.brax_compat.install`).

One environment step is one planning period of the controller (``k_mpc`` = 20
control steps of 1 ms at the defaults, :attr:`Solo12MPC.dt` = 20 ms): the MPC
(seed sections 2-9, :func:`jaxmpc.controller.mpc_update`) at the period's
start, then at each control step the swing generators and the whole-body
controller (sections 4 and 10, :func:`jaxmpc.controller.control_step`) and
one MJX physics step. Every environment plans at every step, so the MPC is no
branch: under ``vmap`` it runs once per period for every environment.

Action, (:data:`ACTION_SIZE`,) = (11,), each entry in [-1, 1]: a residual on
the controller.

* ``action[0:8]``: per-foot footstep offsets (dx, dy) of FL, FR, HL, HR, times
  ``foot_offset_limit`` [m], in the local (heading) frame. They are added to
  the footstep planner's targets of the period (eqs. 20-29,
  :func:`jaxmpc.footsteps.footstep_plan` ``offset``): the MPC plans its forces
  on the shifted footholds and the swing feet fly to them.
* ``action[8:11]``: a velocity-command offset (vx, vy, wz) times
  ``command_offset_limit`` [m/s, m/s, rad/s], added to the episode's command
  before the planner and the MPC (eq. 30).

Entries outside [-1, 1] are clipped; an action with a non-finite entry is
replaced by zeros (the plain controller acts for that period), the step is
flagged (``metrics["bad_action"]``) and the episode ends. A step whose
simulator or controller state turns non-finite keeps the state it started
from and ends the episode (``metrics["nonfinite"]``), so no NaN is stored in
any environment's state.

Observation, (:data:`OBSERVATION_SIZE`,) = (64,), the parts of
:data:`OBSERVATION` in order, at the end of the step:

* ``height`` (1): base height above the ground [m];
* ``gravity`` (3): the unit gravity direction in the base frame;
* ``velocity`` (3): base linear velocity in the local (heading) frame [m/s];
* ``angular_velocity`` (3): base angular velocity in the base frame [rad/s];
* ``joint_positions`` (12): joint angles minus the standing pose q0 [rad];
* ``joint_velocities`` (12) [rad/s];
* ``command`` (3): the episode's command (vx, vy, wz) for the next period,
  local frame [m/s, m/s, rad/s] (without the action's offset);
* ``contacts`` (4): the gait's contact status of each foot for the next
  period (1: stance);
* ``phase`` (4): the fraction of each foot's current stance or swing phase
  elapsed, in [0, 1];
* ``footholds`` (8): each foot's next planned touch-down (x, y) relative to
  the base, local frame [m] (offsets included);
* ``action`` (11): the action just applied (clipped; zeros if it was bad).

Reward of a step (:class:`RewardWeights`), with ``v`` the period's mean local
(vx, vy, wz) and ``c`` the episode's command (offset excluded)::

  r = (1 - done) (w_tracking exp(-|v_xy - c_xy|^2 / s_v^2)
                  + w_yaw exp(-(v_wz - c_wz)^2 / s_w^2) + w_alive)
      - w_energy E

where ``E`` [J] is the period's sum of |torque . joint speed| dt.

Termination: a fall at the period's end (:func:`sims.closed_loop.has_fallen`:
base below 0.10 m, roll or pitch beyond 1 rad), a bad action or a non-finite
step. Episode length is the wrappers' (``episode_length`` of ``wrap``).

State: ``pipeline_state`` is the ``mjx.Data``; ``info["controller"]`` the
controller's :class:`jaxmpc.controller.ControllerState`, ``info["command"]``
the environment's command target, ``info["push"]`` the episode's push (a
:class:`sims.disturbances.Disturbance`: a lateral impulse drawn uniformly
between the bounds ``info["push_impulse"]`` [N s], to the left or the right
of the heading, starting at a time drawn in ``push_window`` [s] after the
episode's start, for ``push_duration`` [s]), ``info["rng"]`` the key of the
next push. ``info["push_impulse"]`` starts as the constructor's
``push_impulse``; set it after a reset to push each environment of a batch
within its own bounds (an evaluation at given impulses) without compiling
again.

Resets: brax's ``AutoResetWrapper`` restores ``pipeline_state`` and ``obs``
but not ``info``. An episode starts wherever the simulator's clock
(``mjx.Data.time``) is zero, as :meth:`Solo12MPC.reset` and that wrapper
leave it (the standing start, the same for every episode): there the step
restarts the controller in its standing-start state and draws a new push.
The command drawn by :meth:`Solo12MPC.reset` stays the environment's for
every episode, as the observation the wrapper restores shows it. The
command ramps linearly from zero over ``command_ramp`` [s].

Public names:
  ENV_NAME                     the name the environment is registered under.
  ACTION_SIZE, OBSERVATION, OBSERVATION_SIZE    the action's size, the observation's parts.
  RewardWeights                the reward's weights and scales.
  sanitize_action(action)      clipped action and its bad-action flag.
  Solo12MPC                    the environment.
  rollout(env, policy, keys, n_steps, ...)    a batch of episodes under a policy, without resets.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
from brax import envs as brax_envs
from brax.envs import base as brax_base

from jaxmpc import controller as ctl
from jaxmpc import estimator as estimation
from jaxmpc import gait as gaits
from jaxmpc import spatial
from jaxmpc.params import Params, as_dtype, default_params, with_state_weights
from jaxmpc.pytree import pytree_dataclass
from sims import brax_compat, closed_loop, solo12
from sims import disturbances as dist
from sims.rollout import mjx

__all__ = ["ENV_NAME", "ACTION_SIZE", "OBSERVATION", "OBSERVATION_SIZE", "RewardWeights", "sanitize_action",
           "Solo12MPC", "rollout"]

ENV_NAME = "solo12_mpc"
"""The name :class:`Solo12MPC` is registered under in ``brax.envs``."""

ACTION_SIZE = 11
"""Footstep offsets (4 feet x (dx, dy)) and a command offset (vx, vy, wz)."""

OBSERVATION = (
    ("height", 1),
    ("gravity", 3),
    ("velocity", 3),
    ("angular_velocity", 3),
    ("joint_positions", 12),
    ("joint_velocities", 12),
    ("command", 3),
    ("contacts", 4),
    ("phase", 4),
    ("footholds", 8),
    ("action", ACTION_SIZE),
)
"""The observation's parts and their sizes, in order (module docstring)."""

OBSERVATION_SIZE = sum(size for _, size in OBSERVATION)


@pytree_dataclass
class RewardWeights:
    """Weights and scales of the reward (module docstring).

    Attributes:
      tracking: w_tracking, weight of the planar velocity tracking term.
      yaw: w_yaw, weight of the yaw-rate tracking term.
      alive: w_alive, reward of a period that ends standing.
      energy: w_energy, cost per joule of the period's mechanical work [1/J].
      velocity_scale: s_v [m/s].
      yaw_rate_scale: s_w [rad/s].
    """

    tracking: jnp.ndarray = 1.0
    yaw: jnp.ndarray = 0.5
    alive: jnp.ndarray = 1.0
    energy: jnp.ndarray = 0.5
    velocity_scale: jnp.ndarray = 0.25
    yaw_rate_scale: jnp.ndarray = 0.5


def sanitize_action(action):
    """The action the environment applies, and whether it was bad.

    Args:
      action: (:data:`ACTION_SIZE`,) policy output.

    Returns:
      ``(action, bad)``: ``action`` clipped to [-1, 1], or zeros if any entry
      was not finite (``bad``, a boolean scalar, is then True). The gradient
      is that of the clip where the action is finite, zero elsewhere.
    """
    finite = jnp.isfinite(action)
    bad = ~jnp.all(finite)
    safe = jnp.where(finite, action, 0.0)
    return jnp.where(bad, 0.0, jnp.clip(safe, -1.0, 1.0)), bad


def _tree_where(cond, a, b):
    return jax.tree_util.tree_map(lambda x, y: jnp.where(cond, x, y), a, b)


def _all_finite(tree):
    leaves = [x for x in jax.tree_util.tree_leaves(tree) if jnp.issubdtype(x.dtype, jnp.inexact)]
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))


def _cast(tree, dtype):
    """``tree`` with its floating leaves (NumPy or JAX arrays) as ``dtype``."""
    def cast(x):
        return x.astype(dtype) if hasattr(x, "dtype") and np.issubdtype(x.dtype, np.floating) else x

    return jax.tree_util.tree_map(cast, tree)


def _check_range(name, value, size, unit, positive=False):
    """``value`` as a (size,) float array, checked finite (and positive)."""
    array = np.asarray(value, dtype=float)
    if array.shape != (size,) or not np.all(np.isfinite(array)) or (positive and not np.all(array > 0)):
        kind = "positive" if positive else "finite"
        raise ValueError(f"{name} must be {size} {kind} number(s) [{unit}], got {value!r}")
    return array


def _check_interval(name, value, unit, lower=-math.inf):
    array = np.asarray(value, dtype=float)
    if array.shape != (2,) or not np.all(np.isfinite(array)) or not lower <= array[0] <= array[1]:
        raise ValueError(f"{name} must be (low, high) with {lower} <= low <= high [{unit}], got {value!r}")
    return array


class Solo12MPC(brax_base.Env):
    """Solo12 walking under the reactive-walking controller, a policy acting on it (module docstring).

    Args:
      params: controller parameters (:func:`jaxmpc.params.default_params`
        when None), cast to ``dtype``.
      dtype: floating dtype of the environment's states, observations and
        rewards; None: JAX's default (float32, float64 under x64), the
        dtype of the counters brax's wrappers add.
      mpc_weights: the MPC state weights, a name of
        :data:`jaxmpc.params.STATE_WEIGHTS` (``"seed"`` keeps those of
        ``params``'s).
      command_low, command_high: (3,) bounds of the uniform draw of the
        episode's command (vx, vy, wz) [m/s, m/s, rad/s] at reset.
      command_ramp: the command rises linearly from zero over this time [s]
        (0: a step).
      push_impulse: (low, high) bounds of the uniform draw of each episode's
        lateral push impulse [N s] ((0, 0): no push).
      push_window: (t0, t1) [s]: a push starts at a time drawn uniformly in
        it, from the episode's start.
      push_duration: how long a push lasts [s].
      foot_offset_limit: largest footstep offset per axis [m] (action 1).
      command_offset_limit: (3,) largest command offsets (vx, vy, wz) [m/s,
        m/s, rad/s] (action 1).
      reward: :class:`RewardWeights`.
      friction: foot/ground friction coefficient of the simulated world.
      solver_iterations: MJX constraint-solver iterations (1 for reverse-mode
        gradients through the physics, e.g. ``apg.train``).
      ls_iterations: MJX line-search iterations.
      estimator: the state the controller is handed (:data:`sims.closed_loop.ESTIMATORS`): the
        simulator's (``"perfect"``) or the complementary filter of the robot's IMU and encoders,
        whose state rides in ``State.info["estimator"]`` (None with the perfect one).

    Raises:
      ValueError: for a bound, range, limit or dtype outside what the
        arguments above allow.
    """

    def __init__(self, params: Params = None, *, dtype=None, mpc_weights: str = "seed",
                 command_low=(0.0, -0.2, -0.3), command_high=(0.5, 0.2, 0.3), command_ramp: float = 0.5,
                 push_impulse=(0.0, 0.0), push_window=(0.5, 1.0), push_duration: float = 0.1,
                 foot_offset_limit: float = 0.04, command_offset_limit=(0.3, 0.3, 0.5),
                 reward: RewardWeights = RewardWeights(), friction: float = 1.0, solver_iterations: int = 4,
                 ls_iterations: int = 8, estimator: str = "perfect"):
        dtype = jnp.zeros(()).dtype if dtype is None else jnp.dtype(dtype)
        if not jnp.issubdtype(dtype, jnp.floating):
            raise ValueError(f"dtype must be a floating type (float32 or float64), got {dtype}")
        low = _check_range("command_low", command_low, 3, "m/s, m/s, rad/s")
        high = _check_range("command_high", command_high, 3, "m/s, m/s, rad/s")
        if np.any(low > high):
            raise ValueError(f"command_low must not exceed command_high, got {command_low} and {command_high}")
        if not (command_ramp >= 0 and math.isfinite(command_ramp)):
            raise ValueError(f"command_ramp must be a non-negative time [s], got {command_ramp}")
        impulse = _check_interval("push_impulse", push_impulse, "N s", lower=0.0)
        window = _check_interval("push_window", push_window, "s", lower=0.0)
        if not (push_duration > 0 and math.isfinite(push_duration)):
            raise ValueError(f"push_duration must be a positive time [s], got {push_duration}")
        foot_limit = _check_range("foot_offset_limit", [foot_offset_limit], 1, "m", positive=True)[0]
        command_limit = _check_range("command_offset_limit", command_offset_limit, 3, "m/s, m/s, rad/s",
                                     positive=True)
        params = default_params(dtype) if params is None else as_dtype(params, dtype)
        if mpc_weights != "seed":
            params = with_state_weights(params, mpc_weights)
        self._params = params
        self._estimator = closed_loop.check_estimator(estimator, params)
        setup = closed_loop.make_setup(params, friction=friction, solver_iterations=solver_iterations,
                                       ls_iterations=ls_iterations)
        self._setup = setup.replace(mjx_model=_cast(setup.mjx_model, dtype), data=_cast(setup.data, dtype))
        seen = closed_loop.measure(self._setup.data)
        self._start_filter = None
        if self._estimator == "complementary":
            self._start_filter = closed_loop.start_estimate(self._setup.mjx_model, params, self._setup.data)
            seen = self._start_filter[1]
        self._start = ctl.init_state(params, seen)
        self._push = jax.tree_util.tree_map(lambda x: x[0], dist.neutral(self._setup, 1, dtype=dtype))
        self._push = self._push.replace(push_duration=jnp.asarray(push_duration, dtype))
        self._dtype = dtype
        self._command_range = (jnp.asarray(low, dtype), jnp.asarray(high, dtype))
        self._command_ramp = float(command_ramp)
        self._push_impulse = tuple(float(x) for x in impulse)
        self._push_window = tuple(float(x) for x in window)
        self._foot_limit = float(foot_limit)
        self._command_limit = jnp.asarray(command_limit, dtype)
        self._reward = as_dtype(reward, dtype)

    # ------------------------------------------------------------ brax's Env

    @property
    def observation_size(self) -> int:
        return OBSERVATION_SIZE

    @property
    def action_size(self) -> int:
        return ACTION_SIZE

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def dt(self) -> float:
        """One environment step [s]: the controller's planning period."""
        return self._params.timing.dt_mpc

    @property
    def params(self) -> Params:
        """The controller's parameters."""
        return self._params

    @property
    def setup(self) -> closed_loop.Setup:
        """The MJX model and the standing start (:class:`sims.closed_loop.Setup`)."""
        return self._setup

    def reset(self, rng) -> brax_base.State:
        """An episode at the standing start, its command drawn from ``rng`` (module docstring)."""
        key_command, key_next = jax.random.split(rng)
        low, high = self._command_range
        target = jax.random.uniform(key_command, (3,), self._dtype, low, high)
        data, controller = self._setup.data, self._start
        action = jnp.zeros(ACTION_SIZE, self._dtype)
        zero = jnp.zeros((), self._dtype)
        info = dict(controller=controller, command=target, push=self._push,
                    push_impulse=jnp.asarray(self._push_impulse, self._dtype), rng=key_next, estimator=self._start_filter)
        obs = self._observe(data, controller, self._command(target, controller.tick), action)
        metrics = dict(tracking=zero, energy=zero, velocity_error=zero, fallen=zero, bad_action=zero, nonfinite=zero)
        return brax_base.State(pipeline_state=data, obs=obs, reward=zero, done=zero, metrics=metrics, info=info)

    def step(self, state: brax_base.State, action) -> brax_base.State:
        """One planning period under ``action`` (module docstring)."""
        data = state.pipeline_state
        fresh = data.time < 0.5 * self._setup.timestep
        rng, key = jax.random.split(state.info["rng"])
        push = _tree_where(fresh, self._draw_push(key, state.info["push_impulse"]), state.info["push"])
        rng = jnp.where(fresh, rng, state.info["rng"])
        controller = _tree_where(fresh, self._start, state.info["controller"])
        filt = _tree_where(fresh, self._start_filter, state.info["estimator"])
        action, bad = sanitize_action(jnp.asarray(action, self._dtype))
        offset = action[:8].reshape(4, 2) * self._foot_limit
        command = self._command(state.info["command"], controller.tick)
        new_controller, new_data, sums, new_filt = jax.checkpoint(self._period)(
            controller, data, command + action[8:] * self._command_limit, offset, push, filt)
        finite = _all_finite((new_data.qpos, new_data.qvel, new_controller, new_filt))
        new_data = _tree_where(finite, new_data, data)
        new_controller = _tree_where(finite, new_controller, controller)
        new_filt = _tree_where(finite, new_filt, filt)
        sums = _tree_where(finite, sums, closed_loop.zero_sums(self._dtype))
        fallen = closed_loop.has_fallen(closed_loop.measure(new_data).q)
        done = fallen | bad | ~finite
        reward, tracking, energy = self._rewards(sums, command, done)
        obs = self._observe(new_data, new_controller, self._command(state.info["command"], new_controller.tick),
                            action)
        info = dict(state.info, controller=new_controller, push=push, rng=rng, estimator=new_filt)
        as_float = lambda x: jnp.asarray(x, self._dtype)
        # Keys a wrapper added (brax's EvalWrapper adds "reward") stay.
        metrics = dict(state.metrics, tracking=tracking, energy=energy,
                       velocity_error=jnp.linalg.norm(sums["velocity"][:2] - command[:2]),
                       fallen=as_float(fallen), bad_action=as_float(bad), nonfinite=as_float(~finite))
        return state.replace(pipeline_state=new_data, obs=obs, reward=reward, done=as_float(done), metrics=metrics,
                             info=info)

    # ------------------------------------------------------------ the period

    def _period(self, controller, data, command, offset, push, filt):
        """The MPC then ``k_mpc`` control steps (whole-body controller and physics) of one robot; the
        controller sees the simulator's state, or with the complementary estimator ``filt``'s
        ``(EstimatorState, Measurement)``, which the step's sensors then update."""
        params, setup = self._params, self._setup
        estimated = filt is not None
        controller = ctl.mpc_update(params, controller, filt[1] if estimated else closed_loop.measure(data), command,
                                    foothold_offset=offset)

        def control(carry, _):
            controller, data, sums, filt = carry
            meas = closed_loop.measure(data)
            tick = controller.tick
            tau, controller, diag = ctl.control_step(params, controller, filt[1] if estimated else meas, command)
            data = dist.apply_push(setup.mjx_model, push, data.replace(ctrl=tau), meas.q, tick, setup.timestep)
            data = mjx.step(setup.mjx_model, data)
            if estimated:
                sensors = solo12.read_sensors(setup.mjx_model, data, self._dtype)
                filt = estimation.step(params, filt[0], sensors, controller.contacts)
            sums = closed_loop.add_control_step(sums, meas, tau, tau, diag.safety, setup.timestep, setup.period)
            return (controller, data, sums, filt), None

        carry = (controller, data, closed_loop.zero_sums(self._dtype), filt)
        # Checkpointed per control step as in closed_loop.run: the reverse pass carries the loop's state, not every
        # step's residuals.
        (controller, data, sums, filt), _ = jax.lax.scan(jax.checkpoint(control), carry, None, length=setup.period)
        return controller, data, sums, filt

    def _command(self, target, tick):
        """The episode's command at control step ``tick``: ``target`` after the ramp."""
        if self._command_ramp == 0:
            return target
        t = tick.astype(self._dtype) * self._setup.timestep
        return target * jnp.clip(t / self._command_ramp, 0.0, 1.0)

    def _draw_push(self, key, bounds):
        """An episode's lateral push, its impulse within ``bounds`` (module docstring)."""
        key_impulse, key_side, key_time = jax.random.split(key, 3)
        impulse = jax.random.uniform(key_impulse, (), self._dtype, bounds[0], bounds[1])
        side = jnp.where(jax.random.bernoulli(key_side), 1.0, -1.0).astype(self._dtype)
        start = jax.random.uniform(key_time, (), self._dtype, *self._push_window)
        return self._push.replace(push_impulse=impulse, push_direction=side * (math.pi / 2), push_time=start)

    def _rewards(self, sums, command, done):
        """The step's reward, its tracking term and its energy [J] (module docstring)."""
        w = self._reward
        velocity = sums["velocity"]
        planar = jnp.sum((velocity[:2] - command[:2]) ** 2)
        yaw = (velocity[2] - command[2]) ** 2
        tracking = w.tracking * jnp.exp(-planar / w.velocity_scale**2) + w.yaw * jnp.exp(-yaw / w.yaw_rate_scale**2)
        standing = 1.0 - jnp.asarray(done, self._dtype)
        reward = standing * (tracking + w.alive) - w.energy * sums["energy"]
        return reward, tracking, sums["energy"]

    def _observe(self, data, controller, command, action):
        """The observation (module docstring) at ``data`` with the controller in ``controller``."""
        timing = self._params.timing
        meas = closed_loop.measure(data)
        q, v = meas.q, meas.v
        rot = spatial.quaternion_to_rotation(q[3:7])
        heading = spatial.rotation_z(spatial.rotation_to_rpy(rot)[2])
        phase = gaits.phase_timing(controller.gait, timing)
        progress = phase.elapsed / jnp.maximum(phase.duration, timing.dt_mpc)
        footholds = (controller.footholds - q[:3]) @ heading
        parts = [
            q[2:3],
            -rot[2],
            heading.T @ (rot @ v[:3]),
            v[3:6],
            q[7:] - self._params.robot.q0[7:],
            v[6:],
            command,
            phase.contact,
            progress,
            footholds[:, :2].reshape(-1),
            action,
        ]
        return jnp.concatenate([jnp.asarray(p, self._dtype) for p in parts])


def rollout(env: Solo12MPC, policy, keys, n_steps: int, push_impulse=None, step=None) -> dict:
    """A batch of episodes of ``n_steps`` periods from ``env.reset(keys)``, without resets.

    Args:
      env: the environment.
      policy: ``policy(obs) -> actions``, batched: (B, 64) -> (B, 11).
      keys: (B, 2) PRNG keys, one reset each.
      n_steps: periods to run.
      push_impulse: (B, 2) bounds of each environment's push impulse [N s]
        (``info["push_impulse"]``); None: the environment's.
      step: the batched step to use (``jax.jit(jax.vmap(env.step))``, so a
        caller can share one compiled step); None: one is made.

    Returns:
      dict of (B, n_steps) NumPy arrays: ``reward``, ``done``, each entry of
      the state's ``metrics``, and ``alive``: no episode end up to and
      including that step.

    Raises:
      ValueError: if ``n_steps`` is not positive or ``push_impulse`` is not
        (B, 2) finite bounds with 0 <= low <= high.
    """
    if n_steps < 1:
        raise ValueError(f"n_steps must be a positive number of periods, got {n_steps}")
    step = jax.jit(jax.vmap(env.step)) if step is None else step
    state = jax.jit(jax.vmap(env.reset))(keys)
    if push_impulse is not None:
        bounds = np.asarray(push_impulse, dtype=float)
        if bounds.shape != (len(keys), 2) or not np.all(np.isfinite(bounds)) or not np.all(
                (0 <= bounds[:, 0]) & (bounds[:, 0] <= bounds[:, 1])):
            raise ValueError(f"push_impulse must be ({len(keys)}, 2) bounds 0 <= low <= high [N s], got "
                             f"{np.asarray(push_impulse).tolist()}")
        state = state.replace(info=dict(state.info, push_impulse=jnp.asarray(bounds, state.reward.dtype)))
    records = []
    for _ in range(n_steps):
        state = step(state, policy(state.obs))
        records.append(dict(state.metrics, reward=state.reward, done=state.done))
    out = {k: np.stack([np.asarray(r[k]) for r in records], axis=1) for k in records[0]}
    out["alive"] = np.cumsum(out["done"] > 0, axis=1) == 0
    return out


brax_envs.register_environment(ENV_NAME, Solo12MPC)
brax_compat.install()
