"""Bounds, validation and clipping of the 62-D action (its layout: ``haco_bench.spaces``)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from haco_bench.sim import constants as C
from haco_bench.spaces import ACTION_DIM, ACTION_SLICES

# EE position targets are bounded to the robot's reachable workspace box (world frame, m).
WORKSPACE_LOW = np.array([-0.3, -0.7, 0.76])
WORKSPACE_HIGH = np.array([0.7, 0.7, 1.5])


def action_bounds() -> tuple[np.ndarray, np.ndarray]:
    """(low, high) float32 arrays of the action box."""
    lo, hi = np.zeros(ACTION_DIM), np.zeros(ACTION_DIM)
    for side in C.SIDES:
        lo[ACTION_SLICES[f"{side}_ee_pos"]], hi[ACTION_SLICES[f"{side}_ee_pos"]] = (
            WORKSPACE_LOW,
            WORKSPACE_HIGH,
        )
        lo[ACTION_SLICES[f"{side}_ee_rot6d"]], hi[ACTION_SLICES[f"{side}_ee_rot6d"]] = -1.0, 1.0
        rng = np.array([C.HAND_RANGE[C.hand_joint_key(j)] for j in C.HAND_JOINTS])
        lo[ACTION_SLICES[f"{side}_hand_q"]], hi[ACTION_SLICES[f"{side}_hand_q"]] = (
            rng[:, 0],
            rng[:, 1],
        )
    return lo.astype(np.float32), hi.astype(np.float32)


def validate_action(action: npt.ArrayLike) -> np.ndarray:
    """Float64 copy of a well-formed action; ValueError naming what is wrong otherwise."""
    if type(action) is np.ndarray and action.dtype.kind == "f" and action.shape == (ACTION_DIM,):
        a = action.astype(np.float64)  # the common case, checked in one pass
        if np.isfinite(a).all():
            return a
    try:
        raw = np.asarray(action)
        if raw.dtype.kind in "cUSVmM" or (raw.dtype == object and _has_complex(raw)):
            kind = "complex" if raw.dtype.kind in "cO" else f"{raw.dtype} (not numbers)"
            raise TypeError(f"its entries are {kind}; state unchanged")
        a = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(
            f"action must be a numeric array of shape ({ACTION_DIM},): {err}"
        ) from None
    if a.shape != (ACTION_DIM,):
        raise ValueError(
            f"action has shape {a.shape}, expected ({ACTION_DIM},) "
            "[left_ee_pos 3, left_ee_rot6d 6, right_ee_pos 3, right_ee_rot6d 6, left_hand_q 22, right_hand_q 22]"
        )
    bad = np.flatnonzero(~np.isfinite(a))
    if bad.size:
        raise ValueError(
            f"action has non-finite values (NaN/inf) at indices {bad.tolist()}; state unchanged"
        )
    return a.copy()


def _has_complex(raw: np.ndarray) -> bool:
    return any(isinstance(x, complex | np.complexfloating) for x in raw.flat)


def clip_action(a: np.ndarray, low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, int]:
    """Clip to the box; returns the clipped action and how many entries were out of range."""
    clipped = np.minimum(np.maximum(a, low), high)  # np.clip's numbers (a has no NaN)
    return clipped, int(np.count_nonzero(clipped != a))
