"""Ready-made simulation scenarios.

Public functions:
  standing(n_robots, duration, ...)   N robots hold the standing pose on MJX
                                      under a joint PD.
"""

import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxmpc.params import STANDING_JOINTS, JointPDParams
from sims import rollout as ro
from sims import solo12

__all__ = ["standing"]


def standing(n_robots: int = 8, duration: float = 2.0, friction: float = 1.0, pd: JointPDParams = None) -> dict:
    """N Solo12 robots on MJX hold the standing pose under a joint PD.

    Every robot starts from the ``standing`` keyframe (feet on the ground, at
    rest) and runs a joint PD towards q0 for ``duration`` seconds.

    Args:
      n_robots: batch size.
      duration: simulated time [s].
      friction: foot/ground friction coefficient.
      pd: joint PD gains (defaults of :class:`jaxmpc.params.JointPDParams`).

    Returns:
      dict with ``robots``, ``sim_seconds``, ``steps``, ``compile_seconds``,
      ``wall_seconds`` (the run after compilation), ``real_time_factor``
      (simulated robot-seconds per wall second), ``base_height`` (n_robots,
      n_steps) [m], ``final_base_height`` (n_robots,) [m] and ``finite``
      (whether every state stayed finite).
    """
    if n_robots < 1:
        raise ValueError(f"n_robots must be at least 1, got {n_robots}")
    if duration <= 0:
        raise ValueError(f"duration must be positive [s], got {duration}")
    pd = JointPDParams() if pd is None else pd
    model = solo12.build_model(friction=friction)
    n_steps = int(round(duration / model.opt.timestep))
    mjx_model = ro.put_model(model)
    data = ro.stack(ro.initial_data(model, mjx_model, model.key_qpos[0]), n_robots)
    params = dict(
        kp=jnp.asarray(pd.kp),
        kd=jnp.asarray(pd.kd),
        q_ref=jnp.asarray(STANDING_JOINTS),
        torque_limit=jnp.asarray(solo12.TORQUE_LIMIT),
    )
    state = jnp.zeros((n_robots,))

    def record(d, info):
        return dict(z=d.qpos[2], finite=jnp.all(jnp.isfinite(d.qpos)))

    run = jax.jit(lambda p, s, d: ro.rollout(mjx_model, ro.joint_pd, p, s, d, n_steps, record))
    t0 = time.perf_counter()
    compiled = run.lower(params, state, data).compile()
    t1 = time.perf_counter()
    _, _, trace = compiled(params, state, data)
    z = np.asarray(trace["z"])
    t2 = time.perf_counter()
    return dict(
        robots=n_robots,
        sim_seconds=n_steps * model.opt.timestep,
        steps=n_steps,
        compile_seconds=t1 - t0,
        wall_seconds=t2 - t1,
        real_time_factor=n_robots * n_steps * model.opt.timestep / (t2 - t1),
        base_height=z,
        final_base_height=z[:, -1],
        finite=bool(np.all(trace["finite"])),
    )
