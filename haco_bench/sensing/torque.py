"""Hand joint torques: what each joint's motor applies (N·m, + along the joint axis).

On the real hand this is the motor-current torque estimate; here it is the force the
position servo produces (`data.actuator_force`, already clamped to the torque limit).
A load that pushes a finger open shows as a torque in the flexion direction.
"""

from __future__ import annotations

import mujoco
import numpy as np


def hand_joint_torques(data: mujoco.MjData, actuator_ids: np.ndarray) -> np.ndarray:
    """(44,) servo torques N·m of the hand actuators, in HAND_JOINT_NAMES order."""
    return data.actuator_force[actuator_ids]  # (a gather: a new array)
