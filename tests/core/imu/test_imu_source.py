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


def _defect_export(m, tmp_path, frames=600, **defects):
    """A clean synthetic export (no noise) with only the stream defects ``defects``."""
    import dataclasses

    from hps_core.io.mvnx import write_mvnx
    from hps_core.synth.xsens_export import ImuErrors, export_xsens

    t = np.arange(frames) / 60.0
    pose = 0.25 * np.sin(2 * np.pi * 0.5 * t[:, None, None] + np.random.default_rng(0).uniform(0, 6, (1, 24, 3)))
    pose[:, [J["left_hand"], J["right_hand"]]] = 0.0
    trans = np.stack([1.0 + 0.8 * t, 2.0 + 0.1 * np.sin(t), 0.93 + 0.01 * np.sin(5 * t)], axis=1)
    errors = dataclasses.replace(ImuErrors.none(), **defects)
    report = {}
    rec = export_xsens(m, pose, trans, 60.0, errors=errors, seed=4, suit_yaw_deg=0.0, report=report)
    path = tmp_path / "defects.mvnx"
    write_mvnx(path, rec, version="4")
    return path, rec, report, pose, trans


def test_mvnx_stream_defects_are_bridged(capsule_body, tmp_path):
    """Dropped bursts stay gaps on the sample counter, 'time' jitter is ignored and frames
    with a zero quaternion are dropped; the rest is the motion itself."""
    from scipy.spatial.transform import Rotation

    from hps_core.imu.source import load_mvnx

    m = capsule_body
    path, rec, report, pose, trans = _defect_export(
        m, tmp_path, dropout_rate=0.03, dropout_burst_max=8, time_jitter_ms=1.0, zero_quaternion_rate=0.01
    )
    assert report["dropped_samples"] > 0 and report["zero_quaternions"] == 6
    assert not np.allclose(rec.time_ms, rec.index * 1000 / 60.0, atol=1e-3)  # jittered
    out = load_mvnx(path, m)
    assert out.meta["missing_samples"] == report["dropped_samples"]
    assert out.meta["bad_orientation_frames"] == report["zero_quaternions"]
    zero = {t for t, _ in report["zero_quaternion_frames"]}
    expected = [k for k in rec.index if k not in zero]
    np.testing.assert_array_equal(out.times_s, np.array(expected) / 60.0)
    k = np.array(expected)
    err = np.degrees(
        (
            Rotation.from_rotvec(out.pose[:, 1:].reshape(-1, 3)).inv()
            * Rotation.from_rotvec(pose[k, 1:].reshape(-1, 3))
        ).magnitude()
    )
    assert err.max() < 1e-3
    np.testing.assert_allclose(out.trans, trans[k] - [trans[0, 0], trans[0, 1], 0.0], atol=2e-5)


def test_mvnx_with_too_many_bad_frames_or_a_bad_calibration_is_refused(capsule_body, tmp_path):
    from hps_core.imu.source import load_mvnx
    from hps_core.io.mvnx import write_mvnx

    m = capsule_body
    path, rec, _, _, _ = _defect_export(m, tmp_path, frames=100)
    rec.channels["orientation"][::8, 3] = 0.0  # 13 of 100 frames
    write_mvnx(path, rec, version="4")
    with pytest.raises(
        InputError, match=r"13 of 100 motion frames .* zero orientation quaternion .*frame index 0, segment T12"
    ):
        load_mvnx(path, m)
    rec.channels["orientation"][::8, 3] = rec.channels["orientation"][1, 3]
    rec.channels["orientation"][::12, 3] = 0.0  # 9 %: bridged
    write_mvnx(path, rec, version="4")
    assert load_mvnx(path, m).meta["bad_orientation_frames"] == 9
    rec.calibration["tpose"].orientation[5] = 0.0
    write_mvnx(path, rec, version="4")
    with pytest.raises(
        InputError, match="zero orientation quaternion in tpose calibration frame, segment Neck"
    ) as info:
        load_mvnx(path, m)
    assert str(path) in str(info.value)
