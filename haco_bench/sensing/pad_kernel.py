"""The pads' wrench and deformation maps in one compiled pass over the contacts.

`haptics.fingertip_wrench` and `haptics.deformation_maps` are the readable definitions;
this kernel computes the same numbers with the same floating-point operations in the same
order (``tests/test_compiled_scans.py`` holds it to them bit for bit on live task states), at a
tenth of their cost: at a few dozen contacts a control step, the numpy versions spend
their time in per-call overhead, ≈ 200 µs a step against ≈ 17 µs here. It reads the
contact forces from the constraint rows, so it serves the elliptic friction cone only
(every HACo task); `haptics.pad_readings` falls back to the numpy path otherwise.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def pad_readings_kernel(
    n, geom, dist, pos, frame, efc_address, dim, efc_force, site_xpos, site_xmat,
    of_geom, sites, radius, grid_u, grid_v, cell2, mask, wrench, deform, masked,
):  # fmt: skip
    """Fill ``wrench`` (P, 6) (zeros on entry) with each pad's force N and torque N·m in
    its pad frame, ``masked`` (P, 6) with the wrench times ``mask``, and ``deform`` (P, R,
    R) float32 (zeros on entry) with its indentation map in mm times ``mask``. The first
    ``n`` contacts are read (MjData's contact and constraint arrays, flattened frames)."""
    res = grid_u.shape[1]
    scratch = np.zeros(deform.shape)  # float64: the largest patch per cell, m
    touched = np.zeros(len(sites), np.bool_)
    f6 = np.empty(6)
    world = np.empty(6)
    ft = np.empty(6)
    local = np.empty(3)
    for c in range(n):
        pad = of_geom[geom[c, 0]]
        sign = 1.0
        if pad < 0:  # the pad is geom 2, or no pad is in this contact
            pad = of_geom[geom[c, 1]]
            sign = -1.0
            if pad < 0:
                continue
        site = sites[pad]
        # the contact point in the pad frame: rotᵀ (p − site)
        for i in range(3):
            acc = 0.0
            for j in range(3):
                acc += site_xmat[site, 3 * j + i] * (pos[c, j] - site_xpos[site, j])
            local[i] = acc
        # force, torque in the contact frame (what mj_contactForce copies from the rows)
        adr = efc_address[c]
        for a in range(6):
            f6[a] = efc_force[adr + a] if adr >= 0 and a < dim[c] else 0.0
        # to world axes (frameᵀ f), the pad's side of the pair (sign), then to the pad frame
        for a in range(2):
            for i in range(3):
                acc = 0.0
                for j in range(3):
                    acc += frame[c, 3 * j + i] * f6[3 * a + j]
                world[3 * a + i] = acc * sign
        for a in range(2):
            for i in range(3):
                acc = 0.0
                for j in range(3):
                    acc += site_xmat[site, 3 * j + i] * world[3 * a + j]
                ft[3 * a + i] = acc
        # torque about the pad site: + local × force
        ft[3] += local[1] * ft[2] - local[2] * ft[1]
        ft[4] += local[2] * ft[0] - local[0] * ft[2]
        ft[5] += local[0] * ft[1] - local[1] * ft[0]
        for a in range(6):
            wrench[pad, a] += ft[a]
        # the indentation patch of this contact, the largest patch per cell
        depth = -dist[c]
        if depth > 0:
            touched[pad] = True
            a2 = max(radius[pad] * depth, cell2[pad])
            for i in range(res):
                du = grid_u[pad, i] - local[0]
                du2 = du * du
                for j in range(res):
                    dv = grid_v[pad, j] - local[1]
                    patch = depth * max(1.0 - (du2 + dv * dv) / a2, 0.0)
                    if patch > scratch[pad, i, j]:
                        scratch[pad, i, j] = patch
    for pad in range(len(sites)):
        for a in range(6):
            masked[pad, a] = wrench[pad, a] * mask[pad]
        if touched[pad]:
            for i in range(res):
                for j in range(res):
                    deform[pad, i, j] = np.float32(scratch[pad, i, j] * 1e3) * mask[pad]


@numba.njit(cache=True, nogil=True)
def force_terms(wrench, safe_force, force):
    """Each pad's force magnitude N, ‖wrench[:, :3]‖, into ``force`` (n,) float32, and
    Σ max(‖f‖ − ``safe_force``, 0) returned: numpy's `norm` and `sum` of them, with their
    order of additions (a row of three in turn; numpy's pairwise sum over the pads)."""
    n = wrench.shape[0]
    excess = np.empty(n)
    for p in range(n):
        mag = np.sqrt(
            (wrench[p, 0] * wrench[p, 0] + wrench[p, 1] * wrench[p, 1])
            + wrench[p, 2] * wrench[p, 2]
        )
        force[p] = np.float32(mag)
        excess[p] = max(mag - safe_force, 0.0)
    return _pairwise_sum(excess)


@numba.njit(cache=True, nogil=True)
def _pairwise_sum(a):
    """numpy's sum of a contiguous float64 array (its pairwise summation, n <= 128)."""
    n = len(a)
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[i]
        return res
    assert n <= 128  # numpy splits longer arrays in halves first
    r = a[:8].copy()
    top = n - n % 8
    for i in range(8, top, 8):
        for j in range(8):
            r[j] += a[i + j]
    res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
    for i in range(top, n):
        res += a[i]
    return res
