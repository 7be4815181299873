"""6-D rotation representation (first two columns of the rotation matrix, Zhou et al. 2019)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt


def mat_to_rot6d(mat: npt.ArrayLike) -> np.ndarray:
    """(3, 3) rotation matrix -> (6,) [column 0, column 1]."""
    m = np.asarray(mat, dtype=np.float64).reshape(3, 3)
    return np.concatenate([m[:, 0], m[:, 1]])


def rot6d_to_mat(r6: npt.ArrayLike, eps: float = 1e-6) -> np.ndarray | None:
    """(6,) -> (3, 3) by Gram-Schmidt; None when the two columns are degenerate."""
    r = np.asarray(r6, dtype=np.float64)
    a, b = r[:3], r[3:]
    na = np.linalg.norm(a)
    if na < eps:
        return None
    x = a / na
    b = b - x * (x @ b)
    nb = np.linalg.norm(b)
    if nb < eps:
        return None
    y = b / nb
    return np.column_stack([x, y, np.cross(x, y)])
