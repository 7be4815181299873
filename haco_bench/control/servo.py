"""Joint position servo targets: writes arm and hand joint targets to `data.ctrl`."""

from __future__ import annotations

import mujoco
import numpy as np

from haco_bench.sim import constants as C


class JointServos:
    """Actuator ids of the 12 arm and 44 hand position servos, and how to command them."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self.arm = np.array([model.actuator(f"{j}_servo").id for j in C.ARM_JOINT_NAMES])
        self.hand = np.array([model.actuator(f"{j}_servo").id for j in C.HAND_JOINT_NAMES])

    def command(self, data: mujoco.MjData, q_arm: np.ndarray, q_hand: np.ndarray) -> None:
        """Set servo targets (rad): arm (12,), hand (44,) in the constants' joint order."""
        data.ctrl[self.arm] = q_arm
        data.ctrl[self.hand] = q_hand
