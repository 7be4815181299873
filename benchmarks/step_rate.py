"""Env steps/s of a HACo task next to the raw physics rate of the same model.

For each phase (random actions near the start pose; a scripted episode with contact:
for UnscrewCap the press-turn-lift primitives of `haco_bench.expert` at their default,
gentle settings, for the other tasks the task's own force-blind plan) the env is stepped
and after each control step the raw reference replays `mj_step` × substeps from the
state before it with the same controls on the same compiled model, so the ratio isolates
what the env adds (IK, sensing, task checks, rendering); the two timings interleave step
by step, so a CPU whose speed drifts (a shared VM) slows both alike. "cpu ratio" is the
same ratio from the thread's CPU time (`time.thread_time`): it leaves out time the host
takes the vCPU away, though not a neighbour's pressure on shared caches. Each task and
phase first runs once
untimed, so the compiled kernels' one-time load at their first call in a process is not
counted as a per-step cost.

    python benchmarks/step_rate.py [--task unscrew_cap|draw_balloon|all] [--steps 300]
        [--repeats 3] [--no-workers] [--no-cameras] [--profile]

``--profile`` adds, per task and phase, where a control step's time goes (µs per step):
physics, IK, servo commands, action handling, haptics (the pads' wrench and
deformation, joint torque, histories), task checks, observation assembly, info and
rendering. Each component is timed by wrapping the function the env calls (a few hundred ns per call),
so the rows add up to the timed step; "other" is the step's own glue.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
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

from haco_bench.envs import base as env_base  # noqa: E402
from haco_bench.envs.base import HACoEnv  # noqa: E402
from haco_bench.expert import hold_action, scripted_plan  # noqa: E402
from haco_bench.expert.plans.unscrew_cap import cap_press_turn, cap_scissor_lift  # noqa: E402
from haco_bench.sensing import suite as sensing_suite  # noqa: E402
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


def phase_actions(env: HACoEnv, phase: str, steps: int, seed: int) -> Iterator[np.ndarray]:
    """The actions of one run: random near the start pose, or the scripted episode."""
    if phase != "random":
        return itertools.islice(scripted_actions(env), steps)
    rng = np.random.default_rng(seed)
    lo, hi = env.action_space.low, env.action_space.high
    base = hold_action(env)
    acts = []
    for _ in range(steps):
        a = rng.uniform(lo, hi)
        a[:18] = base[:18] + rng.normal(0, 0.02, 18)  # EE near the start pose
        acts.append(a)
    return iter(acts)


_WARMED: set[tuple[str, str, tuple[str, ...]]] = set()


def warm_up(task: str, phase: str, steps: int, cameras: tuple[str, ...] = (), seed: int = 0):
    """Run the phase once untimed in this process: the compiled kernels load (or, without
    a cache, compile) at their first call, a one-time cost per process that is not the
    per-step cost measured here."""
    if (task, phase, cameras) in _WARMED:
        return
    env = HACoEnv(task=task, cameras=cameras)
    env.reset(seed=seed)
    for a in phase_actions(env, phase, steps, seed):
        env.step(a)
    env.close()
    _WARMED.add((task, phase, cameras))


def measure(
    cameras: tuple[str, ...], phase: str, steps: int, seed: int = 0, task: str = "unscrew_cap"
) -> dict:
    warm_up(task, phase, steps, cameras, seed)
    env = HACoEnv(task=task, cameras=cameras)
    env.reset(seed=seed)
    acts = phase_actions(env, phase, steps, seed)
    # each control step is replayed as raw physics at once, from the same state with the
    # same controls: the env and raw timings interleave, so CPU clock drift hits both
    m, d_raw = env.model, mujoco.MjData(env.model)
    state = np.empty(mujoco.mj_stateSize(m, STATE))
    env_s = raw_s = env_cpu = raw_cpu = 0.0
    n, ncon = 0, []
    clock, cpu = time.perf_counter, time.thread_time
    for a in acts:
        n += 1
        mujoco.mj_getState(m, env.data, state, STATE)
        c0, t0 = cpu(), clock()
        env.step(a)
        t1, c1 = clock(), cpu()
        mujoco.mj_setState(m, d_raw, state, STATE)
        d_raw.ctrl[:] = env.data.ctrl
        c2, t2 = cpu(), clock()
        mujoco.mj_step(m, d_raw, env.n_substeps)
        t3, c3 = clock(), cpu()
        env_s += t1 - t0
        raw_s += t3 - t2
        env_cpu += c1 - c0
        raw_cpu += c3 - c2
        ncon.append(env.data.ncon)
    env.close()
    return {
        "env_steps_per_s": n / env_s,
        "raw_steps_per_s": n / raw_s,
        "ratio": raw_s / env_s,
        "mean_contacts": float(np.mean(ncon)),
        "cpu_ratio": raw_cpu / env_cpu,  # the same from this thread's CPU time
    }


def measure_median(
    cameras: tuple[str, ...], phase: str, steps: int, repeats: int, task: str = "unscrew_cap"
) -> dict:
    """Median over `repeats` runs (different seeds) of each figure: the env and raw runs
    alternate, so a busy machine slows both."""
    runs = [measure(cameras, phase, steps, seed, task) for seed in range(repeats)]
    return {k: float(np.median([r[k] for r in runs])) for k in runs[0]}


# component -> where the env reaches it: (object or module, attribute name, owner)
PROFILE_ROWS = (
    "physics", "ik", "servo", "action handling", "haptics: pads", "haptics: torque", "haptics: histories", "haptics: other", "task checks",
    "observation", "info", "rendering", "other",
)  # fmt: skip


class _Timers:
    def __init__(self) -> None:
        self.total: dict[str, float] = dict.fromkeys(PROFILE_ROWS, 0.0)

    def wrap(self, name: str, fn):
        @functools.wraps(fn)
        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.total[name] += time.perf_counter() - t0

        return timed


class _TimedMujoco:
    """The `mujoco` module as the env module sees it, with `mj_step` timed."""

    def __init__(self, mj_step) -> None:
        self.mj_step = mj_step

    def __getattr__(self, name):
        return getattr(mujoco, name)


@contextlib.contextmanager
def _patched(pairs):
    """Set (owner, attribute, value) triples for the duration of the block."""
    old = [(owner, attr, getattr(owner, attr)) for owner, attr, _ in pairs]
    try:
        for owner, attr, value in pairs:
            setattr(owner, attr, value)
        yield
    finally:
        for owner, attr, value in reversed(old):
            setattr(owner, attr, value)


def profile(task: str, phase: str, steps: int, cameras: tuple[str, ...] = (), seed: int = 0):
    """(µs per control step of each PROFILE_ROWS component, steps, mean contacts)."""
    warm_up(task, phase, steps, cameras, seed)
    env = HACoEnv(task=task, cameras=cameras)
    env.reset(seed=seed)
    acts = phase_actions(env, phase, steps, seed)
    t = _Timers()
    hap = env.haptics
    pairs = [
        (env_base, "mujoco", _TimedMujoco(t.wrap("physics", mujoco.mj_step))),
        (env.ik, "solve", t.wrap("ik", env.ik.solve)),
        (env.servos, "command", t.wrap("servo", env.servos.command)),
        (env_base, "validate_action", t.wrap("action handling", env_base.validate_action)),
        (env_base, "clip_action", t.wrap("action handling", env_base.clip_action)),
        (env_base, "rot6d_to_mat", t.wrap("action handling", env_base.rot6d_to_mat)),
        (sensing_suite, "pad_readings", t.wrap("haptics: pads", sensing_suite.pad_readings)),
        (sensing_suite, "hand_joint_torques", t.wrap("haptics: torque", sensing_suite.hand_joint_torques)),
        (hap.wrench_hist, "push", t.wrap("haptics: histories", hap.wrench_hist.push)),
        (hap.torque_hist, "push", t.wrap("haptics: histories", hap.torque_hist.push)),
        (hap, "update", t.wrap("haptics: other", hap.update)),
        (env.task, "after_step", t.wrap("task checks", env.task.after_step)),
        (env.task, "evaluate", t.wrap("task checks", env.task.evaluate)),
        (env, "_render_views", t.wrap("rendering", env._render_views)),
        (env, "_observation", t.wrap("observation", env._observation)),
        (env, "_info", t.wrap("info", env._info)),
    ]  # fmt: skip
    n, ncon, step_s = 0, 0, 0.0
    with _patched(pairs):
        for a in acts:
            t0 = time.perf_counter()
            env.step(a)
            step_s += time.perf_counter() - t0
            n += 1
            ncon += env.data.ncon
    env.close()
    us = {k: v * 1e6 / n for k, v in t.total.items()}
    # nested timers: report each component's own time
    sub = ("haptics: pads", "haptics: torque", "haptics: histories")
    us["haptics: other"] -= sum(us[k] for k in sub)
    us["observation"] -= us["rendering"]
    us["other"] = step_s * 1e6 / n - sum(v for k, v in us.items() if k != "other")
    return us, n, ncon / n


def print_profile(tasks: list[str], steps: int, repeats: int) -> None:
    """Per task, both phases: median µs per control step of each component."""
    for task in tasks:
        cols = {}
        for phase in ("random", "scripted"):
            runs = [profile(task, phase, steps, seed=s) for s in range(repeats)]
            cols[phase] = {k: float(np.median([r[0][k] for r in runs])) for k in PROFILE_ROWS}
            cols[phase]["contacts"] = float(np.median([r[2] for r in runs]))
        print(f"\n{task}: µs per control step (median of {repeats} runs of {steps} steps)")
        print(f"{'component':20s} {'random':>9s} {'scripted':>9s}")
        for k in PROFILE_ROWS:
            print(f"{k:20s} {cols['random'][k]:9.1f} {cols['scripted'][k]:9.1f}")
        for label, fn in (
            ("env (not physics)", lambda c: sum(v for k, v in c.items() if k not in ("physics", "contacts"))),
            ("step total", lambda c: sum(v for k, v in c.items() if k != "contacts")),
        ):  # fmt: skip
            print(f"{label:20s} {fn(cols['random']):9.1f} {fn(cols['scripted']):9.1f}")
        ratio = {
            ph: c["physics"] / sum(v for k, v in c.items() if k != "contacts")
            for ph, c in cols.items()
        }
        print(f"{'physics / total':20s} {ratio['random']:9.2f} {ratio['scripted']:9.2f}")
        print(
            f"{'mean contacts':20s} {cols['random']['contacts']:9.1f} {cols['scripted']['contacts']:9.1f}"
        )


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
    p.add_argument(
        "--profile", action="store_true", help="only the per-component time of a control step"
    )
    p.add_argument("--no-cameras", action="store_true", help="skip the rows with cameras")
    args = p.parse_args()
    tasks = list(TASKS) if args.task == "all" else [args.task]
    if args.profile:
        print_profile(tasks, args.steps, args.repeats)
        return
    for task in tasks:
        print(
            f"{task} step rate, {args.steps} control steps per run, median of "
            f"{args.repeats} runs, {os.cpu_count()} CPUs, mujoco {mujoco.__version__}"
        )
        print(
            f"{'phase':8s} {'cameras':22s} {'env st/s':>9s} {'raw st/s':>9s} {'ratio':>6s} "
            f"{'contacts':>8s} {'cpu ratio':>9s}"
        )
        for phase in ("random", "scripted"):
            for cams in ((),) if args.no_cameras else ((), ("ego", "left_wrist", "right_wrist")):
                r = measure_median(cams, phase, args.steps, args.repeats, task)
                name = "none" if not cams else "3 x 128^2"
                print(
                    f"{phase:8s} {name:22s} {r['env_steps_per_s']:9.1f} "
                    f"{r['raw_steps_per_s']:9.1f} {r['ratio']:6.2f} {r['mean_contacts']:8.1f} "
                    f"{r['cpu_ratio']:9.2f}"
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
