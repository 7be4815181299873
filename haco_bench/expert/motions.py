"""Task-agnostic scripted motion primitives: hold, brace with the fingertips, splice arms.

The task plans (``haco_bench.expert.plans``) build on these; postures and orientations
live in ``haco_bench.sim.poses``.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from haco_bench.control import mat_to_rot6d
from haco_bench.sim.poses import BRACE_POINT, BRACE_ROT, scissor_hand_q
from haco_bench.sim.robot import EE_POS
from haco_bench.spaces import (
    ACTION_DIM,
    ACTION_SLICES,
    ARM_SLICES,
    HAND_ACTION,
    LEFT_EE_POS,
    LEFT_EE_ROT6D,
    LEFT_HAND_Q,
    SIDES,
)


def hold_action(env) -> np.ndarray:
    """The action that keeps both EE poses and both hands where they are now."""
    base = env.unwrapped
    a = np.zeros(ACTION_DIM)
    for side in SIDES:
        a[ACTION_SLICES[f"{side}_ee_pos"]] = base.ee_pos(side)
        a[ACTION_SLICES[f"{side}_ee_rot6d"]] = mat_to_rot6d(base.ee_rot(side))
    a[HAND_ACTION] = base.hand_q()
    return np.clip(a, env.action_space.low, env.action_space.high)


def hold_start_grips(env) -> np.ndarray:
    """`hold_action` with both hands commanded to the task's start targets
    (`Task.initial_hand_q`): the arms stay, the grips the task starts with keep closing."""
    a = hold_action(env)
    a[HAND_ACTION] = env.unwrapped.task.initial_hand_q()
    return a


def fingertip_brace(
    env, surface_point: np.ndarray, *, depth_m: float, steps: int = 30,
    approach_offset=(0.0, 0.04, 0.04), action: np.ndarray | None = None,
) -> Iterator[np.ndarray]:  # fmt: skip
    """Actions that bring the left index and middle fingertips (palm down, fingers toward
    -y, straight and together: the pads face down) onto `surface_point` and press
    `depth_m` straight down through it (a force-blind pose), coming in from
    `approach_offset` above it. `action`: the commands to start from for everything else
    (default `hold_action`)."""
    a = hold_action(env) if action is None else np.array(action, dtype=np.float64)
    touch = (
        np.asarray(surface_point) + [0.0, 0.0, -depth_m]
        + BRACE_ROT @ (np.asarray(EE_POS) - BRACE_POINT)
    )  # fmt: skip
    approach = touch + np.asarray(approach_offset)
    q = scissor_hand_q(0.0)
    p0, q0 = a[LEFT_EE_POS].copy(), a[LEFT_HAND_Q].copy()
    a[LEFT_EE_ROT6D] = mat_to_rot6d(BRACE_ROT)
    two_thirds = 2 * steps // 3
    for i in range(1, two_thirds + 1):
        a[LEFT_EE_POS] = p0 + (approach - p0) * i / two_thirds
        a[LEFT_HAND_Q] = q0 + (q - q0) * i / two_thirds
        yield a.copy()
    rest = steps - two_thirds
    for i in range(1, rest + 1):
        a[LEFT_EE_POS] = approach + (touch - approach) * i / rest
        if two_thirds == 0:  # steps < 2: no first part to close the hand in
            a[LEFT_HAND_Q] = q
        yield a.copy()


def with_left_one(a: np.ndarray, left: np.ndarray) -> np.ndarray:
    """A copy of action `a` with the left arm and hand commands of `left`."""
    a = a.copy()
    a[ARM_SLICES["left"]], a[LEFT_HAND_Q] = left[ARM_SLICES["left"]], left[LEFT_HAND_Q]
    return a


def with_left(actions: Iterator[np.ndarray], left: np.ndarray) -> Iterator[np.ndarray]:
    """`actions` with the left arm and hand commands replaced by those of `left`."""
    for a in actions:
        yield with_left_one(a, left)
