"""Expert takeover: a policy drives, the expert takes over and is recorded (DAgger-style).

A policy trained on expert demonstrations drifts into states the expert never visits and
then has no demonstration to follow (Ross et al., AISTATS 2011). HACo's UnscrewCap policy
does so after the thread runs out: its own free sweeps of the loose cap do not look like
the expert's, and it keeps turning instead of lifting. ``record_takeover`` collects the
missing labels: the policy (a checkpoint or any ``load_policy`` spec) runs from the reset
until a *takeover step*, then the compliant expert continues from that very state with
the task plan's ``takeover_plan`` (it resumes from any state) and only the expert's steps are
recorded, as ordinary dataset frames. Intervention data of this kind is what HG-DAgger
(Kelly et al., ICRA 2019) collects from a human.

The takeover step (:class:`TakeoverRule`), the same for every run of an attempt:
- after the policy first reaches ``milestone`` progress (UnscrewCap: 0.8 is the thread
  running out), at the end of its first press that *began* after it: the moment the
  expert decides to lift, on the policy's own states. The expert then finishes with
  ``lift_now``: it lifts the cap off at once;
- if no such press has ended ``after_max`` steps after the milestone, there, and the
  expert resumes its usual cycle (one free sweep, then the lift);
- with probability ``early_share`` (drawn from a generator seeded with the attempt's
  seed), at a uniform step in ``early_steps`` before the milestone: states from anywhere
  along the policy's path, labelled by the expert resuming its press-and-turn cycles.
If the policy reaches the spec's step limit first, the expert takes over there. A press
is the ``hand``'s fingertip forces summing to at least ``press_n`` for at least
``min_press_steps`` steps; it ends when they stay below for ``release_steps`` steps. With
``at_press_start`` the takeover comes ``min_press_steps`` into that press instead, and the
expert finishes the sweep before the lift. An attempt whose policy part ends the episode
(a failure, or a success) records nothing. The expert gets ``extra_steps`` beyond the
spec's limit to finish.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from haco_bench.collect.episode import record_steps
from haco_bench.policies import CompliantExpert, start_episode
from haco_bench.registration import TIMEOUT, make_env
from haco_bench.spaces import CAMERAS, PAD_SLICES, SIDES
from haco_bench.tasks import task_class

TAKEOVER_STREAM = 0x7A4E  # second word of the takeover rule's seed (the first: the episode seed)


@dataclasses.dataclass(frozen=True)
class TakeoverRule:
    """When the expert takes over from the policy (see the module docstring)."""

    milestone: float = 0.8
    after_max: int = 200
    early_share: float = 0.0
    early_steps: tuple[int, int] = (150, 900)
    extra_steps: int = 500
    hand: str = "right"
    press_n: float = 1.0
    release_steps: int = 2
    min_press_steps: int = 10
    at_press_start: bool = False

    def __post_init__(self) -> None:
        lo, hi = self.early_steps
        if not (0.0 < self.milestone <= 1.0 and 0.0 <= self.early_share <= 1.0):
            raise ValueError(
                f"takeover milestone must be in (0, 1] and early_share in [0, 1]: {self}"
            )
        if not (0 <= self.after_max and 1 <= lo <= hi and self.extra_steps >= 1):
            raise ValueError(f"takeover step counts out of range: {self}")
        if (
            self.hand not in SIDES
            or not self.press_n > 0
            or self.release_steps < 1
            or self.min_press_steps < 1
        ):
            raise ValueError(f"takeover press detection out of range: {self}")

    def draw(self, seed: int) -> int | None:
        """The early takeover step of attempt ``seed``, or None."""
        rng = np.random.default_rng([int(seed), TAKEOVER_STREAM])
        early = bool(rng.random() < self.early_share)
        step = int(rng.integers(self.early_steps[0], self.early_steps[1] + 1))
        return step if early else None


class _PressWatch:
    """Follows the presses: when one that began after the milestone has lasted
    ``min_press_steps`` (``started``) and when it ends (``update``)."""

    def __init__(self, rule: TakeoverRule) -> None:
        self.rule = rule
        self.pads = PAD_SLICES[rule.hand]
        self.pressing, self.below, self.began_after, self.steps = False, 0, False, 0

    def update(self, fingertip_force: np.ndarray, after_milestone: bool) -> bool:
        """Feed one step; True at the step a press that began after the milestone and
        lasted ``min_press_steps`` ended (shorter contacts are brushes, not presses)."""
        pressed = float(np.sum(fingertip_force[self.pads])) >= self.rule.press_n
        if pressed:
            if not self.pressing:
                self.began_after, self.steps = after_milestone, 0
            self.pressing, self.below = True, 0
            self.steps += 1
            return False
        if not self.pressing:
            return False
        self.below += 1
        if self.below < self.rule.release_steps:
            return False
        self.pressing = False
        return self.began_after and self.steps >= self.rule.min_press_steps

    def started(self) -> bool:
        """A press that began after the milestone has lasted ``min_press_steps`` so far."""
        return self.pressing and self.began_after and self.steps == self.rule.min_press_steps


def record_takeover(
    task_name: str,
    seed: int,
    mode: str = "expert",
    cameras: Sequence[str] = CAMERAS,
    image_size: int = 128,
    max_steps: int | None = None,
    noise: Sequence[float] | None = None,
    policy: str = "",
    rule: TakeoverRule = TakeoverRule(),
) -> tuple[list[dict[str, np.ndarray]], dict[str, Any]]:
    """Roll out ``policy`` until the takeover step, then the expert; returns ``(frames,
    meta)`` as :func:`~haco_bench.collect.episode.record_episode` does, with the expert's
    frames only. ``meta`` also holds ``takeover_step`` (None when the policy's part
    ended the episode), ``released_at`` (the step the milestone was reached, or None) and
    ``lift_now`` (the takeover came at the end of a press after the milestone).
    ``mode`` must be ``"expert"`` and ``noise`` None: the takeover labels are the
    compliant expert's, undisturbed."""
    if mode != "expert" or noise is not None:
        raise ValueError("an expert takeover records the compliant expert without action noise")
    if not policy:
        raise ValueError("record_takeover needs the policy that drives before the takeover")
    t0 = time.perf_counter()
    early = rule.draw(seed)
    limit = max_steps or task_class(task_name)().spec.max_episode_steps
    env = make_env(task_name, cameras, image_size, limit + rule.extra_steps)
    frames: list[dict[str, np.ndarray]] = []
    takeover = milestone_at = None
    lift_now = False
    info: dict[str, Any] = {}
    watch = _PressWatch(rule)
    try:
        obs, info, driver = start_episode(env, seed, policy)
        done = False
        for t in range(limit):
            obs, _, terminated, truncated, info = env.step(np.asarray(driver.act(obs), np.float32))
            if terminated or truncated:
                done = True
                break
            if milestone_at is None and info["progress"] >= rule.milestone:
                milestone_at = t + 1
            ended = watch.update(info["fingertip_force"], milestone_at is not None)
            if milestone_at is not None and (watch.started() if rule.at_press_start else ended):
                lift_now = True
                break
            due = early if milestone_at is None else milestone_at + rule.after_max
            if due is not None and t + 1 >= due:
                break
        if not done:
            takeover = t + 1
            in_press = lift_now and rule.at_press_start
            kwargs = {"lift_now": lift_now and not in_press, "in_press": in_press}
            expert = CompliantExpert(env, plan="takeover_plan", plan_kwargs=kwargs)
            expert.reset()
            frames, info = record_steps(env, obs, expert)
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
        "lift_now": lift_now,
    }
    return frames, meta
