"""Quaternion conventions at the product's edges.

Files hold quaternions as (w, x, y, z), as Xsens MVNX and the HPS pose JSON do; scipy
and roma work in (x, y, z, w). These two functions are the one place that converts.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def wxyz_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices of (..., 4) w, x, y, z quaternions (normalised here)."""
    flat = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    return Rotation.from_quat(flat[:, [1, 2, 3, 0]]).as_matrix().reshape(np.shape(q)[:-1] + (3, 3))


def matrix_to_wxyz(matrices: np.ndarray) -> np.ndarray:
    """(..., 4) w, x, y, z unit quaternions, w >= 0 (as MVN writes them), of (..., 3, 3) rotations."""
    m = np.asarray(matrices, dtype=np.float64)
    q = Rotation.from_matrix(m.reshape(-1, 3, 3)).as_quat()[:, [3, 0, 1, 2]]
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    return q.reshape(m.shape[:-2] + (4,))
