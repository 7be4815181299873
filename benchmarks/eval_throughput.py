"""Evaluation throughput: `expert` episodes per minute with 1 and 2 worker processes.

DESIGN §10's goal: a 20-episode evaluation of one task with 2 workers in ≤ 2 minutes on a
2-core machine. Each configuration evaluates the same N full-length episodes (eval seeds
of the task) through `haco_bench.eval.evaluate`, the code path of `haco-bench evaluate`,
and the script prints episodes/min, the 2-vs-1 worker ratio and the projected wall time of
a 20-episode run. Rows: cameras on (3 × 128² views rendered every step, what a learned
policy sees) and the built-in policies' default (no cameras).

    python benchmarks/eval_throughput.py [--episodes 4] [--task UnscrewCap-v0]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

os.environ.setdefault("MUJOCO_GL", "egl")

from haco_bench.eval import evaluate  # noqa: E402
from haco_bench.provenance import cpu_model  # noqa: E402


def rate(task: str, episodes: int, workers: int, images: bool) -> tuple[float, int]:
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        res = evaluate(
            "expert", task, episodes=episodes, workers=workers, images=images,
            out=f"{tmp}/r.json", progress=False,
        )  # fmt: skip
        wall = time.perf_counter() - t0
    ok = sum(t["summary"]["successes"] for t in res["tasks"].values())
    return 60.0 * episodes / wall, ok


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    p.add_argument("--episodes", type=int, default=4, help="episodes per configuration")
    p.add_argument("--task", default="UnscrewCap-v0")
    args = p.parse_args()
    print(
        f"cpu: {cpu_model()} x {os.cpu_count()}; {args.task}, {args.episodes} expert episodes per row"
    )
    print(
        f"{'cameras':>12s} {'1 worker':>12s} {'2 workers':>12s} {'ratio':>6s} {'20 eps, 2 workers':>18s}"
    )
    for images in (True, False):
        r1, ok1 = rate(args.task, args.episodes, 1, images)
        r2, ok2 = rate(args.task, args.episodes, 2, images)
        label = "3 x 128^2" if images else "none"
        print(
            f"{label:>12s} {r1:8.1f} ep/min {r2:8.1f} ep/min {r2 / r1:6.2f} {20 / r2 * 60:14.0f} s"
            f"   (successes {ok1}/{args.episodes}, {ok2}/{args.episodes})"
        )


if __name__ == "__main__":
    main()
