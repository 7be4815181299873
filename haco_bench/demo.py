"""`haco-bench demo`: UnscrewCap solved by the compliance-regulated scripted expert.

Until the bundled HACo policy exists (a later issue) the demo runs `expert`: the task's
force-blind plan (press-and-turn regrasp cycles, then a scissor lift; its poses go
through the cap) regulated by the compliance layer (arm admittance + fingertip-force
QP). It writes the three-view mosaic, an animated GIF of the episode, and a JSON summary
with the outcome, fingertip forces and thread state.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import imageio.v3 as iio
import numpy as np


def run_demo(out: str = "demo_out", seed: int = 1, frame_every: int = 4) -> int:
    import gymnasium as gym
    from tqdm import tqdm

    import haco_bench
    from haco_policy import load_policy

    gym.register_envs(haco_bench)
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    env = gym.make("HACo/UnscrewCap-v0", render_mode="rgb_array")
    obs, info = env.reset(seed=seed)
    print(f"HACo/UnscrewCap-v0 (seed {seed}): {info['instruction']}")
    frames = [env.render()]
    iio.imwrite(out_dir / "scene.png", frames[0])
    policy = load_policy("expert", env=env)
    policy.reset()
    forces, steps = [], 0
    t0 = time.perf_counter()
    with tqdm(desc="expert", unit="step") as bar:
        while True:
            obs, reward, terminated, truncated, info = env.step(policy.act(obs))
            steps += 1
            bar.update()
            forces.append(info["fingertip_force"])
            if steps % frame_every == 0:
                frames.append(env.render())
            if terminated or truncated:
                break
    wall = time.perf_counter() - t0
    frames.append(env.render())
    iio.imwrite(out_dir / "episode.gif", np.stack(frames), duration=1000 * frame_every / 20, loop=0)
    forces = np.array(forces)
    active = forces[forces.max(axis=1) > 0.05]
    summary = {
        "task": "HACo/UnscrewCap-v0",
        "seed": seed,
        "steps": steps,
        "sim_s": round(steps * env.unwrapped.dt, 2),
        "wall_s": round(wall, 2),
        "cap_turns": round(info["task/cap_turns"], 3),
        "thread_released": bool(info["task/released"]),
        "cap_lift_m": round(info["task/cap_lift_m"], 3),
        "success": info["success"],
        "failure": info["failure"],
        "mean_active_fingertip_force_n": round(float(active[active > 0.05].mean()), 2)
        if active.size
        else 0.0,
        "peak_fingertip_force_n": round(float(forces.max()), 2),
        "policy": "expert (scripted plan + compliance layer)",
    }
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary, indent=2))
    print(f"wrote {out_dir}/scene.png, {out_dir}/episode.gif, {out_dir}/summary.json")
    env.close()
    return 0
