"""Contact forces of many contacts at once, equal bit for bit to `mujoco.mj_contactForce`.

With an elliptic friction cone (every HACo task) a contact's constraint rows hold its
force in the contact frame (normal, then tangential and torsional), which is what
`mj_contactForce` copies; a gather over those rows gives the same numbers without one
Python call per contact. With a pyramidal cone the forces are decoded by MuJoCo, one call
per contact. The compiled scans below serve the task checks: one pass over the contacts
in place of a dozen numpy calls per step.
"""

from __future__ import annotations

import mujoco
import numba
import numpy as np

_AXES = np.arange(6)
_ELLIPTIC = int(mujoco.mjtCone.mjCONE_ELLIPTIC)  # an int compares ≈3 µs faster than the enum


def is_elliptic(model: mujoco.MjModel) -> bool:
    """``model`` has the elliptic friction cone (its contact rows hold contact-frame forces)."""
    return model.opt.cone == _ELLIPTIC


def contact_forces(model: mujoco.MjModel, data: mujoco.MjData, ids: np.ndarray) -> np.ndarray:
    """(k, 6) force N and torque N·m in the contact frame of the contacts ``ids`` (what
    `mj_contactForce` writes for each; zero for a contact excluded from the solver)."""
    ids = np.asarray(ids, dtype=np.int64)
    out = np.zeros((ids.size, 6))
    if ids.size == 0:
        return out
    if not is_elliptic(model):
        for row, cid in enumerate(ids):
            mujoco.mj_contactForce(model, data, int(cid), out[row])
        return out
    con = data.contact
    adr, dim = con.efc_address[ids], con.dim[ids]
    rows = (adr >= 0)[:, None] & (_AXES < dim[:, None])  # (k, 6): the rows each one has
    out[rows] = data.efc_force[(adr[:, None] + _AXES)[rows]]
    return out


def normal_forces(model: mujoco.MjModel, data: mujoco.MjData, ids: np.ndarray) -> np.ndarray:
    """(k,) normal force N of the contacts ``ids`` (`mj_contactForce`'s first entry)."""
    ids = np.asarray(ids, dtype=np.int64)
    if not is_elliptic(model):
        return contact_forces(model, data, ids)[:, 0]
    adr = data.contact.efc_address[ids]
    out = np.zeros(ids.size)
    live = adr >= 0
    out[live] = data.efc_force[adr[live]]
    return out


def require_elliptic(model: mujoco.MjModel, reader: str) -> None:
    """Raise unless ``model`` has the elliptic friction cone, whose constraint rows hold a
    contact's force in its contact frame: what ``reader`` (a compiled scan) reads."""
    if not is_elliptic(model):
        raise ValueError(
            f"{reader} reads elliptic-cone contact rows; this model's cone is pyramidal"
        )


def all_normal_forces(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """(ncon,) normal force N of every active contact, in contact order (`normal_forces`
    of all of them)."""
    n = data.ncon
    if not is_elliptic(model):
        return normal_forces(model, data, np.arange(n))
    out = np.empty(n)
    _gather_normals(n, data.contact.efc_address, data.efc_force, out)
    return out


@numba.njit(cache=True, nogil=True)
def _gather_normals(n, efc_address, efc_force, out):
    for c in range(n):
        adr = efc_address[c]
        out[c] = efc_force[adr] if adr >= 0 else 0.0


@numba.njit(cache=True, nogil=True)
def grouped_forces(n, geom, force, group_of_geom, other_geom, out):
    """Add to ``out`` (groups,) the ``force`` (ncon,) of each contact between a geom of a
    group (``group_of_geom`` (ngeom,), -1 for none) and one of ``other_geom`` ((ngeom,)
    bool), in contact order."""
    for c in range(n):
        g1, g2 = geom[c, 0], geom[c, 1]
        if group_of_geom[g1] >= 0 and other_geom[g2]:
            out[group_of_geom[g1]] += force[c]
        elif group_of_geom[g2] >= 0 and other_geom[g1]:
            out[group_of_geom[g2]] += force[c]


@numba.njit(cache=True, nogil=True)
def sets_touch(n, geom, first, second):
    """Some of the first ``n`` contacts is between a geom of ``first`` and one of
    ``second`` ((ngeom,) bool masks), either way round."""
    for c in range(n):
        g1, g2 = geom[c, 0], geom[c, 1]
        if (first[g1] and second[g2]) or (first[g2] and second[g1]):
            return True
    return False
