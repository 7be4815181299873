"""Stepping an env with one action for a while (shared by the task physics tests)."""

from __future__ import annotations


def run(env, action, steps, on_step=None):
    """Step `env` with `action` up to `steps` times (calling `on_step()` before each step)
    until it terminates; returns the last info."""
    info = {}
    for _ in range(steps):
        if on_step:
            on_step()
        _, _, terminated, _, info = env.step(action)
        if terminated:
            break
    return info
