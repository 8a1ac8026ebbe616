"""What an Xsens suit reports for a motion of the body model (arbitrary segment axes,
another world frame), for the retargeting and stage tests."""

import numpy as np
from scipy.spatial.transform import Rotation

from hps_core.body import tpose_pose
from hps_core.body.skeleton import JOINT_INDEX as J
from hps_core.imu.retarget import XSENS_SEGMENTS, SourceMotion, global_joint_rotations
from hps_core.synth.xsens_export import SEGMENTS

XSENS_NAMES = list(SEGMENTS)  # the 23 segments of an Xsens full-body export, in MVN's order
# The Xsens world: the subject faces +X with its left towards +Y at calibration.
XSENS_TO_WORLD = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def random_motion(rng, frames=40):
    pose = rng.normal(0, 0.35, (frames, 24, 3))
    pose[:, [J["left_hand"], J["right_hand"]]] = 0.0  # Xsens has no finger segments
    trans = np.cumsum(rng.normal(0, 0.01, (frames, 3)), axis=0) + [0.3, -0.2, 0.9]
    return pose, trans


def export_xsens(model, pose, trans, rng, names=XSENS_NAMES):
    """What an Xsens suit would report for this motion, calibrated in the model's T-pose."""
    a = XSENS_TO_WORLD
    glob = global_joint_rotations(model, pose)
    tpose = tpose_pose(model.rest_joints)
    g_cal = global_joint_rotations(model, tpose[None])[0]
    import torch

    cal_joints = model.forward(torch.as_tensor(tpose[None]), torch.zeros(1, 3, dtype=torch.float64)).joints[0].numpy()
    segment_joint = {s: j for j, s in XSENS_SEGMENTS.items()}
    segment_joint["L5"] = "pelvis"
    conventions = Rotation.random(len(names), random_state=1).as_matrix()  # arbitrary segment axes
    rotations = np.empty((len(pose), len(names), 3, 3))
    calib_rot = np.empty((len(names), 3, 3))
    calib_pos = np.empty((len(names), 3))
    for i, name in enumerate(names):
        j = J[segment_joint[name]]
        rotations[:, i] = a.T @ glob[:, j] @ g_cal[j].T @ a @ conventions[i]
        calib_rot[i] = conventions[i]
        calib_pos[i] = a.T @ cal_joints[j]
    return SourceMotion(
        names=list(names),
        rotations=rotations,
        root_positions=trans @ a,
        calib_rotations=calib_rot,
        calib_positions=calib_pos,
        up=np.array([0.0, 0.0, 1.0]),
        root="Pelvis",
    )


def angle_deg(pose_a, pose_b):
    ra = Rotation.from_rotvec(pose_a.reshape(-1, 3))
    rb = Rotation.from_rotvec(pose_b.reshape(-1, 3))
    return np.degrees((ra.inv() * rb).magnitude()).reshape(pose_a.shape[:-1])
