"""The ``jaxmpc`` command line.

Subcommands:
  walk    the main job: N robots on MJX follow a velocity profile.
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

import numpy as np

__all__ = ["main", "build_parser"]

BENCHMARKS = {}
"""``jaxmpc bench NAME`` -> the module that implements it."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def positive_int(text):
    """argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}")
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {value}")
    return value


def positive_float(text):
    """argparse type: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    if not np.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


def _choice(names, what):
    def parse(text):
        if text not in names:
            raise argparse.ArgumentTypeError(f"unknown {what} {text!r}; choose one of {', '.join(names)}")
        return text

    return parse


def _walk_arguments(p):
    from jaxmpc import gait, joystick

    p.add_argument("--robots", type=positive_int, default=8, help="number of robots simulated in parallel (default 8)")
    p.add_argument("--duration", type=positive_float, default=2.0, help="simulated time [s] (default 2.0)")
    p.add_argument(
        "--gait",
        type=_choice(gait.GAIT_NAMES, "gait"),
        default="walking_trot",
        help=f"gait: {', '.join(gait.GAIT_NAMES)} (default walking_trot)",
    )
    p.add_argument(
        "--profile",
        type=_choice(tuple(joystick.PROFILES), "profile"),
        default="stand",
        help=f"velocity profile: {', '.join(joystick.PROFILES)} (default stand)",
    )
    p.add_argument("--friction", type=positive_float, default=1.0, help="foot/ground friction coefficient (default 1.0)")
    p.add_argument("--json", metavar="PATH", help="also write the printed figures as JSON to PATH")


def build_parser():
    """The argument parser of every subcommand."""
    parser = _Parser(prog="jaxmpc", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    walk = sub.add_parser("walk", help="the main job: robots follow a velocity profile on MJX")
    _walk_arguments(walk)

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


def _walk(args):
    from sims import scenarios

    result = scenarios.standing(n_robots=args.robots, duration=args.duration, friction=args.friction)
    z = result["final_base_height"]
    figures = dict(
        scenario="standing (joint PD)",
        robots=result["robots"],
        sim_seconds=result["sim_seconds"],
        compile_seconds=round(result["compile_seconds"], 3),
        wall_seconds=round(result["wall_seconds"], 3),
        real_time_factor=round(result["real_time_factor"], 2),
        final_base_height_min=float(z.min()),
        final_base_height_max=float(z.max()),
        finite=result["finite"],
    )
    print(f"scenario           {figures['scenario']}")
    print(f"robots             {figures['robots']}")
    print(f"simulated seconds  {figures['sim_seconds']:.3f}")
    print(f"compile time [s]   {figures['compile_seconds']:.2f}")
    print(f"wall time [s]      {figures['wall_seconds']:.2f}")
    print(f"real-time factor   {figures['real_time_factor']:.1f}")
    print(f"final base height  {figures['final_base_height_min']:.4f} .. {figures['final_base_height_max']:.4f} m")
    print(f"all states finite  {figures['finite']}")
    _write_json(args.json, figures)
    return 0 if result["finite"] else 1


def _bench(args):
    mod = importlib.import_module(BENCHMARKS[args.benchmark])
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
        return _bench(args)
    except ValueError as e:
        print(f"jaxmpc {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
