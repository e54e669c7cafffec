"""RNEA, CRBA and feet Jacobians per second: jaxmpc.rbd batched against Pinocchio.

For each robot (Solo12 and anymal_c by default: quadrupeds of
example-robot-data on a free flyer), each function is jitted and vmapped over
a batch of random states and timed on every requested JAX device (CPU, and
GPU where JAX has one) at each batch size; Pinocchio runs the same states one
call at a time from Python on one CPU core. Figures are calls (robot states)
per second, each from the fastest of ten timing rounds (the one least
disturbed by other processes).

At batch 1 on CPU the time is mostly JAX's per-call overhead: by default
(``--dispatch async``) a computation XLA does not deem cheap is handed to a
worker thread, and the handoff costs more than the arithmetic;
``--dispatch sync`` runs it on the calling thread
(``jax_cpu_enable_async_dispatch=False``, which must be set before JAX
starts: run it in a fresh process).
"""

import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxmpc import assets, compilation, rbd, robots
from jaxmpc import tables

__all__ = ["FUNCTIONS", "ROBOTS", "run"]

FUNCTIONS = ("rnea", "crba", "feet_jacobians")
DEVICE_CHOICES = ("all", "cpu", "gpu")

ROBOTS = {
    **{name: (r.urdf, r.feet) for name, r in robots.ROBOTS.items()},
    "anymal_c": ("anymal_c_simple_description/urdf/anymal.urdf", ("LF_FOOT", "LH_FOOT", "RF_FOOT", "RH_FOOT")),
    "go1": ("go1_description/urdf/go1.urdf", ("FL_foot", "FR_foot", "RL_foot", "RR_foot")),
}
"""Benchmarked robots: name -> (URDF under example-robot-data's robots/, feet frames).
Free-flyer trees of revolute joints (what :func:`random_states` draws)."""


def _urdf(robot):
    return os.path.join(assets.example_robot_data_dir(), "robots", ROBOTS[robot][0])


def _devices(which):
    platforms = {"cpu": ["cpu"], "gpu": ["gpu"], "all": ["cpu", "gpu"]}[which]
    found = []
    for p in platforms:
        try:
            found.append(jax.devices(p)[0])
        except RuntimeError:
            if which == "gpu":
                raise ValueError("--device gpu: JAX has no GPU here; use --device cpu or all")
    return found


def random_states(n, seed, nq=19, nv=18):
    """``n`` random states ``(q, v, a)`` in float64 of a free flyer with ``nq - 7`` revolute joints.

    Base in [-1, 1]^3 m, uniform orientation, joints in [-pi, pi]; the
    defaults are Solo12's sizes.
    """
    rng = np.random.default_rng(seed)
    quat = rng.normal(size=(n, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    q = np.concatenate([rng.uniform(-1, 1, (n, 3)), quat, rng.uniform(-np.pi, np.pi, (n, nq - 7))], 1)
    return q, rng.normal(size=(n, nv)), rng.normal(size=(n, nv))


def _jax_functions(model, feet):
    fns = {
        "rnea": lambda q, v, a: rbd.rnea(model, q, v, a),
        "crba": lambda q, v, a: rbd.crba(model, q),
        "feet_jacobians": lambda q, v, a: rbd.frame_jacobian(model, q, feet, "local_world_aligned"),
    }
    return {k: jax.jit(jax.vmap(f)) for k, f in fns.items()}


def _seconds_per_call(call, min_time):
    """Wall time of one ``call()`` in the fastest of rounds that together last about ``min_time``.

    The fastest round is the one least disturbed by other processes (the
    benchmark is meant for shared machines too).
    """
    t0 = time.perf_counter()
    call()
    once = max(time.perf_counter() - t0, 1e-7)
    rounds = 10
    per_round = max(1, int(min_time / rounds / once))
    times = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(per_round):
            call()
        times.append((time.perf_counter() - t0) / per_round)
    return float(np.min(times))


def _time_pinocchio(pin, robot, states, min_time):
    pm = pin.buildModelFromUrdf(_urdf(robot), pin.JointModelFreeFlyer())
    pd = pm.createData()
    feet = [pm.getFrameId(f) for f in ROBOTS[robot][1]]
    q, v, a = states

    def feet_jacobians(qi):
        pin.computeJointJacobians(pm, pd, qi)
        pin.updateFramePlacements(pm, pd)
        return [pin.getFrameJacobian(pm, pd, f, pin.LOCAL_WORLD_ALIGNED) for f in feet]

    calls = {
        "rnea": lambda i: pin.rnea(pm, pd, q[i], v[i], a[i]),
        "crba": lambda i: pin.crba(pm, pd, q[i]),
        "feet_jacobians": lambda i: feet_jacobians(q[i]),
    }
    n = len(q)
    out = {}
    for name, f in calls.items():

        def sweep():
            for i in range(n):
                f(i)

        out[name] = _seconds_per_call(sweep, min_time) / n
    return out


def _table(rows, pinocchio):
    """One robot's rows beside Pinocchio's (one call at a time on one core), as a DataFrame."""
    import pandas as pd

    table = [dict(function=r["function"], device=r["device"], batch=r["batch"], calls_per_s=r["calls_per_s"],
                  us_per_batch=r["seconds_per_batch"] * 1e6,
                  vs_pinocchio=r["calls_per_s"] / pinocchio[r["function"]]["calls_per_s"]) for r in rows]
    table += [dict(function=name, device="pinocchio (1 core)", batch=1, calls_per_s=p["calls_per_s"],
                   us_per_batch=p["seconds_per_call"] * 1e6, vs_pinocchio=1.0) for name, p in pinocchio.items()]
    return pd.DataFrame(table)


def run(args) -> dict:
    """Time the three functions on each robot; print a table per robot; return the figures.

    Returns a dict with ``rows`` (one per robot, function, device and batch
    size: ``robot``, ``calls_per_s``, ``seconds_per_batch``,
    ``compile_seconds``), ``pinocchio`` (per robot, ``calls_per_s`` per
    function, one core) and the set-up (robots, dispatch, devices, dtype, CPU
    cores, versions).

    Raises:
      ValueError: ``--dispatch`` differs from the running JAX's, or a device is missing.
    """
    compilation.check_dispatch(args.dispatch)
    dtype = jnp.float32 if args.dtype == "float32" else jnp.float64
    devices = _devices(args.device)
    import pinocchio as pin

    biggest = max(args.batch_sizes)
    n_pin = min(args.pinocchio_states, biggest)
    rows, pinocchio, models = [], {}, {}
    for robot in args.robots:
        model = rbd.build_model(_urdf(robot), dtype=dtype)
        models[robot] = model
        fns = _jax_functions(model, ROBOTS[robot][1])
        states = random_states(biggest, args.seed, model.nq, model.nv)
        for device in devices:
            for batch in args.batch_sizes:
                inputs = [jax.device_put(jnp.asarray(x[:batch], dtype=dtype), device) for x in states]
                for name in FUNCTIONS:
                    t0 = time.perf_counter()
                    jax.block_until_ready(fns[name](*inputs))
                    compile_s = time.perf_counter() - t0
                    sec = _seconds_per_call(lambda: jax.block_until_ready(fns[name](*inputs)), args.min_time)
                    rows.append(
                        dict(
                            robot=robot,
                            function=name,
                            device=f"{device.platform}:{device.device_kind}",
                            batch=batch,
                            calls_per_s=batch / sec,
                            seconds_per_batch=sec,
                            compile_seconds=compile_s,
                        )
                    )
        pin_sec = _time_pinocchio(pin, robot, tuple(x[:n_pin] for x in states), args.min_time)
        pinocchio[robot] = {k: dict(calls_per_s=1.0 / s, seconds_per_call=s) for k, s in pin_sec.items()}

    print(f"jaxmpc.rbd ({args.dtype}, jit + vmap) vs Pinocchio (float64, one core, one call at a time from Python)")
    print(f"JAX CPU dispatch: {args.dispatch}")
    for robot in args.robots:
        model = models[robot]
        tables.print_table(_table([r for r in rows if r["robot"] == robot], pinocchio[robot]),
                           title=f"{robot} (nq {model.nq}, nv {model.nv})")

    return dict(
        rows=rows,
        pinocchio=pinocchio,
        pinocchio_states=n_pin,
        robots=list(args.robots),
        dispatch=args.dispatch,
        dtype=args.dtype,
        devices=[f"{d.platform}:{d.device_kind}" for d in devices],
        cpu_cores=os.cpu_count(),
        jax_version=jax.__version__,
        pinocchio_version=pin.__version__,
    )
