"""RNEA, CRBA and feet Jacobians per second: jaxmpc.rbd batched vs Pinocchio.

A thin wrapper over :mod:`jaxmpc.benchmarks.rbd` (same as ``jaxmpc bench rbd``):

    .venv/bin/python experiments/bench_rbd.py --batch-sizes 1,256,65536 --json out.json
"""

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from jaxmpc.benchmarks import rbd  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    rbd.add_arguments(parser)
    parser.add_argument("--json", metavar="PATH", help="also write the figures as JSON to PATH")
    args = parser.parse_args(argv)
    figures = rbd.run(args)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(figures, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
