"""Retargeting mocap onto a body model's 24 SMPL-semantics joints.

A source (an Xsens MVNX recording, a BVH file) gives world orientations of its
segments, ``Q_s(t)``, in its own world frame, and a calibration pose where the
subject stood still in a known posture (Xsens' T-pose or N-pose frame, a BVH's
rest pose). Retargeting:

1. **Axes.** ``A`` turns the source world into the product's: the subject's left
   (from the calibration hips) goes to +X, the source's up to +Z, and so the
   subject's forward to -Y, the direction every body model faces at rest.
2. **Calibration pose of the body model.** The model's limbs are pointed along
   the limb directions of the source's calibration frame (smallest rotations,
   :func:`hps_core.body.tpose.limb_pose_globals`); for an ideal T-pose this is
   the model's own T-pose. Its world rotations are ``G_j^cal``.
3. **Segment-to-bone offsets.** For a joint ``j`` driven by segment ``s``, the
   offset ``Q_s(c)^T A^T G_j^cal`` is fixed, so that
   ``G_j(t) = A Q_s(t) Q_s(c)^T A^T G_j^cal``: at the calibration frame the model
   is in its calibration pose, and every later change of the segment turns the
   bone by the same world rotation. This holds whatever axes the source uses
   inside a segment.
4. Joints with no segment (Xsens' hand ends, a missing leg in an upper-body
   recording) keep their calibration pose relative to their parent.
5. **Root translation** is the source root's position, in metres (Xsens), or
   scaled so the source's legs match the model's (BVH units vary by exporter).

The spine: Xsens has L5, L3, T12 and T8 above the pelvis, SMPL has spine1..3.
spine1 follows L3 (so the L5 and L3 bends both land in spine1), spine2 follows
T12 and spine3 follows T8; world orientations of these segments are kept exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch  # retargeting runs in torch  # noqa: TID253
from scipy.spatial.transform import Rotation

from hps_core.body.model import BodyModel
from hps_core.body.skeleton import JOINT_INDEX as J
from hps_core.body.skeleton import JOINT_NAMES, NUM_JOINTS, PARENTS
from hps_core.body.tpose import LIMB_LINKS, limb_pose_globals, local_from_global, tpose_directions
from hps_core.geometry.rotations import wxyz_to_matrix
from hps_core.imu.contacts import map_posed_vertices

# SMPL joint -> Xsens MVN segment (MVNX files; 23 segments, or fewer for upper-body).
XSENS_SEGMENTS: dict[str, str] = {
    "pelvis": "Pelvis",
    "spine1": "L3",
    "spine2": "T12",
    "spine3": "T8",
    "neck": "Neck",
    "head": "Head",
    **{
        f"{s}_{j}": f"{S}{seg}"
        for s, S in (("left", "Left"), ("right", "Right"))
        for j, seg in (
            ("collar", "Shoulder"),
            ("shoulder", "UpperArm"),
            ("elbow", "ForeArm"),
            ("wrist", "Hand"),
            ("hip", "UpperLeg"),
            ("knee", "LowerLeg"),
            ("ankle", "Foot"),
            ("foot", "Toe"),
        )
    },
}
# SMPL joint -> BVH joint, for the CMU (cgspeed) skeleton.
CMU_BVH_JOINTS: dict[str, str] = {
    "pelvis": "Hips",
    "spine1": "LowerBack",
    "spine2": "Spine",
    "spine3": "Spine1",
    "neck": "Neck",
    "head": "Head",
    **{
        f"{s}_{j}": f"{S}{b}"
        for s, S in (("left", "Left"), ("right", "Right"))
        for j, b in (
            ("collar", "Shoulder"),
            ("shoulder", "Arm"),
            ("elbow", "ForeArm"),
            ("wrist", "Hand"),
            ("hand", "FingerBase"),
            ("hip", "UpLeg"),
            ("knee", "Leg"),
            ("ankle", "Foot"),
            ("foot", "ToeBase"),
        )
    },
}
# SMPL joint -> BVH joint, for Xsens MVN's BVH export (Chest..Chest4 are L5, L3, T12, T8).
XSENS_BVH_JOINTS: dict[str, str] = {
    "pelvis": "Hips",
    "spine1": "Chest2",
    "spine2": "Chest3",
    "spine3": "Chest4",
    "neck": "Neck",
    "head": "Head",
    **{
        f"{s}_{j}": f"{S}{b}"
        for s, S in (("left", "Left"), ("right", "Right"))
        for j, b in (
            ("collar", "Collar"),
            ("shoulder", "Shoulder"),
            ("elbow", "Elbow"),
            ("wrist", "Wrist"),
            ("hip", "Hip"),
            ("knee", "Knee"),
            ("ankle", "Ankle"),
            ("foot", "Toe"),
        )
    },
}
BVH_JOINT_MAPS = {"cmu": CMU_BVH_JOINTS, "xsens": XSENS_BVH_JOINTS}
CHUNK_FRAMES = 16384


@dataclass
class SourceMotion:
    """World orientations of a mocap source's segments, in the source's own frame.

    names: (S,) segment names. rotations: (T, S, 3, 3), or (T, S, 4) w, x, y, z
    quaternions (converted chunk by chunk). root_positions: (T, 3).
    calib_rotations: (S, 3, 3) and calib_positions: (S, 3) at the calibration pose
    (positions are segment origins, i.e. joint centres). up: (3,) the source's up.
    units_to_m: metres per source unit, or None to scale the legs to the model's.
    floor: "calibration" (the subject stood on z = 0 in the calibration frame) or
    "motion" (the floor is where the feet are lowest over the motion).
    """

    names: list[str]
    rotations: np.ndarray
    root_positions: np.ndarray
    calib_rotations: np.ndarray
    calib_positions: np.ndarray
    up: np.ndarray
    root: str
    units_to_m: float | None = 1.0
    floor: str = "calibration"


@dataclass
class Retargeted:
    pose: np.ndarray  # (T, 24, 3) axis-angle, local, SMPL semantics
    trans: np.ndarray  # (T, 3) world position of the pelvis joint, metres, Z up
    global_rotations: np.ndarray | None  # (T, 24, 3, 3), kept for short motions only
    axes: np.ndarray  # (3, 3) source world -> product world
    scale: float  # metres per source unit
    joint_sources: dict[str, str]  # joint -> segment actually used


def source_axes(left: np.ndarray, up: np.ndarray) -> np.ndarray:
    """(3, 3) rotation taking the source's (left, up, forward) onto the product's (+X, +Z, -Y)."""
    up = up / np.linalg.norm(up)
    left = left - (left @ up) * up
    left /= np.linalg.norm(left)
    forward = np.cross(left, up)
    source = np.stack([left, up, forward], axis=1)
    target = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]).T
    return target @ source.T


def _leg_length(positions: np.ndarray, index: dict[str, int]) -> float:
    total = []
    for side in ("left", "right"):
        hip, knee, ankle = (positions[index[f"{side}_{n}"]] for n in ("hip", "knee", "ankle"))
        total.append(np.linalg.norm(knee - hip) + np.linalg.norm(ankle - knee))
    return float(np.mean(total))


def retarget(source: SourceMotion, joint_map: dict[str, str], model: BodyModel) -> Retargeted:
    """Retarget ``source`` onto ``model`` through ``joint_map`` (SMPL joint -> source segment)."""
    seg = {n: i for i, n in enumerate(source.names)}
    used = {j: s for j, s in joint_map.items() if s in seg}
    joint_seg = {j: seg[s] for j, s in used.items()}
    has_hips = "left_hip" in joint_seg and "right_hip" in joint_seg
    has_shoulders = "left_shoulder" in joint_seg and "right_shoulder" in joint_seg
    if "pelvis" not in joint_seg or not (has_hips or has_shoulders):
        raise ValueError(f"the source's segments {source.names} lack the pelvis, or both hips and both shoulders")

    # 1. Axes: the hips give the subject's left at calibration; shoulders when there are no legs.
    if has_hips:
        left = source.calib_positions[joint_seg["left_hip"]] - source.calib_positions[joint_seg["right_hip"]]
    else:
        left = source.calib_positions[joint_seg["left_shoulder"]] - source.calib_positions[joint_seg["right_shoulder"]]
    axes = source_axes(left, np.asarray(source.up, float))

    # 2. The model's calibration pose from the source's limb directions. A link the source
    # cannot show (a hand without finger segments, the legs of an upper-body suit) takes
    # the T-pose's direction; a hand, the forearm's, as hands are straight in T- and N-poses.
    directions = tpose_directions()
    for a, b in LIMB_LINKS:
        if a in joint_seg and b in joint_seg:
            d = axes @ (source.calib_positions[joint_seg[b]] - source.calib_positions[joint_seg[a]])
            if np.linalg.norm(d) > 1e-6:
                directions[(a, b)] = d
        elif a.endswith("_wrist") and (elbow := a.replace("wrist", "elbow")) in joint_seg and a in joint_seg:
            directions[(a, b)] = axes @ (
                source.calib_positions[joint_seg[a]] - source.calib_positions[joint_seg[elbow]]
            )
    g_cal = limb_pose_globals(model.rest_joints, directions)  # (24, 3, 3)

    # 3. World rotations of the driven joints, then 4. the rest by their calibration offsets.
    # In chunks of frames, so an hour-long recording needs no hour of 3x3 matrices at once.
    n_frames = source.rotations.shape[0]
    offsets = {
        j: source.calib_rotations[s].T @ axes.T @ g_cal[j]
        for j, s in ((JOINT_NAMES.index(n), s) for n, s in joint_seg.items())
    }
    pose = np.empty((n_frames, NUM_JOINTS, 3))
    keep_globals = n_frames <= CHUNK_FRAMES
    glob_all = None
    for start in range(0, n_frames, CHUNK_FRAMES):
        rot = segment_matrices(source.rotations[start : start + CHUNK_FRAMES])
        glob = np.empty((len(rot), NUM_JOINTS, 3, 3))
        for j in range(NUM_JOINTS):
            if j in offsets:
                glob[:, j] = axes @ rot[:, joint_seg[JOINT_NAMES[j]]] @ offsets[j]
            else:
                p = PARENTS[j]
                glob[:, j] = glob[:, p] @ (g_cal[p].T @ g_cal[j])
        pose[start : start + len(rot)] = (
            Rotation.from_matrix(local_from_global(glob).reshape(-1, 3, 3)).as_rotvec().reshape(len(rot), NUM_JOINTS, 3)
        )
        if keep_globals:
            glob_all = glob

    # 5. Root translation.
    if source.units_to_m is None:
        model_index = {n: i for i, n in enumerate(JOINT_NAMES)}
        source_index = {j: s for j, s in joint_seg.items()}
        scale = _leg_length(model.rest_joints, model_index) / _leg_length(source.calib_positions, source_index)
    else:
        scale = float(source.units_to_m)
    root = source.root_positions @ axes.T * scale
    sole_ids = model.vertex_set_ids(("left_heel", "left_toe", "right_heel", "right_toe"))
    if source.floor == "calibration":
        # The subject stood on the floor (z = 0) in the calibration frame: put the model's
        # soles there in its calibration pose, below the source's pelvis.
        cal_pose = Rotation.from_matrix(local_from_global(g_cal)).as_rotvec()
        with torch.no_grad():
            out = model.forward(torch.as_tensor(cal_pose[None]), torch.zeros(1, 3, dtype=torch.float64), sole_ids)
        pelvis_height = -float(out.vertices[0, :, 2].min())
        cal_root = axes @ source.calib_positions[joint_seg["pelvis"]] * scale
        trans = root - cal_root + [cal_root[0], cal_root[1], pelvis_height]
    else:
        trans = root.copy()
        lowest = map_posed_vertices(model, pose, trans, sole_ids, lambda v: v[..., 2].min(axis=1))
        trans[:, 2] -= float(np.percentile(lowest, 2))
    return Retargeted(pose=pose, trans=trans, global_rotations=glob_all, axes=axes, scale=scale, joint_sources=used)


def segment_matrices(rotations: np.ndarray) -> np.ndarray:
    """(T, S, 3, 3) from (T, S, 3, 3) matrices or (T, S, 4) w, x, y, z quaternions."""
    return wxyz_to_matrix(rotations) if rotations.shape[-1] == 4 else rotations


def global_joint_rotations(model: BodyModel, pose: np.ndarray) -> np.ndarray:
    """(T, 24, 3, 3) world rotations of a (T, 24, 3) pose (rotation only, no skinning)."""
    local = Rotation.from_rotvec(pose.reshape(-1, 3)).as_matrix().reshape(pose.shape[:-1] + (3, 3))
    glob = np.empty_like(local)
    for j, p in enumerate(PARENTS):
        glob[:, j] = local[:, j] if p < 0 else glob[:, p] @ local[:, j]
    return glob


__all__ = [
    "SourceMotion",
    "Retargeted",
    "retarget",
    "XSENS_SEGMENTS",
    "CMU_BVH_JOINTS",
    "XSENS_BVH_JOINTS",
    "BVH_JOINT_MAPS",
    "source_axes",
    "global_joint_rotations",
    "J",
]
