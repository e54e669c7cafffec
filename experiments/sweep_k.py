"""The footstep feedback gain k of eq. 22 from 0 to 0.1 s against forward speeds from 0 to 1.0 m/s.

A thin wrapper over :mod:`sims.sweep` with these defaults: 16 gains k in
[0, 0.1] x 16 commanded forward speeds in [0, 1.0] m/s x 16 seeds (initial
base-velocity perturbations) = 4096 closed-loop runs of 5 simulated seconds,
each ramping to its speed over 1.5 s after 0.5 s at rest, tracking errors
averaged over the last 2.5 s. The same sweep from the command line::

    jaxmpc sweep --param footsteps.k_feedback=lin:0:0.1:16 --vx lin:0:1:16 --seeds 16 --out DIR

Usage (every ``jaxmpc sweep`` option applies; rerun the same line to resume)::

    .venv/bin/python experiments/sweep_k.py --chunk 4096 --out experiments/results/sweep_k --json sweep_k.json
    .venv/bin/python experiments/sweep_k.py --k lin:0:0.1:3 --vx 0.25,0.5 --seeds 1 --duration 1 --chunk 6
"""

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import numpy as np  # noqa: E402

from sims import sweep  # noqa: E402

K_LEAF = "footsteps.k_feedback"


def parse_args(argv=None):
    """The sweep's arguments: those of ``jaxmpc sweep`` with this sweep's defaults, plus ``--k`` and ``--json``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sweep.add_arguments(parser)
    parser.add_argument("--k", type=sweep.parse_values, default=np.linspace(0.0, 0.1, 16).tolist(),
                        help="footstep gains k [s] (a,b,c or lin:A:B:N; default lin:0:0.1:16)")
    parser.add_argument("--json", metavar="PATH", help="also write the figures as JSON to PATH")
    parser.set_defaults(vx=np.linspace(0.0, 1.0, 16).tolist(), seeds=range(16), out=os.path.join("experiments", "results", "sweep_k"))
    helps = dict(vx="forward speeds [m/s] (default lin:0:1:16)", seeds="seeds of each run: N for 0..N-1, A:B for A..B-1 (default 16)",
                 out="output folder (default experiments/results/sweep_k)")
    for action in parser._actions:
        action.help = helps.get(action.dest, action.help)
    args = parser.parse_args(argv)
    if any(name == K_LEAF for _, name, _ in args.param):
        parser.error(f"k is set by --k, not --param {K_LEAF}=...")
    args.param = [("grid", K_LEAF, args.k)] + args.param
    return args


def main(argv=None):
    args = parse_args(argv)
    try:
        figures = sweep.run(args)
    except ValueError as e:
        print(f"sweep_k: error: {e}", file=sys.stderr)
        return 2
    if args.json:
        with open(args.json, "w") as f:
            json.dump(figures, f, indent=2, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
