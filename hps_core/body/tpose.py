"""The pose that brings any body model from its rest pose into a T-pose.

T-pose here means: arms straight out sideways (each arm segment along +X for the
left arm, -X for the right), legs straight down (hip-knee-ankle along -Z), feet,
spine and head as in the rest pose. IMU retargeting calibrates against it.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from hps_core.body.skeleton import JOINT_INDEX as J, NUM_JOINTS


def minimal_rotation(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """The smallest rotation taking direction ``src`` to ``dst`` (3x3)."""
    src = src / np.linalg.norm(src)
    dst = dst / np.linalg.norm(dst)
    axis = np.cross(src, dst)
    s, c = np.linalg.norm(axis), float(np.dot(src, dst))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        perp = np.cross(src, [1.0, 0.0, 0.0] if abs(src[0]) < 0.9 else [0.0, 1.0, 0.0])
        return Rotation.from_rotvec(np.pi * perp / np.linalg.norm(perp)).as_matrix()
    return Rotation.from_rotvec(axis / s * np.arctan2(s, c)).as_matrix()


def tpose_pose(rest_joints: np.ndarray) -> np.ndarray:
    """(24, 3) axis-angle pose taking a model with these (24, 3) rest joints into a T-pose."""
    glob = np.tile(np.eye(3), (NUM_JOINTS, 1, 1))
    x, down = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, -1.0])
    for side, sign in (("left", 1.0), ("right", -1.0)):
        chain = [J[f"{side}_shoulder"], J[f"{side}_elbow"], J[f"{side}_wrist"], J[f"{side}_hand"]]
        for a, b in zip(chain[:-1], chain[1:]):
            glob[a] = minimal_rotation(rest_joints[b] - rest_joints[a], sign * x)
        glob[chain[-1]] = glob[chain[-2]]
        for a, b in ((J[f"{side}_hip"], J[f"{side}_knee"]), (J[f"{side}_knee"], J[f"{side}_ankle"])):
            glob[a] = minimal_rotation(rest_joints[b] - rest_joints[a], down)
    from hps_core.body.skeleton import PARENTS

    local = np.empty_like(glob)
    for j, p in enumerate(PARENTS):
        local[j] = glob[j] if p < 0 else glob[p].T @ glob[j]
    return Rotation.from_matrix(local).as_rotvec()
