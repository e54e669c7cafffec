"""Batched MJX rollouts of a policy.

A policy is a pure function ``policy(params, state, data) -> (ctrl, state,
info)`` on one robot's ``mjx.Data``; :func:`rollout` scans it with the physics
for ``n_steps`` and vmaps over robots (and, through ``params``, over parameter
sets). What is recorded each step is chosen by ``record(data, info)`` so long
rollouts keep only the small signals they need.

Public functions:
  put_model(model)                        the ``mjx.Model`` of a ``mujoco.MjModel``.
  initial_data(model, mjx_model, qpos)    one robot's ``mjx.Data`` at a state.
  stack(tree, n)                          n copies of a pytree along a new axis.
  joint_pd(params, state, data)           the joint PD policy towards q0.
  rollout(...)                            scan physics and policy, vmap over robots.
"""

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx

__all__ = ["put_model", "initial_data", "stack", "joint_pd", "rollout"]


def put_model(model: mujoco.MjModel) -> mjx.Model:
    """Move a compiled MuJoCo model to the device as an ``mjx.Model``."""
    return mjx.put_model(model)


def initial_data(model: mujoco.MjModel, mjx_model: mjx.Model, qpos, qvel=None) -> mjx.Data:
    """One robot's ``mjx.Data`` at ``qpos`` (and ``qvel``, zero when omitted).

    The kinematics are computed by CPU MuJoCo (``mj_forward``) and moved to
    the device: MJX's own ``forward`` would be compiled for this one call.
    Leaves keep the dtypes of ``mjx.make_data`` (``put_data`` gives int64
    under x64 where MJX uses int32).
    """
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    data.qvel[:] = 0.0 if qvel is None else qvel
    mujoco.mj_forward(model, data)
    template = mjx.make_data(mjx_model)
    return jax.tree_util.tree_map(lambda t, x: jnp.asarray(x, t.dtype), template, mjx.put_data(model, data))


def stack(tree, n: int):
    """``n`` copies of every leaf of ``tree`` along a new leading axis."""
    if n < 1:
        raise ValueError(f"n must be a positive number of copies, got {n}")
    return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,) + jnp.shape(x)), tree)


def joint_pd(params, state, data):
    """Joint PD policy: ``tau = kp (q_ref - q) - kd qd``, clipped to the limit.

    Args:
      params: dict with ``kp`` [N m/rad], ``kd`` [N m s/rad], ``q_ref`` (12,)
        [rad] and ``torque_limit`` [N m].
      state: unused policy state (returned unchanged).
      data: one robot's ``mjx.Data``.

    Returns:
      ``(tau, state, info)`` with ``info = {"tau": tau}``.
    """
    tau = params["kp"] * (params["q_ref"] - data.qpos[7:]) - params["kd"] * data.qvel[6:]
    tau = jnp.clip(tau, -params["torque_limit"], params["torque_limit"])
    return tau, state, {"tau": tau}


def rollout(mjx_model, policy, params, state, data, n_steps: int, record, in_axes=(None, 0, 0)):
    """Run ``policy`` and MJX physics for ``n_steps`` on a batch of robots.

    Args:
      mjx_model: the ``mjx.Model`` (shared by the batch).
      policy: ``policy(params, state, data) -> (ctrl, state, info)``.
      params: policy parameters; batched or shared as ``in_axes[0]`` says.
      state: the batch of policy states (leading axis = robots).
      data: the batch of ``mjx.Data`` (leading axis = robots).
      n_steps: physics steps (static).
      record: ``record(data, info) -> pytree`` of what to keep each step.
      in_axes: vmap axes of ``(params, state, data)``.

    Returns:
      ``(data, state, trace)``: final data and policy state, and the recorded
      pytree with leading axes ``(robots, n_steps)``.
    """
    if n_steps < 1:
        raise ValueError(f"n_steps must be at least 1, got {n_steps}")

    def one_robot(p, s, d):
        def body(carry, _):
            s, d = carry
            ctrl, s, info = policy(p, s, d)
            d = mjx.step(mjx_model, d.replace(ctrl=ctrl))
            return (s, d), record(d, info)

        (s, d), trace = jax.lax.scan(body, (s, d), None, length=n_steps)
        return d, s, trace

    return jax.vmap(one_robot, in_axes=in_axes)(params, state, data)
