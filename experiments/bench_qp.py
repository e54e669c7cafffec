"""QP solver: jaxmpc.qp against OSQP on MPC-sized problems (CPU latency,
batched throughput, per-iteration floor).

A thin wrapper over :mod:`jaxmpc.benchmarks.qp` (same as ``jaxmpc bench qp``):

    .venv/bin/python experiments/bench_qp.py --forms staged,condensed --eps 1e-3 --json out.json
"""

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from jaxmpc.benchmarks import qp  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    qp.add_arguments(parser)
    parser.add_argument("--json", metavar="PATH", help="also write the figures as JSON to PATH")
    args = parser.parse_args(argv)
    figures = qp.run(args)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(figures, f, indent=2, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
