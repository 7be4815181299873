"""Env steps/s of HACo/UnscrewCap-v0 next to the raw physics rate of the same model.

For each phase (random actions; both hands in contact with the bottle and cap) the env
is stepped and the MuJoCo states at each control step are recorded; the raw reference
replays `mj_step` × substeps from the same states on the same compiled model, so the
ratio isolates what the env adds (IK, sensing, task checks, rendering).

    python benchmarks/step_rate.py [--steps 100] [--workers-check]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from haco_bench.envs.base import HACoEnv  # noqa: E402
from haco_bench.expert import bottle_wrap, cap_press_turn, hold_action  # noqa: E402

STATE = mujoco.mjtState.mjSTATE_INTEGRATION


def grasp_actions(env: HACoEnv, n: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Two-hand grasp of the bottle: the left hand wraps the wall (nominal close-through
    pose), then the right fingertips press on the cap and turn it. Returns (approach
    actions, untimed) and (n timed actions in the grasp)."""
    approach = list(bottle_wrap(env, close=1.0))
    for a in approach:
        env.step(a)
    timed = []
    for a in cap_press_turn(env, cycles=50):
        a = a.copy()
        a[0:9], a[18:40] = approach[-1][0:9], approach[-1][18:40]
        timed.append(a)
        if len(timed) == n + 26:
            break
    for a in timed[:26]:  # reach the cap (untimed)
        env.step(a)
    return approach, timed[26:]


def measure(cameras: tuple[str, ...], phase: str, steps: int, seed: int = 0) -> dict:
    env = HACoEnv(task="unscrew_cap", cameras=cameras)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    if phase == "random":
        lo, hi = env.action_space.low, env.action_space.high
        base = hold_action(env)
        acts = []
        for _ in range(steps):
            a = rng.uniform(lo, hi)
            a[:18] = base[:18] + rng.normal(0, 0.02, 18)  # EE near the start pose
            acts.append(a)
    else:
        _, acts = grasp_actions(env, steps)
    size = mujoco.mj_stateSize(env.model, STATE)
    states, ctrls, ncon = [], [], []
    t0 = time.perf_counter()
    for a in acts:
        s = np.empty(size)
        mujoco.mj_getState(env.model, env.data, s, STATE)
        states.append(s)
        env.step(a)
        ctrls.append(env.data.ctrl.copy())
        ncon.append(env.data.ncon)
    env_s = time.perf_counter() - t0
    # raw physics from the same states, same model, same controls
    m, d = env.model, mujoco.MjData(env.model)
    t0 = time.perf_counter()
    for s, c in zip(states, ctrls, strict=False):
        mujoco.mj_setState(m, d, s, STATE)
        d.ctrl[:] = c
        mujoco.mj_step(m, d, env.n_substeps)
    raw_s = time.perf_counter() - t0
    env.close()
    return {
        "env_steps_per_s": steps / env_s,
        "raw_steps_per_s": steps / raw_s,
        "ratio": raw_s / env_s,
        "mean_contacts": float(np.mean(ncon)),
    }


def measure_median(cameras: tuple[str, ...], phase: str, steps: int, repeats: int) -> dict:
    """Median over `repeats` runs (different seeds) of each figure: the env and raw runs
    alternate, so a busy machine slows both."""
    runs = [measure(cameras, phase, steps, seed) for seed in range(repeats)]
    return {k: float(np.median([r[k] for r in runs])) for k in runs[0]}


def _worker(args):
    cameras, steps, seed = args
    return measure(cameras, "random", steps, seed)["env_steps_per_s"]


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--repeats", type=int, default=3, help="runs per row (median reported)")
    p.add_argument("--no-workers", action="store_true", help="skip the 1-vs-2 process check")
    args = p.parse_args()
    print(
        f"HACo/UnscrewCap-v0 step rate, {args.steps} control steps per run, median of "
        f"{args.repeats} runs, {os.cpu_count()} CPUs, mujoco {mujoco.__version__}"
    )
    print(
        f"{'phase':8s} {'cameras':22s} {'env st/s':>9s} {'raw st/s':>9s} {'ratio':>6s} {'contacts':>8s}"
    )
    for phase in ("random", "grasp"):
        for cams in ((), ("ego", "left_wrist", "right_wrist")):
            r = measure_median(cams, phase, args.steps, args.repeats)
            name = "none" if not cams else "3 x 128^2"
            print(
                f"{phase:8s} {name:22s} {r['env_steps_per_s']:9.1f} {r['raw_steps_per_s']:9.1f} "
                f"{r['ratio']:6.2f} {r['mean_contacts']:8.1f}"
            )
    if not args.no_workers:
        t0 = time.perf_counter()
        _worker(((), args.steps, 0))
        one = time.perf_counter() - t0
        with mp.get_context("spawn").Pool(2) as pool:
            pool.map(_worker, [((), 5, 0)] * 2)  # warm-up: imports and model build
            t0 = time.perf_counter()
            pool.map(_worker, [((), args.steps, 0), ((), args.steps, 1)])
            two = time.perf_counter() - t0
        print(
            f"2 worker processes: {2 * one / two:.2f} x the throughput of one (same work per process)"
        )


if __name__ == "__main__":
    main()
