"""Retargeting: a motion made with the body model, exported as Xsens-style segment
orientations in another frame with arbitrary segment axes, comes back exactly."""

import numpy as np
import pytest
from helpers.xsens import XSENS_NAMES, XSENS_TO_WORLD, angle_deg, export_xsens, random_motion

from hps_core.body import tpose_pose
from hps_core.body.skeleton import JOINT_INDEX as J
from hps_core.body.skeleton import JOINT_NAMES
from hps_core.imu.retarget import XSENS_SEGMENTS, global_joint_rotations, retarget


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
