"""The expert / expert-nominal gap on HACo/UnscrewCap-v0 (issue 3's acceptance table).

For seeds collect_seed_start + 0..N-1 it runs both policies to the end of the episode
and prints successes, failure reasons and the mean and peak fingertip force over
contact-active steps (pads reading > 0.05 N).

    python benchmarks/expert_gap.py [--seeds 50]
"""

from __future__ import annotations

import argparse
import collections
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import haco_bench  # noqa: E402, F401  (pins the CPU kernels before numpy loads)

# isort: split
import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

from haco_policy import load_policy  # noqa: E402

MODES = ("expert", "expert-nominal")


def run(mode: str, seed: int) -> dict:
    env = gym.make("HACo/UnscrewCap-v0", cameras=())
    obs, info = env.reset(seed=seed)
    policy = load_policy(mode, env=env)
    policy.reset()
    forces = []
    while True:
        obs, _, terminated, truncated, info = env.step(policy.act(obs))
        f = info["fingertip_force"]
        forces.extend(f[f > 0.05])
        if terminated or truncated:
            break
    env.close()
    failure = info["failure"] or (None if info["success"] else "timeout")
    return {"success": info["success"], "failure": failure, "forces": np.array(forces)}


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--seeds", type=int, default=50)
    args = p.parse_args()
    from haco_bench.tasks import task_class

    seed0 = task_class("unscrew_cap")().spec.collect_seed_start
    t0 = time.perf_counter()
    print(f"HACo/UnscrewCap-v0, seeds {seed0}..{seed0 + args.seeds - 1}")
    print(f"{'policy':16s} {'success':>9s} {'mean F (N)':>10s} {'peak F (N)':>10s}  failures")
    for mode in MODES:
        rows = [run(mode, seed0 + i) for i in range(args.seeds)]
        forces = np.concatenate([r["forces"] for r in rows])
        fails = collections.Counter(r["failure"] for r in rows if r["failure"])
        ok = sum(r["success"] for r in rows)
        print(
            f"{mode:16s} {ok:4d}/{args.seeds:<4d} {forces.mean():10.2f} {forces.max():10.2f}  "
            f"{dict(sorted(fails.items()))}"
        )
    print(f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
