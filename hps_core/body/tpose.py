"""Calibration poses: the pose that points a body model's limbs along given directions.

:func:`tpose_pose` is the T-pose: arms straight out sideways (each arm segment
along +X for the left arm, -X for the right), legs straight down
(hip-knee-ankle along -Z), feet, spine and head as in the rest pose. IMU
retargeting calibrates against it, or against :func:`limb_pose` with the
directions a recording's own calibration frame shows (an N-pose, say).
"""

from __future__ import annotations

import numpy as np

from hps_core.body.skeleton import JOINT_INDEX as J
from hps_core.body.skeleton import NUM_JOINTS, PARENTS
from hps_core.geometry.rotations import matrix_to_rotvec, rotvec_to_matrix

# The limb links a calibration pose sets, as (joint, child joint) pairs.
LIMB_LINKS: tuple[tuple[str, str], ...] = tuple(
    link
    for side in ("left", "right")
    for link in (
        (f"{side}_shoulder", f"{side}_elbow"),
        (f"{side}_elbow", f"{side}_wrist"),
        (f"{side}_wrist", f"{side}_hand"),
        (f"{side}_hip", f"{side}_knee"),
        (f"{side}_knee", f"{side}_ankle"),
    )
)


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
        return rotvec_to_matrix(np.pi * perp / np.linalg.norm(perp))
    return rotvec_to_matrix(axis / s * np.arctan2(s, c))


def limb_pose_globals(rest_joints: np.ndarray, directions: dict[tuple[str, str], np.ndarray]) -> np.ndarray:
    """(24, 3, 3) world rotations that turn each limb link (joint, child) of the rest
    pose by the smallest rotation onto ``directions[(joint, child)]``. Joints not named
    keep their rest orientation (the feet stay flat), except that the hands follow the
    wrists."""
    glob = np.tile(np.eye(3), (NUM_JOINTS, 1, 1))
    for (a, b), direction in directions.items():
        glob[J[a]] = minimal_rotation(rest_joints[J[b]] - rest_joints[J[a]], np.asarray(direction, float))
    for side in ("left", "right"):  # a hand has no link of its own: it follows its wrist
        glob[J[f"{side}_hand"]] = glob[J[f"{side}_wrist"]]
    return glob


def local_from_global(glob: np.ndarray) -> np.ndarray:
    """(..., 24, 3, 3) local rotations from world rotations on the 24-joint chain."""
    local = np.empty_like(glob)
    for j, p in enumerate(PARENTS):
        local[..., j, :, :] = (
            glob[..., j, :, :] if p < 0 else np.swapaxes(glob[..., p, :, :], -1, -2) @ glob[..., j, :, :]
        )
    return local


def limb_pose(rest_joints: np.ndarray, directions: dict[tuple[str, str], np.ndarray]) -> np.ndarray:
    """(24, 3) axis-angle pose of :func:`limb_pose_globals`."""
    return matrix_to_rotvec(local_from_global(limb_pose_globals(rest_joints, directions)))


def tpose_directions() -> dict[tuple[str, str], np.ndarray]:
    x, down = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, -1.0])
    out = {}
    for a, b in LIMB_LINKS:
        arm = a.split("_", 1)[1] in ("shoulder", "elbow", "wrist")
        out[(a, b)] = (x if a.startswith("left") else -x) if arm else down
    return out


def tpose_pose(rest_joints: np.ndarray) -> np.ndarray:
    """(24, 3) axis-angle pose taking a model with these (24, 3) rest joints into a T-pose."""
    return limb_pose(rest_joints, tpose_directions())
