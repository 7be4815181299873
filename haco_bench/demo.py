"""`haco-bench demo`: build UnscrewCap, render the three views, run a short episode.

Until the bundled HACo policy exists (a later issue) the demo runs the hold-pose policy
of the dm_env adapter: it shows the scene, the sensing and the step loop, not a skill.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import imageio.v3 as iio
import numpy as np


def run_demo(out: str = "demo_out", steps: int = 40, seed: int = 0) -> int:
    import gymnasium as gym

    import haco_bench
    from haco_bench.dm_env_adapter import hold_pose_action

    gym.register_envs(haco_bench)
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    env = gym.make("HACo/UnscrewCap-v0", render_mode="rgb_array")
    obs, info = env.reset(seed=seed)
    print(f"task: HACo/UnscrewCap-v0 — {info['instruction']}")
    frames = [env.render()]
    iio.imwrite(out_dir / "scene.png", frames[0])
    low, high = env.action_space.low, env.action_space.high
    action = np.clip(hold_pose_action(obs["state"]), low, high)
    t0 = time.perf_counter()
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(action)
        frames.append(env.render())
        if terminated or truncated:
            break
    wall = time.perf_counter() - t0
    iio.imwrite(out_dir / "episode.gif", np.stack(frames[::2]), duration=100, loop=0)
    summary = {
        "steps": len(frames) - 1,
        "wall_s": round(wall, 2),
        "success": info["success"],
        "failure": info["failure"],
        "progress": info["progress"],
        "peak_fingertip_force_n": float(np.max(info["fingertip_force"])),
    }
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2))
    print(f"wrote {out_dir}/scene.png, {out_dir}/episode.gif, {out_dir}/summary.json")
    env.close()
    return 0
