"""`haco-bench demo`: UnscrewCap with the scripted motion primitives.

Until the bundled HACo policy exists (a later issue) the demo drives the right hand with
`haco_bench.expert.cap_press_turn` (force-blind regrasp cycles that turn the cap by
fingertip friction) and then `cap_scissor_lift` (the cap taken between the index and
middle fingertips and lifted off), and writes the three-view mosaic, an animated GIF of
the episode, and a JSON summary with the outcome, fingertip forces and thread state.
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
    from haco_bench.expert import cap_press_turn, cap_scissor_lift

    gym.register_envs(haco_bench)
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    env = gym.make("HACo/UnscrewCap-v0", render_mode="rgb_array")
    obs, info = env.reset(seed=seed)
    print(f"HACo/UnscrewCap-v0 (seed {seed}): {info['instruction']}")
    frames = [env.render()]
    iio.imwrite(out_dir / "scene.png", frames[0])
    forces, steps, done = [], 0, False
    t0 = time.perf_counter()
    with tqdm(desc="unscrew + lift", unit="step") as bar:
        for phase in (cap_press_turn, cap_scissor_lift):
            for action in phase(env):
                obs, reward, terminated, truncated, info = env.step(action)
                steps += 1
                bar.update()
                forces.append(info["fingertip_force"])
                if steps % frame_every == 0:
                    frames.append(env.render())
                if terminated or truncated:
                    done = True
                    break
            if done or not info["task/released"]:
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
        "note": "scripted force-blind primitives, not the compliance-regulated expert (issue 3)",
    }
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary, indent=2))
    print(f"wrote {out_dir}/scene.png, {out_dir}/episode.gif, {out_dir}/summary.json")
    env.close()
    return 0
