"""Procedural UR5e-class 6-DoF arm from primitives.

Link offsets, axes, ranges, masses and servo gains re-derived from the MuJoCo Menagerie
``universal_robots_ur5e`` model (BSD-3-Clause, Copyright 2018 ROS Industrial Consortium)
and Universal Robots' DH table; the capsule geometry is our own.
"""

from __future__ import annotations

import mujoco

from haco_bench.sim import constants as C

# Capsules per link, in the link frame: (fromto, radius).
_LINK_GEOMS = {
    "base": [((0, 0, 0.0), (0, 0, 0.06), 0.075)],
    "shoulder_link": [((0, 0, -0.06), (0, 0, 0.06), 0.06)],
    "upper_arm_link": [((0, 0.0, 0.0), (0, 0, 0.425), 0.054)],
    "forearm_link": [((0, 0.0, 0.0), (0, 0, 0.392), 0.04)],
    "wrist_1_link": [((0, 0.0, 0.0), (0, 0.127, 0), 0.04)],
    "wrist_2_link": [((0, 0, 0.0), (0, 0, 0.1), 0.04)],
    "wrist_3_link": [((0, 0.0, 0.0), (0, 0.09, 0), 0.04)],
}


def _capsule(body: mujoco.MjsBody, name: str, a, b, r, side: str, mass: float, rgba) -> None:
    body.add_geom(
        name=name, type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=(*a, *b), size=(r, 0, 0),
        contype=C.CONTYPE[side], conaffinity=C.CONAFFINITY[side], mass=mass, rgba=rgba,
        solref=C.LINK_SOLREF,
    )  # fmt: skip


def add_arm(
    parent: mujoco.MjsBody, side: str, pos, quat, rgba=(0.55, 0.6, 0.68, 1.0)
) -> mujoco.MjsBody:
    """Add a 6-DoF arm with its base at (pos, quat) under `parent`; returns the flange body.

    The flange body carries the end-effector site, the wrist F/T site and the wrist
    camera; the hand (if any) is attached to it at identity.
    """
    p = f"{side}_"
    base = parent.add_body(name=p + "base", pos=pos, quat=quat)
    for k, (a, b, r) in enumerate(_LINK_GEOMS["base"]):
        _capsule(base, f"{p}base_geom{k}", a, b, r, side, C.ARM_BASE_MASS, rgba)
    body = base
    for (name, bpos, bquat, axis, rng, mass), joint in zip(
        C.ARM_BODIES, C.ARM_JOINTS, strict=False
    ):
        body = body.add_body(name=p + name, pos=bpos, quat=bquat)
        body.gravcomp = 1.0  # the UR controller compensates gravity (no servo sag)
        body.add_joint(
            name=p + joint, type=mujoco.mjtJoint.mjJNT_HINGE, axis=axis,
            range=(-rng, rng), armature=C.ARM_ARMATURE, actgravcomp=True,
        )  # fmt: skip
        for k, (a, b, r) in enumerate(_LINK_GEOMS[name]):
            _capsule(body, f"{p}{name}_geom{k}", a, b, r, side, mass if k == 0 else 0.0, rgba)
    flange = body.add_body(name=p + "flange", pos=C.FLANGE_POS, quat=C.FLANGE_QUAT)
    return flange


def add_arm_actuators(spec: mujoco.MjSpec, side: str) -> None:
    """Stiff joint position servos (kp, kv and torque limits of the facts file)."""
    for joint in C.ARM_JOINTS:
        kp, kv, limit = C.ARM_SERVO[joint]
        a = spec.add_actuator(name=f"{side}_{joint}_servo", target=f"{side}_{joint}")
        a.trntype = mujoco.mjtTrn.mjTRN_JOINT
        a.set_to_position(kp=kp, kv=kv)
        a.forcerange = (-limit, limit)
        a.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
