"""Differential IK for both arms with mink, on an arm-only copy of the robot.

The QP runs over the 12 arm joints only (the hand joints do not move the end-effector
sites), which keeps one solve well under a millisecond; joint-position and joint-velocity
limits are constraints of the QP (mink ``ConfigurationLimit`` and ``VelocityLimit``).
"""

from __future__ import annotations

import functools

import daqp
import mink
import mujoco
import numpy as np

from haco_bench.sim import constants as C
from haco_bench.sim.scene import new_spec


@functools.cache
def _ik_model() -> mujoco.MjModel:
    return new_spec(with_hands=False).compile()


class ArmIK:
    """Turns EE pose targets (world frame) into arm joint targets, both arms at once."""

    def __init__(self, *, dt: float, iterations: int = 1) -> None:
        self.model = _ik_model()
        self.dt = dt
        self.iterations = iterations
        self.solver = "daqp"
        self.damping = 1e-3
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
        self._objective = [*self.tasks, self.posture]
        self._vel_limit = self.limits[1]
        self._vel_rows: tuple[float, mink.limits.Constraint] | None = None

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
        """`mink.solve_ik`'s velocity for this step, the same numbers with less per-call
        work: the QP is assembled from mink's task residuals and limit rows as mink's
        `build_ik` assembles it (H = WᵀW + (damping + Σμ)·I, c = −eᵀW; G, h stacked in
        limit order), the velocity limit's rows (a function of the step only) are kept
        from the previous call, and daqp gets the problem as qpsolvers would pass it."""
        cfg = self.configuration
        weighted, errors, mu = [], [], 0.0
        for task in self._objective:
            w, e, m = task.compute_qp_residual(cfg)
            weighted.append(w)
            errors.append(e)
            mu += m
        W = np.vstack(weighted)
        H = W.T @ W
        c = -(np.concatenate(errors) @ W)
        H.flat[:: H.shape[0] + 1] += self.damping + mu
        G, h = [], []
        for limit in self.limits:
            if limit is self._vel_limit:
                con = self._velocity_rows(step)
            else:
                con = limit.compute_qp_inequalities(cfg, step)
            if not con.inactive:
                G.append(con.G)
                h.append(con.h)
        G, h = np.vstack(G), np.hstack(h)
        dq, _, flag, _ = daqp.solve(H, c, G, h, np.full(h.size, -1e30), np.zeros(h.size, np.intc))
        if flag <= 0:
            raise mink.NoSolutionFound(self.solver)
        return dq / step

    def _velocity_rows(self, step: float) -> mink.limits.Constraint:
        if self._vel_rows is None or self._vel_rows[0] != step:
            self._vel_rows = (
                step,
                self._vel_limit.compute_qp_inequalities(self.configuration, step),
            )
        return self._vel_rows[1]
