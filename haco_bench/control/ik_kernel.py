"""The IK's per-step pieces in compiled loops (`ik.ArmIK` states the problem).

At twelve joints the QP's pieces are a few hundred flops; as numpy expressions and
separate MuJoCo calls each costs a call of overhead, here one call does a piece: the
MuJoCo functions are called from the kernels (``sim.mjc``), the elementwise terms are
loops. The products (the Hessian, the gradient's Jacobian term, the collision rows) stay
numpy's, so the numbers are the same to the bit.
"""

from __future__ import annotations

import numba
import numpy as np

from haco_bench.sim.mjc import (
    mj_comPos,
    mj_jac,
    mj_jacSite,
    mj_kinematics,
    mju_mat2Quat,
    mju_mulMatVec3,
    mju_subQuat,
)


@numba.njit(cache=True, nogil=True)
def kinematics(m, d):
    """mj_kinematics then mj_comPos (the positions and the frames the Jacobians need) of
    the model and data at addresses ``m``, ``d``."""
    mj_kinematics(m, d)
    mj_comPos(m, d)


@numba.njit(cache=True, nogil=True)
def residual(
    m, d, sites, site_xpos, site_xmat, left, left_rot, right, right_rot, cost, jac, err,
    quat, weighed_jac, weighed_err,
):  # fmt: skip
    """The site Jacobians ``jac`` (12, nv: left linear, angular, then right) of ``sites``
    and the pose errors ``err`` (12,) [p* − p, log(R* Rᵀ)] toward the targets (``left``
    (3,), ``left_rot`` (3, 3) C-contiguous, and the right's), world axes; then w J and
    w e (`weigh_task`). ``quat`` (3, 4) is scratch."""
    for k in range(2):
        site, rot = sites[k], left_rot if k == 0 else right_rot
        mj_jacSite(m, d, jac[6 * k].ctypes.data, jac[6 * k + 3].ctypes.data, site)
        mju_mat2Quat(quat[0].ctypes.data, rot.ctypes.data)
        mju_mat2Quat(quat[1].ctypes.data, site_xmat[site].ctypes.data)
        mju_subQuat(quat[2].ctypes.data, quat[0].ctypes.data, quat[1].ctypes.data)  # site frame
        mju_mulMatVec3(
            err[6 * k + 3 :].ctypes.data, site_xmat[site].ctypes.data, quat[2].ctypes.data
        )
    weigh_task(jac, err, cost, left, right, site_xpos, sites, weighed_jac, weighed_err)


@numba.njit(cache=True, nogil=True)
def qp_terms(
    hessian, damping, task_grad, q, posture, posture_cost2, vmax, gain, lower, upper,
    linear, bu, bl,
):  # fmt: skip
    """Add ``damping`` to the diagonal of ``hessian`` (n, n), and fill ``linear`` (n,)
    = w_p² (q − q_posture) − ``task_grad`` and the first n entries of ``bu``, ``bl`` with
    the box max(−v_max, γ q_min − γ q) ≤ Δq ≤ min(v_max, γ q_max − γ q) (``lower``,
    ``upper`` are γ q_min, γ q_max)."""
    for a in range(len(q)):
        hessian[a, a] += damping
        linear[a] = posture_cost2 * (q[a] - posture[a]) - task_grad[a]
        bu[a] = min(vmax, upper[a] - gain * q[a])
        bl[a] = max(-vmax, lower[a] - gain * q[a])


@numba.njit(cache=True, nogil=True)
def collision_pairs(
    m, d, n, geom, pos, frame, dist, geom_body, detection, min_distance, gain, step,
    ends, normal, bound, jac,
):  # fmt: skip
    """The checked pairs among the first ``n`` contacts, each by its contact of least
    distance under ``detection`` (a pair's margins add up; the first such contact on a
    tie), in the order the pairs first appear; returns their number k and fills rows
    0..k-1 of: ``normal`` (·, 3) (frame row 0, geom 1 toward geom 2), ``ends`` (·, 2, 3)
    the nearest points pos ∓ d n / 2 on geom 1 and geom 2, ``bound`` (·,) the collision
    row's γ (d − d_min) / step (0 once nearer than d_min) and ``jac`` (·, 2, 3, nv) the
    translational Jacobians of the two points (`mj_jac` on the two geoms' bodies)."""
    rows = np.empty(n, np.int64)
    k = 0
    for c in range(n):
        if dist[c] >= detection:
            continue
        for p in range(k):
            r = rows[p]
            if geom[r, 0] == geom[c, 0] and geom[r, 1] == geom[c, 1]:
                if dist[c] < dist[r]:
                    rows[p] = c
                break
        else:
            rows[k] = c
            k += 1
    for p in range(k):
        c = rows[p]
        for i in range(3):
            normal[p, i] = frame[c, i]
            half = 0.5 * dist[c] * frame[c, i]
            ends[p, 0, i] = pos[c, i] - half
            ends[p, 1, i] = pos[c, i] + half
        gap = dist[c] - min_distance
        bound[p] = gain * gap / step if gap > 0 else 0.0
        for e in range(2):
            body = geom_body[geom[c, e]]
            mj_jac(m, d, jac[p, e].ctypes.data, 0, ends[p, e].ctypes.data, body)
    return k


@numba.njit(cache=True, nogil=True)
def weigh_task(jac, err, cost, left, right, site_xpos, sites, weighed_jac, weighed_err):
    """The position rows of ``err`` (12,) (p* − p for the ``left`` and ``right`` targets
    against ``site_xpos[sites]``; its orientation rows are filled already), then w J into
    ``weighed_jac`` and w e into ``weighed_err`` with the row weights ``cost``."""
    for i in range(3):
        err[i] = left[i] - site_xpos[sites[0], i]
        err[6 + i] = right[i] - site_xpos[sites[1], i]
    for r in range(jac.shape[0]):
        weighed_err[r] = cost[r] * err[r]
        for j in range(jac.shape[1]):
            weighed_jac[r, j] = cost[r] * jac[r, j]
