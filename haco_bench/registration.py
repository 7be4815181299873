"""Registers every HACo task with Gymnasium (string entry points: nothing is built here)."""

from __future__ import annotations

import tomllib

import gymnasium as gym

from haco_bench.paths import tasks_dir
from haco_bench.tasks.base import TASKS

ENTRY_POINT = "haco_bench.envs.base:HACoEnv"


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
