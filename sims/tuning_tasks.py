"""Named tuning tasks (tracker issue 21): objectives in which the footstep law counts.

The footstep feedback of eq. 22, ``k (v - v_ref)``, moves the feet to
correct a velocity error. A batch of short nominal rollouts hardly has one,
so its tracking error hardly depends on k (issue 10). A task's robots have
velocity errors to correct: their commands step (from rest to a forward
and lateral speed, a turn switched on and off), their base is pushed
sideways once, and they walk on ground of random friction carrying a
payload the controller is not told (:mod:`sims.disturbances`), for several
seconds. The controller starts from the task's MPC state weights (the
original's later ones, :meth:`Task.controller`). The score is the tracking
error plus an instability penalty: height and tilt errors (smooth) and a
fixed cost per fallen step (:class:`sims.tuning.Weights`).

A task draws two batches from different seeds: a training batch, on which
the parameters are tuned, and a held-out batch, on which they are compared
(and which a sweep evaluates). Each robot's scenario comes from its own
generator ``numpy.random.default_rng([seed, b])`` (robot ``b`` of the robots
drawn with ``seed``), so robot ``b`` is the same in any batch that holds it
and a held-out set can be cut into batches of one size (``first``), which
share one compiled program.

Public names:
  Task                  what a task fixes (scenarios, duration, controller weights, scoring, estimator);
                        ``with_duration``, ``controller``.
  TASKS                 the tasks by name (names and one-line descriptions: :data:`sims.catalog.TUNING_TASKS`).
  get_task(name)        a task by name.
  scenario_batch(...)   a batch of a task's robots (:class:`sims.tuning.Batch`).
  objective(...)        the task's objective on a batch of a seed.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxmpc import joystick
from jaxmpc.params import Params, check_state_weights, with_state_weights
from sims import catalog
from sims import disturbances as dist
from sims import tuning

__all__ = ["Task", "TASKS", "get_task", "scenario_batch", "objective"]


@dataclasses.dataclass(frozen=True)
class Task:
    """A tuning task: how its robots are drawn, how long they run, how they are scored.

    Every range is ``(low, high)``, drawn uniformly per robot.

    Attributes:
      name: the task's name (a key of :data:`sims.catalog.TUNING_TASKS`).
      duration: simulated time per rollout [s].
      start: time left out of the score at the start [s].
      gait: the gait (:data:`jaxmpc.gait.GAIT_NAMES`).
      speed: forward command after the first step [m/s].
      lateral: lateral command after the first step [m/s].
      turn: magnitude of the yaw-rate command while turning [rad/s] (random sign).
      first_step: when the command steps from rest to (speed, lateral) [s].
      turn_on: when the turn is switched on [s].
      turn_length: how long it stays on [s].
      rise: how long each command step takes (a linear ramp) [s].
      push: lateral push impulse [N s] (to the left or right of the heading,
        :data:`sims.catalog.DISTURBANCES`).
      push_window: when the push starts [s] (it lasts
        :data:`sims.catalog.PUSH_DURATION`).
      friction: foot/ground friction coefficient mu.
      payload: mass added at the base's centre of mass [kg], not told to
        the controller.
      mpc_weights: the MPC state weights the controller starts from
        (:data:`jaxmpc.catalog.STATE_WEIGHT_SETS`): the original's later ones,
        because with the seed's soft height loop the untold payload sinks
        and fells most robots within the 3 s whatever k is (16 held-out
        robots at k = 0.03: 9 fallen against 5, J 0.363 against 0.208;
        experiments/RESULTS.md, twelfth session), and their stiff height
        loop is what the 1 m/s commands need.
      velocity_weights, height_weight, tilt_weight, fall_cost: the score
        (:func:`sims.tuning.make_weights`).
      train_seed, train_robots: the training batch.
      held_out_seed, held_out_robots: the held-out batch.
      smoothing: default randomised smoothing, ``((path, sigma), ...)``.
      window, clip: default gradient estimator (:class:`sims.tuning.Estimator`):
        truncation window [MPC steps] and clipping norm of one robot's
        gradient in one window (1: the ninth session's exact per-robot dJ/dk
        over 1 s lay within 0.42, while single windows through a fall or a
        contact jump reach 1e2-1e5 and, unclipped, freeze or fling adam;
        experiments/RESULTS.md, eleventh and twelfth sessions).
      gradient: default estimator kind (:data:`sims.tuning.ESTIMATOR_KINDS`):
        mixed, because the pathwise estimate does not see the falls, which
        are what rises with k here: on the 3 s curve at 32 held-out robots it
        was negative at 16 of 24 evaluations and took every start up the
        curve (ends 1.3-3.2x the sweep's best), where the mixed one turned
        two of three starts back to its bottom (1.24x and 1.03x; the third
        stayed at 0.15); experiments/RESULTS.md, fourteenth and fifteenth
        sessions.
      resample: tune on a fresh training batch at every evaluation (the
        training seed's next robots; stochastic gradient descent on the
        expected objective) rather than on one fixed batch, whose own optimum
        a small batch fits instead of the held-out one's.
    """

    name: str
    duration: float = 3.0
    start: float = 0.0
    gait: str = "walking_trot"
    speed: tuple = (0.3, 1.0)
    lateral: tuple = (-0.2, 0.2)
    turn: tuple = (0.3, 0.8)
    first_step: tuple = (0.2, 0.5)
    turn_on: tuple = (1.0, 1.6)
    turn_length: tuple = (0.4, 0.8)
    rise: float = 0.1
    push: tuple = (1.0, 3.0)
    push_window: tuple = (0.5, 2.4)
    friction: tuple = (0.5, 1.0)
    payload: tuple = (0.0, 0.5)
    mpc_weights: str = "later"
    velocity_weights: tuple = (1.0, 1.0, 0.1)
    height_weight: float = 100.0
    tilt_weight: float = 1.0
    fall_cost: float = 1.0
    train_seed: int = 0
    train_robots: int = 8
    held_out_seed: int = 1000
    held_out_robots: int = 16
    smoothing: tuple = (("footsteps.k_feedback", 0.01),)
    window: int = 25
    clip: float = 1.0
    gradient: str = "mixed"
    resample: bool = True

    def check(self):
        """Raise ``ValueError`` for a task no batch can be drawn from."""
        for name in ("speed", "lateral", "turn", "first_step", "turn_on", "turn_length", "push", "push_window",
                     "friction", "payload"):
            lo, hi = getattr(self, name)
            if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi):
                raise ValueError(f"task {self.name!r}: {name} must be a finite (low, high) with low <= high, "
                                 f"got {getattr(self, name)}")
        if not self.rise > 0:
            raise ValueError(f"task {self.name!r}: rise must be positive [s], got {self.rise}")
        last = self.turn_on[1] + self.turn_length[1] + self.rise
        if not (0 <= self.first_step[0] and self.first_step[1] + self.rise <= self.turn_on[0] and last <= self.duration):
            raise ValueError(f"task {self.name!r}: the command steps must come in order within the {self.duration} s "
                             "rollout (first step, then the turn on and off)")
        if self.push_window[1] + catalog.PUSH_DURATION > self.duration or self.push[0] < 0:
            raise ValueError(f"task {self.name!r}: pushes must be non-negative and end within the rollout")
        if self.friction[0] <= 0 or self.payload[0] < 0:
            raise ValueError(f"task {self.name!r}: friction must be positive and payloads non-negative")
        try:
            check_state_weights(self.mpc_weights)
            tuning.Estimator(kind=self.gradient).check()
        except ValueError as e:
            raise ValueError(f"task {self.name!r}: {e}") from None

    def fill(self, args, *names: str, **renamed: str):
        """``args`` (an ``argparse.Namespace``) with each of its settings ``names`` that is None set to the
        task's attribute of that name, and each ``renamed`` setting (``setting="attribute"``) to the task's
        attribute named: the task's defaults for what a command line leaves unset."""
        for name, attribute in dict({n: n for n in names}, **renamed).items():
            if getattr(args, name) is None:
                setattr(args, name, getattr(self, attribute))
        return args

    def controller(self, params: Params) -> Params:
        """``params`` with the task's MPC state weights (:func:`jaxmpc.params.with_state_weights`), the
        controller its robots start from."""
        self.check()
        return with_state_weights(params, self.mpc_weights)

    def with_duration(self, duration: float) -> "Task":
        """The task with every time of its scenarios (steps, rise, push window, score start) scaled by
        ``duration / self.duration`` (the push's own length stays :data:`sims.catalog.PUSH_DURATION`, the
        estimator's window its number of MPC steps): a shorter version for small runs."""
        if not duration > 0:
            raise ValueError(f"duration must be positive [s], got {duration}")
        f = duration / self.duration
        scale = {name: tuple(f * x for x in getattr(self, name))
                 for name in ("first_step", "turn_on", "turn_length", "push_window")}
        return dataclasses.replace(self, duration=duration, start=f * self.start, rise=f * self.rise, **scale)

    def profiles(self, rngs, dtype=None) -> joystick.Profile:
        """The robots' command profiles (one generator each): rest, a step to (vx, vy), a turn on and off."""
        times, values = [], []
        for rng in rngs:
            a = rng.uniform(*self.first_step)
            b = rng.uniform(*self.turn_on)
            c = b + rng.uniform(*self.turn_length)
            vx, vy = rng.uniform(*self.speed), rng.uniform(*self.lateral)
            wz = rng.choice([-1.0, 1.0]) * rng.uniform(*self.turn)
            r = self.rise
            times.append([0.0, a, a + r, b, b + r, c, c + r])
            values.append([[0, 0, 0], [0, 0, 0], [vx, vy, 0], [vx, vy, 0], [vx, vy, wz], [vx, vy, wz], [vx, vy, 0]])
        each = [joystick.piecewise(t, v) for t, v in zip(times, values)]
        return jax.tree_util.tree_map(lambda *x: jnp.asarray(jnp.stack(x), dtype), *each)

    def specs(self, rngs):
        """The robots' disturbance specifications and seeds (:func:`sims.disturbances.make_disturbances`)."""
        specs, seeds = [], []
        for rng in rngs:
            specs.append(dict(lateral_push=rng.uniform(*self.push), friction=rng.uniform(*self.friction),
                              payload=rng.uniform(*self.payload)))
            seeds.append(int(rng.integers(2**31)))
        return specs, seeds


_TASKS = {
    "push_recovery": Task(name="push_recovery"),
}
TASKS = {name: _TASKS[name] for name in catalog.TUNING_TASKS}
"""The named tasks (their names and descriptions are :data:`sims.catalog.TUNING_TASKS`)."""


def get_task(name: str) -> Task:
    """The task named ``name``.

    Raises:
      ValueError: for an unknown name (the message lists the known ones).
    """
    if name not in TASKS:
        raise ValueError(f"unknown tuning task {name!r}; choose one of {', '.join(TASKS)}")
    return TASKS[name]


def scenario_batch(task: Task, setup, seed: int, n_robots: int, leaves: tuning.LeafSpec, params: Params,
                   dtype=None, first: int = 0, paired: bool = False) -> tuning.Batch:
    """Robots ``first, ..., first + n_robots - 1`` of the task's robots drawn with ``seed`` (module
    docstring), at rest at the start.

    Args:
      task: the task.
      setup: the set-up they run in (:func:`sims.tuning.make_setup`).
      seed: non-negative seed of the batch.
      n_robots: robots, even (antithetic smoothing draws).
      first: the first robot's index (a set of robots split into batches of
        one size shares one compiled program).
      leaves: the tuned leaves (shapes of the smoothing draws).
      params: parameters whose leaf shapes the draws follow.
      dtype: floating dtype.
      paired: robot ``first + b + n/2`` runs robot ``first + b``'s scenario
        (a batch of ``n/2`` scenarios, each at both draws of its antithetic
        pair: :class:`sims.tuning.Batch`).

    Raises:
      ValueError: for a bad task, a negative seed or an odd batch.
    """
    task.check()
    if int(seed) != seed or seed < 0 or int(first) != first or first < 0:
        raise ValueError(f"seed and first must be non-negative integers, got {seed} and {first}")
    if n_robots < 2 or n_robots % 2:
        raise ValueError(f"n_robots must be even and at least 2 (antithetic pairs), got {n_robots}")
    scenario = [b % (n_robots // 2) if paired else b for b in range(n_robots)]
    rngs = [np.random.default_rng([int(seed), int(first) + i]) for i in scenario]
    profiles = task.profiles(rngs, dtype)
    specs, seeds = task.specs(rngs)
    settings = dist.Settings(push_window=tuple(task.push_window))
    disturbance = dist.make_disturbances(setup, specs, seeds, settings, dtype=dtype)
    noise = tuning.smoothing_draws(np.random.default_rng([int(seed), int(first), n_robots, 1]), n_robots, leaves,
                                   params, dtype)
    return tuning.Batch(profiles=profiles, base_velocity=jnp.zeros((n_robots, 6), dtype), noise=noise,
                        disturbance=disturbance, paired=bool(paired))


def objective(task: Task, params: Params, leaves: tuning.LeafSpec, *, seed: int, n_robots: int, first: int = 0,
              setup=None, smoothing=None, devices=None, estimator: str = "perfect",
              paired: bool = False) -> tuning.Objective:
    """The task's objective on ``n_robots`` drawn with ``seed`` (:func:`scenario_batch`).

    Args:
      task: the task.
      params: controller parameters (their dtype is the objective's; the
        task's own are :meth:`Task.controller` of the defaults).
      leaves: the tuned leaves.
      seed, n_robots, first: the batch (the task's ``train_seed`` or
        ``held_out_seed``; :func:`scenario_batch`).
      setup: a set-up to share (default: :func:`sims.tuning.make_setup`).
      smoothing: path -> sigma (default: the task's, for the leaves tuned).
      devices: the devices the rollouts are split over.
      estimator: the state the controller is handed (:data:`sims.closed_loop.ESTIMATORS`).
      paired: the batch in antithetic pairs of one scenario (:func:`scenario_batch`; the
        zeroth-order and mixed gradient estimators need it).
    """
    dtype = jnp.asarray(params.footsteps.k_feedback).dtype
    setup = tuning.make_setup(params) if setup is None else setup
    if smoothing is None:
        smoothing = {p: s for p, s in task.smoothing if p in leaves.paths}
    weights = tuning.make_weights(task.velocity_weights, task.height_weight, 0.0, task.tilt_weight, task.fall_cost,
                                  dtype=dtype)
    batch = scenario_batch(task, setup, seed, n_robots, leaves, params, dtype, first, paired)
    return tuning.build_objective(setup, params, leaves, batch, weights,
                                  duration=task.duration, start=task.start,
                                  gait=task.gait, smoothing=smoothing, devices=devices, estimator=estimator)
