"""Camera-pose accuracy: position and rotation errors against reference poses, and the
similarity transform that brings a model-frame reconstruction (SfM) onto them."""

from __future__ import annotations

import numpy as np


def umeyama(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(scale s, rotation R (3, 3), translation t (3,)) minimizing |dst - (s R src + t)|^2
    over (N, 3) point pairs (Umeyama 1991)."""
    src, dst = np.asarray(src, float), np.asarray(dst, float)
    if len(src) < 3:
        raise ValueError("a similarity transform needs at least 3 point pairs")
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    cov = b.T @ a / len(src)
    u, d, vt = np.linalg.svd(cov)
    sign = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2, 2] = -1
    rot = u @ sign @ vt
    scale = float(np.trace(np.diag(d) @ sign) / (a * a).sum(1).mean())
    return scale, rot, mu_d - scale * rot @ mu_s


def pose_similarity(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(scale s, rotation R, translation t) that bring (N, 4, 4) camera-to-world poses ``src``
    onto ``dst``: R is the chordal mean of the cameras' relative rotations, s and t the least
    squares fit of the centres. Unlike :func:`umeyama` on the centres alone, this holds when
    the centres lie on a line (photos taken walking down a street), about which the centres
    leave the rotation free."""
    src, dst = np.asarray(src, float), np.asarray(dst, float)
    if len(src) < 2:
        raise ValueError("a similarity transform of poses needs at least 2 of them")
    u, _, vt = np.linalg.svd(np.einsum("nij,nkj->ik", dst[:, :3, :3], src[:, :3, :3]))
    sign = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    rot = u @ sign @ vt
    a, b = src[:, :3, 3] @ rot.T, dst[:, :3, 3]
    a0, b0 = a - a.mean(0), b - b.mean(0)
    scale = float((a0 * b0).sum() / max((a0 * a0).sum(), 1e-300))
    return scale, rot, b.mean(0) - scale * a.mean(0)


def apply_similarity(poses: np.ndarray, scale: float, rot: np.ndarray, trans: np.ndarray) -> np.ndarray:
    """(N, 4, 4) camera-to-world poses moved by x -> s R x + t (the camera axes turn by R)."""
    out = np.array(poses, dtype=float, copy=True)
    out[:, :3, :3] = rot @ out[:, :3, :3]
    out[:, :3, 3] = (scale * (rot @ out[:, :3, 3].T)).T + trans
    return out


def pose_errors(estimated: np.ndarray, reference: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N,) position errors (same unit as the poses) and (N,) rotation errors in degrees of
    (N, 4, 4) camera-to-world poses."""
    estimated, reference = np.asarray(estimated, float), np.asarray(reference, float)
    dpos = np.linalg.norm(estimated[:, :3, 3] - reference[:, :3, 3], axis=1)
    return dpos, rotation_angle_deg(estimated[:, :3, :3], reference[:, :3, :3])


def rotation_angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,) geodesic angle in degrees, in [0, 180], between rotations a (N, 3, 3) and b (N, 3, 3).
    atan2 of the skew part and the trace, not arccos of the trace: arccos loses half the digits
    near 0, where a float32 pose would read as hundredths of a degree off a perfect match."""
    rel = np.einsum("nji,njk->nik", a, b)
    sin = 0.5 * np.linalg.norm(
        np.stack([rel[:, 2, 1] - rel[:, 1, 2], rel[:, 0, 2] - rel[:, 2, 0], rel[:, 1, 0] - rel[:, 0, 1]], axis=-1),
        axis=-1,
    )
    cos = 0.5 * (np.trace(rel, axis1=1, axis2=2) - 1.0)
    return np.degrees(np.arctan2(sin, cos))
