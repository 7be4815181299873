"""One scripted, force-blind plan per task, parallel to ``haco_bench.tasks``.

A plan module defines ``plan(env)``, a generator of nominal 62-D actions from a reset, and
may define ``takeover_plan(env, **kwargs)``, the plan taken up from whatever state another
controller left. Both read privileged object state from the env they are bound to, the
way a teleoperator watches the scene. A plan imports its task, never the reverse.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterator
from types import ModuleType

import numpy as np

from haco_bench.errors import UnknownTask

# Task name -> plan module; a module is imported only when its plan is run.
PLANS = {
    "unscrew_cap": "haco_bench.expert.plans.unscrew_cap",
    "draw_balloon": "haco_bench.expert.plans.draw_balloon",
    "squeeze_toothpaste": "haco_bench.expert.plans.squeeze_toothpaste",
    "open_book": "haco_bench.expert.plans.open_book",
    "insert_card": "haco_bench.expert.plans.insert_card",
}
PLAN_KINDS = ("plan", "takeover_plan")

__all__ = ["PLANS", "PLAN_KINDS", "plan_module", "scripted_plan"]


def plan_module(task: str) -> ModuleType:
    """The plan module of task ``task`` (e.g. "unscrew_cap")."""
    try:
        return importlib.import_module(PLANS[task])
    except KeyError:
        raise UnknownTask(f"no scripted plan for task {task!r}; known: {sorted(PLANS)}") from None


def scripted_plan(task: str, kind: str = "plan") -> Callable[..., Iterator[np.ndarray]]:
    """The plan function ``kind`` ("plan" or "takeover_plan") of task ``task``."""
    if kind not in PLAN_KINDS:
        raise ValueError(f"plan must be one of {PLAN_KINDS}, got {kind!r}")
    fn = getattr(plan_module(task), kind, None)
    if fn is None:
        raise TypeError(f"task {task!r} has no scripted {kind} ({PLANS[task]}.{kind})")
    return fn
