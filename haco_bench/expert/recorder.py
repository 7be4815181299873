"""Record one expert episode as dataset frames (DESIGN §6): what a `collect` worker runs.

``record_episode(task, seed, mode, cameras, image_size, max_steps)`` builds a fresh env
with ``gymnasium.make`` (so an episode never depends on the episodes a worker ran before
it), resets it with ``seed``, binds the expert (``haco_policy.load_policy(mode, env=env)``)
and rolls out until the episode terminates or is truncated. Each frame holds the
observation the command was computed from, ``action`` (the command executed: compliant in
``expert`` mode, nominal in ``expert-nominal`` mode), ``action.nominal`` (the operator's
force-blind command; equal to ``action`` in ``expert-nominal`` mode) and
``observation.state_next`` (the state the step produced).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from haco_bench.sim import constants as C

MODES = ("expert", "expert-nominal")
TIMEOUT = "timeout"  # failure label of an episode truncated before it succeeded


def env_id_of(task_name: str) -> str:
    """Gymnasium id of a registered task name (``unscrew_cap`` -> ``HACo/UnscrewCap-v0``)."""
    from haco_bench.errors import UnknownTask
    from haco_bench.registration import registered_tasks

    tasks = registered_tasks()
    for env_id, info in tasks.items():
        if info["task"] == task_name:
            return env_id
    names = sorted(info["task"] for info in tasks.values())
    raise UnknownTask(f"unknown task name {task_name!r}; registered: {names}")


def make_env(
    task_name: str,
    cameras: Sequence[str] = C.CAMERAS,
    image_size: int = 128,
    max_steps: int | None = None,
    **kwargs: Any,
):
    """The task's registered env (TimeLimit included), with ``max_steps`` overriding the
    spec's ``max_episode_steps`` when given; ``kwargs`` go to the env (e.g. render_mode)."""
    import gymnasium as gym

    import haco_bench  # noqa: F401  (registers HACo/*)

    kwargs |= {"cameras": tuple(cameras), "image_size": int(image_size)}
    if max_steps is not None:
        kwargs["max_episode_steps"] = int(max_steps)
    return gym.make(env_id_of(task_name), **kwargs)


def record_episode(
    task_name: str,
    seed: int,
    mode: str = "expert",
    cameras: Sequence[str] = C.CAMERAS,
    image_size: int = 128,
    max_steps: int | None = None,
) -> tuple[list[dict[str, np.ndarray]], dict[str, Any]]:
    """Roll out one expert episode; returns ``(frames, meta)``.

    ``frames`` are :func:`haco_bench.data.step_frame` dicts, one per control step.
    ``meta`` is ``{"seed", "success", "failure", "steps", "wall_s"}``; ``failure`` is the
    env's failure reason, ``"timeout"`` when the episode was truncated without success,
    and None on success.
    """
    from haco_bench.data import step_frame
    from haco_policy import load_policy

    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    t0 = time.perf_counter()
    env = make_env(task_name, cameras, image_size, max_steps)
    frames: list[dict[str, np.ndarray]] = []
    try:
        obs, info = env.reset(seed=int(seed))
        policy = load_policy(mode, env=env)
        policy.reset()
        done = False
        while not done:
            action = np.asarray(policy.act(obs), dtype=np.float32)
            nominal = action if mode == "expert-nominal" else policy.last_nominal
            nxt, _, terminated, truncated, info = env.step(action)
            frames.append(
                step_frame(obs, action=action, action_nominal=nominal, state_next=nxt["state"])
            )
            obs, done = nxt, terminated or truncated
    finally:
        env.close()
    success = bool(info.get("success", False))
    failure = None if success else (info.get("failure") or TIMEOUT)
    meta = {
        "seed": int(seed),
        "success": success,
        "failure": failure,
        "steps": len(frames),
        "wall_s": time.perf_counter() - t0,
    }
    return frames, meta
