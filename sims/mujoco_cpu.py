"""One robot on CPU MuJoCo under the controller, one control step at a time.

The physics is MuJoCo's C library (``mujoco.mj_step``) on the model of
:mod:`sims.solo12`; between two physics steps a controller's pure ``step``
(a :class:`jaxmpc.controller.Controller`, reactive walking by default,
compiled once for one robot) reads the state from ``MjData`` and writes the
torques to ``data.ctrl``. This is how the controller drives a simulator it
does not know -- or a robot: a Python loop that measures, calls the
controller, applies the torques. One robot should cost what the controller
computes and nothing more, so the step is cut where the loop can decide on
the host:

* the loop knows which steps start a planning period, so it calls one of two
  compiled steps, with ``plan`` a Python ``True`` or ``False`` (the
  reactive-walking controller then traces its MPC in the first only, rather
  than a ``lax.cond`` whose untaken branch, as large as the MPC, still costs
  tens of microseconds on the CPU);
* the step it calls every period runs the whole-body QP from the previous
  step's active set without the ADMM fallback (``WBCParams.admm_fallback``
  off); on the rare step where that fails the loop redoes it with the
  fallback, another compiled step (compiled when first needed, its compile
  time counted apart);
* the steps are compiled ahead of time and called with the carry packed into
  one flat array per dtype and the sample (qpos, qvel, sensordata) into one
  array, so a call hands over few arrays.

With ``estimator="complementary"`` the controller sees what
:mod:`jaxmpc.estimator` makes of the sensor sample MuJoCo left in
``data.sensordata`` (IMU and encoders, one physics step old), stepped at the
start of each call on the previous step's planned contacts: the same sequence
as :func:`sims.closed_loop.run`'s.

What is recorded is :func:`sims.closed_loop.run`'s :class:`jaxmpc.trace.Trace`
(one entry per MPC step, a leading robot axis of one), so
:func:`sims.closed_loop.metrics` applies to both.

Public names:
  Loop                             the compiled controller step and its model.
  make_loop(params, gait, ...)     build and compile it.
  run(loop, profile, duration)     simulate from the standing start.
"""

import dataclasses
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import tqdm

from jaxmpc import controller as ctl
from jaxmpc import estimator as estimation, joystick, rbd
from jaxmpc.qp import status as qp_status
from jaxmpc import gait as gaits
from jaxmpc.params import Params
from jaxmpc.trace import Trace
from sims import closed_loop, solo12

__all__ = ["Loop", "make_loop", "run"]


@dataclasses.dataclass(frozen=True)
class Loop:
    """What :func:`run` needs: the model, the parameters and the jitted functions.

    Attributes:
      model: the ``mujoco.MjModel`` (physics step = the control period).
      params: the controller parameters (with the gait followed from the start).
      controller: the :class:`jaxmpc.controller.Controller`.
      step: ``step(profile, state, acc, meas, truth, period, first) -> (tau,
        state, acc, row, diagnostics)``, one control step for one robot with
        ``params`` built in: the controller sees ``meas``, ``acc`` sums
        ``truth`` (both ``controller.Measurement``); ``period`` is the MPC
        step it belongs to, ``first`` (a Python bool) whether it is that
        step's first control step (the controller's ``plan``).
      packed_step: ``packed_step(packing, flat, sample, period, first,
        fallback) -> (tau, flat, retry)``, the loop's control step jitted on
        its carry ``(profile, state, acc, row, estimator)`` packed into a few
        flat arrays; ``acc`` restarts at the first control step of each MPC
        step; ``estimator`` is the complementary filter and its latest
        estimate (None with the perfect estimator), stepped on the sample's
        sensors first from the second call on. ``sample`` is ``[qpos, qvel,
        sensordata]``; ``first`` and ``fallback`` are static: ``fallback``
        lets the whole-body QP call the ADMM, and ``retry`` says that without
        it the QP was not solved (always False for controllers without one).
      observe: ``observe(packing, flat, sample) -> row``, what is recorded at
        the end of an MPC step, jitted likewise.
      estimator: one of :data:`sims.closed_loop.ESTIMATORS`.
    """

    model: mujoco.MjModel
    params: Params
    controller: object
    step: object
    packed_step: object
    observe: object
    estimator: str = "perfect"


def _measurement(params, qpos, qvel):
    dtype = params.robot.mass.dtype
    q, v = rbd.from_mujoco(jnp.asarray(qpos).astype(dtype), jnp.asarray(qvel).astype(dtype))
    return ctl.Measurement(q=q, v=v)


@dataclasses.dataclass(frozen=True)
class _Packing:
    """Where each leaf of a pytree lives in one flat array per dtype.

    A jitted call's dispatch cost grows with the number of arrays handed over
    (about 100 us for the controller state's leaves on one CPU core, a tenth
    of a control period), so the step takes and returns its carry as a few
    flat arrays. Hashable: it is a static argument of the jitted step.
    """

    treedef: object
    slots: tuple
    dtypes: tuple

    @classmethod
    def of(cls, tree):
        leaves, treedef = jax.tree_util.tree_flatten(tree)
        dtypes = tuple(sorted({jnp.result_type(x).name for x in leaves}))
        sizes = [0] * len(dtypes)
        slots = []
        for x in leaves:
            group = dtypes.index(jnp.result_type(x).name)
            slots.append((group, sizes[group], tuple(np.shape(x))))
            sizes[group] += int(np.prod(np.shape(x), dtype=int))
        return cls(treedef=treedef, slots=tuple(slots), dtypes=dtypes)

    def pack(self, tree):
        groups = [[] for _ in self.dtypes]
        for (group, _, _), x in zip(self.slots, jax.tree_util.tree_leaves(tree)):
            groups[group].append(jnp.ravel(jnp.asarray(x, self.dtypes[group])))
        return tuple(jnp.concatenate(parts) for parts in groups)

    def unpack(self, flat):
        leaves = [flat[g][start:start + int(np.prod(shape, dtype=int))].reshape(shape) for g, start, shape in self.slots]
        return jax.tree_util.tree_unflatten(self.treedef, leaves)


def _make_step(ctrl, params, model, estimator: str):
    timing = params.timing
    k_mpc = timing.k_mpc
    timestep = model.opt.timestep
    cut = np.cumsum([model.nq, model.nv])
    wbc_params = getattr(params, "wbc", None)
    fast = params if wbc_params is None else params.replace(wbc=wbc_params.replace(admm_fallback=False))

    def step(profile, state, acc, meas, truth, period, first, params=params):
        # The command is held over each MPC step, as in sims.closed_loop.run.
        cmd = joystick.command(profile, period * timing.dt_mpc).astype(meas.q.dtype)
        tau, state, diag = ctrl.step(params, state, meas, cmd, first)
        safety = getattr(diag, "safety", jnp.zeros((), bool))
        acc = closed_loop.add_control_step(acc, truth, tau, tau, safety, timestep, k_mpc)
        return tau, state, acc, dict(command=cmd, tau=tau, diagnostics=diag), diag

    def estimate(state, filt, sensordata):
        """The filter after the last physics step, and its estimate (the start's on the first call)."""
        sensors = solo12.sensors(model, sensordata, dtype=params.robot.mass.dtype)
        stepped = estimation.step(params, filt[0], sensors, state.contacts)
        return jax.tree_util.tree_map(lambda a, b: jnp.where(state.tick == 0, a, b), filt, stepped)

    def packed(packing, flat, sample, period, first, fallback):
        qpos, qvel, sensordata = jnp.split(sample, cut)
        profile, state, acc, _, filt = packing.unpack(flat)
        if first:
            acc = jax.tree_util.tree_map(jnp.zeros_like, acc)
        truth = _measurement(params, qpos, qvel)
        meas = truth
        if estimator == "complementary":
            filt = estimate(state, filt, sensordata)
            meas = filt[1]
        tau, state, acc, row, diag = step(profile, state, acc, meas, truth, period, first,
                                          params if fallback else fast)
        status = getattr(diag, "wbc_qp_status", None)
        retry = jnp.zeros((), bool) if status is None else status != qp_status.SOLVED
        return tau, packing.pack((profile, state, acc, row, filt)), retry

    def observe(packing, flat, sample):
        qpos, qvel, sensordata = jnp.split(sample, cut)
        _, state, _, _, filt = packing.unpack(flat)
        row = _observe(params, qpos, qvel)
        if estimator == "complementary":
            seen = estimate(state, filt, sensordata)[1]
            row.update(estimate_q=seen.q, estimate_v=seen.v)
        return row

    return step, jax.jit(packed, static_argnums=(0, 4, 5)), jax.jit(observe, static_argnums=0)


def _observe(params, qpos, qvel):
    meas = _measurement(params, qpos, qvel)
    return dict(q=meas.q, v=meas.v, height=closed_loop.com_height(params.model, meas.q, params.robot.feet),
                fallen=closed_loop.has_fallen(meas.q))


def make_loop(params: Params, gait: gaits.Gait = None, friction: float = 1.0, controller=None,
              estimator: str = "perfect", **model_kwargs) -> Loop:
    """The CPU MuJoCo model of the parameters' robot (``params.robot_name``) and the controller step.

    Args:
      params: controller parameters (one robot; ``timing.dt`` is the physics
        step).
      gait: the gait to follow (one robot's :class:`jaxmpc.gait.Gait`;
        default ``params.gait``).
      friction: foot/ground friction coefficient.
      controller: a :class:`jaxmpc.controller.Controller` (default: reactive
        walking).
      estimator: one of :data:`sims.closed_loop.ESTIMATORS` (default the
        simulator's state; ``"complementary"`` needs the reactive-walking
        controller's parameters).
      **model_kwargs: more :func:`sims.solo12.build_model` arguments.

    Raises:
      ValueError: if ``gait`` is batched or ``estimator`` unknown (or
        complementary with parameters that have no estimator).
    """
    if gait is not None:
        if gait.durations.ndim != 1:
            raise ValueError(f"make_loop drives one robot: pass one gait, not a batch of shape {gait.durations.shape}")
        params = params.replace(gait=gait)
    ctrl = ctl.reactive_walking() if controller is None else controller
    closed_loop.check_estimator(estimator, params)
    model = solo12.build_model(friction=friction, timestep=params.timing.dt, robot=params.robot_name, **model_kwargs)
    step, packed_step, observe = _make_step(ctrl, params, model, estimator)
    return Loop(model=model, params=params, controller=ctrl, step=step, packed_step=packed_step, observe=observe,
                estimator=estimator)


def run(loop: Loop, profile: joystick.Profile, duration: float, qvel0=None, progress: bool = False) -> tuple:
    """Simulate the robot from the ``standing`` keyframe for ``duration`` seconds.

    Args:
      loop: from :func:`make_loop`.
      profile: the velocity command (:mod:`jaxmpc.joystick`), one robot's.
      duration: simulated time [s], rounded to whole MPC steps.
      qvel0: initial velocity in MuJoCo's convention, shape (nv,) (default zero).
      progress: show a progress bar over simulated time.

    Returns:
      ``(trace, timing)``: ``trace`` is a :class:`jaxmpc.trace.Trace`, as
      :func:`sims.closed_loop.run`'s, of NumPy arrays with leading axes (1
      robot, MPC steps); ``timing`` is a dict of ``compile_seconds`` (the
      steps' compilation and first calls, and the fallback step's
      compilation and first call if a step needed it) and ``wall_seconds``
      (the loop itself, that compilation left out).

    Raises:
      ValueError: if ``duration`` is shorter than one MPC step or ``qvel0``
        has the wrong shape.
    """
    params = loop.params
    timing = params.timing
    n_mpc = int(round(duration / timing.dt_mpc))
    if not duration > 0 or n_mpc < 1:
        raise ValueError(f"duration must be at least one MPC step ({timing.dt_mpc} s), got {duration}")
    model = loop.model
    data = mujoco.MjData(model)
    data.qpos[:] = model.key_qpos[0]
    if qvel0 is not None:
        qvel0 = np.asarray(qvel0, float)
        if qvel0.shape != (model.nv,):
            raise ValueError(f"qvel0 must have shape ({model.nv},), got {qvel0.shape}")
        data.qvel[:] = qvel0
    mujoco.mj_forward(model, data)
    dtype = params.robot.mass.dtype
    meas = _measurement(params, data.qpos, data.qvel)
    filt = None
    if loop.estimator == "complementary":
        filt = closed_loop.start_estimate(model, params, data)
        meas = filt[1]
    state = loop.controller.init(params, meas)
    acc0 = closed_loop.zero_sums(dtype)
    period0 = np.int32(0)
    row0 = jax.tree_util.tree_map(
        lambda s: jnp.zeros(s.shape, s.dtype),
        jax.eval_shape(lambda *a: loop.step(*a, True), profile, state, acc0, meas, meas, period0)[3])
    packing = _Packing.of((profile, state, acc0, row0, filt))
    flat = packing.pack((profile, state, acc0, row0, filt))

    def sample():
        return np.concatenate([data.qpos, data.qvel, data.sensordata])

    compiled = {}
    lazy = [0.0]

    def compiled_step(first, fallback, *args):
        """The step, compiled when first asked for and then called once on ``args``: its first call costs
        tens of milliseconds more than the next ones (the fallback's 46 ms on one core), which is
        counted with its compilation, not with the loop."""
        if (first, fallback) not in compiled:
            t = time.perf_counter()
            step = loop.packed_step.lower(packing, flat, sample(), period0, first, fallback).compile()
            jax.block_until_ready(step(*args))
            compiled[first, fallback] = step
            lazy[0] += time.perf_counter() - t
        return compiled[first, fallback]

    t0 = time.perf_counter()
    steps = {first: compiled_step(first, False, flat, sample(), period0) for first in (True, False)}
    observe = loop.observe.lower(packing, flat, sample()).compile()
    jax.block_until_ready(observe(flat, sample()))
    compile_s = time.perf_counter() - t0
    lazy[0] = 0.0
    rows = []
    fallen = False
    t0 = time.perf_counter()
    for period in tqdm.trange(n_mpc, unit="MPC step", disable=not progress, leave=False):
        at = np.int32(period)
        for k in range(timing.k_mpc):
            now = sample()
            tau, stepped, retry = steps[k == 0](flat, now, at)
            if bool(retry):
                tau, stepped, _ = compiled_step(k == 0, True, flat, now, at)(flat, now, at)
            flat = stepped
            data.ctrl[:] = np.asarray(tau)
            mujoco.mj_step(model, data)
        seen = observe(flat, sample())
        fallen = fallen or bool(seen["fallen"])
        _, _, acc, row, _ = packing.unpack([np.asarray(f) for f in flat])
        rows.append({**row, **acc, **seen, "fallen": np.asarray(fallen)})
    wall = time.perf_counter() - t0 - lazy[0]
    stacked = jax.tree_util.tree_map(lambda *x: np.stack([np.asarray(v) for v in x])[None], *rows)
    trace = Trace(t=(np.arange(1, n_mpc + 1) * timing.dt_mpc).astype(np.dtype(dtype)), **stacked)
    return trace, dict(compile_seconds=compile_s + lazy[0], wall_seconds=wall)
