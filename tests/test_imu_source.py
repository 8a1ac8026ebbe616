"""Real recordings retargeted onto the body model."""
import numpy as np
import pytest
import torch

from conftest import real_file
from hps_core.body.skeleton import JOINT_INDEX as J
from hps_core.contacts import detect_foot_contacts, posed_vertices
from hps_core.errors import InputError
from hps_core.imu_source import load_imu

SOLES = ("left_heel", "left_toe", "right_heel", "right_toe")


def test_cmu_walk_becomes_a_walk(anny_body):
    m = anny_body
    motion = load_imu(real_file("cmu_bvh/walk.bvh"), m)
    assert motion.format == "bvh" and motion.rate == pytest.approx(120.0, rel=1e-4)
    assert motion.pose.shape == (344, 24, 3)
    # It walks about 3 m, forward (-Y is where the body faces), at a steady pelvis height.
    travel = motion.trans[-1] - motion.trans[0]
    assert np.linalg.norm(travel[:2]) > 2.0
    assert abs(travel[2]) < 0.1
    out = m.forward(torch.as_tensor(motion.pose, dtype=torch.float32), torch.as_tensor(motion.trans, dtype=torch.float32))
    joints = out.joints.numpy()
    facing = np.cross(joints[:, J["left_hip"]] - joints[:, J["right_hip"]], [0, 0, 1])
    walk_dir = travel[:2] / np.linalg.norm(travel[:2])
    assert np.mean(facing[:, :2] @ walk_dir / np.linalg.norm(facing[:, :2], axis=1)) > 0.9
    assert (joints[:, J["head"], 2] > joints[:, J["pelvis"], 2] + 0.4).all()  # upright
    # The feet reach the floor (z = 0) and the stance alternates.
    soles = posed_vertices(m, motion.pose, motion.trans, m.vertex_set_ids(SOLES))
    assert np.percentile(soles[..., 2].min(axis=1), 2) == pytest.approx(0.0, abs=1e-3)
    contacts = detect_foot_contacts(m, motion.pose[::4], motion.trans[::4], fps=30.0)
    left, right = contacts[:, :2].any(axis=1), contacts[:, 2:].any(axis=1)
    assert (left | right).mean() > 0.9
    assert (left & ~right).sum() > 5 and (right & ~left).sum() > 5
    # The knees bend forward (flexion is a positive rotation about +X here).
    assert motion.pose[:, J["left_knee"], 0].max() > 0.5


def test_unknown_imu_format(tmp_path):
    path = tmp_path / "motion.c3d"
    path.write_bytes(b"\0")
    with pytest.raises(InputError, match="unknown IMU format"):
        load_imu(path, None)
    with pytest.raises(InputError, match="does not exist"):
        load_imu(tmp_path / "none.bvh", None)
