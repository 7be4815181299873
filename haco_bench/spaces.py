"""The one definition of the action, state and observation layout (DESIGN §4).

Every module that indexes an action, a state vector or an observation key takes its
slices, dims and names from here; policies outside the package read it as the contract.
The robot facts the layout is built from (joint names, pads, cameras) live in
``haco_bench.sim.constants`` and are re-exported here for policies.
"""

from __future__ import annotations

import numpy as np

from haco_bench.sim.constants import (
    ARM_JOINTS,
    CAMERAS,
    DIGITS,
    HAND_JOINT_NAMES,
    HAND_JOINTS,
    N_ARM,
    N_HAND,
    PAD_GEOMS,
    SIDES,
)

__all__ = [
    "ACTION_DIM", "ACTION_PARTS", "ACTION_SLICES", "ARM_JOINTS", "ARM_POS", "ARM_SLICES",
    "CAMERAS", "DEFAULT_DEFORM_RES", "DEFAULT_IMAGE_SIZE", "DIGITS", "EE_POS_STATE",
    "HAND_ACTION", "HAND_JOINTS", "HAND_JOINT_NAMES", "HAND_Q_STATE", "HAND_SLICES",
    "HISTORY", "IMAGE_KEYS", "LEFT_EE_POS", "LEFT_EE_ROT6D", "LEFT_HAND_Q", "N_ARM",
    "N_HAND", "N_PADS", "OBS_KEYS", "PAD_NAMES", "PAD_SLICES", "RIGHT_EE_POS",
    "RIGHT_EE_ROT6D", "RIGHT_HAND_Q", "SIDES", "STATE_DIM", "STATE_SLICES",
    "action_names", "observation_shapes", "state_names",
]  # fmt: skip

N_PADS = len(PAD_GEOMS)  # 10 fingertip pads: L thumb..pinky, R thumb..pinky
PAD_NAMES = PAD_GEOMS
HISTORY = 9  # steps of wrench and torque history in the observation (oldest first)
DEFAULT_DEFORM_RES = 16  # deformation map R x R per pad
DEFAULT_IMAGE_SIZE = 128

# ---------------------------------------------------------------------------- action
# [left_ee_pos 3, left_ee_rot6d 6, right_ee_pos 3, right_ee_rot6d 6, left_hand_q 22,
#  right_hand_q 22]: absolute world-frame targets (m, 6-D rotation, rad).
ACTION_PARTS = (
    ("left_ee_pos", 3), ("left_ee_rot6d", 6), ("right_ee_pos", 3), ("right_ee_rot6d", 6),
    ("left_hand_q", N_HAND), ("right_hand_q", N_HAND),
)  # fmt: skip


def _consecutive(parts: tuple[tuple[str, int], ...], start: int = 0) -> dict[str, slice]:
    out = {}
    for name, n in parts:
        out[name] = slice(start, start + n)
        start += n
    return out


ACTION_SLICES: dict[str, slice] = _consecutive(ACTION_PARTS)
ACTION_DIM = ACTION_SLICES["right_hand_q"].stop  # 62
LEFT_EE_POS, LEFT_EE_ROT6D = ACTION_SLICES["left_ee_pos"], ACTION_SLICES["left_ee_rot6d"]
RIGHT_EE_POS, RIGHT_EE_ROT6D = ACTION_SLICES["right_ee_pos"], ACTION_SLICES["right_ee_rot6d"]
LEFT_HAND_Q, RIGHT_HAND_Q = ACTION_SLICES["left_hand_q"], ACTION_SLICES["right_hand_q"]
# One arm's whole EE target (position + rot6d) inside the action.
ARM_SLICES = {
    "left": slice(LEFT_EE_POS.start, LEFT_EE_ROT6D.stop),
    "right": slice(RIGHT_EE_POS.start, RIGHT_EE_ROT6D.stop),
}
# One hand's 22 joints inside a both-hands (44,) vector, and one hand's 5 pads among the 10.
HAND_SLICES = {"left": slice(0, N_HAND), "right": slice(N_HAND, 2 * N_HAND)}
PAD_SLICES = {"left": slice(0, N_PADS // 2), "right": slice(N_PADS // 2, N_PADS)}
# Both hands' joint targets (44) and both EE position targets (6) inside the action.
HAND_ACTION = slice(ACTION_SLICES["left_hand_q"].start, ACTION_SLICES["right_hand_q"].stop)
ARM_POS = np.r_[ACTION_SLICES["left_ee_pos"], ACTION_SLICES["right_ee_pos"]]

# ----------------------------------------------------------------------------- state
# q (56) and qdot (56) per side arm then hand, then per side EE pos (3) + rot6d (6).
_STATE_PARTS = tuple(
    (f"{side}_{name}_{part}", n)
    for part in ("q", "qdot")
    for side in SIDES
    for name, n in (("arm", N_ARM), ("hand", N_HAND))
) + tuple((f"{side}_ee_{p}", n) for side in SIDES for p, n in (("pos", 3), ("rot6d", 6)))
STATE_SLICES: dict[str, slice] = _consecutive(_STATE_PARTS)
STATE_DIM = STATE_SLICES["right_ee_rot6d"].stop  # 130
# Hand joints inside state q, in the action's order (left hand 22, right hand 22).
HAND_Q_STATE = np.r_[STATE_SLICES["left_hand_q"], STATE_SLICES["right_hand_q"]]
# Observed EE positions inside the state (left xyz, right xyz).
EE_POS_STATE = np.r_[STATE_SLICES["left_ee_pos"], STATE_SLICES["right_ee_pos"]]


# ----------------------------------------------------------------------- observation
IMAGE_KEYS = tuple(f"images/{c}" for c in CAMERAS)
OBS_KEYS = (
    *IMAGE_KEYS, "state", "tactile/wrench", "tactile/deform", "torque", "masks/tactile",
    "masks/torque",
)  # fmt: skip


def observation_shapes(
    cameras: tuple[str, ...] = CAMERAS,
    image_size: int = DEFAULT_IMAGE_SIZE,
    deform_res: int = DEFAULT_DEFORM_RES,
) -> dict[str, tuple[int, ...]]:
    """Shape of every observation key for the given cameras and resolutions."""
    out: dict[str, tuple[int, ...]] = {f"images/{c}": (image_size, image_size, 3) for c in cameras}
    out |= {
        "state": (STATE_DIM,),
        "tactile/wrench": (N_PADS, HISTORY, 6),  # force N xyz, torque N*m xyz, pad frame
        "tactile/deform": (N_PADS, deform_res, deform_res),  # mm
        "torque": (HISTORY, len(HAND_JOINT_NAMES)),  # N*m
        "masks/tactile": (N_PADS,),
        "masks/torque": (len(HAND_JOINT_NAMES),),
    }
    return out


def action_names() -> list[str]:
    """The 62 action entry names, in the order of ``ACTION_SLICES``."""
    names: list[str] = []
    for part, _ in ACTION_PARTS:
        if part.endswith("ee_pos"):
            names += [f"{part}_{ax}" for ax in "xyz"]
        elif part.endswith("ee_rot6d"):
            names += [f"{part}_{i}" for i in range(6)]
        else:  # "<side>_hand_q"
            names += [f"{part}_{j}" for j in HAND_JOINTS]
    return names


def state_names() -> list[str]:
    """The 130 state entry names: q (56), qdot (56), EE pos + rot6d per side (18)."""
    joints = [f"{s}_{j}" for s in SIDES for j in (*ARM_JOINTS, *HAND_JOINTS)]
    ee = []
    for s in SIDES:
        ee += [f"{s}_ee_pos_{a}" for a in "xyz"] + [f"{s}_ee_rot6d_{i}" for i in range(6)]
    return [f"{j}_q" for j in joints] + [f"{j}_qdot" for j in joints] + ee
