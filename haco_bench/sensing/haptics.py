"""Fingertip wrench and pad deformation maps from MuJoCo contacts (pure functions).

Pad frame (one site per pad, made in ``sim/hand.py``): z = outward palmar normal of the
pad, x = along the digit toward the tip, y = z × x. A wrench is the force (N) and torque
(N·m, about the pad site) that the pad exerts on what it touches, so pressing an object
reads +Fz. Contacts are selected with numpy before ``mj_contactForce`` is called on the
pad contacts only (DESIGN §11: ≈0.75 ms instead of ≈2.1 ms for a Python loop).
"""

from __future__ import annotations

import mujoco
import numpy as np


def pad_contacts(data: mujoco.MjData, pad_of_geom: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Contacts touching a pad: (contact ids, pad index, +1 if the pad is geom1 else -1).

    `pad_of_geom` maps geom id -> pad index (0..9) or -1.
    """
    n = data.ncon
    if n == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, empty
    geoms = data.contact.geom[:n]  # (n, 2)
    p1, p2 = pad_of_geom[geoms[:, 0]], pad_of_geom[geoms[:, 1]]
    ids = np.flatnonzero((p1 >= 0) | (p2 >= 0))
    pad = np.where(p1[ids] >= 0, p1[ids], p2[ids])
    sign = np.where(p1[ids] >= 0, 1, -1)
    return ids, pad, sign


def fingertip_wrench(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    pad_of_geom: np.ndarray,
    pad_site_ids: np.ndarray,
) -> np.ndarray:
    """(n_pads, 6) force N + torque N·m that each pad exerts, in its pad frame."""
    n_pads = len(pad_site_ids)
    out = np.zeros((n_pads, 6))
    ids, pad, sign = pad_contacts(data, pad_of_geom)
    f6 = np.zeros(6)
    for cid, k, s in zip(ids, pad, sign):
        mujoco.mj_contactForce(model, data, int(cid), f6)
        frame = data.contact.frame[cid].reshape(3, 3)  # rows: normal (geom1->geom2), t1, t2
        # Contact-frame force acts on geom2; the pad pushes the other geom: + if pad is geom1.
        force_w = s * (frame.T @ f6[:3])
        torque_w = s * (frame.T @ f6[3:])
        site = pad_site_ids[k]
        rot = data.site_xmat[site].reshape(3, 3)
        arm = data.contact.pos[cid] - data.site_xpos[site]
        out[k, :3] += rot.T @ force_w
        out[k, 3:] += rot.T @ (torque_w + np.cross(arm, force_w))
    return out


def pad_grid(half_length_m: float, half_width_m: float, res: int) -> tuple[np.ndarray, np.ndarray]:
    """Cell centres (u along the pad x, v along pad y) of a res x res grid, in metres."""
    u = (np.arange(res) + 0.5) / res * 2 * half_length_m - half_length_m
    v = (np.arange(res) + 0.5) / res * 2 * half_width_m - half_width_m
    return u, v


def deformation_map(
    points_m: np.ndarray, depths_m: np.ndarray, pad_radius_m: float,
    u: np.ndarray, v: np.ndarray,
) -> np.ndarray:
    """(R, R) pad indentation in mm from contact points (k, 2) in the pad's (x, y) plane.

    Each contact of depth δ is splatted as a Hertz-like patch of radius a = sqrt(r_pad δ)
    (at least one cell), height δ at its centre; overlapping patches take the maximum.
    """  # fmt: skip
    grid = np.zeros((len(u), len(v)))
    cell = max(u[1] - u[0], v[1] - v[0]) if len(u) > 1 else 1e-3
    for (x, y), depth in zip(points_m, depths_m):
        if depth <= 0:
            continue
        a = max(np.sqrt(pad_radius_m * depth), cell)
        rho2 = (u[:, None] - x) ** 2 + (v[None, :] - y) ** 2
        patch = depth * np.clip(1.0 - rho2 / a**2, 0.0, None)
        np.maximum(grid, patch, out=grid)
    return grid * 1e3


def deformation_maps(
    data: mujoco.MjData, pad_of_geom: np.ndarray, pad_site_ids: np.ndarray,
    pad_half_length_m: np.ndarray, pad_radius_m: np.ndarray, res: int,
) -> np.ndarray:
    """(n_pads, R, R) indentation maps (mm) of every pad from the current contacts."""
    n_pads = len(pad_site_ids)
    maps = np.zeros((n_pads, res, res))
    ids, pad, _ = pad_contacts(data, pad_of_geom)
    for k in np.unique(pad):
        sel = ids[pad == k]
        depth = -data.contact.dist[sel]
        if not np.any(depth > 0):
            continue
        site = pad_site_ids[k]
        rot = data.site_xmat[site].reshape(3, 3)
        local = (data.contact.pos[sel] - data.site_xpos[site]) @ rot  # (k, 3) in pad frame
        u, v = pad_grid(pad_half_length_m[k], pad_radius_m[k], res)
        maps[k] = deformation_map(local[:, :2], depth, pad_radius_m[k], u, v)
    return maps
