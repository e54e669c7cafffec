"""The ``jaxmpc`` command line.

Subcommands:
  walk    the main job: N robots on MJX follow a velocity profile.
  sweep   parallel sweeps over parameter leaves, commands and seeds.
  tune    gradient tuning of parameter leaves (optax) through the closed loop.
  view    open a rerun recording.
  bench   benchmarks (``jaxmpc bench --help`` lists them).

Every subcommand that prints figures takes ``--json PATH`` and writes the same
figures there. A bad argument exits with status 2 and one line naming the
argument and what is allowed.
"""

import argparse
import importlib
import json
import os
import sys


from jaxmpc import argtypes

__all__ = ["main", "build_parser"]

COMMANDS = {
    "sweep": ("sims.sweep", "parallel sweeps of parameter leaves x commands x seeds (CSV, plots, resumable)"),
    "tune": ("sims.tuning", "gradient tuning of parameter leaves with optax through the closed loop"),
}
"""``jaxmpc NAME`` -> (module with ``add_arguments`` and ``run``, help line)."""

BENCHMARKS = {
    "qp": "jaxmpc.benchmarks.qp",
    "rbd": "jaxmpc.benchmarks.rbd",
    "rollout": "sims.benchmark",
    "robustness": "sims.robustness",
}
"""``jaxmpc bench NAME`` -> the module that implements it."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def _walk_arguments(p):
    from jaxmpc import gait, joystick
    from jaxmpc.params import STATE_WEIGHTS

    p.add_argument("--robots", type=argtypes.positive_int, default=4, help="number of robots simulated in parallel (default 4)")
    p.add_argument("--duration", type=argtypes.positive_float, default=5.0, help="simulated time [s] (default 5.0)")
    p.add_argument(
        "--gait",
        type=argtypes.choice(gait.GAIT_NAMES, "gait"),
        default="walking_trot",
        help=f"gait: {', '.join(gait.GAIT_NAMES)} (default walking_trot)",
    )
    p.add_argument(
        "--profile",
        type=argtypes.choice(tuple(joystick.PROFILES), "profile"),
        default="forward",
        help=f"velocity profile: {', '.join(joystick.PROFILES)} (default forward: ramp to 0.5 m/s)",
    )
    p.add_argument("--friction", type=argtypes.positive_float, default=1.0, help="foot/ground friction coefficient (default 1.0)")
    p.add_argument("--mpc-weights", type=argtypes.choice(tuple(STATE_WEIGHTS), "MPC state weights"), default="seed",
                   help="MPC state weights: seed (2020) or later (the original's later, stiffer height and yaw; "
                        "needed for 1 m/s, pacing and bounding) (default seed)")
    p.add_argument("--simulator", choices=("mjx", "mujoco"), default="mjx",
                   help="mjx (batched) or mujoco (CPU MuJoCo, one robot: --robots 1) (default mjx)")
    p.add_argument("--plot", metavar="PATH", default="out/walk_velocity.png",
                   help="velocity-tracking plot (PNG) (default out/walk_velocity.png; '' for none)")
    p.add_argument("--rrd", metavar="PATH", help="also write a rerun recording of the first robots (at most 4)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", metavar="PATH", help="also write the printed figures as JSON to PATH")


def build_parser():
    """The argument parser of every subcommand."""
    parser = _Parser(prog="jaxmpc", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    walk = sub.add_parser("walk", help="the main job: robots follow a velocity profile on MJX")
    _walk_arguments(walk)

    view = sub.add_parser("view", help="open a rerun recording (.rrd) in the rerun viewer")
    view.add_argument("path", help="the .rrd file")

    for name, (module, help_line) in COMMANDS.items():
        c = sub.add_parser(name, help=help_line)
        importlib.import_module(module).add_arguments(c)
        if not any(a.dest == "json" for a in c._actions):
            c.add_argument("--json", metavar="PATH", help="also write the figures as JSON to PATH")

    bench = sub.add_parser("bench", help="benchmarks: " + ", ".join(BENCHMARKS))
    bench_sub = bench.add_subparsers(dest="benchmark", required=True, parser_class=_Parser)
    for name, module in BENCHMARKS.items():
        mod = importlib.import_module(module)
        b = bench_sub.add_parser(name, help=(mod.__doc__ or name).strip().splitlines()[0])
        mod.add_arguments(b)
        if not any(a.dest == "json" for a in b._actions):
            b.add_argument("--json", metavar="PATH", help="also write the figures as JSON to PATH")
    return parser


def _write_json(path, figures):
    if path:
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        with open(path, "w") as f:
            json.dump(figures, f, indent=2, default=float)


def _summary(result):
    """The figures ``jaxmpc walk`` prints: batch means and worst cases."""
    m = result["metrics"]
    return dict(
        robots=result["robots"],
        sim_seconds=round(result["sim_seconds"], 3),
        vx_error_mean=float(m["vx_error"].mean()),
        vy_error_mean=float(m["vy_error"].mean()),
        wz_error_mean=float(m["wz_error"].mean()),
        height_error_mean=float(m["height_error"].mean()),
        height_error_max=float(m["height_error"].max()),
        falls=int(m["fallen"].sum()),
        qp_failures=int(m["qp_failures"].sum()),
        safety_steps=int(m["safety_steps"].sum()),
        tau_peak=float(m["tau_peak"].max()),
        compile_seconds=round(result["compile_seconds"], 2),
        wall_seconds=round(result["wall_seconds"], 2),
        real_time_factor=round(result["real_time_factor"], 3),
    )


_WALK_ROWS = (
    ("robots", "robots", "{}"),
    ("simulated seconds", "sim_seconds", "{:.2f}"),
    ("vx error [m/s]", "vx_error_mean", "{:.4f}"),
    ("vy error [m/s]", "vy_error_mean", "{:.4f}"),
    ("wz error [rad/s]", "wz_error_mean", "{:.4f}"),
    ("height error [m]", "height_error_mean", "{:.4f}"),
    ("height error max [m]", "height_error_max", "{:.4f}"),
    ("falls", "falls", "{}"),
    ("QP failures (MPC)", "qp_failures", "{}"),
    ("safety steps", "safety_steps", "{}"),
    ("peak torque [N m]", "tau_peak", "{:.3f}"),
    ("compile time [s]", "compile_seconds", "{:.1f}"),
    ("wall time [s]", "wall_seconds", "{:.1f}"),
    ("real-time factor", "real_time_factor", "{:.3f}"),
)


def _walk(args):
    from jaxmpc import plotting
    from jaxmpc.params import default_params, with_state_weights
    from sims import scenarios

    result = scenarios.walk(
        n_robots=args.robots,
        params=with_state_weights(default_params(), args.mpc_weights),
        duration=args.duration,
        gait=args.gait,
        profile=args.profile,
        friction=args.friction,
        progress=not args.no_progress,
        simulator=args.simulator,
    )
    figures = dict(gait=args.gait, profile=args.profile, mpc_weights=args.mpc_weights, **_summary(result))
    print(f"gait {args.gait}, profile {args.profile}, MPC weights {args.mpc_weights} (errors: mean over robots of the mean absolute error "
          f"over the second half)")
    for label, key, fmt in _WALK_ROWS:
        print(f"  {label:<22} {fmt.format(figures[key])}")
    if args.plot:
        from jaxmpc.params import robot_constants

        plotting.velocity_tracking(result["trace"], args.plot, height_ref=robot_constants().height)
        print(f"  velocity plot          {args.plot}")
    if args.rrd:
        from jaxmpc import viz

        viz.log_rollout(result["trace"], args.rrd, robots=list(range(min(args.robots, 4))))
        print(f"  rerun recording        {args.rrd}")
    _write_json(args.json, figures)
    return 0


def _view(args):
    from jaxmpc import viz

    try:
        viz.view(args.path)
    except RuntimeError as e:
        print(f"jaxmpc view: {e}", file=sys.stderr)
        return 1
    return 0


def _bench(args):
    mod = importlib.import_module(BENCHMARKS[args.benchmark])
    figures = mod.run(args)
    _write_json(args.json, figures)
    return 0


def _command(args):
    mod = importlib.import_module(COMMANDS[args.command][0])
    figures = mod.run(args)
    _write_json(args.json, figures)
    return 0


def main(argv=None):
    """Entry point of the ``jaxmpc`` command."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.command == "walk":
            return _walk(args)
        if args.command == "view":
            return _view(args)
        if args.command in COMMANDS:
            return _command(args)
        return _bench(args)
    except ValueError as e:
        print(f"jaxmpc {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
