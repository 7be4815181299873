"""The force-blind scripted operator: runs a task's plan and emits nominal commands.

A plan is a generator of 62-D nominal actions defined in the task's plan module
(`haco_bench.expert.plans`), reading privileged object state from the env it is bound to, the
way a teleoperator watches the scene. Its hand targets close *through* objects (as a
retargeted glove pose does): forces are not looked at. `ScriptedOperator` exposes it as a
policy; wrapped by `haco_bench.expert.compliance.ComplianceLayer` it becomes the expert.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from haco_bench.expert.motions import hold_action
from haco_bench.expert.plans import scripted_plan


class ScriptedOperator:
    """`reset()` starts the task's plan; `act(obs)` returns its next nominal action, and
    holds the last pose once the plan is done. ``plan`` names the plan function that makes
    it: ``"plan"`` (from a reset) or ``"takeover_plan"`` (from any mid-episode
    state, where the task has one), called with ``plan_kwargs``."""

    def __init__(self, env, plan: str = "plan", plan_kwargs: dict | None = None) -> None:
        self.env = env.unwrapped
        self._make_plan = scripted_plan(self.env.task.name, plan)
        self._plan_kwargs = dict(plan_kwargs or {})
        self._plan: Iterator[np.ndarray] | None = None
        self._last: np.ndarray | None = None
        self.phase = "idle"

    def reset(self) -> None:
        self._plan = self._make_plan(self.env, **self._plan_kwargs)
        self._last = None
        self.phase = "plan"

    def act(self, obs=None) -> np.ndarray:
        if self._plan is None:
            self.reset()
        try:
            self._last = np.asarray(next(self._plan), dtype=np.float64)
        except StopIteration:
            self.phase = "done"
            if self._last is None:
                self._last = hold_action(self.env)
        return self._last.astype(np.float32)
