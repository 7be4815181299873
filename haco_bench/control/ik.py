"""Differential IK for both arms: one small QP per control step, on an arm-only copy of
the robot.

The QP runs over the displacement Δq of the 12 arm joints (the hand joints do not move
the end-effector sites) and is solved by daqp:

    min  Σ_arms ‖w ⊙ (J Δq − e)‖² + ‖w_p (Δq + q − q_posture)‖² + λ ‖Δq‖²
    s.t. max(−v_max·dt, γ_q (q_min − q)) ≤ Δq ≤ min(v_max·dt, γ_q (q_max − q))
         −n·(J_b − J_a) Δq ≤ γ_c (d − d_min) / dt     for arm-link pairs nearer than d_det

``J`` is the site Jacobian (world axes; linear, angular) from ``mj_jacSite`` and ``e`` the
pose error [p* − p, log(R* Rᵀ)]; ``w`` weighs position 1 and orientation 0.3 per metre /
radian, ``w_p`` = 1e-3 pulls toward the posture, and λ = 1e-3 plus a Levenberg–Marquardt
term 1e-3·‖w ⊙ e‖² damps it. The collision rows keep the links off the table and off
each other (hands are not in the IK model; their contacts are the task's business); d
and the normal n come from MuJoCo's collision pipeline run with d_det as the links'
margin.

This is the problem mink 1.3 (``FrameTask``, ``PostureTask``, ``ConfigurationLimit``,
``VelocityLimit``, ``CollisionAvoidanceLimit``) poses with the settings used here, written
for these two fixed six-joint chains: the pose error is the decoupled one above rather
than the SE(3) logarithm (the two agree to first order in the error), and the joint
limits are box bounds. ``tests/test_control.py`` checks the step against mink's.
"""

from __future__ import annotations

import functools

import daqp
import mujoco
import numpy as np

from haco_bench.control.ik_kernel import collision_pairs, kinematics, qp_terms, residual
from haco_bench.sim import constants as C
from haco_bench.sim.scene import new_spec

POSITION_COST = 1.0
ORIENTATION_COST = 0.3
POSTURE_COST = 1e-3
DAMPING = 1e-3
LM_DAMPING = 1e-3
JOINT_LIMIT_GAIN = 0.95
COLLISION_GAIN = 0.85
COLLISION_MIN_DISTANCE = 0.02  # m
COLLISION_DETECTION_DISTANCE = 0.08  # m
_MOVING_LINKS = ("upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link", "wrist_3_link")


class IKFailed(RuntimeError):
    """The IK's QP had no solution (daqp's exit flag is reported)."""


@functools.cache
def _ik_model() -> mujoco.MjModel:
    """The arms without hands. Collision detection is left to the checked pairs (each
    arm's moving links against the table and against the other arm's), reported out to
    the detection distance: the links get that margin, every other geom stops colliding
    (the arms' contype/conaffinity already keep an arm's links off each other)."""
    model = new_spec(with_hands=False).compile()
    links = [model.geom(f"{s}_{b}_geom0").id for s in C.SIDES for b in _MOVING_LINKS]
    table = model.geom("table").id
    for g in range(model.ngeom):
        if g in links:
            model.geom_margin[g] = COLLISION_DETECTION_DISTANCE
        elif g != table:
            model.geom_contype[g] = model.geom_conaffinity[g] = 0
    # MuJoCo 4.0.1's midphase drops link-table pairs within the margin that
    # mj_geomDistance finds (the table is a world-body geom); 19 geoms need no midphase
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_MIDPHASE
    return model


class ArmIK:
    """Turns EE pose targets (world frame) into arm joint targets, both arms at once."""

    def __init__(self, *, dt: float, iterations: int = 1) -> None:
        self.model = m = _ik_model()
        self.data = mujoco.MjData(m)
        self.dt = dt
        self.iterations = iterations
        joints = np.array([m.joint(j).id for j in C.ARM_JOINT_NAMES])
        self._qadr = m.jnt_qposadr[joints]
        assert m.nq == m.nv == len(C.ARM_JOINT_NAMES), "the IK model holds the arms only"
        assert np.array_equal(self._qadr, m.jnt_dofadr[joints])  # hinges: qpos, dofs line up
        self._sites = np.array([m.site(s).id for s in C.EE_SITES])
        self.posture = np.zeros(m.nv)
        self._no_rows = (np.empty((0, m.nv)), np.empty(0))
        self._site_jac = np.empty((12, m.nv))  # left site (linear, angular), then right
        self._err = np.empty(12)
        self._quat = np.empty((3, 4))
        self._cost = np.array(([POSITION_COST] * 3 + [ORIENTATION_COST] * 3) * 2)
        self._weighed = (np.empty((12, m.nv)), np.empty(12))  # w J, w e (`_residual`)
        self._diag = POSTURE_COST**2 + DAMPING
        # γ_q q_min, γ_q q_max: the joint-limit bounds are these less γ_q q
        self._gain_lower, self._gain_upper = JOINT_LIMIT_GAIN * m.jnt_range[joints].T

    @property
    def q(self) -> np.ndarray:
        """The IK's own arm joint positions (12,), ARM_JOINT_NAMES order."""
        return self.data.qpos[self._qadr]

    def reset(self, q_arm: np.ndarray) -> None:
        """Start from arm joint positions (12,) in ARM_JOINT_NAMES order; the posture
        target becomes q_arm."""
        self.data.qpos[:] = self.model.qpos0
        self.data.qpos[self._qadr] = q_arm
        self.posture = self.data.qpos.copy()
        self._update()

    def ee_poses(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Current EE poses of the IK configuration, [(pos (3,), rot (3, 3))] x 2."""
        d = self.data
        return [(d.site_xpos[s].copy(), d.site_xmat[s].reshape(3, 3).copy()) for s in self._sites]

    def solve(self, targets: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
        """One control step of IK toward [(pos (3,), rot (3,3))] x 2; returns q_arm (12,)."""
        step = self.dt / self.iterations
        for _ in range(self.iterations):
            self.data.qpos += self._displacement(targets, step)
            self._update()
        return self.q  # (a new array: `q` gathers)

    def _update(self) -> None:
        kinematics(self.model._address, self.data._address)  # mj_kinematics, mj_comPos

    def _residual(self, targets) -> tuple[np.ndarray, np.ndarray]:
        """Weighted site Jacobians w J (12, 12: left linear, angular, then right) and pose
        errors w e (12,), e = [p* − p, log(R* Rᵀ)] of both EE sites, world axes."""
        m, d = self.model, self.data
        (left, left_rot), (right, right_rot) = targets
        residual(
            m._address, d._address, self._sites, d.site_xpos, d.site_xmat, left,
            np.ascontiguousarray(left_rot, np.float64), right,
            np.ascontiguousarray(right_rot, np.float64),
            self._cost, self._site_jac, self._err, self._quat, *self._weighed,
        )  # fmt: skip
        return self._weighed

    def _displacement(self, targets, step: float) -> np.ndarray:
        q = self.data.qpos
        wj, we = self._residual(targets)
        G, h = self._collision_rows(step)
        nv, k = q.size, h.size
        H, c, bu, bl = wj.T @ wj, np.empty(nv), np.empty(nv + k), np.empty(nv + k)
        qp_terms(
            H, self._diag + LM_DAMPING * float(we @ we), we @ wj, q, self.posture,
            POSTURE_COST**2, C.ARM_MAX_SPEED * step, JOINT_LIMIT_GAIN, self._gain_lower,
            self._gain_upper, c, bu, bl,
        )  # fmt: skip
        if k:
            bu[nv:], bl[nv:] = h, -1e30
        dq, _, flag, _ = daqp.solve(H, c, G, bu, bl, np.zeros(bu.size, np.intc))
        if flag <= 0:
            raise IKFailed(f"IK: daqp found no solution (exit flag {flag})")
        return dq

    def _collision_rows(self, step: float) -> tuple[np.ndarray, np.ndarray]:
        """Rows G Δq ≤ h, one per checked pair nearer than the detection distance."""
        m, d = self.model, self.data
        mujoco.mj_collision(m, d)
        n = d.ncon
        if n == 0:
            return self._no_rows
        con = d.contact
        ends, normal, h = np.empty((n, 2, 3)), np.empty((n, 3)), np.empty(n)
        jac = np.empty((n, 2, 3, m.nv))
        k = collision_pairs(
            m._address, d._address, n, con.geom, con.pos, con.frame, con.dist,
            m.geom_bodyid, COLLISION_DETECTION_DISTANCE, COLLISION_MIN_DISTANCE,
            COLLISION_GAIN, step, ends, normal, h, jac,
        )  # fmt: skip
        if k == 0:
            return self._no_rows
        G = np.matmul(normal[:k, None, :], jac[:k, 0] - jac[:k, 1])[:, 0]  # −(approach speed)·dt
        return G, h[:k]
