"""Real recordings retargeted onto the body model."""

import numpy as np
import pytest
import torch
from helpers import real_file

from hps_core.body.skeleton import JOINT_INDEX as J
from hps_core.errors import InputError
from hps_core.imu.contacts import detect_foot_contacts, posed_vertices
from hps_core.imu.source import load_imu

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
    out = m.forward(
        torch.as_tensor(motion.pose, dtype=torch.float32), torch.as_tensor(motion.trans, dtype=torch.float32)
    )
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


# Xsens MVN's BVH naming, as (BVH joint, parent, SMPL joint whose rest position it takes).
XSENS_BVH = [
    ("Hips", None, "pelvis"),
    ("Chest", "Hips", None),
    ("Chest2", "Chest", "spine1"),
    ("Chest3", "Chest2", "spine2"),
    ("Chest4", "Chest3", "spine3"),
    ("Neck", "Chest4", "neck"),
    ("Head", "Neck", "head"),
    *[
        (f"{S}{b}", p if p == "Chest4" else f"{S}{p}", f"{s}_{j}")
        for s, S in (("right", "Right"), ("left", "Left"))
        for b, p, j in (
            ("Collar", "Chest4", "collar"),
            ("Shoulder", "Collar", "shoulder"),
            ("Elbow", "Shoulder", "elbow"),
            ("Wrist", "Elbow", "wrist"),
        )
    ],
    *[
        (f"{S}{b}", "Hips" if p == "Hips" else f"{S}{p}", f"{s}_{j}")
        for s, S in (("right", "Right"), ("left", "Left"))
        for b, p, j in (
            ("Hip", "Hips", "hip"),
            ("Knee", "Hip", "knee"),
            ("Ankle", "Knee", "ankle"),
            ("Toe", "Ankle", "foot"),
        )
    ],
]


def test_xsens_bvh_round_trip(capsule_body, tmp_path):
    """A motion made with the body model, written as an Xsens-named BVH (Y up, YXZ
    channels, centimetres, T-pose rest) and loaded back, keeps its rotations."""
    from scipy.spatial.transform import Rotation

    from hps_core.body import tpose_pose
    from hps_core.body.smpl_model import Y_TO_Z
    from hps_core.imu.retarget import global_joint_rotations
    from hps_core.io.bvh import BvhMotion, write_bvh

    m = capsule_body
    rng = np.random.default_rng(3)
    frames = 50
    pose = rng.normal(0, 0.3, (frames, 24, 3))
    pose[:, [J["left_hand"], J["right_hand"]]] = 0.0
    trans = np.cumsum(rng.normal(0, 0.01, (frames, 3)), axis=0) + [0, 0, 0.95]
    tpose = tpose_pose(m.rest_joints)
    rest = m.forward(torch.as_tensor(tpose[None]), torch.as_tensor(m.rest_joints[None, 0])).joints[0].numpy()
    g = global_joint_rotations(m, pose)
    g_t = global_joint_rotations(m, tpose[None])[0]
    a = Y_TO_Z  # BVH (Y up, facing +Z) to the product's frame
    names = [n for n, _, _ in XSENS_BVH]
    parents = [names.index(p) if p else -1 for _, p, _ in XSENS_BVH]
    smpl = [j if j else "pelvis" for _, _, j in XSENS_BVH]
    positions = np.stack([rest[J[j]] for j in smpl]) @ a  # (B, 3) in BVH axes
    positions[names.index("Chest")] = 0.5 * (positions[0] + positions[names.index("Chest2")])
    offsets = np.stack([positions[i] - (positions[p] if p >= 0 else 0) for i, p in enumerate(parents)]) * 100.0
    glob = np.stack([a.T @ g[:, J[j]] @ g_t[J[j]].T @ a for j in smpl], axis=1)  # (T, B, 3, 3)
    local = np.stack(
        [glob[:, i] if p < 0 else np.swapaxes(glob[:, p], -1, -2) @ glob[:, i] for i, p in enumerate(parents)], axis=1
    )
    euler = Rotation.from_matrix(local.reshape(-1, 3, 3)).as_euler("YXZ", degrees=True).reshape(frames, -1)
    root = (trans @ a) * 100.0
    values = np.concatenate([root, euler], axis=1)
    channels = [["Xposition", "Yposition", "Zposition", "Yrotation", "Xrotation", "Zrotation"]] + [
        ["Yrotation", "Xrotation", "Zrotation"]
    ] * (len(names) - 1)
    path = tmp_path / "xsens.bvh"
    write_bvh(path, BvhMotion.from_frames(names, parents, offsets, channels, values, 1 / 60))

    motion = load_imu(path, m)
    assert motion.meta["scale_m_per_unit"] == pytest.approx(0.01, rel=1e-9)
    err = np.degrees(
        (Rotation.from_rotvec(motion.pose.reshape(-1, 3)).inv() * Rotation.from_rotvec(pose.reshape(-1, 3))).magnitude()
    )
    assert err.max() < 1e-3  # below 1 degree by far: exact up to the file's printed digits
    np.testing.assert_allclose(motion.trans[:, :2], trans[:, :2], atol=1e-6)


def test_mvnx_foot_contacts_become_the_labels(tmp_path):
    """An MVNX with footContacts: `hps imu` takes them instead of the detector."""
    import dataclasses

    from helpers import run_hps

    from hps_core.io.mvnx import read_mvnx, write_mvnx

    real = read_mvnx(real_file("xsens_mvnx_full_body/Meri-020.mvnx"))
    frames = 40
    tile = np.arange(frames) % real.num_frames
    pattern = np.zeros((frames, 4), dtype=bool)
    pattern[:20, :2] = True
    pattern[10:, 2:] = True
    rec = dataclasses.replace(
        real,
        time_ms=np.arange(frames) * 1000 / 240,
        timecode=[""] * frames,
        index=np.arange(frames),
        ms=None,
        channels={**{k: v[tile] for k, v in real.channels.items()}, "footContacts": pattern},
    )
    path = tmp_path / "contacts.mvnx"
    write_mvnx(path, rec, version="4")
    out = tmp_path / "imu.npz"
    result = run_hps(
        "imu", "--input", str(path), "--out", str(out), "--set", "body.model=capsule", "--set", "capture.fps=120"
    )
    assert result.returncode == 0, result.stderr
    z = np.load(out)
    assert str(z["contact_source"]) == "recording"
    # 120 fps frames of a 240 Hz recording take every other sample's flags.
    np.testing.assert_array_equal(z["contacts"][:, :4], pattern[: 2 * len(z["contacts"]) - 1 : 2])
