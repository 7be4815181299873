"""The IK's elementwise QP terms in compiled loops (`ik.ArmIK` states the problem).

At twelve joints the QP's pieces are a few hundred flops; as numpy expressions the
elementwise ones cost a call of overhead each, here one call for all. The products (the
Hessian, the gradient's Jacobian term, the collision rows) stay numpy's, so the numbers
are the same to the bit.
"""

from __future__ import annotations

import numba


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
def pair_points(rows, pos, frame, dist, ends, normal, bound, min_distance, gain, step):
    """For the contacts ``rows`` (k,): the normal (k, 3) (frame row 0, geom 1 toward geom
    2), the two nearest points (k, 2, 3), pos ∓ d n / 2, on geom 1 and geom 2, and the
    collision row's bound (k,) γ (d − d_min) / step (0 once nearer than d_min)."""
    for p in range(len(rows)):
        c = rows[p]
        for i in range(3):
            normal[p, i] = frame[c, i]
            half = 0.5 * dist[c] * frame[c, i]
            ends[p, 0, i] = pos[c, i] - half
            ends[p, 1, i] = pos[c, i] + half
        gap = dist[c] - min_distance
        bound[p] = gain * gap / step if gap > 0 else 0.0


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
