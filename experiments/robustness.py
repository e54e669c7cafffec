"""Survival and tracking of the 0.5 m/s walking trot under lateral pushes, low friction, payload and state noise.

A thin wrapper over :mod:`sims.robustness` (the same as ``jaxmpc bench
robustness``), with its defaults: eight sizes each of a lateral push impulse
(0 to 2 N s, at a random time in [2, 2.5] s, lasting 0.1 s), ground friction
(mu 0.3 to 1.0), a payload at the base's centre of mass (0 to 2 kg) and
measurement noise (levels 0 to 8 of :data:`sims.disturbances.NOISE_UNIT`),
times 128 seeds = 4096 closed-loop runs of 5 simulated seconds (1024 per
kind). Rows are appended to ``results.csv`` chunk by chunk; rerun the same
line to resume. Other kinds (``push``, ``com_offset``, ``torque_scale``,
``delay``, ``steps``) are added with ``--disturbance KIND=SIZES``.

Usage::

    .venv/bin/python experiments/robustness.py --chunk 4096 --out experiments/results/robustness --json robustness.json
    .venv/bin/python experiments/robustness.py --disturbance lateral_push=0,1.5 --seeds 2 --duration 1 --push-window 0.5,0.5 --chunk 4
"""

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from sims import robustness  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    robustness.add_arguments(parser)
    parser.add_argument("--json", metavar="PATH", help="also write the figures as JSON to PATH")
    parser.set_defaults(out=os.path.join("experiments", "results", "robustness"))
    for action in parser._actions:
        if action.dest == "out":
            action.help = "output folder (default experiments/results/robustness)"
    args = parser.parse_args(argv)
    try:
        figures = robustness.run(args)
    except ValueError as e:
        print(f"robustness: error: {e}", file=sys.stderr)
        return 2
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as f:
            json.dump(figures, f, indent=2, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
