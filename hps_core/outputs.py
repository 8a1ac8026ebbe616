"""Readers of the files that stages leave in a capture's ``work/`` folder, for the stages
that read them and for Blender's side (numpy only: no torch, OpenCV or scipy here).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from hps_core.errors import InputError, read_json


def read_localization(path: Path, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """(F, 3, 3) rotations and (F, 3) positions (NaN where null) of a localization.json."""
    from hps_core.camera import pose_from_json

    data = read_json(path, "localization")
    if not isinstance(data, dict):
        raise InputError(path, "expected {frame: pose or null}")
    rot = np.tile(np.eye(3), (n_frames, 1, 1))
    pos = np.full((n_frames, 3), np.nan)
    for key, pose in data.items():
        try:
            frame = int(key)
        except ValueError:
            raise InputError(path, f"frame key {key!r} is not an integer") from None
        if pose is None or not 0 <= frame < n_frames:
            continue
        try:
            m = pose_from_json(pose)
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(path, f"frame {key}: not a pose ({exc})") from None
        if not np.all(np.isfinite(m)):
            raise InputError(path, f"frame {key}: the pose is not finite")
        rot[frame], pos[frame] = m[:3, :3], m[:3, 3]
    if not np.isfinite(pos[:, 0]).any():
        raise InputError(path, "no frame is localized: the fit needs the head camera in the scene")
    return rot, pos
