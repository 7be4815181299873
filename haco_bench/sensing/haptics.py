"""Fingertip wrench and pad deformation maps from MuJoCo contacts (pure functions).

Pad frame (one site per pad, made in ``sim/hand.py``): z = outward palmar normal of the
pad, x = along the digit toward the tip, y = z × x. A wrench is the force (N) and torque
(N·m, about the pad site) that the pad exerts on what it touches, so pressing an object
reads +Fz. Pad contacts are selected with numpy and their forces gathered at once
(``sim.contacts``), with no Python loop over pads or contacts. `pad_readings`, what the
env reads each step, computes both channels in one compiled pass (``pad_kernel``) that
gives these functions' numbers bit for bit.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import mujoco
import numpy as np

from haco_bench.sensing.pad_kernel import pad_readings_kernel
from haco_bench.sim.contacts import contact_forces, is_elliptic

# Levi-Civita symbol: a × b = ε_ijk a_j b_k, one einsum over many rows
_EPS = np.zeros((3, 3, 3))
_EPS[0, 1, 2] = _EPS[1, 2, 0] = _EPS[2, 0, 1] = 1.0
_EPS[0, 2, 1] = _EPS[2, 1, 0] = _EPS[1, 0, 2] = -1.0


@dataclasses.dataclass(frozen=True, eq=False)
class Pads:
    """The sensing pads of a compiled model: ``of_geom`` maps geom id -> pad index or -1,
    ``sites`` the pad frames (site ids), and each pad's half length (with its caps) and
    radius, m."""

    of_geom: np.ndarray
    sites: np.ndarray
    half_length: np.ndarray
    radius: np.ndarray

    @functools.cache  # noqa: B019 (a Pads lives as long as its model's sensors)
    def grids(self, res: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Each pad's deformation grid: cell centres u (n, R), v (n, R) and cell² (n,)."""
        u, v = pad_grid(self.half_length[:, None], self.radius[:, None], res)
        cell = (
            np.maximum(u[:, 1] - u[:, 0], v[:, 1] - v[:, 0])
            if res > 1
            else np.full(len(self.sites), 1e-3)
        )
        return u, v, cell**2


class PadContacts(NamedTuple):
    """The contacts touching a pad in one state: contact ids (k,), pad index (k,), +1 if the
    pad is geom1 else -1, each pad frame's rotation (k, 3, 3) and each contact point in its
    pad frame (k, 3), m."""

    ids: np.ndarray
    pad: np.ndarray
    sign: np.ndarray
    rot: np.ndarray
    local: np.ndarray


def pad_contacts(data: mujoco.MjData, pads: Pads) -> PadContacts:
    """The contacts of `data` that touch one of `pads` (a pad touching a pad counts for the
    pad that is geom1)."""
    n = data.ncon
    con = data.contact
    pg = pads.of_geom[con.geom[:n]]  # (n, 2)
    ids = np.flatnonzero(pg.max(axis=1) >= 0)
    if ids.size == 0:
        empty = np.zeros(0, dtype=np.int64)
        return PadContacts(empty, empty, empty, np.zeros((0, 3, 3)), np.zeros((0, 3)))
    first = pg[ids, 0]
    pad = np.where(first >= 0, first, pg[ids, 1])
    sites = pads.sites[pad]
    rot = data.site_xmat[sites].reshape(-1, 3, 3)
    local = np.einsum("kji,kj->ki", rot, con.pos[ids] - data.site_xpos[sites])
    return PadContacts(ids, pad, np.where(first >= 0, 1, -1), rot, local)


def fingertip_wrench(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    pads: Pads,
    contacts: PadContacts | None = None,
) -> np.ndarray:
    """(n_pads, 6) force N + torque N·m that each pad exerts, in its pad frame.
    ``contacts``: `pad_contacts` of this state, if already found."""
    out = np.zeros((len(pads.sites), 6))
    ids, pad, sign, rot, local = pad_contacts(data, pads) if contacts is None else contacts
    if ids.size == 0:
        return out
    f6 = contact_forces(model, data, ids).reshape(-1, 2, 3)  # force, torque; contact frame
    frame = data.contact.frame[ids].reshape(-1, 3, 3)  # rows: normal (geom1->geom2), t1, t2
    # Contact-frame force acts on geom2; the pad pushes the other geom: + if pad is geom1.
    world = np.einsum("kji,kaj->kai", frame, f6) * sign[:, None, None]
    ft = np.einsum("kji,kaj->kai", rot, world)  # pad frame
    ft[:, 1] += np.einsum("ijk,nj,nk->ni", _EPS, local, ft[:, 0])  # + arm × force
    np.add.at(out, pad, ft.reshape(-1, 6))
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
    data: mujoco.MjData, pads: Pads, res: int, contacts: PadContacts | None = None
) -> np.ndarray:
    """(n_pads, R, R) indentation maps (mm) of every pad from the current contacts.
    ``contacts``: `pad_contacts` of this state, if already found."""
    maps = np.zeros((len(pads.sites), res, res))
    ids, pad, _, _, local = pad_contacts(data, pads) if contacts is None else contacts
    depth = -data.contact.dist[ids]
    keep = depth > 0
    if not keep.any():
        return maps
    if not keep.all():
        pad, depth, local = pad[keep], depth[keep], local[keep]
    grid_u, grid_v, cell2 = pads.grids(res)
    u, v = grid_u[pad], grid_v[pad]  # each contact's pad grid, (k, R)
    a2 = np.maximum(pads.radius[pad] * depth, cell2[pad])
    rho2 = (u[:, :, None] - local[:, 0, None, None]) ** 2 + (
        v[:, None, :] - local[:, 1, None, None]
    ) ** 2
    patch = depth[:, None, None] * np.maximum(1.0 - rho2 / a2[:, None, None], 0.0)
    # the largest patch per pad: a loop over the few contacts measured 4x faster than
    # np.maximum.at or a sorted reduceat (a max is exact, so all give the same numbers)
    for k, p in enumerate(pad.tolist()):
        np.maximum(maps[p], patch[k], out=maps[p])
    return maps * 1e3


def pad_readings(
    model: mujoco.MjModel, data: mujoco.MjData, pads: Pads, res: int, mask: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`fingertip_wrench` (n_pads, 6), the same times ``mask`` (n_pads,) float32, and
    `deformation_maps` (n_pads, R, R) as float32 times ``mask``, in one compiled pass
    (elliptic cones; the numpy functions otherwise)."""
    n = len(pads.sites)
    if not is_elliptic(model):
        contacts = pad_contacts(data, pads)
        wrench = fingertip_wrench(model, data, pads, contacts)
        deform = deformation_maps(data, pads, res, contacts).astype(np.float32)
        deform *= mask[:, None, None]
        return wrench, wrench * mask[:, None], deform
    u, v, cell2 = pads.grids(res)
    wrench, masked = np.zeros((n, 6)), np.empty((n, 6))
    deform = np.zeros((n, res, res), np.float32)
    con = data.contact
    pad_readings_kernel(
        data.ncon, con.geom, con.dist, con.pos, con.frame, con.efc_address, con.dim,
        data.efc_force, data.site_xpos, data.site_xmat, pads.of_geom, pads.sites,
        pads.radius, u, v, cell2, mask, wrench, deform, masked,
    )  # fmt: skip
    return wrench, masked, deform
