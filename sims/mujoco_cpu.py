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
  off) and factors with LAPACK (``WBCParams.lapack``: one robot, no
  ``vmap``); on the rare step where that fails the loop redoes it with the
  fallback and the pure-JAX factorisations, another compiled step (compiled
  when first needed, its compile time counted apart);
* the steps are compiled ahead of time and hand over two arrays in and one
  out: the sample (qpos, qvel, sensordata) and the previous call's output,
  32-bit words that hold the torques, a retry flag and the carry, every dtype
  bit for bit. The call's hand-over is then about 20 us on one core, or 10 us
  with JAX's synchronous CPU dispatch (``jax_cpu_enable_async_dispatch``
  off before JAX starts: ``jaxmpc bench rollout --dispatch sync``, its
  default), which spares the hand-off to a worker thread.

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
from jax import lax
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
      packed_step: ``packed_step(packing, words, sample, period, first,
        fallback) -> words``, the loop's control step jitted on its carry
        ``(profile, state, acc, row, estimator)`` packed into one array of
        32-bit words (``packing``, behind the torques and the retry flag of the
        step that made it); ``acc`` restarts at the first control step of each MPC
        step; ``estimator`` is the complementary filter and its latest
        estimate (None with the perfect estimator), stepped on the sample's
        sensors first from the second call on. ``sample`` is ``[qpos, qvel,
        sensordata]``; ``first`` and ``fallback`` are static: ``fallback``
        lets the whole-body QP call the ADMM, and the retry flag says that
        without it the QP was not solved (always False for controllers without
        one).
      observe: ``observe(packing, words, sample) -> row``, what is recorded at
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


_WORD = np.dtype(np.uint32)


def _words(x):
    """``x`` as 32-bit words: bit for bit (bool as 0 or 1); a 64-bit element takes two."""
    x = jnp.asarray(x)
    if x.dtype == jnp.bool_:
        return jnp.ravel(x.astype(_WORD))
    return jnp.ravel(lax.bitcast_convert_type(x, _WORD))


def _n_words(dtype, shape):
    """How many words :func:`_words` makes of an array of ``dtype`` and ``shape``."""
    return int(np.prod(shape, dtype=int)) * max(np.dtype(dtype).itemsize // _WORD.itemsize, 1)


def _from_words(words, dtype, shape, xp):
    """The inverse of :func:`_words` on ``words`` (jnp inside the step, NumPy on the host)."""
    dtype = np.dtype(dtype)
    if dtype == np.bool_:
        return (words != 0).reshape(shape)
    if xp is np:
        return np.ascontiguousarray(words).view(dtype).reshape(shape)
    per = dtype.itemsize // _WORD.itemsize
    return lax.bitcast_convert_type(words.reshape((-1, per) if per > 1 else (-1,)), dtype).reshape(shape)


@dataclasses.dataclass(frozen=True)
class _Packing:
    """Where each leaf of a pytree lives in one flat array of 32-bit words.

    A jitted call's dispatch cost grows with the arrays handed over: about
    100 us a call for the controller state's leaves on one CPU core (a tenth
    of a control period), 35 us for one array per dtype with the torques and
    the retry flag apart, 20 us (10 with synchronous dispatch) for one array
    in and one out. So the step takes the previous call's output whole and
    returns one array of words: the torques, the retry flag, then the carry;
    every dtype is carried bit for bit. Hashable: it is a
    static argument of the jitted step.
    """

    treedef: object
    slots: tuple
    tau: tuple
    flag: int

    @classmethod
    def of(cls, tree, tau):
        """The packing of ``tree`` behind a header of ``tau`` (an array like the torques) and one flag word."""
        leaves, treedef = jax.tree_util.tree_flatten(tree)
        tau = (jnp.result_type(tau).name, tuple(np.shape(tau)))
        flag = _n_words(*tau)
        start = flag + 1
        slots = []
        for x in leaves:
            n = _n_words(jnp.result_type(x), np.shape(x))
            slots.append((start, n, jnp.result_type(x).name, tuple(np.shape(x))))
            start += n
        return cls(treedef=treedef, slots=tuple(slots), tau=tau, flag=flag)

    def pack(self, tree, tau=None, retry=False):
        """One array of words: ``tau`` (zeros if None), ``retry``, the leaves of ``tree``."""
        tau = jnp.zeros(self.tau[1], self.tau[0]) if tau is None else jnp.asarray(tau, self.tau[0])
        parts = [_words(tau), _words(jnp.asarray(retry))]
        parts += [_words(jnp.asarray(x, dtype)) for (_, _, dtype, _), x in zip(self.slots, jax.tree_util.tree_leaves(tree))]
        return jnp.concatenate(parts)

    def unpack(self, words, xp=jnp):
        """The tree in ``words`` (``xp=np`` on the host)."""
        leaves = [_from_words(words[start:start + n], dtype, shape, xp) for start, n, dtype, shape in self.slots]
        return jax.tree_util.tree_unflatten(self.treedef, leaves)

    def header(self, words):
        """``(tau, retry)`` of a step's output, on the host (NumPy)."""
        words = np.asarray(words)
        return _from_words(words[:self.flag], self.tau[0], self.tau[1], np), bool(words[self.flag])


def _make_step(ctrl, params, model, estimator: str):
    timing = params.timing
    k_mpc = timing.k_mpc
    timestep = model.opt.timestep
    cut = np.cumsum([model.nq, model.nv])
    wbc_params = getattr(params, "wbc", None)
    fast = params if wbc_params is None else params.replace(wbc=wbc_params.replace(admm_fallback=False, lapack=True))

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

    def packed(packing, words, sample, period, first, fallback):
        qpos, qvel, sensordata = jnp.split(sample, cut)
        profile, state, acc, _, filt = packing.unpack(words)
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
        return packing.pack((profile, state, acc, row, filt), tau, retry)

    def observe(packing, words, sample):
        qpos, qvel, sensordata = jnp.split(sample, cut)
        _, state, _, _, filt = packing.unpack(words)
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
    tau0 = np.zeros(model.nu, np.dtype(dtype))
    packing = _Packing.of((profile, state, acc0, row0, filt), tau0)
    words = packing.pack((profile, state, acc0, row0, filt))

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
            step = loop.packed_step.lower(packing, words, sample(), period0, first, fallback).compile()
            jax.block_until_ready(step(*args))
            compiled[first, fallback] = step
            lazy[0] += time.perf_counter() - t
        return compiled[first, fallback]

    t0 = time.perf_counter()
    steps = {first: compiled_step(first, False, words, sample(), period0) for first in (True, False)}
    observe = loop.observe.lower(packing, words, sample()).compile()
    jax.block_until_ready(observe(words, sample()))
    compile_s = time.perf_counter() - t0
    lazy[0] = 0.0
    rows = []
    fallen = False
    t0 = time.perf_counter()
    for period in tqdm.trange(n_mpc, unit="MPC step", disable=not progress, leave=False):
        at = np.int32(period)
        for k in range(timing.k_mpc):
            now = sample()
            stepped = steps[k == 0](words, now, at)
            tau, retry = packing.header(stepped)
            if retry:
                stepped = compiled_step(k == 0, True, words, now, at)(words, now, at)
                tau, _ = packing.header(stepped)
            words = stepped
            data.ctrl[:] = tau
            mujoco.mj_step(model, data)
        seen = observe(words, sample())
        fallen = fallen or bool(seen["fallen"])
        _, _, acc, row, _ = packing.unpack(np.asarray(words), np)
        rows.append({**row, **acc, **seen, "fallen": np.asarray(fallen)})
    wall = time.perf_counter() - t0 - lazy[0]
    stacked = jax.tree_util.tree_map(lambda *x: np.stack([np.asarray(v) for v in x])[None], *rows)
    trace = Trace(t=(np.arange(1, n_mpc + 1) * timing.dt_mpc).astype(np.dtype(dtype)), **stacked)
    return trace, dict(compile_seconds=compile_s + lazy[0], wall_seconds=wall)
