"""The synthetic Xsens export: written with the product's MVNX writer, read back by the
reader built for real files, and retargeted back onto the body model."""

import numpy as np
from scipy.spatial.transform import Rotation

from hps_core.body.skeleton import JOINT_INDEX as J
from hps_core.imu.source import load_mvnx
from hps_core.io.mvnx import read_mvnx, write_mvnx
from hps_core.io.mvnx_schema import validate_mvnx
from hps_core.sync.clap import detect_imu_claps
from hps_core.synth.xsens_export import ImuErrors, export_xsens


def motion(frames=240, rate=60.0, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / rate
    pose = 0.25 * np.sin(2 * np.pi * 0.5 * t[:, None, None] + rng.uniform(0, 6, (1, 24, 3)))
    pose[:, [J["left_hand"], J["right_hand"]]] = 0.0
    trans = np.stack([1.0 + 0.8 * t, 2.0 + 0.1 * np.sin(t), 0.93 + 0.01 * np.sin(5 * t)], axis=1)
    contacts = np.zeros((frames, 4), bool)
    contacts[(t % 1.0) < 0.6, :2] = True
    contacts[((t + 0.5) % 1.0) < 0.6, 2:] = True
    return pose, trans, contacts


def angles_deg(a, b):
    return np.degrees(
        (Rotation.from_rotvec(a.reshape(-1, 3)).inv() * Rotation.from_rotvec(b.reshape(-1, 3))).magnitude()
    ).reshape(a.shape[:-1])


def test_exact_export_reads_back_to_the_motion(capsule_body, tmp_path):
    m = capsule_body
    pose, trans, contacts = motion()
    rec = export_xsens(m, pose, trans, 60.0, foot_contacts=contacts, errors=ImuErrors.none(), suit_yaw_deg=37.0)
    path = tmp_path / "imu.mvnx"
    write_mvnx(path, rec, version="4")
    validate_mvnx(path)  # the product's MVNX schema
    back = read_mvnx(path)
    assert back.version == "4" and back.configuration == "FullBody" and len(back.segment_names) == 23
    assert set(back.calibration) == {"npose", "tpose"}
    np.testing.assert_array_equal(back.channels["footContacts"], contacts)

    out = load_mvnx(path, m)
    assert out.meta["calibration"] == "tpose"
    # Every joint but the root keeps its rotation; the root turns by the suit's unknown heading.
    assert angles_deg(out.pose[:, 1:], pose[:, 1:]).max() < 1e-3
    yaw = Rotation.from_euler("z", 37.0, degrees=True)
    root = Rotation.from_rotvec(out.pose[:, 0]) * (yaw * Rotation.from_rotvec(pose[:, 0])).inv()
    assert np.degrees(root.magnitude()).max() < 1e-3
    expected = yaw.apply(trans - [trans[0, 0], trans[0, 1], 0.0])
    np.testing.assert_allclose(out.trans, expected, atol=2e-5)


def test_errors_look_like_a_real_suit(capsule_body, tmp_path):
    m = capsule_body
    rate, frames = 60.0, 3600  # a minute
    pose, trans, contacts = motion(frames, rate)
    errors = ImuErrors(heading_drift_deg_per_min=2.0, contact_flip_rate=0.02)
    rec = export_xsens(
        m, pose, trans, rate, foot_contacts=contacts, clap_times=(1.5, 42.25), errors=errors, seed=3, suit_yaw_deg=0.0
    )
    path = tmp_path / "imu.mvnx"
    write_mvnx(path, rec, version="4")
    out = load_mvnx(path, m)
    # Heading drifts by about 2 degrees over the minute; joint noise stays small.
    drift = angles_deg(out.pose[-60:, 0], pose[-60:, 0]).mean()
    assert 1.0 < drift < 3.0
    assert np.median(angles_deg(out.pose[:, 1:], pose[:, 1:])) < 1.5
    # Translation drifts a few percent of the distance walked.
    walked = np.linalg.norm(trans[-1, :2] - trans[0, :2])
    err = np.linalg.norm(out.trans[-1, :2] - (trans[-1, :2] - trans[0, :2]))
    assert 0.005 * walked < err < 0.1 * walked
    flipped = (out.foot_contacts != contacts).mean()
    assert 0.005 < flipped < 0.05
    claps = detect_imu_claps(out.times_s, out.hand_acceleration)
    assert [round(c.time_s * rate) for c in claps] == [90, 2535]


def test_same_seed_same_recording(capsule_body):
    pose, trans, contacts = motion(60)
    a = export_xsens(capsule_body, pose, trans, 60.0, foot_contacts=contacts, seed=7)
    b = export_xsens(capsule_body, pose, trans, 60.0, foot_contacts=contacts, seed=7)
    c = export_xsens(capsule_body, pose, trans, 60.0, foot_contacts=contacts, seed=8)
    for k in a.channels:
        np.testing.assert_array_equal(a.channels[k], b.channels[k])
    assert not np.array_equal(a.channels["orientation"], c.channels["orientation"])
