"""The env's per-step array work in compiled loops: the action's check and clip, and the
observation's state vector. Each gives numpy's numbers (a float32 cast, a clip, a count
are exact); as numpy expressions they cost a call of overhead each, here one call."""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def check_and_clip(action, low, high, out):
    """``out`` (n,) float64 = ``action`` clipped to [low, high]; returns how many entries
    were clipped, or -1 (``out`` unspecified) if some entry is NaN or infinite."""
    clipped = 0
    for i in range(len(action)):
        a = np.float64(action[i])
        if not np.isfinite(a):
            return -1
        c = min(max(a, low[i]), high[i])
        clipped += c != a
        out[i] = c
    return clipped


@numba.njit(cache=True, nogil=True)
def gather_state(qpos, qvel, site_xpos, site_xmat, q_ids, v_ids, sites, rot6d, out):
    """``out`` float32 = [qpos[q_ids], qvel[v_ids], then per EE site: position, the
    rotation matrix's entries ``rot6d`` (row-major: columns 0 and 1)]."""
    k = 0
    for i in q_ids:
        out[k] = qpos[i]
        k += 1
    for i in v_ids:
        out[k] = qvel[i]
        k += 1
    for s in sites:
        for i in range(3):
            out[k] = site_xpos[s, i]
            k += 1
        for e in rot6d:
            out[k] = site_xmat[s, e]
            k += 1
