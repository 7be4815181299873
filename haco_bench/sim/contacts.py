"""Contact forces of many contacts at once, equal bit for bit to `mujoco.mj_contactForce`.

With an elliptic friction cone (every HACo task) a contact's constraint rows hold its
force in the contact frame (normal, then tangential and torsional), which is what
`mj_contactForce` copies; a gather over those rows gives the same numbers without one
Python call per contact. With a pyramidal cone the forces are decoded by MuJoCo, one call
per contact.
"""

from __future__ import annotations

import mujoco
import numpy as np

_AXES = np.arange(6)


def contact_forces(model: mujoco.MjModel, data: mujoco.MjData, ids: np.ndarray) -> np.ndarray:
    """(k, 6) force N and torque N·m in the contact frame of the contacts ``ids`` (what
    `mj_contactForce` writes for each; zero for a contact excluded from the solver)."""
    ids = np.asarray(ids, dtype=np.int64)
    out = np.zeros((ids.size, 6))
    if ids.size == 0:
        return out
    if model.opt.cone != mujoco.mjtCone.mjCONE_ELLIPTIC:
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
    if model.opt.cone != mujoco.mjtCone.mjCONE_ELLIPTIC:
        return contact_forces(model, data, ids)[:, 0]
    adr = data.contact.efc_address[ids]
    out = np.zeros(ids.size)
    live = adr >= 0
    out[live] = data.efc_force[adr[live]]
    return out
