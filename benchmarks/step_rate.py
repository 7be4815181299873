"""Env steps/s of a HACo task next to the raw physics rate of the same model.

For each phase (random actions near the start pose; a scripted episode with contact:
for UnscrewCap the press-turn-lift primitives of `haco_bench.expert` at their default,
gentle settings, for the other tasks the task's own force-blind plan) the env is stepped
and the MuJoCo state
at each control step is recorded; the raw reference replays `mj_step` × substeps from
the same states with the same controls on the same compiled model, so the ratio
isolates what the env adds (IK, sensing, task checks, rendering).

    python benchmarks/step_rate.py [--task unscrew_cap|draw_balloon|all] [--steps 300]
        [--repeats 3] [--no-workers]
"""

from __future__ import annotations

import argparse
import itertools
import multiprocessing as mp
import os
import time
from collections.abc import Iterator

os.environ.setdefault("MUJOCO_GL", "egl")

import haco_bench  # noqa: E402, F401  (pins the CPU kernels before numpy loads)

# isort: split
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from haco_bench.envs.base import HACoEnv  # noqa: E402
from haco_bench.expert import hold_action, scripted_plan  # noqa: E402
from haco_bench.expert.plans.unscrew_cap import cap_press_turn, cap_scissor_lift  # noqa: E402
from haco_bench.tasks.base import TASKS  # noqa: E402

STATE = mujoco.mjtState.mjSTATE_INTEGRATION


def scripted_actions(env: HACoEnv) -> Iterator[np.ndarray]:
    """A scripted episode (live: each action reads the state the previous one produced).
    UnscrewCap: the right fingertips press and turn the cap in regrasp cycles, then a
    scissor grasp lifts it. Other tasks: their force-blind plan, then holding still."""
    if env.task.name != "unscrew_cap":
        yield from scripted_plan(env.task.name)(env)
        while True:
            yield hold_action(env)
    yield from cap_press_turn(env)
    if env.task.threaded(env.data):
        return
    yield from cap_scissor_lift(env)


def measure(
    cameras: tuple[str, ...], phase: str, steps: int, seed: int = 0, task: str = "unscrew_cap"
) -> dict:
    env = HACoEnv(task=task, cameras=cameras)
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
        acts = itertools.islice(scripted_actions(env), steps)
    size = mujoco.mj_stateSize(env.model, STATE)
    states, ctrls, ncon = [], [], []
    t0 = time.perf_counter()
    n = 0
    for a in acts:
        n += 1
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
        "env_steps_per_s": n / env_s,
        "raw_steps_per_s": n / raw_s,
        "ratio": raw_s / env_s,
        "mean_contacts": float(np.mean(ncon)),
    }


def measure_median(
    cameras: tuple[str, ...], phase: str, steps: int, repeats: int, task: str = "unscrew_cap"
) -> dict:
    """Median over `repeats` runs (different seeds) of each figure: the env and raw runs
    alternate, so a busy machine slows both."""
    runs = [measure(cameras, phase, steps, seed, task) for seed in range(repeats)]
    return {k: float(np.median([r[k] for r in runs])) for k in runs[0]}


def _worker(args):
    cameras, steps, seed = args
    return measure(cameras, "random", steps, seed)["env_steps_per_s"]


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--task", default="unscrew_cap", help="task name, or all")
    p.add_argument("--steps", type=int, default=300, help="control steps per run")
    p.add_argument("--repeats", type=int, default=3, help="runs per row (median reported)")
    p.add_argument("--no-workers", action="store_true", help="skip the 1-vs-2 process check")
    args = p.parse_args()
    tasks = list(TASKS) if args.task == "all" else [args.task]
    for task in tasks:
        print(
            f"{task} step rate, {args.steps} control steps per run, median of "
            f"{args.repeats} runs, {os.cpu_count()} CPUs, mujoco {mujoco.__version__}"
        )
        print(
            f"{'phase':8s} {'cameras':22s} {'env st/s':>9s} {'raw st/s':>9s} {'ratio':>6s} {'contacts':>8s}"
        )
        for phase in ("random", "scripted"):
            for cams in ((), ("ego", "left_wrist", "right_wrist")):
                r = measure_median(cams, phase, args.steps, args.repeats, task)
                name = "none" if not cams else "3 x 128^2"
                print(
                    f"{phase:8s} {name:22s} {r['env_steps_per_s']:9.1f} "
                    f"{r['raw_steps_per_s']:9.1f} {r['ratio']:6.2f} {r['mean_contacts']:8.1f}"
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
