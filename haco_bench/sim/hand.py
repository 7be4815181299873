"""Procedural 22-DoF hand from primitives (capsules, boxes), built into an MjSpec body.

Kinematics, masses, joint classes and servo gains are facts re-derived from the MuJoCo
Menagerie ``sharpa_wave`` model (Apache-2.0, Copyright 2025 Sharpa Group); the geometry
is our own. Palm frame (right hand, q = 0): +Z along the fingers, +X the palm normal
(flexion moves the fingertips toward +X), thumb on +Y. The left hand is the mirror image.
"""

from __future__ import annotations

import mujoco
import numpy as np

from haco_bench.sim import constants as C

# Body tree of the right hand: (body, parent, pos, quat, joint or None, mass kg).
_FINGER_BASE = {
    "index": (0.001, 0.0303, 0.0959),
    "middle": (0.0, 0.01, 0.0989),
    "ring": (0.0015, -0.0103, 0.0929),
}
_Q_MCP_VL = (0.499998, 0.500002, -0.5, 0.5)
_Q_PP = (0.707105, -0.707108, 0.0, 0.0)
_Q_MP = (0.707105, 0.707108, 0.0, 0.0)
_FINGER_PP_RADIUS = {"index": 0.0105, "middle": 0.0093, "ring": 0.0097, "pinky": 0.0107}
_CAPSULE_ALONG_X = (0.70710678, 0.0, 0.70710678, 0.0)


def _tree() -> list[tuple[str, str, tuple, tuple, str | None, float]]:
    t = [
        ("thumb_CMC_VL", "palm", (0.01, 0.026, 0.0214), (0.707105, 0, 0, 0.707108), "thumb_CMC_FE", 0.002),
        ("thumb_MC", "thumb_CMC_VL", (0, 0.005, 0), (0.65328, -0.653282, -0.270598, -0.270599), "thumb_CMC_AA", 0.136),
        ("thumb_MCP_VL", "thumb_MC", (0.065, 0.006, -0.010392), (0.965926, 0.25882, 0, 0), "thumb_MCP_FE", 0.002),
        ("thumb_PP", "thumb_MCP_VL", (0, 0, 0), _Q_PP, "thumb_MCP_AA", 0.031),
        ("thumb_DP", "thumb_PP", (0.039, 0, 0), _Q_MP, "thumb_IP", 0.010),
        ("pinky_MC", "palm", (0.01136, -0.0263, 0.0869), (0, 0, 1, 0), "pinky_CMC", 0.125),
        ("pinky_MCP_VL", "pinky_MC", (0.00836, -0.0048, 0), (-0.499998, -0.5, -0.5, 0.500002), "pinky_MCP_FE", 0.0022),
    ]  # fmt: skip
    for f, pos in _FINGER_BASE.items():
        t.append((f"{f}_MCP_VL", "palm", pos, _Q_MCP_VL, f"{f}_MCP_FE", 0.0022))
    for f in ("index", "middle", "ring", "pinky"):
        t += [
            (f"{f}_PP", f"{f}_MCP_VL", (0, 0, 0), _Q_PP, f"{f}_MCP_AA", 0.0474),
            (f"{f}_MP", f"{f}_PP", (0.047, 0, 0), _Q_MP, f"{f}_PIP", 0.0182),
            (f"{f}_DP", f"{f}_MP", (0.0315, 0, 0), (1, 0, 0, 0), f"{f}_DIP", 0.0047),
        ]
    return t


def _mirror_pos(p, side):
    return (p[0], -p[1], p[2]) if side == "left" else tuple(p)


def _mirror_quat(q, side):
    return (q[0], -q[1], q[2], -q[3]) if side == "left" else tuple(q)


def _capsules(body: str) -> list[tuple[float, float, tuple]]:
    """Collision capsules of a right-hand body: (radius, half-length, pos), axis local x."""
    digit = body.split("_")[0]
    if body == "thumb_MC":
        return [(0.0207, 0.0169, (0.0398, 0.0107, -0.0111))]
    if body == "thumb_PP":
        return [(0.0117, 0.0137, (0.0237, 0.0, 0.0012))]
    if body.endswith("_PP"):
        return [(_FINGER_PP_RADIUS[digit], 0.0172, (0.0305, 0.0, 0.0001))]
    if body.endswith("_MP"):
        return [(0.0099, 0.0147, (0.0147, 0.0012, 0.0))]
    return []


def _pad_normal(side: str) -> np.ndarray:
    """Outward palmar normal of a fingertip pad in its distal body's frame.

    Flexion of every distal joint moves the tip along local -y on the right hand (joint
    axis -z), +y on the mirrored left hand: that is the side that touches objects.
    """
    return np.array([0.0, 1.0, 0.0]) if side == "left" else np.array([0.0, -1.0, 0.0])


def _pad_site_quat(side: str) -> np.ndarray:
    """Pad frame: z = outward palmar normal, x = along the digit (distal)."""
    z = _pad_normal(side)
    x = np.array([1.0, 0.0, 0.0])
    x = x - z * (x @ z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.column_stack([x, y, z]).ravel())
    return quat


def add_hand(mount: mujoco.MjsBody, side: str, rgba=(0.85, 0.82, 0.78, 1.0)) -> mujoco.MjsBody:
    """Add a 22-DoF hand (bodies, joints, geoms, pad sites) under `mount`; returns the palm."""
    p = f"{side}_"
    ct, ca = C.CONTYPE[side], C.CONAFFINITY[side]
    axis = (0, 0, 1) if side == "left" else (0, 0, -1)
    palm = mount.add_body(name=p + "palm")
    # Gravity compensation of the hand's own links: applied through the arm servos
    # (arm joints have actgravcomp) and passively at the hand joints, so the hand joint
    # torques read the loads of held objects, not the fingers' own weight.
    palm.gravcomp = 1.0
    palm.mass = 0.72
    palm.ipos = _mirror_pos((-0.004, 0.002, 0.05), side)
    palm.inertia = (1.4e-3, 1.1e-3, 5.0e-4)  # box inertia of the 0.72 kg palm block
    palm.explicitinertial = True
    palm.add_geom(
        name=p + "palm_geom", type=mujoco.mjtGeom.mjGEOM_BOX,
        size=(0.013, 0.042, 0.045), pos=_mirror_pos((-0.004, 0.002, 0.048), side),
        rgba=rgba, contype=ct, conaffinity=ca, solref=C.LINK_SOLREF, mass=0.0,
    )  # fmt: skip
    bodies = {"palm": palm}
    pad_quat = _pad_site_quat(side)
    for name, parent, pos, quat, joint, mass in _tree():
        b = bodies[parent].add_body(
            name=p + name, pos=_mirror_pos(pos, side), quat=_mirror_quat(quat, side)
        )
        bodies[name] = b
        b.gravcomp = 1.0  # the arm carries the hand's weight (see add_hand)
        b.mass = mass
        b.ipos = (0.015, 0, 0) if mass > 0.005 else (0, 0, 0)
        i = mass * 1e-2**2 if mass > 0.005 else 1e-7
        b.inertia = (i, i, i)
        b.explicitinertial = True
        key = C.hand_joint_key(joint)
        limit, armature, damping, friction = C.JOINT_CLASS[C.hand_joint_class(joint)]
        b.add_joint(
            name=p + joint, type=mujoco.mjtJoint.mjJNT_HINGE, axis=axis,
            range=C.HAND_RANGE[key], armature=armature, damping=(damping, 0, 0),
            frictionloss=friction, actfrclimited=mujoco.mjtLimited.mjLIMITED_TRUE,
            actfrcrange=(-limit, limit),
        )  # fmt: skip
        for k, (r, hl, gpos) in enumerate(_capsules(name)):
            b.add_geom(
                name=f"{p}{name}_geom{k}", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                size=(r, hl, 0), pos=_mirror_pos(gpos, side), quat=_CAPSULE_ALONG_X,
                rgba=rgba, contype=ct, conaffinity=ca, solref=C.LINK_SOLREF, mass=0.0,
            )  # fmt: skip
        if name.endswith("_DP"):
            kind = "thumb" if name.startswith("thumb") else "finger"
            digit = name.split("_")[0]
            b.add_geom(
                name=f"{p}{digit}_pad", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                size=(C.PAD_RADIUS[kind], C.PAD_HALFLEN[kind], 0),
                pos=_mirror_pos(C.PAD_POS[kind], side), quat=_CAPSULE_ALONG_X,
                rgba=(0.25, 0.3, 0.35, 1), contype=ct, conaffinity=ca,
                solref=C.PAD_SOLREF, friction=C.PAD_FRICTION, condim=C.PAD_CONDIM, mass=0.0,
            )  # fmt: skip
            b.add_site(
                name=f"{p}{digit}_pad_site", pos=_mirror_pos(C.PAD_POS[kind], side),
                quat=pad_quat, size=(0.002, 0, 0), rgba=(1, 0.3, 0.2, 0.0),
            )  # fmt: skip
            b.add_site(name=f"{p}{digit}_tip", pos=_mirror_pos(C.TIP_POS[kind], side))
    return palm


def add_hand_actuators(spec: mujoco.MjSpec, side: str) -> None:
    """Position servos on every hand joint: kp of the facts file, damping ratio 0.9."""
    for joint in C.HAND_JOINTS:
        key = C.hand_joint_key(joint)
        limit = C.JOINT_CLASS[C.hand_joint_class(joint)][0]
        a = spec.add_actuator(name=f"{side}_{joint}_servo", target=f"{side}_{joint}")
        a.trntype = mujoco.mjtTrn.mjTRN_JOINT
        a.set_to_position(kp=C.HAND_KP[key], dampratio=C.HAND_DAMPRATIO)
        a.ctrlrange = C.HAND_RANGE[key]
        a.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        a.forcerange = (-limit, limit)
        a.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
