"""Differential IK for both arms with mink, on an arm-only copy of the robot.

The QP runs over the 12 arm joints only (the hand joints do not move the end-effector
sites), which keeps one solve well under a millisecond; joint-position and joint-velocity
limits are constraints of the QP (mink ``ConfigurationLimit`` and ``VelocityLimit``).
"""

from __future__ import annotations

import ctypes
import functools

import daqp
import mink
import mujoco
import numpy as np
import qpsolvers

from haco_bench.sim import constants as C
from haco_bench.sim.scene import new_spec


@functools.cache
def _ik_model() -> mujoco.MjModel:
    return new_spec(with_hands=False).compile()


class ArmIK:
    """Turns EE pose targets (world frame) into arm joint targets, both arms at once."""

    def __init__(self, *, dt: float, iterations: int = 1, solver: str = "daqp") -> None:
        self.model = _ik_model()
        self.dt = dt
        self.iterations = iterations
        self.solver = solver
        self.configuration = mink.Configuration(self.model)
        self.tasks = [
            mink.FrameTask(site, "site", position_cost=1.0, orientation_cost=0.3, lm_damping=1e-3)
            for site in C.EE_SITES
        ]
        self.posture = mink.PostureTask(self.model, cost=1e-3)
        moving = ("upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link", "wrist_3_link")
        links = {
            side: [f"{side}_{b}_geom0" for b in moving] for side in C.SIDES
        }  # fmt: skip
        self.limits = [
            mink.ConfigurationLimit(self.model),
            mink.VelocityLimit(self.model, {j: C.ARM_MAX_SPEED for j in C.ARM_JOINT_NAMES}),
            # keep the arm links off the table and off each other (hands are not in the
            # IK model; their contacts are the task's business)
            mink.CollisionAvoidanceLimit(
                self.model,
                [
                    (links["left"], ["table"]),
                    (links["right"], ["table"]),
                    (links["left"], links["right"]),
                ],
                minimum_distance_from_collisions=0.02,
                collision_detection_distance=0.08,
            ),
        ]
        self._qadr = np.array([self.model.joint(j).qposadr[0] for j in C.ARM_JOINT_NAMES])

    def reset(self, q_arm: np.ndarray) -> None:
        """Start from arm joint positions (12,) in ARM_JOINT_NAMES order."""
        q = self.model.qpos0.copy()
        q[self._qadr] = q_arm
        self.configuration.update(q)
        self.posture.set_target(q)

    def ee_poses(self) -> list[mink.SE3]:
        """Current EE poses of the IK configuration (left, right)."""
        return [self.configuration.get_transform_frame_to_world(s, "site") for s in C.EE_SITES]

    def solve(self, targets: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
        """One control step of IK toward [(pos (3,), rot (3,3))] x 2; returns q_arm (12,)."""
        for task, (pos, rot) in zip(self.tasks, targets, strict=False):
            task.set_target(mink.SE3.from_rotation_and_translation(mink.SO3.from_matrix(rot), pos))
        step = self.dt / self.iterations
        for _ in range(self.iterations):
            self.configuration.integrate_inplace(self._velocity(step), step)
        return self.configuration.q[self._qadr].copy()

    def _velocity(self, step: float) -> np.ndarray:
        """`mink.solve_ik`'s velocity, the same numbers: mink builds the QP; with daqp it
        goes to the solver as qpsolvers would pass it, without qpsolvers' per-call checks
        (and without mink's limit check, which only logs)."""
        qp = mink.build_ik(
            self.configuration, [*self.tasks, self.posture], step, damping=1e-3,
            limits=self.limits,
        )  # fmt: skip
        if self.solver != "daqp" or qp.G is None or qp.A is not None:
            result = qpsolvers.solve_problem(qp, solver=self.solver)
            found, dq = result.found, result.x
        else:
            rows = qp.G.shape[0]
            dq, _, flag, _ = daqp.solve(
                qp.P, qp.q, qp.G, qp.h, np.full(rows, -1e30), np.zeros(rows, dtype=ctypes.c_int)
            )
            found = flag > 0
        if not found:
            raise mink.NoSolutionFound(self.solver)
        return dq / step
