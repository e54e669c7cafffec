"""Closed-loop against bare-MJX rollout throughput; thin script over ``sims.benchmark``.

    python experiments/bench_rollout.py --batch 1 16 256 4096 --seconds 0.2
"""

import argparse
import json
import sys

from sims import benchmark

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=benchmark.__doc__.splitlines()[0])
    benchmark.add_arguments(parser)
    parser.add_argument("--json", metavar="PATH", help="also write the figures as JSON")
    args = parser.parse_args()
    figures = benchmark.run(args)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(figures, f, indent=2)
    sys.exit(0)
