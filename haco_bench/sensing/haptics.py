"""Fingertip wrench and pad deformation maps from MuJoCo contacts (pure functions).

Pad frame (one site per pad, made in ``sim/hand.py``): z = outward palmar normal of the
pad, x = along the digit toward the tip, y = z × x. A wrench is the force (N) and torque
(N·m, about the pad site) that the pad exerts on what it touches, so pressing an object
reads +Fz. Pad contacts are selected with numpy and their forces gathered at once
(``sim.contacts``), with no Python loop over pads or contacts.
"""

from __future__ import annotations

import mujoco
import numpy as np

from haco_bench.sim.contacts import contact_forces


def pad_contacts(
    data: mujoco.MjData, pad_of_geom: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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
    contacts: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """(n_pads, 6) force N + torque N·m that each pad exerts, in its pad frame.
    ``contacts``: `pad_contacts` of this state, if already found."""
    out = np.zeros((len(pad_site_ids), 6))
    ids, pad, sign = pad_contacts(data, pad_of_geom) if contacts is None else contacts
    if ids.size == 0:
        return out
    f6 = contact_forces(model, data, ids)
    frame = data.contact.frame[ids].reshape(-1, 3, 3)  # rows: normal (geom1->geom2), t1, t2
    # Contact-frame force acts on geom2; the pad pushes the other geom: + if pad is geom1.
    force_w = sign[:, None] * np.einsum("kji,kj->ki", frame, f6[:, :3])
    torque_w = sign[:, None] * np.einsum("kji,kj->ki", frame, f6[:, 3:])
    sites = pad_site_ids[pad]
    rot = data.site_xmat[sites].reshape(-1, 3, 3)
    arm = data.contact.pos[ids] - data.site_xpos[sites]
    torque_w += _cross(arm, force_w)
    local = np.concatenate(
        [np.einsum("kji,kj->ki", rot, force_w), np.einsum("kji,kj->ki", rot, torque_w)], axis=1
    )
    np.add.at(out, pad, local)
    return out


def pad_grid(
    half_length_m: float | np.ndarray, half_width_m: float | np.ndarray, res: int
) -> tuple[np.ndarray, np.ndarray]:
    """Cell centres (u along the pad x, v along pad y) of a res x res grid, in metres; with
    (k, 1) half sizes, the (k, R) grids of k pads."""
    u = (np.arange(res) + 0.5) / res * 2 * half_length_m - half_length_m
    v = (np.arange(res) + 0.5) / res * 2 * half_width_m - half_width_m
    return u, v


def deformation_map(
    points_m: np.ndarray,
    depths_m: np.ndarray,
    pad_radius_m: float,
    u: np.ndarray,
    v: np.ndarray,
) -> np.ndarray:
    """(R, R) pad indentation in mm from contact points (k, 2) in the pad's (x, y) plane.

    Each contact of depth δ is splatted as a Hertz-like patch of radius a = sqrt(r_pad δ)
    (at least one cell), height δ at its centre; overlapping patches take the maximum.
    """  # fmt: skip
    points_m, depths_m = np.asarray(points_m, float).reshape(-1, 2), np.asarray(depths_m, float)
    keep = depths_m > 0
    if not np.any(keep):
        return np.zeros((len(u), len(v)))
    pts, depth = points_m[keep], depths_m[keep]
    cell = max(u[1] - u[0], v[1] - v[0]) if len(u) > 1 else 1e-3
    a2 = np.maximum(pad_radius_m * depth, cell**2)  # (k,) patch radius squared
    rho2 = (u[None, :, None] - pts[:, 0, None, None]) ** 2 + (
        v[None, None, :] - pts[:, 1, None, None]
    ) ** 2
    patch = depth[:, None, None] * np.clip(1.0 - rho2 / a2[:, None, None], 0.0, None)
    return patch.max(axis=0) * 1e3


def deformation_maps(
    data: mujoco.MjData,
    pad_of_geom: np.ndarray,
    pad_site_ids: np.ndarray,
    pad_half_length_m: np.ndarray,
    pad_radius_m: np.ndarray,
    res: int,
    contacts: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """(n_pads, R, R) indentation maps (mm) of every pad from the current contacts.
    ``contacts``: `pad_contacts` of this state, if already found."""
    maps = np.zeros((len(pad_site_ids), res, res))
    ids, pad, _ = pad_contacts(data, pad_of_geom) if contacts is None else contacts
    depth = -data.contact.dist[ids]
    keep = depth > 0
    if not np.any(keep):
        return maps
    ids, pad, depth = ids[keep], pad[keep], depth[keep]
    sites = pad_site_ids[pad]
    rot = data.site_xmat[sites].reshape(-1, 3, 3)
    local = np.einsum("kji,kj->ki", rot, data.contact.pos[ids] - data.site_xpos[sites])
    # each contact's pad grid, (k, R)
    u, v = pad_grid(pad_half_length_m[pad][:, None], pad_radius_m[pad][:, None], res)
    cell = np.maximum(u[:, 1] - u[:, 0], v[:, 1] - v[:, 0])
    a2 = np.maximum(pad_radius_m[pad] * depth, cell**2)
    rho2 = (u[:, :, None] - local[:, 0, None, None]) ** 2 + (
        v[:, None, :] - local[:, 1, None, None]
    ) ** 2
    patch = depth[:, None, None] * np.maximum(1.0 - rho2 / a2[:, None, None], 0.0)
    # the largest patch per pad: a loop over the few contacts measured 4x faster than
    # np.maximum.at or a sorted reduceat (a max is exact, so all give the same numbers)
    for k, p in enumerate(pad.tolist()):
        np.maximum(maps[p], patch[k], out=maps[p])
    return maps * 1e3


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise a × b of (k, 3) arrays: `np.cross`'s numbers without its axis handling."""
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out
