"""Episodes per minute of `haco-bench collect`, with and without images, 1 and 2 workers.

Each configuration records the same full-length expert attempts (seeds collect_seed_start
+ 0..N-1, failures kept so every configuration writes the same work) into a fresh
temporary dataset; the time is the whole `collect()` call (worker start-up, rollouts,
PNG encoding and the atomic dataset writes), so it is what a user waits for.

    python benchmarks/collect_rate.py [--episodes 4] [--mode expert] [--image-size 128]
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from haco_bench.collect import collect  # noqa: E402
from haco_bench.provenance import cpu_model  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=4, help="attempts per configuration")
    ap.add_argument("--mode", default="expert", choices=["expert", "expert-nominal"])
    ap.add_argument("--image-size", type=int, default=128)
    ap.add_argument("--task", default="unscrew_cap")
    args = ap.parse_args()

    print(f"{args.task}, mode {args.mode}, {args.episodes} full-length attempts per row")
    print(f"cpu: {cpu_model()} x {os.cpu_count()}")
    header = f"{'images':>12s} {'workers':>7s} {'ok':>5s} {'frames':>6s} {'wall s':>7s} {'ep/min':>7s} {'frames/s':>8s}"
    print(header)
    print("-" * len(header))
    rates: dict[tuple[bool, int], float] = {}
    with tempfile.TemporaryDirectory(prefix="collect_rate_") as tmp:
        for images in (False, True):
            for workers in (1, 2):
                out = Path(tmp) / f"img{int(images)}_w{workers}"
                res = collect(
                    args.task,
                    args.episodes,
                    out,
                    workers=workers,
                    mode=args.mode,
                    keep_failures=True,
                    images=images,
                    image_size=args.image_size,
                    progress=False,
                    command=["benchmarks/collect_rate.py"],
                )
                rate = res.attempts / res.wall_s * 60
                rates[images, workers] = rate
                label = f"3x{args.image_size}^2" if images else "none"
                print(
                    f"{label:>12s} {workers:7d} {res.successes:2d}/{res.attempts:<2d} "
                    f"{res.frames:6d} {res.wall_s:7.1f} {rate:7.2f} {res.frames / res.wall_s:8.0f}",
                    flush=True,
                )
    for images in (False, True):
        label = "with images" if images else "no images"
        print(f"2 vs 1 workers, {label}: x{rates[images, 2] / rates[images, 1]:.2f}")


if __name__ == "__main__":
    main()
