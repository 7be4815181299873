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
    a0, a1, a2, b0, b1, b2 = np.asarray(r6, dtype=np.float64).tolist()
    na = (a0 * a0 + a1 * a1 + a2 * a2) ** 0.5
    if na < eps:
        return None
    x0, x1, x2 = a0 / na, a1 / na, a2 / na
    dot = x0 * b0 + x1 * b1 + x2 * b2
    b0, b1, b2 = b0 - x0 * dot, b1 - x1 * dot, b2 - x2 * dot
    nb = (b0 * b0 + b1 * b1 + b2 * b2) ** 0.5
    if nb < eps:
        return None
    y0, y1, y2 = b0 / nb, b1 / nb, b2 / nb
    z = (x1 * y2 - x2 * y1, x2 * y0 - x0 * y2, x0 * y1 - x1 * y0)
    return np.array([[x0, y0, z[0]], [x1, y1, z[1]], [x2, y2, z[2]]])
