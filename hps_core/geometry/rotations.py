"""Quaternion and axis-angle conventions at the product's edges, in plain numpy.

Files hold quaternions as (w, x, y, z), as Xsens MVNX and the HPS pose JSON do; scipy
and roma work in (x, y, z, w). These functions are the one place that converts. They
need numpy only, so that Blender's side (a Blender whose Python has numpy and nothing
else) can use them; scipy's ``Rotation`` gives the same numbers (the tests check it).
"""

from __future__ import annotations

import numpy as np


def wxyz_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices of (..., 4) w, x, y, z quaternions (normalised here)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - z * w)
    out[..., 0, 2] = 2 * (x * z + y * w)
    out[..., 1, 0] = 2 * (x * y + z * w)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - x * w)
    out[..., 2, 0] = 2 * (x * z - y * w)
    out[..., 2, 1] = 2 * (y * z + x * w)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def matrix_to_wxyz(matrices: np.ndarray) -> np.ndarray:
    """(..., 4) w, x, y, z unit quaternions, w >= 0 (as MVN writes them), of (..., 3, 3) rotations.

    Shepperd's method: the quaternion is built from whichever of w, x, y, z is largest,
    so no division comes near zero (scipy's ``Rotation.from_matrix`` does the same)."""
    m = np.asarray(matrices, dtype=np.float64)
    flat = m.reshape(-1, 3, 3)
    diag = np.stack([flat[:, 0, 0], flat[:, 1, 1], flat[:, 2, 2]], axis=1)
    trace = diag.sum(axis=1)
    choice = np.argmax(np.concatenate([diag, trace[:, None]], axis=1), axis=1)
    q = np.empty((len(flat), 4))  # x, y, z, w here; reordered at the end
    for i in range(3):  # the largest component is x, y or z
        rows = choice == i
        j, k = (i + 1) % 3, (i + 2) % 3
        f = flat[rows]
        q[rows, i] = 1 - trace[rows] + 2 * f[:, i, i]
        q[rows, j] = f[:, j, i] + f[:, i, j]
        q[rows, k] = f[:, k, i] + f[:, i, k]
        q[rows, 3] = f[:, k, j] - f[:, j, k]
    rows = choice == 3  # the largest component is w
    f = flat[rows]
    q[rows, 0] = f[:, 2, 1] - f[:, 1, 2]
    q[rows, 1] = f[:, 0, 2] - f[:, 2, 0]
    q[rows, 2] = f[:, 1, 0] - f[:, 0, 1]
    q[rows, 3] = 1 + trace[rows]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q = q[:, [3, 0, 1, 2]]
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    return q.reshape(m.shape[:-2] + (4,))


def rotvec_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices of (..., 3) axis-angle vectors (Rodrigues' formula,
    with its series near zero, so that tiny angles keep their digits)."""
    r = np.asarray(rotvec, dtype=np.float64)
    theta2 = np.sum(r * r, axis=-1)
    theta = np.sqrt(theta2)
    small = theta < 1e-4
    safe = np.where(small, 1.0, theta)
    # sin(t)/t and (1 - cos(t))/t^2, by their Taylor series below 1e-4 rad.
    a = np.where(small, 1 - theta2 / 6 + theta2 * theta2 / 120, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta2 / 24 + theta2 * theta2 / 720, (1 - np.cos(safe)) / (safe * safe))
    x, y, z = np.moveaxis(r, -1, 0)
    out = np.empty(r.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - b * (y * y + z * z)
    out[..., 0, 1] = b * x * y - a * z
    out[..., 0, 2] = b * x * z + a * y
    out[..., 1, 0] = b * x * y + a * z
    out[..., 1, 1] = 1 - b * (x * x + z * z)
    out[..., 1, 2] = b * y * z - a * x
    out[..., 2, 0] = b * x * z - a * y
    out[..., 2, 1] = b * y * z + a * x
    out[..., 2, 2] = 1 - b * (x * x + y * y)
    return out


def matrix_to_rotvec(matrices: np.ndarray) -> np.ndarray:
    """(..., 3) axis-angle vectors, angles in [0, pi], of (..., 3, 3) rotations."""
    q = matrix_to_wxyz(matrices)  # w >= 0
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1)
    angle = 2.0 * np.arctan2(s, q[..., 0])
    # angle / sin(angle / 2); where the angle is tiny (w is then 1), its limit 2 / w.
    scale = np.where(s < 1e-8, 2.0 / np.maximum(q[..., 0], 0.5), angle / np.maximum(s, 1e-300))
    return v * scale[..., None]
