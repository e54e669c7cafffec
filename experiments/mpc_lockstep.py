"""The MPC's ADMM iterations in a tuning task's closed loop, and what a batch waits for.

Under ``vmap`` a batch's MPC solve runs until its slowest member stops: on a
GPU, where the batch's members run side by side, a planning period costs
about the slowest robot's iterations times one iteration's latency (on the
CPU the batch-aware loop runs only the members still iterating). This script
runs the task's held-out robots (the task's controller at --k, from the
standing start, one compiled ``sims.closed_loop.run_batch`` with the full
trace) once per MPC stall rule of --stall-checks
(``jaxmpc.params.MPCParams.stall_checks``) and prints, for each, the seconds
of the call (compiling apart), the robots fallen at the end, the MPC
iterations of a robot-period (mean, and mean over the upright robots), the
batch's slowest a period (mean; what the GPU waits for), the upright
robot-periods' 99.9th percentile, the share of periods whose slowest member
reached ``max_iter``, and the share of robot-periods whose last control step
ran the whole-body QP's ADMM fallback (and of periods where any robot's did).
With --park 1,0 each rule runs with and without parking a fallen robot's
controller (``sims.closed_loop.run``'s ``park_fallen``, the tuning tasks'
choice), with the mean MPC iterations of the robot-periods after a fall.
Each row goes to --json as soon as it is measured. On the CPU (2 cores, 16 robots, 3 s, float32, 2026-12-22)
the slowest a period fell from 2032 to 440 iterations with the stall rule:

    .venv/bin/python experiments/mpc_lockstep.py --robots 16 --json out/mpc_lockstep.json
"""

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxmpc import argtypes, compilation  # noqa: E402

COLUMNS = ("stall_checks", "park", "compile_s", "run_s", "fallen", "iterations_mean", "iterations_upright_mean",
           "after_fall_mean", "slowest_mean", "upright_p999", "slowest_at_max", "wbc_fallback", "wbc_fallback_any")
"""The fields of a row, in the printed order."""


def build_parser():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="push_recovery", help="tuning task (sims.tuning_tasks; default push_recovery)")
    p.add_argument("--robots", type=argtypes.positive(int), default=16, help="held-out robots (default 16)")
    p.add_argument("--duration", type=argtypes.positive(float), default=None,
                   help="simulated seconds, a multiple of the MPC period (default: the task's)")
    p.add_argument("--k", type=float, default=0.03, help="footstep feedback gain k (default 0.03, the original's)")
    p.add_argument("--stall-checks", type=argtypes.counts, default=[8, 0],
                   help="MPC stall rules to compare, comma-separated (default 8,0: the default and OSQP's rule)")
    p.add_argument("--park", type=argtypes.counts, default=[1],
                   help="1 (park a fallen robot's controller, as the tuning tasks do: sims.closed_loop.run's "
                        "park_fallen) and/or 0 (not), comma-separated (default 1)")
    p.add_argument("--dtype", choices=("float32", "float64"), default="float32", help="dtype (default float32)")
    p.add_argument("--json", default=None, help="write the rows here as they are measured")
    return p


def lockstep(trace, max_iter):
    """The iteration figures of a full trace (``jaxmpc.trace.Trace``, robots x periods)."""
    it = np.asarray(trace.diagnostics.mpc_iterations)
    fallen = np.asarray(trace.fallen)
    upright = ~fallen[:, -1]
    # A period's MPC runs at its start, on the state the previous period left.
    after_fall = np.concatenate([np.zeros_like(fallen[:, :1]), fallen[:, :-1]], axis=1)
    wbc = np.asarray(trace.diagnostics.wbc_qp_iterations)
    slowest = it.max(axis=0)
    return dict(
        fallen=int((~upright).sum()),
        iterations_mean=float(it.mean()),
        iterations_upright_mean=float(it[upright].mean()) if upright.any() else float("nan"),
        after_fall_mean=float(it[after_fall].mean()) if after_fall.any() else float("nan"),
        slowest_mean=float(slowest.mean()),
        upright_p999=float(np.percentile(it[upright], 99.9)) if upright.any() else float("nan"),
        slowest_at_max=float(np.mean(slowest >= max_iter)),
        wbc_fallback=float(np.mean(wbc > 0)),
        wbc_fallback_any=float(np.mean(np.any(wbc > 0, axis=0))),
    )


def measure(task, params, robots, stall_checks, park=True):
    """One rule's row: the held-out robots' loop compiled, run and summarised."""
    from sims import closed_loop, tuning, tuning_tasks

    params = params.replace(mpc=params.mpc.replace(stall_checks=stall_checks))
    leaves = tuning.parse_leaves("footsteps.k_feedback", params)
    objective = tuning_tasks.objective(task, params, leaves, seed=task.held_out_seed, n_robots=robots)
    batch = objective.batch

    def loop(p, b):
        return closed_loop.run_batch(objective.setup, p, b.profiles, b.base_velocity, b.disturbance,
                                     n_mpc_steps=objective.n_mpc_steps, full_trace=True, park_fallen=park)

    executable, compile_s = compilation.compiled(
        jax.jit(loop), objective.params, batch,
        what=f"the closed loop ({robots} robots, stall_checks {stall_checks}, {'' if park else 'not '}parked)")
    t0 = time.perf_counter()
    trace = jax.block_until_ready(executable(objective.params, batch))
    run_s = time.perf_counter() - t0
    return dict(stall_checks=stall_checks, park=int(park), compile_s=compile_s, run_s=run_s,
                **lockstep(trace, params.mpc.max_iter))


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    if any(x not in (0, 1) for x in args.park):
        parser.error(f"argument --park: 1 and/or 0, got {','.join(map(str, args.park))}")
    if args.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    from jaxmpc.params import default_params
    from sims import tuning_tasks

    dtype = jnp.float64 if args.dtype == "float64" else jnp.float32
    task = tuning_tasks.get_task(args.task)
    task = task if args.duration is None else task.with_duration(args.duration)
    params = task.controller(default_params(dtype))
    params = params.replace(footsteps=params.footsteps.replace(k_feedback=jnp.asarray(args.k, dtype)))
    head = dict(task=task.name, robots=args.robots, duration=task.duration, k=args.k, dtype=args.dtype,
                device=str(jax.devices()[0]), max_iter=params.mpc.max_iter, rows=[])
    print(f"task {task.name}, {args.robots} held-out robots x {task.duration:g} s, k {args.k:g}, {args.dtype}, "
          f"{head['device']}, MPC max_iter {params.mpc.max_iter}")
    widths = [max(len(c), 10) for c in COLUMNS]
    print("  ".join(f"{c:>{w}s}" for c, w in zip(COLUMNS, widths)))
    for stall, park in [(s, p) for s in args.stall_checks for p in args.park]:
        row = measure(task, params, args.robots, stall, bool(park))
        head["rows"].append(row)
        print("  ".join(f"{row[c]:>{w}.4g}" for c, w in zip(COLUMNS, widths)), flush=True)
        if args.json:
            os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
            with open(args.json, "w") as f:
                json.dump(head, f, indent=1)
    return head


if __name__ == "__main__":
    main()
