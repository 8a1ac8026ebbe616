"""Retargeting: a motion made with the body model, exported as Xsens-style segment
orientations in another frame with arbitrary segment axes, comes back exactly."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hps_core.body import tpose_pose
from hps_core.body.skeleton import JOINT_INDEX as J
from hps_core.body.skeleton import JOINT_NAMES
from hps_core.imu.retarget import XSENS_SEGMENTS, SourceMotion, global_joint_rotations, retarget

XSENS_NAMES = [
    "Pelvis",
    "L5",
    "L3",
    "T12",
    "T8",
    "Neck",
    "Head",
    "RightShoulder",
    "RightUpperArm",
    "RightForeArm",
    "RightHand",
    "LeftShoulder",
    "LeftUpperArm",
    "LeftForeArm",
    "LeftHand",
    "RightUpperLeg",
    "RightLowerLeg",
    "RightFoot",
    "RightToe",
    "LeftUpperLeg",
    "LeftLowerLeg",
    "LeftFoot",
    "LeftToe",
]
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


@pytest.mark.parametrize("body", ["capsule_body", "anny_body"])
def test_xsens_round_trip_below_one_degree(body, request):
    model = request.getfixturevalue(body)
    rng = np.random.default_rng(0)
    pose, trans = random_motion(rng)
    out = retarget(export_xsens(model, pose, trans, rng), XSENS_SEGMENTS, model)
    err = angle_deg(out.pose, pose)
    assert err.max() < 1.0, (err.max(), JOINT_NAMES[int(err.max(axis=0).argmax())])
    assert err.max() < 1e-6  # exact up to round-off, in fact
    np.testing.assert_allclose(out.axes, XSENS_TO_WORLD, atol=1e-9)
    # The trajectory keeps its shape; only the floor offset is chosen at calibration.
    shift = out.trans - trans
    np.testing.assert_allclose(shift, shift[:1].repeat(len(shift), 0), atol=1e-9)
    np.testing.assert_allclose(shift[0, :2], 0.0, atol=1e-9)


def test_upper_body_source_keeps_the_legs_in_calibration(capsule_body):
    model = capsule_body
    rng = np.random.default_rng(1)
    pose, trans = random_motion(rng, frames=10)
    upper = [n for n in XSENS_NAMES if "Leg" not in n and "Foot" not in n and "Toe" not in n]
    out = retarget(export_xsens(model, pose, trans, rng, names=upper), XSENS_SEGMENTS, model)
    arms = [J[f"{s}_{j}"] for s in ("left", "right") for j in ("collar", "shoulder", "elbow", "wrist")]
    assert angle_deg(out.pose[:, arms], pose[:, arms]).max() < 1e-6
    # The legs hang straight down from the pelvis (their T-pose), whatever the pelvis does.
    glob = out.global_rotations
    tpose_glob = global_joint_rotations(model, tpose_pose(model.rest_joints)[None])[0]
    for j in (J["left_knee"], J["right_ankle"]):
        rel = np.swapaxes(glob[:, 0], -1, -2) @ glob[:, j]
        np.testing.assert_allclose(rel, np.broadcast_to(tpose_glob[j], rel.shape), atol=1e-9)


def test_missing_pelvis_is_refused(capsule_body):
    rng = np.random.default_rng(2)
    pose, trans = random_motion(rng, frames=3)
    src = export_xsens(capsule_body, pose, trans, rng)
    src.names = [n.replace("Pelvis", "Hip") for n in src.names]
    with pytest.raises(ValueError, match="lack the pelvis"):
        retarget(src, XSENS_SEGMENTS, capsule_body)
