"""Names and numbers of the bimanual robot, in one place.

Facts re-derived from the public MuJoCo Menagerie models ``sharpa_wave`` (Apache-2.0,
Copyright 2025 Sharpa Group) and ``universal_robots_ur5e`` (BSD-3-Clause, Copyright 2018
ROS Industrial Consortium), and Universal Robots' published DH table. Our hand is a
22-DoF hand with Sharpa-Wave-like kinematics built from primitives; it is not the Sharpa
model. Lengths in metres, angles in radians, quaternions (w, x, y, z).
"""

from __future__ import annotations

SIDES = ("left", "right")

# Hand joint order of the facts file (per side, prefixed "left_"/"right_").
HAND_JOINTS = (
    "thumb_CMC_FE", "thumb_CMC_AA", "thumb_MCP_FE", "thumb_MCP_AA", "thumb_IP",
    "index_MCP_FE", "index_MCP_AA", "index_PIP", "index_DIP",
    "middle_MCP_FE", "middle_MCP_AA", "middle_PIP", "middle_DIP",
    "ring_MCP_FE", "ring_MCP_AA", "ring_PIP", "ring_DIP",
    "pinky_CMC", "pinky_MCP_FE", "pinky_MCP_AA", "pinky_PIP", "pinky_DIP",
)  # fmt: skip
DIGITS = ("thumb", "index", "middle", "ring", "pinky")
N_HAND = len(HAND_JOINTS)  # 22
ARM_JOINTS = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
N_ARM = len(ARM_JOINTS)  # 6

HAND_RANGE = {
    "thumb_CMC_FE": (-0.1745, 1.9199), "thumb_CMC_AA": (-0.3491, 0.3491),
    "thumb_MCP_FE": (-0.5236, 1.3963), "thumb_MCP_AA": (-0.3491, 0.3491),
    "thumb_IP": (0.0, 1.7453), "pinky_CMC": (0.0, 0.2618),
    "MCP_FE": (-0.1745, 1.5708), "MCP_AA": (-0.3491, 0.3491),
    "PIP": (0.0, 1.7453), "DIP": (0.0, 1.3963),
}  # fmt: skip

# Joint classes: (torque limit N*m, armature kg*m^2, damping N*m*s/rad, frictionloss N*m).
JOINT_CLASS = {
    "CMC": (3.3, 0.00451, 4.2e-5, 0.132),
    "pinky_CMC": (0.5285, 0.000136, 4.2e-5, 0.012),
    "MCP": (1.864, 0.00129, 2.38e-5, 0.0746),
    "PIP": (0.638, 0.000415, 4.06e-6, 0.0128),
    "DIP": (0.189, 2.42e-5, 1.21e-6, 0.00379),
}
# Position-servo stiffness kp (N*m/rad) per joint; damping ratio 0.9.
HAND_KP = {
    "thumb_CMC_FE": 6.95, "thumb_CMC_AA": 13.2, "thumb_MCP_FE": 4.76,
    "thumb_MCP_AA": 6.62, "thumb_IP": 0.9, "pinky_CMC": 1.38,
    "MCP_FE": 4.76, "MCP_AA": 6.62, "PIP": 0.9, "DIP": 0.9,
}  # fmt: skip
HAND_DAMPRATIO = 0.9


def hand_joint_key(joint: str) -> str:
    """Key of a hand joint in HAND_RANGE / HAND_KP: its own name or its finger-generic kind."""
    if joint in HAND_RANGE:
        return joint
    return joint.split("_", 1)[1]


def hand_joint_class(joint: str) -> str:
    """Actuator/joint class of a hand joint (facts file table)."""
    if joint == "pinky_CMC":
        return "pinky_CMC"
    if joint.startswith("thumb_CMC"):
        return "CMC"
    if joint == "thumb_IP" or joint.endswith("_PIP"):
        return "PIP"
    if joint.endswith("_DIP"):
        return "DIP"
    return "MCP"


# Arm (UR5e): body, parent-relative pos, quat, joint axis, range, mass.
ARM_BODIES = (
    ("shoulder_link", (0, 0, 0.163), (1, 0, 0, 0), (0, 0, 1), 6.283, 3.7),
    ("upper_arm_link", (0, 0.138, 0), (0.70710678, 0, 0.70710678, 0), (0, 1, 0), 6.283, 8.393),
    ("forearm_link", (0, -0.131, 0.425), (1, 0, 0, 0), (0, 1, 0), 3.1415, 2.275),
    ("wrist_1_link", (0, 0, 0.392), (0.70710678, 0, 0.70710678, 0), (0, 1, 0), 6.283, 1.219),
    ("wrist_2_link", (0, 0.127, 0), (1, 0, 0, 0), (0, 0, 1), 6.283, 1.219),
    ("wrist_3_link", (0, 0, 0.1), (1, 0, 0, 0), (0, 1, 0), 6.283, 0.1889),
)
ARM_BASE_MASS = 4.0
FLANGE_POS = (0.0, 0.1, 0.0)
FLANGE_QUAT = (-0.70710678, 0.70710678, 0.0, 0.0)
ARM_ARMATURE = 0.1
# Servo gains and torque limits: (kp N*m/rad, kv N*m*s/rad, torque limit N*m).
ARM_SERVO = {
    "shoulder_pan": (2000.0, 400.0, 150.0), "shoulder_lift": (2000.0, 400.0, 150.0),
    "elbow": (2000.0, 400.0, 150.0), "wrist_1": (500.0, 100.0, 28.0),
    "wrist_2": (500.0, 100.0, 28.0), "wrist_3": (500.0, 100.0, 28.0),
}  # fmt: skip
ARM_MAX_SPEED = 3.14  # rad/s, UR5e joint speed limit
ARM_HOME = (-1.5708, -1.5708, 1.5708, -1.5708, -1.5708, 0.0)
# Seeds for the IK that finds each task's start pose: the solution branches that keep
# each arm's wrist on its own side of the workspace (the UR's lateral offsets point the
# same way on both arms, so the mirrored branch is not the same joint values). Found by
# searching IK seeds for the largest clearance between the two arms' links.
ARM_SEED = {
    "left": (2.26, -2.72, -2.36, 1.94, 0.88, 0.0),
    "right": (-1.28, -1.21, 1.68, -2.04, -1.57, -1.28),
}

# Fingertip pads (soft elastomer capsules in each distal body; axis along local x).
PAD_RADIUS = {"thumb": 0.00943, "finger": 0.00806}
PAD_HALFLEN = {"thumb": 0.00677, "finger": 0.00535}
PAD_POS = {"thumb": (0.0164, 0.0018, 0.0), "finger": (0.0139, 0.0009, 0.0)}
TIP_POS = {"thumb": (0.0276, 0.0, 0.0), "finger": (0.0260, 0.0, 0.0)}
PAD_SOLREF = (0.06, 0.9)
LINK_SOLREF = (0.02, 1.0)
PAD_FRICTION = (1.0, 0.005, 0.0001)
PAD_CONDIM = 4  # torsional friction matters for turning a cap

# Collision bitmasks: a hand never collides with itself, but with the other hand and
# with every object (rule: (ct1 & ca2) or (ct2 & ca1)).
CONTYPE = {"left": 1, "right": 4, "object": 2}
CONAFFINITY = {"left": 2 | 4, "right": 2 | 1, "object": 1 | 2 | 4}

CAMERAS = ("ego", "left_wrist", "right_wrist")


def pad_names(side: str) -> list[str]:
    """Pad geom names of one hand, thumb to pinky."""
    return [f"{side}_{d}_pad" for d in DIGITS]


PAD_GEOMS = tuple(n for s in SIDES for n in pad_names(s))  # 10, L thumb..pinky, R thumb..pinky
PAD_SITES = tuple(n + "_site" for n in PAD_GEOMS)
HAND_JOINT_NAMES = tuple(f"{s}_{j}" for s in SIDES for j in HAND_JOINTS)  # 44
ARM_JOINT_NAMES = tuple(f"{s}_{j}" for s in SIDES for j in ARM_JOINTS)  # 12
EE_SITES = ("left_ee", "right_ee")
WRIST_FT_SITES = ("left_wrist_ft", "right_wrist_ft")
