"""Gradient tuning of controller parameters through the closed loop (tracker issue 10).

The objective is the mean squared velocity-tracking error of a batch of
closed-loop rollouts (:func:`sims.closed_loop.run`) with randomised commands
and initial base velocities, as a function of chosen parameter leaves
(``footsteps.k_feedback``, the gain k of the seed's eq. 22, first). Its
gradient is taken end to end by reverse mode through MJX (the JAX
implementation, with ``opt.iterations = 1``: the constraint solver's
``while_loop`` is not reverse-differentiable otherwise), the controller and
its two QPs (the centroidal MPC of sections 6-9 and the inverse dynamics of
section 10, both differentiated implicitly through their KKT conditions by
:mod:`jaxmpc.qp.diff`). The rollout is ``jax.checkpoint``-ed per MPC step, so
the memory of a gradient grows with the number of MPC steps, not control
steps.

Gradients through contact are noisy: a touch-down that moves by one physics
step changes the trajectory by a jump that the pathwise derivative does not
see. Two things make the objective's gradient usable: the batch average, and
randomised smoothing (Gaussian smoothing of the parameters with common random
numbers): robot ``b`` of the batch runs at ``phi + sigma * eps_b`` with fixed
antithetic draws ``eps_b``, so the batch mean estimates
``E_eps J(phi + sigma eps)`` and stays one deterministic function of ``phi``
that finite differences and a parameter sweep can check.

Parameters are optimised in coordinates ``phi``: the leaf itself, or its
logarithm for leaves named with a ``log:`` prefix (weights that must stay
positive).

Public names:
  get_leaf, set_leaf                  a parameter leaf by its dotted path.
  LeafSpec, parse_leaves              which leaves are tuned, in which coordinates.
  Batch, sample_batch                 randomised commands, initial velocities, smoothing draws.
  Weights                             the objective's weights.
  Objective, make_objective           what one evaluation of the objective needs.
  loss                                the objective and its per-robot figures.
  value, value_and_grad, sweep        the jitted objective, its gradient, a parallel batch of it.
  central_difference                  central finite difference along one leaf.
  tune                                an optax loop with a progress bar.
  add_arguments, run                  the ``jaxmpc tune`` command line.
"""

import argparse
import csv
import functools
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxmpc import centroidal
from jaxmpc import gait as gaits
from jaxmpc import joystick, parallel
from jaxmpc.params import Params, default_params
from jaxmpc.pytree import pytree_dataclass, static_field
from sims import closed_loop

__all__ = [
    "get_leaf",
    "set_leaf",
    "LeafSpec",
    "parse_leaves",
    "Batch",
    "sample_batch",
    "Weights",
    "Objective",
    "make_objective",
    "loss",
    "value",
    "value_and_grad",
    "sweep",
    "central_difference",
    "tune",
    "add_arguments",
    "run",
]


def _split(path):
    parts = path.split(".")
    if len(parts) != 2 or not all(parts):
        raise ValueError(f"a leaf path is 'group.name' (e.g. footsteps.k_feedback), got {path!r}")
    return parts


def _group(params: Params, path):
    group, name = _split(path)
    if group in ("timing", "model", "robot") or not hasattr(params, group):
        raise ValueError(
            f"{path!r}: tunable groups are footsteps, swing, mpc and wbc (timing is static; robot and model "
            "are the robot's own quantities)"
        )
    sub = getattr(params, group)
    if not hasattr(sub, name):
        fields = ", ".join(f for f in sub.__dataclass_fields__)
        raise ValueError(f"{path!r}: params.{group} has no leaf {name!r}; it has {fields}")
    return group, name, sub


def get_leaf(params: Params, path: str):
    """The leaf ``params.<group>.<name>`` named by ``path`` ('group.name').

    Raises:
      ValueError: for a malformed path, an unknown leaf, or a group that is
        not a controller gain (timing, robot, model).
    """
    _, name, sub = _group(params, path)
    return getattr(sub, name)


def set_leaf(params: Params, path: str, value) -> Params:
    """``params`` with the leaf named by ``path`` replaced by ``value`` (same checks as :func:`get_leaf`)."""
    group, name, sub = _group(params, path)
    return params.replace(**{group: sub.replace(**{name: value})})


@pytree_dataclass
class LeafSpec:
    """Which leaves are tuned and in which coordinates (all static).

    Attributes:
      paths: dotted leaf paths ('group.name'), in order.
      log: per path, whether it is optimised as ``phi = log(value)``.
    """

    paths: tuple = static_field(())
    log: tuple = static_field(())

    def to_params(self, phi: dict) -> dict:
        """Leaf values from optimiser coordinates."""
        return {p: jnp.exp(phi[p]) if lg else phi[p] for p, lg in zip(self.paths, self.log)}

    def from_params(self, values: dict) -> dict:
        """Optimiser coordinates from leaf values."""
        return {p: jnp.log(values[p]) if lg else jnp.asarray(values[p]) for p, lg in zip(self.paths, self.log)}


def parse_leaves(text: str, params: Params) -> LeafSpec:
    """A :class:`LeafSpec` from 'path[,log:path...]' (e.g. 'footsteps.k_feedback,log:mpc.state_weights').

    Raises:
      ValueError: for an empty list, a repeated or unknown leaf, or a log
        leaf whose current value is not positive.
    """
    items = [t.strip() for t in text.split(",") if t.strip()]
    if not items:
        raise ValueError("name at least one leaf to tune, e.g. footsteps.k_feedback")
    paths, log = [], []
    for item in items:
        lg = item.startswith("log:")
        path = item[4:] if lg else item
        value = np.asarray(get_leaf(params, path))
        if path in paths:
            raise ValueError(f"leaf {path!r} is named twice")
        if lg and not np.all(value > 0):
            raise ValueError(f"log:{path} needs a positive value, got {value.tolist()}")
        paths.append(path)
        log.append(lg)
    return LeafSpec(paths=tuple(paths), log=tuple(log))


@pytree_dataclass
class Batch:
    """The randomised part of the objective, one entry per robot.

    Attributes:
      profiles: (robots,) velocity profiles (constant commands (vx, vy, wz)).
      base_velocity: (robots, 6) initial base velocity in MuJoCo's qvel
        convention (linear in the world frame [m/s], angular in the base frame
        [rad/s]).
      noise: dict path -> (robots, *leaf shape) standard normal draws of the
        randomised smoothing, in antithetic pairs.
    """

    profiles: joystick.Profile
    base_velocity: jnp.ndarray
    noise: dict


def _ranges(ranges):
    ranges = np.asarray(ranges, dtype=float)
    if ranges.shape != (3, 2) or not np.all(np.isfinite(ranges)) or np.any(ranges[:, 1] < ranges[:, 0]):
        raise ValueError(f"command ranges must be three finite (low, high) pairs with low <= high, got {ranges.tolist()}")
    return ranges


def sample_batch(seed: int, n_robots: int, command_ranges, base_velocity_std, leaves: LeafSpec, params: Params,
                 dtype=None) -> Batch:
    """Random constant commands, initial base velocities and smoothing draws.

    Args:
      seed: NumPy seed (the batch is fixed: every evaluation of one objective
        sees the same robots).
      n_robots: batch size; even (the smoothing draws come in pairs
        ``eps, -eps``).
      command_ranges: ((vx_lo, vx_hi), (vy_lo, vy_hi), (wz_lo, wz_hi))
        [m/s, m/s, rad/s]; commands are uniform in these boxes.
      base_velocity_std: standard deviation of the initial base linear
        velocity (x, y) [m/s] and yaw rate [rad/s] (the other components
        start at rest, so the feet stay on the ground).
      leaves: the tuned leaves (shapes of their draws).
      params: parameters whose leaf shapes the draws follow.
      dtype: floating dtype of the arrays.

    Raises:
      ValueError: for an odd or non-positive batch, bad ranges or a negative
        standard deviation.
    """
    if n_robots < 2 or n_robots % 2:
        raise ValueError(f"n_robots must be even and at least 2 (antithetic pairs), got {n_robots}")
    if not base_velocity_std >= 0:
        raise ValueError(f"base_velocity_std must be non-negative, got {base_velocity_std}")
    ranges = _ranges(command_ranges)
    rng = np.random.default_rng(seed)
    commands = rng.uniform(ranges[:, 0], ranges[:, 1], size=(n_robots, 3))
    velocity = np.zeros((n_robots, 6))
    velocity[:, [0, 1, 5]] = base_velocity_std * rng.standard_normal((n_robots, 3))
    half = n_robots // 2
    noise = {}
    for path in leaves.paths:
        draw = rng.standard_normal((half,) + np.shape(get_leaf(params, path)))
        noise[path] = jnp.asarray(np.concatenate([draw, -draw]), dtype)
    profiles = joystick.Profile(
        times=jnp.zeros((n_robots, 1), dtype), values=jnp.asarray(commands[:, None, :], dtype)
    )
    return Batch(profiles=profiles, base_velocity=jnp.asarray(velocity, dtype), noise=noise)


@pytree_dataclass
class Weights:
    """Weights of the objective (leaves).

    Attributes:
      velocity: (3,) weights of the squared (vx, vy, wz) errors [s^2/m^2,
        s^2/m^2, s^2/rad^2].
      height: weight of the squared CoM height error [1/m^2] (0: off).
      energy: weight of the mean mechanical power |tau . qd| [1/W] (0: off).
    """

    velocity: jnp.ndarray
    height: jnp.ndarray
    energy: jnp.ndarray


@pytree_dataclass
class Objective:
    """One closed-loop objective: the rollouts and how they are scored.

    Attributes:
      setup: the MJX model and standing start (``solver_iterations=1``).
      params: the parameters the tuned leaves are written into.
      gait: the gait every robot follows.
      batch: the randomised commands, initial velocities and draws.
      weights: the objective's weights.
      smoothing: dict path -> standard deviation of the randomised smoothing
        in optimiser coordinates (0: none).
      leaves: the tuned leaves (static).
      n_mpc_steps: MPC steps per rollout (static).
      start_step: MPC steps left out of the score at the start (static).
      mesh: the devices the batch's rollouts are split over (static; see
        :func:`jaxmpc.parallel.over_runs`).
    """

    setup: closed_loop.Setup
    params: Params
    gait: gaits.Gait
    batch: Batch
    weights: Weights
    smoothing: dict
    leaves: LeafSpec = static_field(LeafSpec())
    n_mpc_steps: int = static_field(25)
    start_step: int = static_field(0)
    mesh: object = static_field(None)


def make_objective(params: Params, leaves: LeafSpec, *, n_robots: int, duration: float, start: float = 0.0,
                   gait: str = "walking_trot", command_ranges=((0.0, 0.5), (-0.2, 0.2), (-0.3, 0.3)),
                   base_velocity_std: float = 0.05, velocity_weights=(1.0, 1.0, 0.1), height_weight: float = 0.0,
                   energy_weight: float = 0.0, smoothing=None, friction: float = 1.0, seed: int = 0,
                   ls_iterations: int = 8, devices=None) -> Objective:
    """Build an :class:`Objective` (the MJX model is built here, with ``opt.iterations = 1``).

    Args:
      params: controller parameters (their dtype is the objective's).
      leaves: the tuned leaves.
      n_robots: rollouts per evaluation (even).
      duration: simulated time of each rollout [s], a multiple of ``dt_mpc``.
      start: time left out of the score at the start [s].
      gait: a :data:`jaxmpc.gait.GAIT_NAMES` gait.
      command_ranges, base_velocity_std, seed: see :func:`sample_batch`.
      velocity_weights, height_weight, energy_weight: see :class:`Weights`.
      smoothing: dict path -> sigma (optimiser coordinates); missing: 0.
      friction: foot/ground friction coefficient.
      ls_iterations: MJX line-search iterations.
      devices: the devices the rollouts are split over, evenly (default:
        every local device).

    Raises:
      ValueError: for a duration that is not a positive multiple of
        ``dt_mpc``, a start outside [0, duration), negative weights or
        sigmas, a smoothing entry for a leaf that is not tuned, or a batch
        that does not split evenly over the devices.
    """
    dt_mpc = params.timing.dt_mpc
    n_mpc = int(round(duration / dt_mpc))
    if n_mpc < 1 or abs(n_mpc * dt_mpc - duration) > 1e-9:
        raise ValueError(f"duration must be a positive multiple of dt_mpc = {dt_mpc} s, got {duration}")
    start_step = int(round(start / dt_mpc))
    if not 0 <= start_step < n_mpc:
        raise ValueError(f"start must be in [0, duration) = [0, {duration}) s, got {start}")
    smoothing = dict(smoothing or {})
    unknown = set(smoothing) - set(leaves.paths)
    if unknown:
        raise ValueError(f"smoothing given for leaves that are not tuned: {sorted(unknown)}")
    if any(not s >= 0 for s in smoothing.values()):
        raise ValueError(f"smoothing sigmas must be non-negative, got {smoothing}")
    w = np.asarray(velocity_weights, dtype=float)
    if w.shape != (3,) or np.any(~(w >= 0)) or not height_weight >= 0 or not energy_weight >= 0:
        raise ValueError("weights must be non-negative, with three velocity weights (vx, vy, wz)")
    mesh = parallel.runs_mesh(devices)
    if n_robots % mesh.devices.size:
        raise ValueError(f"n_robots must be a multiple of the {mesh.devices.size} devices it is split over, "
                         f"got {n_robots}")
    dtype = jnp.asarray(params.footsteps.k_feedback).dtype
    setup = closed_loop.make_setup(params, friction=friction, solver_iterations=1, ls_iterations=ls_iterations)
    batch = sample_batch(seed, n_robots, command_ranges, base_velocity_std, leaves, params, dtype)
    objective = Objective(
        setup=setup,
        params=params,
        gait=gaits.library_gait(gait, params.timing),
        batch=batch,
        weights=Weights(
            velocity=jnp.asarray(w, dtype), height=jnp.asarray(height_weight, dtype),
            energy=jnp.asarray(energy_weight, dtype),
        ),
        smoothing={p: jnp.asarray(smoothing.get(p, 0.0), dtype) for p in leaves.paths},
        leaves=leaves,
        n_mpc_steps=n_mpc,
        start_step=start_step,
        mesh=mesh,
    )
    return parallel.place(objective, False, mesh)


def _robot_params(objective: Objective, phi: dict):
    """Parameters batched over robots at ``phi + sigma eps_b`` and their vmap axes."""
    leaves = objective.leaves
    n = objective.batch.base_velocity.shape[0]
    per_robot = {
        p: jnp.broadcast_to(phi[p], (n,) + jnp.shape(phi[p])) + objective.smoothing[p] * objective.batch.noise[p]
        for p in leaves.paths
    }
    values = leaves.to_params(per_robot)
    params = objective.params
    axes = jax.tree_util.tree_map(lambda _: None, objective.params)
    for p in leaves.paths:
        params = set_leaf(params, p, values[p])
        axes = set_leaf(axes, p, 0)
    return params, axes


def loss(objective: Objective, phi: dict):
    """The objective at optimiser coordinates ``phi`` (dict path -> array).

    ``J = mean_b mean_{t >= start} [sum_c w_c (vbar_{b,t,c} - cmd_{b,t,c})^2
    + w_h (h_{b,t} - h)^2] + w_e mean_b P_b``, with ``vbar`` the local
    (vx, vy, wz) averaged over MPC step t (``trace['velocity']``), ``h`` the
    reference CoM height of eq. 44, and ``P_b`` robot b's mean mechanical
    power over the scored steps.

    Returns:
      ``(J, aux)``; ``aux`` holds per-robot ``tracking`` (the mean squared
      weighted velocity error), ``rms_velocity_error`` (vx, vy, wz) [m/s,
      m/s, rad/s], ``fallen``, ``safety_steps`` and ``qp_failures`` (MPC
      steps whose QP was not solved).
    """
    params, axes = _robot_params(objective, phi)

    def simulate(setup, gait, params, profiles, base_velocity):
        state = closed_loop.init(setup, params, gait, base_velocity.shape[0], axes)
        qvel = state.data.qvel.at[:, :6].set(base_velocity.astype(state.data.qvel.dtype))
        state = state.replace(data=state.data.replace(qvel=qvel))
        _, trace = closed_loop.run(setup, params, profiles, state, objective.n_mpc_steps, axes)
        return {k: trace[k] for k in ("velocity", "command", "height", "energy", "fallen", "safety_steps",
                                      "qp_status")}

    batched = parallel.batched_spec(objective.params, objective.leaves.paths, set_leaf)
    split = parallel.over_runs(simulate, (False, False, batched, True, True), True, objective.mesh)
    trace = split(objective.setup, objective.gait, params, objective.batch.profiles, objective.batch.base_velocity)
    s = objective.start_step
    error = trace["velocity"][:, s:] - trace["command"][:, s:]
    w = objective.weights
    tracking = jnp.mean(jnp.sum(w.velocity * error**2, axis=-1), axis=1)
    height = jnp.mean((trace["height"][:, s:] - objective.params.robot.height) ** 2, axis=1)
    power = jnp.sum(trace["energy"][:, s:], axis=1) / ((objective.n_mpc_steps - s) * objective.params.timing.dt_mpc)
    total = jnp.mean(tracking + w.height * height + w.energy * power)
    aux = dict(
        tracking=tracking,
        rms_velocity_error=jnp.sqrt(jnp.mean(error**2, axis=1)),
        fallen=trace["fallen"][:, -1],
        safety_steps=jnp.sum(trace["safety_steps"], axis=1),
        qp_failures=jnp.sum(trace["qp_status"] != centroidal.STATUS_SOLVED, axis=1),
    )
    return total, aux


value = jax.jit(loss)
"""``value(objective, phi) -> (J, aux)``: :func:`loss`, jitted. The objective is
an argument, so every objective of the same sizes shares one executable."""

value_and_grad = jax.jit(jax.value_and_grad(loss, argnums=1, has_aux=True))
"""``value_and_grad(objective, phi) -> ((J, aux), dJ/dphi)``: reverse mode
through the checkpointed rollout, jitted."""

sweep = jax.jit(jax.vmap(loss, in_axes=(None, 0)))
"""``sweep(objective, phis) -> (J, aux)``: :func:`loss` at every point of
``phis`` (leaves with a leading axis), all in one parallel batch, jitted."""


def central_difference(value, phi: dict, path: str, h: float, index=()):
    """``(J(phi + h e) - J(phi - h e)) / 2h`` along one component of one leaf.

    Args:
      value: ``value(phi) -> (J, aux)`` (e.g. ``functools.partial(value, objective)``).
      phi: the point (optimiser coordinates).
      path: the leaf.
      h: the step (> 0).
      index: the component of a vector leaf (``()`` for a scalar leaf).

    Raises:
      ValueError: for a non-positive step or a leaf not in ``phi``.
    """
    if not h > 0:
        raise ValueError(f"the finite-difference step must be positive, got {h}")
    if path not in phi:
        raise ValueError(f"leaf {path!r} is not among the tuned leaves {sorted(phi)}")
    plus = dict(phi, **{path: jnp.asarray(phi[path]).at[index].add(h)})
    minus = dict(phi, **{path: jnp.asarray(phi[path]).at[index].add(-h)})
    return (float(value(plus)[0]) - float(value(minus)[0])) / (2.0 * h)


def _as_lists(tree):
    return jax.tree_util.tree_map(lambda x: np.asarray(x).tolist(), tree)


def _fresh(phi):
    """``phi`` as new, strongly typed arrays on no particular device: every point then has the same jit
    signature (an update computed from the objective's committed arrays is committed, a start given as
    ``jnp.asarray(0.1)`` is weakly typed, and either would compile the objective again)."""
    return {p: jnp.asarray(np.asarray(v)) for p, v in phi.items()}


def tune(value_and_grad, phi0: dict, leaves: LeafSpec, optimizer, steps: int, progress: bool = True, callback=None):
    """Run ``optimizer`` (an optax ``GradientTransformation``) for ``steps`` updates from ``phi0``.

    The objective and its gradient are evaluated ``steps + 1`` times: before
    each update and once at the end, so the history ends with the value of
    the returned point.

    Args:
      value_and_grad: ``value_and_grad(phi) -> ((J, aux), dJ/dphi)``.
      phi0: start (optimiser coordinates).
      leaves: the tuned leaves (for the logged leaf values).
      optimizer: optax transformation.
      steps: number of updates (>= 0).
      progress: show a tqdm progress bar with the loss and gradient norm.
      callback: called with each history entry as it is made (e.g. to save).

    Returns:
      ``(phi, history)``: the final point and one dict per evaluation with
      ``step``, ``loss``, ``grad_norm``, ``phi``, ``grad`` (dJ/dphi),
      ``values`` (leaf values), ``fallen`` (robots fallen), ``seconds``.
    """
    import optax
    from tqdm import tqdm

    if steps < 0:
        raise ValueError(f"steps must be non-negative, got {steps}")
    phi = _fresh(phi0)
    opt_state = optimizer.init(phi)
    history = []
    bar = tqdm(total=steps + 1, disable=not progress, desc="tune", unit="eval")
    for step in range(steps + 1):
        t0 = time.perf_counter()
        (value, aux), grad = value_and_grad(phi)
        grad_norm = float(optax.tree.norm(grad))
        entry = dict(
            step=step,
            loss=float(value),
            grad_norm=grad_norm,
            phi=_as_lists(phi),
            grad=_as_lists(grad),
            values=_as_lists(leaves.to_params(phi)),
            fallen=int(np.sum(aux["fallen"])),
            seconds=time.perf_counter() - t0,
        )
        history.append(entry)
        if callback is not None:
            callback(entry)
        bar.set_postfix(loss=f"{entry['loss']:.5g}", grad=f"{grad_norm:.3g}")
        bar.update(1)
        if step < steps:
            updates, opt_state = optimizer.update(grad, opt_state, phi)
            phi = _fresh(optax.apply_updates(phi, updates))
    bar.close()
    return phi, history


def _pair(text):
    try:
        lo, hi = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be 'low,high' (two numbers), got {text!r}")
    if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi):
        raise argparse.ArgumentTypeError(f"must be finite with low <= high, got {text!r}")
    return lo, hi


def _assignment(text):
    path, sep, value = text.partition("=")
    if not sep or not path:
        raise argparse.ArgumentTypeError(f"must be PATH=VALUE (e.g. footsteps.k_feedback=0.1), got {text!r}")
    try:
        numbers = [float(x) for x in value.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"VALUE must be a number or comma-separated numbers, got {value!r}")
    return path.strip(), numbers[0] if len(numbers) == 1 else numbers


def _number(kind, low, strict):
    def parse(text):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number, got {text!r}")
        if not (value > low if strict else value >= low) or not np.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be {'>' if strict else '>='} {low}, got {text}")
        return value

    return parse


def _weights(text):
    try:
        w = [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be three comma-separated numbers, got {text!r}")
    if len(w) != 3 or not all(x >= 0 for x in w):
        raise argparse.ArgumentTypeError(f"must be three non-negative numbers (vx, vy, wz), got {text!r}")
    return tuple(w)


def add_arguments(parser):
    """Command-line options of ``jaxmpc tune``."""
    pos_int, pos_float, nonneg = _number(int, 0, True), _number(float, 0.0, True), _number(float, 0.0, False)
    parser.add_argument(
        "--leaves", default="footsteps.k_feedback",
        help="comma-separated leaves to tune, 'log:' before a positive one to tune its logarithm "
        "(default footsteps.k_feedback; e.g. footsteps.k_feedback,log:mpc.state_weights)",
    )
    parser.add_argument("--init", type=_assignment, action="append", default=[], metavar="PATH=VALUE",
                        help="start value of a tuned leaf (repeatable; default: the parameter defaults)")
    parser.add_argument("--steps", type=_number(int, 0, False), default=20, help="optimiser updates (default 20)")
    parser.add_argument("--optimizer", choices=("adam", "sgd"), default="adam", help="optax optimiser (default adam)")
    parser.add_argument("--lr", type=pos_float, default=0.005,
                        help="learning rate, in optimiser coordinates (default 0.005)")
    parser.add_argument("--robots", type=pos_int, default=8, help="rollouts per evaluation, even (default 8)")
    parser.add_argument("--duration", type=pos_float, default=1.0, help="simulated time per rollout [s] (default 1.0)")
    parser.add_argument("--start", type=nonneg, default=0.0,
                        help="time left out of the score at the start [s] (default 0)")
    parser.add_argument("--gait", choices=gaits.GAIT_NAMES, default="walking_trot", help="gait (default walking_trot)")
    parser.add_argument("--vx", type=_pair, default=(0.0, 0.5),
                        help="range of commanded vx [m/s] (default 0,0.5; a negative low as --vx=-0.2,0.3)")
    parser.add_argument("--vy", type=_pair, default=(-0.2, 0.2), help="range of commanded vy [m/s] (default -0.2,0.2)")
    parser.add_argument("--wz", type=_pair, default=(-0.3, 0.3),
                        help="range of commanded yaw rate [rad/s] (default -0.3,0.3)")
    parser.add_argument("--base-velocity-std", type=nonneg, default=0.05,
                        help="std of the initial base vx, vy [m/s] and yaw rate [rad/s] (default 0.05)")
    parser.add_argument("--velocity-weights", type=_weights, default=(1.0, 1.0, 0.1),
                        help="weights of the squared vx, vy, wz errors (default 1,1,0.1)")
    parser.add_argument("--height-weight", type=nonneg, default=0.0,
                        help="weight of the squared CoM height error [1/m^2] (default 0)")
    parser.add_argument("--energy-weight", type=nonneg, default=0.0,
                        help="weight of the mean mechanical power [1/W] (default 0)")
    parser.add_argument("--smoothing", type=_assignment, action="append", default=[], metavar="PATH=SIGMA",
                        help="randomised smoothing of a tuned leaf, sigma in optimiser coordinates (repeatable)")
    parser.add_argument("--sweep", type=_number(int, 1, True), default=None, metavar="N",
                        help="also evaluate N values of the (single, scalar) tuned leaf in one parallel batch")
    parser.add_argument("--sweep-range", type=_pair, default=(0.0, 0.1),
                        help="range of the sweep, in optimiser coordinates (default 0,0.1)")
    parser.add_argument("--friction", type=pos_float, default=1.0, help="foot/ground friction (default 1.0)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the randomised batch (default 0)")
    parser.add_argument("--dtype", choices=("float32", "float64"), default="float32",
                        help="JAX dtype (default float32; float64 for gradient checks on CPU)")
    parser.add_argument("--out", metavar="DIR", default=None,
                        help="write history.csv, tune.json (and sweep.csv) and tune.png there")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _start_point(args, params, leaves):
    values = {p: get_leaf(params, p) for p in leaves.paths}
    for path, value in args.init:
        if path not in leaves.paths:
            raise ValueError(f"--init names {path!r}, which is not among the tuned leaves {list(leaves.paths)}")
        value = jnp.asarray(value, values[path].dtype)
        if value.shape != jnp.shape(values[path]) and value.ndim:
            raise ValueError(f"--init {path} needs shape {jnp.shape(values[path])}, got {value.shape}")
        values[path] = jnp.broadcast_to(value, jnp.shape(values[path]))
    for path, lg in zip(leaves.paths, leaves.log):
        if lg and not bool(jnp.all(values[path] > 0)):
            raise ValueError(f"log:{path} needs a positive start value")
    return leaves.from_params(values)


def _write_history(path, history, leaves):
    columns = ["step", "loss", "grad_norm", "fallen", "seconds"]
    rows = []
    for e in history:
        row = {k: e[k] for k in columns}
        for p in leaves.paths:
            for i, (v, g) in enumerate(zip(np.ravel(e["values"][p]), np.ravel(e["grad"][p]))):
                suffix = "" if np.ndim(e["values"][p]) == 0 else f"[{i}]"
                row[f"{p}{suffix}"] = v
                row[f"d_loss/d_phi {p}{suffix}"] = g
        rows.append(row)
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def _plot(path, history, leaves, swept):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [e["step"] for e in history]
    panels = 3 if swept is not None else 2
    fig, axes = plt.subplots(1, panels, figsize=(4.5 * panels, 3.5))
    axes[0].plot(steps, [e["loss"] for e in history], "o-")
    axes[0].set_xlabel("step")
    axes[0].set_ylabel("objective")
    for p in leaves.paths:
        values = np.array([np.ravel(e["values"][p]) for e in history])
        for i in range(values.shape[1]):
            axes[1].plot(steps, values[:, i], label=p if values.shape[1] == 1 else f"{p}[{i}]")
    axes[1].set_xlabel("step")
    axes[1].set_ylabel("parameter value")
    axes[1].legend(fontsize=7)
    if swept is not None:
        axes[2].plot(swept["phi"], swept["loss"], ".-", label="sweep")
        axes[2].plot([e["phi"][leaves.paths[0]] for e in history], [e["loss"] for e in history], "o-", label="tuning")
        axes[2].set_xlabel(leaves.paths[0] + (" (log)" if leaves.log[0] else ""))
        axes[2].set_ylabel("objective")
        axes[2].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run(args) -> dict:
    """``jaxmpc tune``: tune the chosen leaves with optax; print a summary; return the figures.

    Returns a dict with the settings, ``initial`` and ``final`` (loss and
    leaf values), ``best`` (the lowest loss met and its values),
    ``history`` (every evaluation), ``sweep`` (when asked: the values and
    losses, and the best), ``compile_seconds`` and ``wall_seconds``.
    """
    import optax

    if args.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    dtype = jnp.float32 if args.dtype == "float32" else jnp.float64
    params = default_params(dtype)
    leaves = parse_leaves(args.leaves, params)
    phi0 = _start_point(args, params, leaves)
    smoothing = {}
    for path, sigma in args.smoothing:
        if np.ndim(sigma) or sigma < 0:
            raise ValueError(f"--smoothing {path} needs one non-negative sigma, got {sigma}")
        smoothing[path] = sigma
    if args.sweep is not None and (len(leaves.paths) != 1 or np.ndim(phi0[leaves.paths[0]]) != 0):
        raise ValueError("--sweep needs exactly one scalar tuned leaf")
    objective = make_objective(
        params, leaves, n_robots=args.robots, duration=args.duration, start=args.start, gait=args.gait,
        command_ranges=(args.vx, args.vy, args.wz), base_velocity_std=args.base_velocity_std,
        velocity_weights=args.velocity_weights, height_weight=args.height_weight, energy_weight=args.energy_weight,
        smoothing=smoothing, friction=args.friction, seed=args.seed,
    )
    grad_fn = functools.partial(value_and_grad, objective)
    optimizer = optax.adam(args.lr) if args.optimizer == "adam" else optax.sgd(args.lr)
    if args.out:
        os.makedirs(args.out, exist_ok=True)

    t0 = time.perf_counter()
    jax.block_until_ready(grad_fn(phi0))
    compile_s = time.perf_counter() - t0
    saved = []

    def save(entry):
        saved.append(entry)
        if args.out:
            _write_history(os.path.join(args.out, "history.csv"), saved, leaves)

    t1 = time.perf_counter()
    _, history = tune(grad_fn, phi0, leaves, optimizer, args.steps, not args.no_progress, save)
    wall_s = time.perf_counter() - t1

    swept = None
    if args.sweep is not None:
        path = leaves.paths[0]
        grid = np.linspace(args.sweep_range[0], args.sweep_range[1], args.sweep)
        losses, _ = sweep(objective, {path: jnp.asarray(grid, dtype)})
        losses = np.asarray(losses)
        best = int(np.argmin(losses))
        swept = dict(phi=grid.tolist(), loss=losses.tolist(), best_phi=float(grid[best]), best_loss=float(losses[best]))
    best = min(history, key=lambda e: e["loss"])
    figures = dict(
        leaves=list(leaves.paths),
        log=list(leaves.log),
        optimizer=args.optimizer,
        lr=args.lr,
        steps=args.steps,
        robots=args.robots,
        duration=args.duration,
        dtype=args.dtype,
        device=jax.devices()[0].platform,
        devices=int(objective.mesh.devices.size),
        initial=dict(loss=history[0]["loss"], values=history[0]["values"]),
        final=dict(loss=history[-1]["loss"], values=history[-1]["values"]),
        best=dict(loss=best["loss"], values=best["values"], step=best["step"]),
        sweep=swept,
        compile_seconds=compile_s,
        wall_seconds=wall_s,
        history=history,
    )
    if args.out:
        with open(os.path.join(args.out, "tune.json"), "w") as f:
            json.dump(figures, f, indent=2)
        if swept is not None:
            with open(os.path.join(args.out, "sweep.csv"), "w") as f:
                f.write("phi,loss\n" + "".join(f"{p},{v}\n" for p, v in zip(swept["phi"], swept["loss"])))
        _plot(os.path.join(args.out, "tune.png"), history, leaves, swept)
    print(f"leaves             {', '.join(('log:' if lg else '') + p for p, lg in zip(leaves.paths, leaves.log))}")
    print(f"robots x duration  {args.robots} x {args.duration} s ({args.dtype}, {figures['device']}, split over "
          f"{figures['devices']} device(s))")
    print(f"compile time [s]   {compile_s:.1f}")
    print(f"wall time [s]      {wall_s:.1f} for {args.steps + 1} gradient evaluations")
    print(f"objective          {figures['initial']['loss']:.6g} -> {figures['final']['loss']:.6g} "
          f"(best {best['loss']:.6g} at step {best['step']})")
    for p in leaves.paths:
        print(f"{p:18s} {figures['initial']['values'][p]} -> {figures['final']['values'][p]}")
    if swept is not None:
        print(f"sweep best         {swept['best_loss']:.6g} at {swept['best_phi']:.4g} ({args.sweep} points)")
    return figures
