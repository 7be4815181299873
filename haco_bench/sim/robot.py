"""Two UR5e-class arms with 22-DoF hands, wrist F/T sensors, EE sites and wrist cameras.

Robot facts: MuJoCo Menagerie ``sharpa_wave`` (Apache-2.0, Copyright 2025 Sharpa Group)
and ``universal_robots_ur5e`` (BSD-3-Clause, Copyright 2018 ROS Industrial Consortium).
"""

from __future__ import annotations

import mujoco

from haco_bench.sim import constants as C
from haco_bench.sim.arm import add_arm, add_arm_actuators
from haco_bench.sim.hand import add_hand, add_hand_actuators

TABLE_Z = 0.75  # table top height, m
# Arm bases on the near table edge, facing +x (the workspace); left arm on +y.
PEDESTAL_H = 0.15  # arms stand on pedestals so the wrists can work low without the
# forearms touching the table (as in most bimanual rigs)
BASE_POS = {
    "left": (-0.42, 0.28, TABLE_Z + PEDESTAL_H),
    "right": (-0.42, -0.28, TABLE_Z + PEDESTAL_H),
}
BASE_QUAT = {
    "left": (0.70710678, 0.0, 0.0, 0.70710678),
    "right": (0.70710678, 0.0, 0.0, 0.70710678),
}
# End-effector point in the flange (= palm) frame: 3.4 cm in front of the palm, where the
# thumb pad meets the curled index pad in a pinch (found by least squares on the FK).
EE_POS = (0.034, 0.020, 0.095)


def add_robot(spec: mujoco.MjSpec, with_hands: bool = True) -> None:
    """Add both arms (and hands), actuators, sensors and wrist cameras to `spec`."""
    for side in C.SIDES:
        x, y, z = BASE_POS[side]
        spec.worldbody.add_geom(
            name=f"{side}_pedestal", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=(0.08, PEDESTAL_H / 2, 0), pos=(x, y, z - PEDESTAL_H / 2),
            rgba=(0.3, 0.3, 0.32, 1), contype=0, conaffinity=0,
        )  # fmt: skip
        flange = add_arm(spec.worldbody, side, BASE_POS[side], BASE_QUAT[side])
        flange.add_site(name=f"{side}_ee", pos=EE_POS, size=(0.005, 0, 0), rgba=(0, 1, 0, 0))
        flange.add_site(name=f"{side}_wrist_ft", size=(0.005, 0, 0), rgba=(0, 0, 1, 0))
        # Looks along the fingers (+Z) from the palmar side; image up = away from palm.
        flange.add_camera(
            name=f"{side}_wrist", pos=(0.07, 0.0, 0.0), fovy=75.0,
            quat=_xyaxes_quat((0, 1, 0), (1, 0, 0)),
        )  # fmt: skip
        add_arm_actuators(spec, side)
        if with_hands:
            add_hand(flange, side)
            add_hand_actuators(spec, side)
            spec.add_sensor(
                name=f"{side}_wrist_force", type=mujoco.mjtSensor.mjSENS_FORCE,
                objtype=mujoco.mjtObj.mjOBJ_SITE, objname=f"{side}_wrist_ft",
            )  # fmt: skip
            spec.add_sensor(
                name=f"{side}_wrist_torque", type=mujoco.mjtSensor.mjSENS_TORQUE,
                objtype=mujoco.mjtObj.mjOBJ_SITE, objname=f"{side}_wrist_ft",
            )  # fmt: skip


def _xyaxes_quat(x, y) -> tuple[float, float, float, float]:
    """Quaternion of a frame whose x and y axes are given (z = x × y)."""
    import numpy as np

    x = np.asarray(x, float) / np.linalg.norm(x)
    y = np.asarray(y, float)
    y = y - x * (x @ y)
    y /= np.linalg.norm(y)
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.column_stack([x, y, np.cross(x, y)]).ravel())
    return tuple(q)
