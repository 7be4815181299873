"""Expert takeover: a policy drives, the expert takes over and is recorded (DAgger-style).

A policy trained on expert demonstrations drifts into states the expert never visits and
then has no demonstration to follow (Ross et al., AISTATS 2011). HACo's UnscrewCap policy
does so after the thread runs out: its own free sweeps of the loose cap do not look like
the expert's, and it keeps turning instead of lifting. ``record_takeover`` collects the
missing labels: the policy (a checkpoint or any ``load_policy`` spec) runs from the reset
until a *takeover step*, then the compliant expert continues from that very state with
the task's ``takeover_plan`` (it resumes from any state) and only the expert's steps are
recorded, as ordinary dataset frames. Intervention data of this kind is what HG-DAgger
(Kelly et al., ICRA 2019) collects from a human.

The takeover step (:class:`TakeoverRule`), drawn per attempt from a generator seeded with
the attempt's seed, so an attempt is as reproducible as an expert episode:
- with probability ``early_share``, a step drawn uniformly from ``early_steps``: states
  from anywhere along the policy's own path, labelled by the expert;
- otherwise ``0 .. after_max`` steps after the policy first reaches ``milestone`` progress
  (UnscrewCap: 0.8 is the thread running out): the policy's states around the decision it
  misses.
If the policy reaches the spec's step limit first, the expert takes over there. An
attempt whose policy part ends the episode (a failure, or a success) records nothing.
The expert gets ``extra_steps`` beyond the spec's limit to finish.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from haco_bench.expert.recorder import TIMEOUT, make_env
from haco_bench.sim import constants as C

TAKEOVER_STREAM = 0x7A4E  # second word of the takeover rule's seed (the first: the episode seed)


@dataclasses.dataclass(frozen=True)
class TakeoverRule:
    """When the expert takes over from the policy (see the module docstring)."""

    milestone: float = 0.8
    after_max: int = 200
    early_share: float = 0.3
    early_steps: tuple[int, int] = (150, 900)
    extra_steps: int = 500

    def __post_init__(self) -> None:
        lo, hi = self.early_steps
        if not (0.0 < self.milestone <= 1.0 and 0.0 <= self.early_share <= 1.0):
            raise ValueError(
                f"takeover milestone must be in (0, 1] and early_share in [0, 1]: {self}"
            )
        if not (0 <= self.after_max and 1 <= lo <= hi and self.extra_steps >= 1):
            raise ValueError(f"takeover step counts out of range: {self}")

    def draw(self, seed: int) -> tuple[int | None, int]:
        """(early takeover step or None, delay after the milestone) for attempt ``seed``."""
        rng = np.random.default_rng([int(seed), TAKEOVER_STREAM])
        early = bool(rng.random() < self.early_share)
        step = int(rng.integers(self.early_steps[0], self.early_steps[1] + 1))
        delay = int(rng.integers(0, self.after_max + 1))
        return (step if early else None), delay


def record_takeover(
    task_name: str,
    seed: int,
    mode: str = "expert",
    cameras: Sequence[str] = C.CAMERAS,
    image_size: int = 128,
    max_steps: int | None = None,
    noise: Sequence[float] | None = None,
    policy: str = "",
    rule: TakeoverRule = TakeoverRule(),
) -> tuple[list[dict[str, np.ndarray]], dict[str, Any]]:
    """Roll out ``policy`` until the takeover step, then the expert; returns ``(frames,
    meta)`` as :func:`~haco_bench.expert.recorder.record_episode` does, with the expert's
    frames only. ``meta`` also holds ``takeover_step`` (None when the policy's part
    ended the episode) and ``released_at`` (the step the milestone was reached, or None).
    ``mode`` must be ``"expert"`` and ``noise`` None: the takeover labels are the
    compliant expert's, undisturbed."""
    import torch

    from haco_bench.data import step_frame
    from haco_bench.eval.episode import policy_kwargs
    from haco_policy import load_policy
    from haco_policy.api import CompliantExpert

    if mode != "expert" or noise is not None:
        raise ValueError("an expert takeover records the compliant expert without action noise")
    if not policy:
        raise ValueError("record_takeover needs the policy that drives before the takeover")
    t0 = time.perf_counter()
    early, delay = rule.draw(seed)
    env = make_env(task_name, cameras, image_size)  # to read the spec's step limit
    limit = max_steps or env.unwrapped.task.spec.max_episode_steps
    env.close()
    env = make_env(task_name, cameras, image_size, limit + rule.extra_steps)
    frames: list[dict[str, np.ndarray]] = []
    takeover = milestone_at = None
    info: dict[str, Any] = {}
    try:
        np.random.seed(int(seed) % 2**32)
        torch.manual_seed(int(seed))
        obs, info = env.reset(seed=int(seed))
        driver = load_policy(policy, env=env, **policy_kwargs(policy, int(seed), "cpu"))
        driver.reset()
        done = False
        for t in range(limit):
            obs, _, terminated, truncated, info = env.step(np.asarray(driver.act(obs), np.float32))
            if terminated or truncated:
                done = True
                break
            if milestone_at is None and info["progress"] >= rule.milestone:
                milestone_at = t + 1
            due = early if milestone_at is None else min(milestone_at + delay, early or limit)
            if due is not None and t + 1 >= due:
                break
        if not done:
            takeover = t + 1
            expert = CompliantExpert(env, plan="takeover_plan")
            expert.reset()
            while not done:
                action = np.asarray(expert.act(obs), dtype=np.float32)
                nxt, _, terminated, truncated, info = env.step(action)
                frames.append(
                    step_frame(
                        obs, action=action, action_nominal=expert.last_nominal,
                        state_next=nxt["state"],
                    )
                )  # fmt: skip
                obs, done = nxt, terminated or truncated
    finally:
        env.close()
    success = takeover is not None and bool(info.get("success", False))
    if takeover is None:
        failure = f"policy ended the episode: {info.get('failure') or ('success' if info.get('success') else TIMEOUT)}"
    else:
        failure = None if success else (info.get("failure") or TIMEOUT)
    meta = {
        "seed": int(seed),
        "success": success,
        "failure": failure,
        "steps": len(frames),
        "wall_s": time.perf_counter() - t0,
        "takeover_step": takeover,
        "released_at": milestone_at,
    }
    return frames, meta
