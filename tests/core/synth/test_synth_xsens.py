"""The synthetic Xsens export: written with the product's MVNX writer, read back by the
reader built for real files, and retargeted back onto the body model."""

import dataclasses
import json

import numpy as np
import pytest
from helpers.mvnx_structure import assert_structure_of_a_real_export
from scipy.spatial.transform import Rotation

from hps_core.body.skeleton import JOINT_INDEX as J
from hps_core.geometry.rotations import wxyz_to_matrix
from hps_core.imu.source import load_mvnx
from hps_core.io.mvnx import read_mvnx, write_mvnx
from hps_core.io.mvnx_schema import validate_mvnx
from hps_core.sync.clap import detect_imu_claps
from hps_core.synth.xsens_export import (
    GRAVITY,
    SEGMENTS,
    SENSORS,
    ImuErrors,
    angular_velocity,
    center_of_mass,
    export_xsens,
    joint_angles,
    sensor_mounting,
)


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


# ------------------------------------------------------------------ a harsh suit (issue 17)


def hard_export(m, tmp_path, frames=3600, seed=3, errors_seed=4, **changes):
    pose, trans, contacts = motion(frames, 60.0)
    errors = dataclasses.replace(ImuErrors.hard(np.random.default_rng(errors_seed)), **changes)
    report = {}
    rec = export_xsens(
        m, pose, trans, 60.0, foot_contacts=contacts, errors=errors, seed=seed, suit_yaw_deg=0.0, report=report
    )
    path = tmp_path / "hard.mvnx"
    write_mvnx(path, rec, version="4")
    validate_mvnx(path)
    return path, rec, report, (pose, trans, contacts), errors


def test_hard_suit_errors_are_at_xsens_magnitudes_and_reported(capsule_body, tmp_path):
    m = capsule_body
    path, rec, report, (pose, trans, _), errors = hard_export(m, tmp_path)
    json.dumps(report)  # plain JSON types
    assert 0.2 <= errors.heading_drift_deg_per_min <= 1.0 and 0.05 <= errors.height_drift_m_per_min <= 0.2
    assert 0.2 - 0.05 < abs(report["heading_drift_deg_per_min"]) < 1.0 + 0.05
    assert report["magnetic_disturbances"]
    for step in report["magnetic_disturbances"]:
        assert 5 <= abs(step["size_deg"]) <= 20 and 10 <= step["settle_s"] <= 30
    assert 1.0 <= report["translation_drift_pct"] <= 5.0
    assert 0.05 - 0.01 < abs(report["height_drift_m_per_min"]) < 0.2 + 0.01
    assert 0.5 < report["wobble_amplitude_deg"] <= 3.0
    assert report["dropped_samples"] == sum(n for _, n in report["dropped_bursts"]) > 0
    assert report["zero_quaternions"] >= 1
    assert report["time_jitter_std_ms"] == pytest.approx(errors.time_jitter_ms, rel=0.2)

    # Measured again from what the product reads: the retargeted motion against the truth.
    out = load_mvnx(path, m)
    assert out.meta["missing_samples"] == report["dropped_samples"]
    assert out.meta["bad_orientation_frames"] == report["zero_quaternions"]
    k = np.round(out.times_s * 60.0).astype(int)
    np.testing.assert_allclose(out.times_s, k / 60.0, atol=1e-12)  # the sample counter, not the jittered time
    t_min = k / 3600.0
    yaw = Rotation.from_rotvec(out.pose[:, 0]) * Rotation.from_rotvec(pose[k, 0]).inv()
    yaw_deg = np.degrees(np.unwrap(yaw.as_euler("ZYX")[:, 0]))
    quiet = np.ones(len(k), bool)
    for step in report["magnetic_disturbances"]:
        quiet &= ~((out.times_s >= step["time_s"]) & (out.times_s < step["time_s"] + 2 * step["settle_s"]))
    rate = (t_min[quiet] @ yaw_deg[quiet]) / (t_min[quiet] @ t_min[quiet])
    assert rate == pytest.approx(report["heading_drift_deg_per_min"], abs=0.15)
    height = np.polyfit(t_min, out.trans[:, 2] - trans[k, 2], 1)[0]
    assert height == pytest.approx(report["height_drift_m_per_min"], abs=0.01)
    truth = trans[k] - [trans[0, 0], trans[0, 1], 0.0]
    end = np.linalg.norm(out.trans[-1, :2] - truth[-1, :2])
    assert end == pytest.approx(report["translation_error_end_m"], abs=0.01)
    # The body's pose still matches the truth: noise and wobble, a few degrees at most.
    err = angles_deg(out.pose[:, 1:], pose[k, 1:])
    assert np.median(err) < 2.0 and np.percentile(err, 99) < 6.0


def test_hard_suit_is_deterministic_per_seed(capsule_body):
    pose, trans, contacts = motion(600)
    errors = ImuErrors.hard(np.random.default_rng(1))
    assert errors == ImuErrors.hard(np.random.default_rng(1)) != ImuErrors.hard(np.random.default_rng(2))
    ra, rb = {}, {}
    a = export_xsens(capsule_body, pose, trans, 60.0, foot_contacts=contacts, errors=errors, seed=5, report=ra)
    b = export_xsens(capsule_body, pose, trans, 60.0, foot_contacts=contacts, errors=errors, seed=5, report=rb)
    c = export_xsens(capsule_body, pose, trans, 60.0, foot_contacts=contacts, errors=errors, seed=6)
    assert ra == rb
    for key in a.channels:
        np.testing.assert_array_equal(a.channels[key], b.channels[key])
    np.testing.assert_array_equal(a.time_ms, b.time_ms)
    assert not np.array_equal(a.channels["position"][:100], c.channels["position"][:100])


def test_the_clean_export_is_unchanged_by_the_new_errors(capsule_body):
    """ImuErrors() draws nothing new: the new channels come on top, the old ones are as they were."""
    pose, trans, contacts = motion(120)
    a = export_xsens(capsule_body, pose, trans, 60.0, foot_contacts=contacts, seed=2)
    b = export_xsens(
        capsule_body,
        pose,
        trans,
        60.0,
        foot_contacts=contacts,
        seed=2,
        errors=ImuErrors(magnetic_disturbances_per_min=0.0, wobble_deg=0.0, dropout_rate=0.0),
    )
    for key in a.channels:
        np.testing.assert_array_equal(a.channels[key], b.channels[key])
    np.testing.assert_array_equal(a.time_ms, np.arange(120) / 60.0 * 1000.0)
    np.testing.assert_array_equal(a.index, np.arange(120))


def _windowed(x, w=15):
    kernel = np.ones(w) / w
    return np.apply_along_axis(lambda v: np.convolve(v, kernel, mode="valid"), 0, x)


@pytest.mark.parametrize("kind", ["clean", "hard"])
def test_channels_are_consistent_with_the_motion(capsule_body, tmp_path, kind):
    m = capsule_body
    pose, trans, contacts = motion(600)
    if kind == "clean":
        errors = ImuErrors.none()
    else:  # every hard error but the stream defects, which the reader's tests cover
        errors = dataclasses.replace(
            ImuErrors.hard(np.random.default_rng(7)), dropout_rate=0.0, zero_quaternion_rate=0.0
        )
        errors.magnetic_disturbances_per_min = 1.0
    rec = export_xsens(m, pose, trans, 60.0, foot_contacts=contacts, errors=errors, seed=1)
    path = tmp_path / "imu.mvnx"
    write_mvnx(path, rec, version="4")
    validate_mvnx(path)
    c = read_mvnx(path).channels
    t = np.arange(600) / 60.0
    pos, ori = c["position"], wxyz_to_matrix(c["orientation"])
    np.testing.assert_allclose(c["velocity"], np.gradient(pos, t, axis=0), atol=2e-4)
    second = np.gradient(c["velocity"], t, axis=0)
    residual = (c["acceleration"] - second)[5:-5]
    if kind == "clean":
        assert np.abs(residual).max() < 0.02
    else:
        assert 0.15 < residual.std() < 0.3  # the accelerometers' noise, 0.2 m/s^2, and nothing else
    np.testing.assert_allclose(c["angularAcceleration"], np.gradient(c["angularVelocity"], t, axis=0), atol=0.02)
    omega = angular_velocity(t, ori)
    if kind == "clean":
        np.testing.assert_allclose(c["angularVelocity"], omega, atol=2e-3)
    else:  # the orientations carry white noise: compare over a quarter of a second
        assert np.median(np.abs(_windowed(c["angularVelocity"]) - _windowed(omega))) < 0.05
    # Sensors: a fixed mounting on their segment, the global frame's gravity and field.
    seg = [SEGMENTS.index(s) for s in SENSORS]
    sensor = wxyz_to_matrix(c["sensorOrientation"])
    mount = np.swapaxes(ori[:, seg], -1, -2) @ sensor
    assert np.abs(mount - mount[:1]).max() < 1e-5
    np.testing.assert_allclose(mount[0], sensor_mounting(1), atol=1e-5)
    free = c["sensorFreeAcceleration"]
    specific = np.einsum("tsij,tsj->tsi", sensor, c["sensorAcceleration"]) - [0, 0, GRAVITY]
    gyro = np.einsum("tsij,tsj->tsi", sensor, c["sensorAngularVelocity"])
    field = np.einsum("tsij,tsj->tsi", sensor, c["sensorMagneticField"])
    if kind == "clean":
        np.testing.assert_allclose(free, c["acceleration"][:, seg], atol=1e-5)
        np.testing.assert_allclose(specific, free, atol=1e-4)
        np.testing.assert_allclose(gyro, c["angularVelocity"][:, seg], atol=1e-4)
        np.testing.assert_allclose(field, np.broadcast_to(field[:1], field.shape), atol=1e-5)
    else:
        assert np.abs(free - c["acceleration"][:, seg]).std() < 0.35
        assert np.abs(specific - free).std() < 0.5
        assert np.median(np.abs(gyro - c["angularVelocity"][:, seg])) < 0.05
    np.testing.assert_allclose(np.linalg.norm(field, axis=-1), 1.0, atol=0.03)
    np.testing.assert_allclose(field[..., 2], -np.sin(np.radians(60.0)), atol=0.03)
    # Joint angles from the orientations, centre of mass from the positions.
    np.testing.assert_allclose(c["jointAngle"], joint_angles(ori, "ZXY"), atol=2e-3)
    np.testing.assert_allclose(c["jointAngleXZY"], joint_angles(ori, "XZY"), atol=2e-3)
    np.testing.assert_allclose(c["centerOfMass"], center_of_mass(pos), atol=1e-5)
    assert np.linalg.norm(c["centerOfMass"] - pos[:, 0], axis=1).max() < 0.25


def test_joint_angles_have_mvn_axes(capsule_body):
    """Bending a knee alone is flexion about the ISB Z axis: the joint angle's third value
    (the capsule's zero pose is not quite its T-pose, hence the changes from the first frame,
    and a little cross-talk into the other two)."""
    pose = np.zeros((3, 24, 3))
    pose[:, J["left_knee"], 0] = np.radians([0.0, 30.0, 60.0])
    trans = np.tile([0.0, 0.0, 0.93], (3, 1))
    rec = export_xsens(capsule_body, pose, trans, 60.0, errors=ImuErrors.none(), suit_yaw_deg=0.0)
    knee = list(rec.joint_names).index("jLeftKnee")
    change = rec.channels["jointAngle"] - rec.channels["jointAngle"][:1]
    np.testing.assert_allclose(np.abs(change[:, knee, 2]), [0.0, 30.0, 60.0], atol=0.05)
    np.testing.assert_allclose(change[:, knee, :2], 0.0, atol=2.0)
    assert np.abs(np.delete(change, knee, axis=1)).max() < 1e-3


@pytest.mark.parametrize("kind", ["clean", "hard"])
def test_synthetic_mvnx_has_the_structure_of_a_real_export(capsule_body, tmp_path, kind):
    pose, trans, contacts = motion(120)
    errors = ImuErrors() if kind == "clean" else ImuErrors.hard(np.random.default_rng(0))
    rec = export_xsens(capsule_body, pose, trans, 60.0, foot_contacts=contacts, errors=errors, seed=2)
    path = tmp_path / "imu.mvnx"
    write_mvnx(path, rec, version="4")
    validate_mvnx(path)
    assert_structure_of_a_real_export(path)
