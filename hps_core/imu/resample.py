"""Resampling IMU-rate motion onto video frame times.

Rotations are interpolated by slerp (shortest arc), translations linearly, and
flags take the nearest sample. Target times outside the recording are marked
invalid and hold the nearest end sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation


def slerp(q0: np.ndarray, q1: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Shortest-arc slerp of unit quaternions (..., 4) (x, y, z, w) by alpha (...,)."""
    dot = np.sum(q0 * q1, axis=-1)
    q1 = np.where(dot[..., None] < 0, -q1, q1)
    dot = np.abs(dot).clip(max=1.0)
    theta = np.arccos(dot)
    sin = np.sin(theta)
    small = sin < 1e-8
    safe = np.where(small, 1.0, sin)
    w0 = np.where(small, 1.0 - alpha, np.sin((1.0 - alpha) * theta) / safe)
    w1 = np.where(small, alpha, np.sin(alpha * theta) / safe)
    q = w0[..., None] * q0 + w1[..., None] * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


@dataclass
class Resampled:
    pose: np.ndarray  # (F, 24, 3) axis-angle
    trans: np.ndarray  # (F, 3)
    flags: np.ndarray | None  # (F, K) nearest-sample flags
    valid: np.ndarray  # (F,) target time inside the source's time span
    source_index: np.ndarray  # (F,) fractional source sample index of each target


def resample_motion(
    source_times: np.ndarray,
    pose: np.ndarray,
    trans: np.ndarray,
    target_times: np.ndarray,
    flags: np.ndarray | None = None,
) -> Resampled:
    """Resample (T, 24, 3) ``pose``, (T, 3) ``trans`` and optional (T, K) ``flags``
    sampled at increasing ``source_times`` (T,) onto ``target_times`` (F,)."""
    source_times = np.asarray(source_times, dtype=np.float64)
    target_times = np.asarray(target_times, dtype=np.float64)
    if len(source_times) < 2:
        raise ValueError("resampling needs at least two source samples")
    if np.any(np.diff(source_times) <= 0):
        raise ValueError("source times must increase strictly")
    valid = (target_times >= source_times[0]) & (target_times <= source_times[-1])
    t = target_times.clip(source_times[0], source_times[-1])
    i1 = np.searchsorted(source_times, t, side="right").clip(1, len(source_times) - 1)
    i0 = i1 - 1
    alpha = (t - source_times[i0]) / (source_times[i1] - source_times[i0])

    n_joints = pose.shape[1]
    quats = Rotation.from_rotvec(pose.reshape(-1, 3)).as_quat().reshape(len(pose), n_joints, 4)
    q = slerp(quats[i0], quats[i1], np.repeat(alpha[:, None], n_joints, axis=1))
    out_pose = Rotation.from_quat(q.reshape(-1, 4)).as_rotvec().reshape(len(t), n_joints, 3)
    out_trans = trans[i0] + alpha[:, None] * (trans[i1] - trans[i0])
    out_flags = None
    if flags is not None:
        nearest = np.where(alpha < 0.5, i0, i1)
        out_flags = np.asarray(flags)[nearest]
    return Resampled(pose=out_pose, trans=out_trans, flags=out_flags, valid=valid, source_index=i0 + alpha)
