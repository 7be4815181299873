"""Low-level control: differential IK, joint servos, action handling."""

from haco_bench.control.actions import (
    action_bounds,
    clip_action,
    validate_action,
)
from haco_bench.control.ik import ArmIK
from haco_bench.control.rotations import mat_to_rot6d, rot6d_to_mat
from haco_bench.control.servo import JointServos

__all__ = [
    "ArmIK", "JointServos", "action_bounds", "clip_action",
    "mat_to_rot6d", "rot6d_to_mat", "validate_action",
]  # fmt: skip
