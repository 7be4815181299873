"""MuJoCo's C functions, callable from compiled (numba) kernels.

The Python bindings cost a call of overhead each (argument checks, array buffers); a
kernel that needs a dozen small MuJoCo calls a step (the IK's Jacobians and quaternion
errors) makes them here directly, in the same library the bindings load, so the numbers
are the same to the bit. A kernel gets a model and data as their addresses
(``model._address``, ``data._address``; the caller keeps the objects alive) and arrays as
``a.ctypes.data`` of C-contiguous float64 arrays. Pointers are declared as 64-bit
integers, which is how the x86-64 and AArch64 calling conventions pass them.

The symbols are resolved by name when a kernel is compiled or loaded from numba's cache,
so the library is loaded for symbol lookup first, at import; a library or symbol that is
not there is an ImportError then, not a crash later.
"""

from __future__ import annotations

import pathlib

import llvmlite.binding
import mujoco
from numba import types

_PACKAGE = pathlib.Path(mujoco.__file__).parent
_LIBRARY = [p for pattern in ("libmujoco.so*", "libmujoco*.dylib", "mujoco.dll")
            for p in sorted(_PACKAGE.glob(pattern))]  # fmt: skip
if not _LIBRARY:
    raise ImportError(
        f"haco_bench.sim.mjc: no MuJoCo library (libmujoco.so*, libmujoco*.dylib, mujoco.dll) "
        f"in {_PACKAGE}"
    )
llvmlite.binding.load_library_permanently(str(_LIBRARY[0]))

_P, _INT = types.intp, types.int32  # a pointer, an int
_VOID = types.void

mj_kinematics = types.ExternalFunction("mj_kinematics", _VOID(_P, _P))
mj_comPos = types.ExternalFunction("mj_comPos", _VOID(_P, _P))
# (m, d, jacp, jacr, site): jacp, jacr (3, nv) each
mj_jacSite = types.ExternalFunction("mj_jacSite", _VOID(_P, _P, _P, _P, _INT))
# (m, d, jacp, jacr or 0, point (3,), body)
mj_jac = types.ExternalFunction("mj_jac", _VOID(_P, _P, _P, _P, _P, _INT))
mju_mat2Quat = types.ExternalFunction("mju_mat2Quat", _VOID(_P, _P))  # (quat (4,), mat (9,))
mju_subQuat = types.ExternalFunction("mju_subQuat", _VOID(_P, _P, _P))  # (res (3,), qa, qb)
# (res (3,), mat (9,), vec (3,))
mju_mulMatVec3 = types.ExternalFunction("mju_mulMatVec3", _VOID(_P, _P, _P))

_UNRESOLVED = [
    f.symbol
    for f in (
        mj_kinematics,
        mj_comPos,
        mj_jacSite,
        mj_jac,
        mju_mat2Quat,
        mju_subQuat,
        mju_mulMatVec3,
    )
    if not llvmlite.binding.address_of_symbol(f.symbol)
]
if _UNRESOLVED:
    raise ImportError(f"haco_bench.sim.mjc: {_LIBRARY[0]} lacks {_UNRESOLVED}")
