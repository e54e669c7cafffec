"""``jaxmpc bench NAME``: the benchmarks (qp, rbd, rollout, robustness).

Each prints its table and, with ``--json PATH``, writes its figures. The
measuring is the library's (:mod:`jaxmpc.benchmarks.qp`,
:mod:`jaxmpc.benchmarks.rbd`, :mod:`sims.benchmark`, :mod:`sims.robustness`);
this module holds their options (which import no JAX) and their output.
"""

import argparse
import os

from jaxmpc import argtypes, catalog
from jaxmpc import tables
from jaxmpc.cli import interrupt, options
from sims import catalog as sims_catalog

__all__ = ["add_arguments", "check", "run", "saved", "QP_SOURCES", "QP_FORMS", "KKT_BACKENDS", "RBD_FUNCTIONS",
           "RBD_DEVICES", "H100_BANDWIDTH_GBS"]

RESUMABLE = True
QP_SOURCES = ("centroidal", "random")
"""Problem sources of ``bench qp`` (those of :mod:`jaxmpc.benchmarks.qp`)."""
QP_FORMS = ("staged", "condensed", "dense")
"""QP forms of ``bench qp``."""
KKT_BACKENDS = ("auto", "cholesky", "inverse", "banded")
"""Linear-system back-ends of the QP solver (:data:`jaxmpc.qp.settings.KKT_BACKENDS`)."""
RBD_FUNCTIONS = ("rnea", "crba", "feet_jacobians")
"""What ``bench rbd`` times."""
RBD_DEVICES = ("all", "cpu", "gpu")
"""Devices ``bench rbd`` times on."""
RBD_ROBOTS = ("solo12", "go2", "anymal_c", "go1")
"""Robots ``bench rbd`` times (:data:`jaxmpc.benchmarks.rbd.ROBOTS`)."""
H100_BANDWIDTH_GBS = 3350.0
"""H100 SXM HBM3 bandwidth [GB/s], the floor's default."""
DEFAULT_COMPACTION = 4
"""The QP solver's default batch-aware loop ratio (:attr:`jaxmpc.qp.Settings.compaction`)."""


def _compactions(text):
    """``--compaction``: comma-separated loop settings, each 0 (plain vmap) or an integer >= 2."""
    try:
        values = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        values = []
    if not values or any(v < 0 or v == 1 for v in values):
        raise argparse.ArgumentTypeError(f"must be comma-separated integers, each 0 or >= 2, got {text!r}")
    return values


def _qp_arguments(parser):
    parser.add_argument("--source", type=argtypes.choice(QP_SOURCES, "problem source"), default="centroidal",
                        help="problem source: centroidal (the MPC's own problems) or random (default centroidal)")
    parser.add_argument("--forms", type=argtypes.names(QP_FORMS), default=["staged", "condensed"],
                        help=f"QP forms, comma-separated from {', '.join(QP_FORMS)} (default staged,condensed)")
    parser.add_argument("--horizon", type=argtypes.positive_int, default=16, help="MPC horizon [steps] (default 16)")
    parser.add_argument("--eps", type=argtypes.positive_float, default=1e-3,
                        help="eps_abs = eps_rel of both solvers (default 1e-3)")
    parser.add_argument("--max-iter", type=argtypes.positive_int, default=4000,
                        help="iteration budget, a multiple of 25 (default 4000)")
    parser.add_argument("--problems", type=argtypes.positive_int, default=64, help="distinct problems [count] (default 64)")
    parser.add_argument("--batch-sizes", type=argtypes.positive_ints, default=[1, 16, 256, 4096, 65536],
                        help="batch sizes of the throughput runs, comma-separated (default 1,16,256,4096,65536)")
    options.dtype(parser, "throughput dtype")
    parser.add_argument("--kkt", type=argtypes.choice(KKT_BACKENDS, "back-end"), default=None,
                        help=f"linear-system back-end: {', '.join(KKT_BACKENDS)} (default: per form)")
    parser.add_argument("--compaction", type=_compactions, default=[0, DEFAULT_COMPACTION],
                        help=f"loops of the throughput runs, comma-separated: 0 plain vmap, n >= 2 batch-aware with "
                             f"buffers batch/n, batch/n^2, ... (default 0,{DEFAULT_COMPACTION})")
    parser.add_argument("--hard-members", type=argtypes.positive_int, default=None,
                        help="members of each throughput batch made primal infeasible (default none)")
    parser.add_argument("--repeats", type=argtypes.positive_int, default=3, help="timed runs per batch size (default 3)")
    parser.add_argument("--cpu-problems", type=argtypes.positive_int, default=None,
                        help="problems in the CPU comparison (default all)")
    parser.add_argument("--skip-cpu", action="store_true", help="skip the per-problem CPU comparison")
    parser.add_argument("--skip-throughput", action="store_true", help="skip the batched throughput runs")
    parser.add_argument("--bandwidth", type=argtypes.positive_float, default=H100_BANDWIDTH_GBS,
                        help="memory bandwidth of the floor [GB/s] (default H100 SXM 3350)")
    parser.add_argument("--tflops", type=argtypes.positive_float, default=None,
                        help="peak rate of the floor [TFLOP/s] (default H100 SXM: 67 float32, 34 float64)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the problems (default 0)")
    options.json(parser)


def _rbd_arguments(parser):
    parser.add_argument("--batch-sizes", type=argtypes.positive_ints, default=[1, 16, 256, 4096, 65536],
                        help="comma-separated batch sizes [robot states] (default 1,16,256,4096,65536)")
    parser.add_argument("--device", type=argtypes.choice(RBD_DEVICES, "device"), default="all",
                        help="JAX devices to time: all (every platform JAX has), cpu or gpu (default all)")
    options.dtype(parser)
    parser.add_argument("--min-time", type=argtypes.positive_float, default=0.5,
                        help="time spent measuring each figure [s] (default 0.5)")
    parser.add_argument("--pinocchio-states", type=argtypes.positive_int, default=2000,
                        help="states Pinocchio is timed on [calls] (default 2000)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random states (default 0)")
    parser.add_argument("--robots", type=argtypes.names(RBD_ROBOTS), default=["solo12", "go2"],
                        help=f"comma-separated robots: {', '.join(RBD_ROBOTS)} (default solo12,go2)")
    options.dispatch(parser, "async", "the batch-1 latency without the hand-over")
    options.json(parser)


def _rollout_arguments(parser):
    parser.add_argument("--batch", type=argtypes.positive_int, nargs="+", default=[1, 4, 16], metavar="N",
                        help="batch sizes [robots] (default 1 4 16)")
    parser.add_argument("--seconds", type=argtypes.positive_float, default=0.2,
                        help="simulated time per timed call [s] (default 0.2)")
    parser.add_argument("--repeats", type=argtypes.positive_int, default=2, help="timed calls per measurement (default 2)")
    options.dtype(parser)
    options.robot(parser)
    parser.add_argument("--cpu-mujoco", action="store_true",
                        help="also time one robot on CPU MuJoCo with the controller on the CPU")
    options.dispatch(parser, "sync", "a one-robot loop's per-step call hands over in about half the time; a batched "
                                     "rollout is one call either way")
    parser.add_argument("--estimator", type=argtypes.choice(catalog.ESTIMATORS, "estimator"), nargs="+",
                        default=list(catalog.ESTIMATORS), metavar="NAME",
                        help=f"state estimators timed, each in its own row: {', '.join(catalog.ESTIMATORS)} "
                             "(default both)")
    parser.add_argument("--out", type=argtypes.output_path(".jsonl"), metavar="PATH", default="out/bench_rollout.jsonl",
                        help="JSON-lines file the figures are appended to as they are measured "
                             "(default out/bench_rollout.jsonl; '' for none)")
    options.json(parser)


def _robustness_arguments(parser):
    defaults = "; ".join(f"{k}={','.join(f'{v:g}' for v in s)}" for k, s in sims_catalog.DEFAULT_DISTURBANCES.items())
    parser.add_argument(
        "--disturbance", action="append", type=argtypes.kind_sizes(sims_catalog.DISTURBANCES), default=None,
        metavar="KIND=SIZES",
        help="a kind of disturbance and its sizes (repeatable; sizes as a,b,c or lin:A:B:N). Kinds: "
             + "; ".join(f"{k}: {v}" for k, v in sims_catalog.DISTURBANCES.items()) + f". Default: {defaults}")
    parser.add_argument("--seeds", type=argtypes.positive_int, default=128,
                        help="seeds per size (push time and side, noise, steps; default 128)")
    parser.add_argument("--duration", type=argtypes.positive_float, default=5.0, help="simulated time per run [s] (default 5)")
    parser.add_argument("--vx", type=float, default=0.5, help="commanded forward speed [m/s] (default 0.5)")
    parser.add_argument("--vy", type=float, default=0.0, help="commanded lateral speed [m/s] (default 0)")
    parser.add_argument("--wz", type=float, default=0.0, help="commanded yaw rate [rad/s] (default 0)")
    parser.add_argument("--t-start", type=argtypes.at_least(float, 0.0), default=0.5,
                        help="rest before the command ramp [s] (default 0.5)")
    parser.add_argument("--t-ramp", type=argtypes.positive_float, default=1.0, help="ramp to the command [s] (default 1)")
    options.robot(parser)
    options.gait(parser)
    options.estimator(parser)
    options.friction(parser, "ground friction of the runs that do not change it (default 1.0)")
    window = sims_catalog.PUSH_WINDOW
    parser.add_argument("--push-window", type=argtypes.pair, default=window, metavar="T0,T1",
                        help=f"a push starts at a uniform time in [T0, T1] s (default {window[0]:g},{window[1]:g})")
    parser.add_argument("--push-duration", type=argtypes.positive_float, default=sims_catalog.PUSH_DURATION,
                        help=f"push length [s] (default {sims_catalog.PUSH_DURATION:g})")
    parser.add_argument("--step-boxes", type=argtypes.positive_int, default=4, help="step boxes of a steps run (default 4)")
    parser.add_argument("--velocity-noise", type=argtypes.weights(2), default=(0.1, 0.1), metavar="LIN,ANG",
                        help="std of a seed's initial base velocity, linear [m/s] and angular [rad/s]; seed 0 starts "
                             "at rest (default 0.1,0.1)")
    parser.add_argument("--window", type=argtypes.interval, default=None, metavar="T0,T1",
                        help="time window of the tracking errors [s] (default: the second half of the run)")
    options.dtype(parser)
    parser.add_argument("--model-error", type=argtypes.choice(sims_catalog.MODEL_ERRORS, "model error"),
                        default="unknown",
                        help="known: each run's controller is told its payload and CoM offset (its model, the MPC's "
                             "mass and inertia and the reference height include them); unknown: it keeps the nominal "
                             "model. Other disturbances stay unknown to it (default unknown)")
    options.mpc_weights(parser)
    options.chunks(parser)
    parser.add_argument("--out", default=os.path.join("out", "robustness"),
                        help="output folder: results.csv, config.json, table.md, table.csv, survival.png "
                             "(default out/robustness)")
    parser.add_argument("--plots-only", action="store_true", help="only write the table and plot from --out")
    options.progress(parser)
    options.json(parser)


_BENCHMARKS = {"qp": _qp_arguments, "rbd": _rbd_arguments, "rollout": _rollout_arguments,
               "robustness": _robustness_arguments}


def add_arguments(parser):
    """The ``bench`` subcommands and their options."""
    sub = parser.add_subparsers(dest="benchmark", required=True, parser_class=type(parser))
    for name, arguments in _BENCHMARKS.items():
        help_line = sims_catalog.BENCHMARKS[name]
        arguments(sub.add_parser(name, help=help_line, description=help_line))


def check(args):
    """Refuse option combinations before anything runs (the messages name the flags)."""
    if args.benchmark == "qp":
        if args.max_iter % 25:
            raise ValueError(f"--max-iter must be a multiple of 25 (the solver's check interval), got {args.max_iter}")
        args.x64 = True
    if args.benchmark == "robustness":
        kinds = [k for k, _ in args.disturbance or ()]
        twice = sorted({k for k in kinds if kinds.count(k) > 1})
        if twice:
            raise ValueError(f"--disturbance {', '.join(twice)} is given twice: give all of a kind's sizes at once")
        if args.window is not None and args.window[1] > args.duration:
            raise ValueError(f"--window {args.window[0]:g},{args.window[1]:g} ends after --duration {args.duration:g}")
        if not 0 <= args.push_window[0] <= args.push_window[1]:
            raise ValueError(f"--push-window must be T0,T1 with 0 <= T0 <= T1, got {args.push_window}")
        if args.plots_only and not os.path.exists(os.path.join(args.out, "results.csv")):
            raise ValueError(f"--plots-only: no results.csv in --out {args.out!r}")


def run(args) -> dict:
    """Run the chosen benchmark."""
    return {"qp": _run_qp, "rbd": _run_rbd, "rollout": _run_rollout, "robustness": _run_robustness}[args.benchmark](args)


def _run_qp(args):
    from jaxmpc.benchmarks import qp

    return qp.run(args)


def _run_rbd(args):
    from jaxmpc.benchmarks import rbd

    return rbd.run(args)


def _run_rollout(args):
    import json

    import jax.numpy as jnp

    from jaxmpc import compilation
    from sims import benchmark

    compilation.check_dispatch(args.dispatch)
    dtype = jnp.float64 if args.dtype == "float64" else jnp.float32
    if args.out:
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    jobs = [(str(b), b, lambda b=b, e=e: benchmark.measure(b, args.seconds, args.repeats, dtype, e, args.robot))
            for b in args.batch for e in args.estimator]
    if args.cpu_mujoco:
        jobs += [("1 (CPU MuJoCo)", 1, lambda e=e: benchmark.measure_cpu_mujoco(args.seconds, dtype, e, args.robot))
                 for e in args.estimator]
    rows, table = [], []
    for label, batch, job in jobs:
        row = dict(job(), dispatch=args.dispatch)
        rows.append(row)
        if args.out:
            with open(args.out, "a") as f:
                f.write(json.dumps(row) + "\n")
        table.append({"batch": label, "estimator": row["estimator"], "closed loop [steps/s]": row["closed_loop_steps_per_s"],
                      "bare physics [steps/s]": row["physics_steps_per_s"], "ratio": row["ratio"],
                      "RTF per robot": row["real_time_factor"] / batch})
    tables.print_table(table, title=f"closed loop against bare physics ({args.robot}, {args.dtype}, {rows[0]['device']}, "
                                    f"{args.dispatch} CPU dispatch)")
    return dict(rows=rows)


def _run_robustness(args):
    import time

    import jax

    from sims import disturbances as dist
    from sims import robustness, runner

    figures = {}
    if not args.plots_only:
        settings = dist.Settings(push_window=tuple(args.push_window), push_duration=args.push_duration)
        config = robustness.Config(
            duration=args.duration, command=(args.vx, args.vy, args.wz), t_start=args.t_start, t_ramp=args.t_ramp,
            gait=args.gait, friction=args.friction, settings=settings, step_boxes=args.step_boxes,
            velocity_noise=tuple(args.velocity_noise), window=args.window, dtype=args.dtype,
            model_error=args.model_error, mpc_weights=args.mpc_weights, estimator=args.estimator, robot=args.robot)
        sizes = dict(args.disturbance) if args.disturbance else dict(sims_catalog.DEFAULT_DISTURBANCES)
        t0 = time.perf_counter()
        figures.update(robustness.run_experiment(sizes, range(args.seeds), args.out, config, chunk_size=args.chunk,
                                                 max_chunks=args.max_chunks, progress=not args.no_progress,
                                                 on_chunk=interrupt.check))
        figures["wall_seconds"] = time.perf_counter() - t0
    path = os.path.join(args.out, runner.RESULTS_FILE)
    results = runner.load_results(path)
    table = robustness.summarize(results)
    files = robustness.write_table(table, args.out)
    figures.update(rows=len(results), table=table.to_dict(orient="records"), targets=robustness.targets(table),
                   files=files)
    device = jax.devices()[0]
    figures["device"] = f"{device.platform}:{device.device_kind}"
    figures["jax_version"] = jax.__version__
    pairs = [("results", f"{path} ({len(results)} rows)")]
    if "runs" in figures:
        pairs += [("runs", f"{figures['runs']} (skipped {figures['skipped']}, computed {figures['computed']}, "
                           f"remaining {figures['remaining']}) in {figures['chunks']} chunks"),
                  ("compile time [s]", f"{figures['compile_seconds']:.1f}"),
                  ("run time [s]", f"{figures['run_seconds']:.1f}")]
        if figures["robot_seconds_per_second"]:
            pairs.append(("robot-s per s", f"{figures['robot_seconds_per_second']:.1f}"))
    tables.print_pairs(pairs, indent=0)
    print(open(files[0]).read(), end="")
    for t in figures["targets"]:
        if t["survival"] is not None:
            print(f"target {t['kind']} {t['size']:g}: survival {100 * t['survival']:.1f} % "
                  f"(goal {100 * t['goal']:.0f} %: {'met' if t['met'] else 'NOT met'})")
    tables.print_pairs([("wrote", p) for p in files], indent=0)
    return figures


def saved(args) -> str:
    """What an interrupted benchmark leaves behind."""
    if args.benchmark == "robustness":
        from sims import runner

        path = os.path.join(args.out, runner.RESULTS_FILE)
        return f"{len(runner.load_results(path))} finished runs are saved in {path}"
    if args.benchmark == "rollout" and args.out:
        return f"the batch sizes measured so far are in {args.out}"
    return "nothing was saved (this benchmark prints and writes its figures at the end)"
