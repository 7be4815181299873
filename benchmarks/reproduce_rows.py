"""Rerun a result file's first episodes and say which rows come out bit for bit the same
(``haco_bench.eval.reproduce``; ``--help`` for the options).

    python benchmarks/reproduce_rows.py leaderboards/results/haco.json --episodes 4
"""

import sys

import haco_bench  # noqa: F401  (pins the CPU kernels before numpy loads)

# isort: split
from haco_bench.eval.reproduce import main

if __name__ == "__main__":
    sys.exit(main())
