"""The shared scene: physics options, floor, table, lights, ego camera and the robot.

Task modules add their objects to the spec this returns (MjSpec composition, compiled
once per task spec and cached).
"""

from __future__ import annotations

import mujoco

from haco_bench.sim import constants as C
from haco_bench.sim.robot import TABLE_Z, _xyaxes_quat, add_robot

TABLE_HALF = (0.45, 0.6, 0.025)
TABLE_CENTER = (0.2, 0.0, TABLE_Z - TABLE_HALF[2])
# Ego (head) camera between the arms, above and behind them, looking at the workspace.
EGO_POS = (-0.35, 0.05, 1.45)
EGO_TARGET = (0.18, 0.05, TABLE_Z + 0.07)


def new_spec(*, with_hands: bool = True, integrator: str = "implicitfast") -> mujoco.MjSpec:
    """Spec with the options of DESIGN §3/§11, the table, lights, ego camera and robot."""
    import numpy as np

    spec = mujoco.MjSpec()
    spec.modelname = "haco_bench"
    spec.compiler.degree = False  # every angle in this project is in radians
    o = spec.option
    o.timestep = 0.002
    o.integrator = {
        "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
        "euler": mujoco.mjtIntegrator.mjINT_EULER,
    }[integrator]
    o.solver = mujoco.mjtSolver.mjSOL_NEWTON
    o.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    o.impratio = 10.0
    o.iterations = 50
    o.ls_iterations = 20  # ≥ 10: 3 gave NaN in the prototype (DESIGN §11)
    q = spec.visual.quality
    q.numslices, q.numstacks, q.shadowsize = 8, 8, 0  # CPU rasterisation: cut triangles
    q.offsamples = 0  # no multisampling: 3 x 128^2 views 4.8 ms instead of 11.7 on llvmpipe
    spec.visual.headlight.ambient = (0.35, 0.35, 0.35)
    spec.visual.headlight.diffuse = (0.5, 0.5, 0.5)
    spec.visual.map.znear = 0.01

    world = spec.worldbody
    world.add_light(name="key", pos=(0.2, 0.0, 2.5), dir=(0, 0, -1), castshadow=False)
    world.add_geom(
        name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=(3, 3, 0.1),
        rgba=(0.32, 0.34, 0.36, 1), contype=C.CONTYPE["object"],
        conaffinity=C.CONAFFINITY["object"],
    )  # fmt: skip
    world.add_geom(
        name="table", type=mujoco.mjtGeom.mjGEOM_BOX, size=TABLE_HALF, pos=TABLE_CENTER,
        rgba=(0.62, 0.5, 0.38, 1), contype=C.CONTYPE["object"],
        conaffinity=C.CONAFFINITY["object"], friction=(0.8, 0.005, 0.0001),
    )  # fmt: skip
    world.add_geom(
        name="back_wall", type=mujoco.mjtGeom.mjGEOM_BOX, size=(0.02, 2.0, 1.0),
        pos=(1.2, 0.0, 1.0), rgba=(0.72, 0.74, 0.76, 1), contype=0, conaffinity=0,
    )  # fmt: skip  # visual only: a background for the wrist cameras
    fwd = np.subtract(EGO_TARGET, EGO_POS)
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, (0, 0, 1.0))
    world.add_camera(
        name="ego", pos=EGO_POS, fovy=52.0, quat=_xyaxes_quat(right, np.cross(right, fwd))
    )
    add_robot(spec, with_hands=with_hands)
    return spec
