"""The one place a task name becomes an env: Gymnasium registration of every HACo task
(string entry points: nothing is built here), ``resolve_task``, ``env_id`` and ``make_env``."""

from __future__ import annotations

import tomllib
from collections.abc import Sequence
from typing import Any

import gymnasium as gym

from haco_bench.errors import UnknownTask
from haco_bench.paths import tasks_dir
from haco_bench.spaces import CAMERAS, DEFAULT_IMAGE_SIZE
from haco_bench.tasks.base import TASKS

ENTRY_POINT = "haco_bench.envs.base:HACoEnv"

__all__ = ["TIMEOUT", "env_id", "make_env", "register_all", "registered_tasks", "resolve_task"]


def _spec_header(name: str) -> dict:
    """id, instruction and episode length from a task TOML, without building the task."""
    return tomllib.loads((tasks_dir() / f"{name}.toml").read_text())


def registered_tasks() -> dict[str, dict]:
    """{env id: {"task": name, "instruction": ..., "max_episode_steps": ...}}."""
    out = {}
    for name in TASKS:
        head = _spec_header(name)
        out[head["id"]] = {
            "task": name,
            "instruction": head["instruction"],
            "max_episode_steps": head["max_episode_steps"],
        }
    return out


def register_all() -> None:
    for env_id, info in registered_tasks().items():
        if env_id in gym.registry:
            continue
        gym.register(
            id=env_id,
            entry_point=ENTRY_POINT,
            kwargs={"task": info["task"]},
            max_episode_steps=info["max_episode_steps"],
        )


TIMEOUT = "timeout"  # failure label of an episode truncated before it succeeded


def resolve_task(task: str) -> str:
    """Accept 'HACo/UnscrewCap-v0', 'UnscrewCap-v0' or 'unscrew_cap'; return the task name."""
    tasks = registered_tasks()
    for eid, info in tasks.items():
        if task in (eid, eid.removeprefix("HACo/"), info["task"]):
            return info["task"]
    raise UnknownTask(f"unknown task {task!r}; registered: {sorted(tasks)}")


def env_id(task_name: str) -> str:
    """Gymnasium id of a registered task name (``unscrew_cap`` -> ``HACo/UnscrewCap-v0``)."""
    tasks = registered_tasks()
    for eid, info in tasks.items():
        if info["task"] == task_name:
            return eid
    names = sorted(info["task"] for info in tasks.values())
    raise UnknownTask(f"unknown task name {task_name!r}; registered: {names}")


def make_env(
    task_name: str,
    cameras: Sequence[str] = CAMERAS,
    image_size: int = DEFAULT_IMAGE_SIZE,
    max_steps: int | None = None,
    **kwargs: Any,
) -> gym.Env:
    """The task's registered env (TimeLimit included), with ``max_steps`` overriding the
    spec's ``max_episode_steps`` when given; ``kwargs`` go to the env (e.g. render_mode).
    The ids are registered already: importing this module runs ``haco_bench``'s
    ``register_all()``."""
    kwargs |= {"cameras": tuple(cameras), "image_size": int(image_size)}
    if max_steps is not None:
        kwargs["max_episode_steps"] = int(max_steps)
    return gym.make(env_id(task_name), **kwargs)
