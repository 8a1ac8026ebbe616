"""IMU-to-scene alignment, the camera mount and the initialization, on constructed data."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from hps_core.body.skeleton import JOINT_INDEX
from hps_core.errors import InputError
from hps_core.fusion.alignment import (
    Alignment,
    align_imu_to_scene,
    apply_alignment,
    initial_motion,
    rot_z,
    start_alignment,
)

FPS = 30.0
YAW, TAU = 1.1, np.array([3.0, -2.0, 0.4])
# A forehead camera: OpenCV axes (z forward = the head's -Y, y down) and a few degrees off.
R_OFF = Rotation.from_euler("xyz", [92.0, 4.0, -7.0], degrees=True).as_matrix()
P_OFF = np.array([0.02, -0.11, 0.07])


def angle_deg(a, b):
    return float(np.degrees(Rotation.from_matrix(a.T @ b).magnitude()))


def head_track(n=600, seed=0, yaw_only=False):
    """Head joint rotations (T, 3, 3) and positions (T, 3) of a walk, in the IMU world."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / FPS
    pos = np.stack([2 * np.sin(0.3 * t) + 0.5 * t, 1.5 * np.cos(0.2 * t), 1.6 + 0.03 * np.sin(6 * t)], axis=1)
    if yaw_only:
        rot = rot_z(np.cumsum(rng.normal(0, 0.05, n)) + 0.8 * np.sin(0.7 * t))
    else:
        rot = Rotation.from_rotvec(rng.normal(0, 0.4, (n, 3))).as_matrix()
    return rot, pos


def camera(head_rot, head_pos, yaw=YAW, tau=TAU, r_off=R_OFF, p_off=P_OFF):
    """The localized camera (scene) of the model R_C = R_yaw R_head R_off, p_C = R_yaw (J + R_head p_off) + tau."""
    r_yaw = rot_z(yaw)
    return r_yaw @ head_rot @ r_off, (head_pos + head_rot @ p_off) @ r_yaw.T + tau


def test_exact_recovery_without_noise():
    head_rot, head_pos = head_track()
    cam_rot, cam_pos = camera(head_rot, head_pos)
    valid = np.ones(len(cam_pos), bool)
    valid[::7] = False
    cam_pos[::7] = np.nan  # frames that are not valid are never read
    a = align_imu_to_scene(cam_rot, cam_pos, head_rot, head_pos, valid)
    assert a.yaw == pytest.approx(YAW, abs=1e-6)
    np.testing.assert_allclose(a.rotation, rot_z(YAW), atol=1e-6)
    np.testing.assert_allclose(a.translation, TAU, atol=1e-6)
    np.testing.assert_allclose(a.offset_rotation, R_OFF, atol=1e-6)
    np.testing.assert_allclose(a.offset_translation, P_OFF, atol=1e-6)
    assert a.rms_position_m < 1e-6 and a.rms_rotation_deg < 1e-5


def test_noise_and_outliers():
    head_rot, head_pos = head_track(seed=1)
    cam_rot, cam_pos = camera(head_rot, head_pos)
    rng = np.random.default_rng(2)
    n = len(cam_pos)
    cam_pos = cam_pos + rng.normal(0, 0.0115, cam_pos.shape)  # ~2 cm
    cam_rot = Rotation.from_rotvec(rng.normal(0, np.radians(1.0), (n, 3))).as_matrix() @ cam_rot
    wrong = rng.random(n) < 0.05
    # All wrong the same way (1-3 m along +X, any orientation): a plain least-squares fit would be
    # pulled ~10 cm along X by them.
    cam_pos[wrong] += np.array([1.0, 0.0, 0.0]) * rng.uniform(1, 3, (wrong.sum(), 1))
    cam_rot[wrong] = Rotation.random(wrong.sum(), random_state=3).as_matrix()
    a = align_imu_to_scene(cam_rot, cam_pos, head_rot, head_pos, np.ones(n, bool))
    assert np.degrees(abs(a.yaw - YAW)) < 0.2
    assert np.abs(a.translation - TAU).max() < 0.01
    assert angle_deg(a.offset_rotation, R_OFF) < 0.5
    assert np.abs(a.offset_translation - P_OFF).max() < 0.01
    assert 0.015 < a.rms_position_m < 0.03 and 1.0 < a.rms_rotation_deg < 2.5


def test_head_that_only_yaws_still_gets_the_yaw_from_the_positions():
    head_rot, head_pos = head_track(yaw_only=True)
    # The mount itself is yawed 25 degrees: from orientations alone, world yaw + 25 deg with a
    # straight mount would explain them just as well.
    r_off = rot_z(np.radians(25.0)) @ R_OFF
    cam_rot, cam_pos = camera(head_rot, head_pos, r_off=r_off)
    alt_rot, _ = camera(head_rot, head_pos, yaw=YAW + np.radians(25.0), r_off=R_OFF)
    np.testing.assert_allclose(alt_rot, cam_rot, atol=1e-12)  # the ambiguity is real
    a = align_imu_to_scene(cam_rot, cam_pos, head_rot, head_pos, np.ones(len(cam_pos), bool))
    assert a.yaw == pytest.approx(YAW, abs=1e-6)
    np.testing.assert_allclose(a.offset_rotation, r_off, atol=1e-6)
    # Turning about the vertical cannot separate the heights of tau and p_off; their sum is exact
    # and the horizontal part of the mount is recovered.
    np.testing.assert_allclose(a.offset_translation[:2], P_OFF[:2], atol=1e-6)
    np.testing.assert_allclose(a.translation[:2], TAU[:2], atol=1e-6)
    assert a.translation[2] + a.offset_translation[2] == pytest.approx(TAU[2] + P_OFF[2], abs=1e-6)
    # A guess of the mount fills what the motion cannot tell.
    b = align_imu_to_scene(
        cam_rot,
        cam_pos,
        head_rot,
        head_pos,
        np.ones(len(cam_pos), bool),
        offset_guess=(np.eye(3), np.array([0.0, -0.1, P_OFF[2]])),
    )
    np.testing.assert_allclose(b.offset_translation, P_OFF, atol=1e-6)
    np.testing.assert_allclose(b.translation, TAU, atol=1e-6)


def test_standing_still_reads_the_yaw_from_the_orientations_through_a_mount_guess():
    head_rot, head_pos = head_track(seed=9)
    head_pos = np.broadcast_to(head_pos[0], head_pos.shape) + 0.01 * np.sin(np.arange(len(head_pos)))[:, None]
    cam_rot, cam_pos = camera(head_rot, head_pos)
    cam_pos += np.random.default_rng(10).normal(0, 0.0115, cam_pos.shape)  # noise > the sway
    valid = np.ones(len(cam_pos), bool)
    a = align_imu_to_scene(cam_rot, cam_pos, head_rot, head_pos, valid, offset_guess=(R_OFF, P_OFF))
    assert a.yaw == pytest.approx(YAW, abs=1e-9)
    np.testing.assert_allclose(a.translation, TAU, atol=0.01)
    # A guess 2 degrees off gives a yaw about that far off, not the arbitrary one the noisy
    # positions of a standing subject would give.
    b = align_imu_to_scene(
        cam_rot, cam_pos, head_rot, head_pos, valid, offset_guess=(rot_z(np.radians(2.0)) @ R_OFF, P_OFF + 0.01)
    )
    assert np.degrees(abs(b.yaw - YAW)) < 3.0


def test_too_few_frames_is_an_input_error():
    head_rot, head_pos = head_track(n=10)
    cam_rot, cam_pos = camera(head_rot, head_pos)
    valid = np.zeros(10, bool)
    valid[:2] = True
    with pytest.raises(InputError):
        align_imu_to_scene(cam_rot, cam_pos, head_rot, head_pos, valid)
    with pytest.raises(InputError):
        start_alignment(cam_rot, cam_pos, head_rot, head_pos, np.zeros(10, bool), R_OFF, P_OFF, FPS)


def test_start_alignment_fixes_the_start_and_ignores_later_drift():
    head_rot, head_pos = head_track(seed=4)
    cam_rot, cam_pos = camera(head_rot, head_pos)
    n = len(cam_pos)
    # After the first 1.5 s the IMU drifts: its heading turns and its position walks off.
    t = np.arange(n) / FPS
    late = np.clip(t - 1.5, 0, None)
    drift = rot_z(0.02 * late)
    head_rot_imu = drift @ head_rot
    head_pos_imu = np.einsum("nij,nj->ni", drift, head_pos) + 0.05 * late[:, None] * np.array([1.0, 0.5, 0.0])
    valid = np.ones(n, bool)
    valid[:5] = False  # the recording starts before the first localization
    cam_pos[7] += [2.0, 0.0, 0.0]  # one stray localization inside the window
    a = start_alignment(cam_rot, cam_pos, head_rot_imu, head_pos_imu, valid, R_OFF, P_OFF, FPS, seconds=1.0)
    assert a.yaw == pytest.approx(YAW, abs=1e-9)
    np.testing.assert_allclose(a.translation, TAU, atol=1e-9)
    np.testing.assert_array_equal(a.offset_rotation, R_OFF)
    np.testing.assert_array_equal(a.offset_translation, P_OFF)
    # The global fit spreads the drift over the recording instead.
    g = align_imu_to_scene(cam_rot, cam_pos, head_rot_imu, head_pos_imu, valid)
    assert abs(g.yaw - YAW) > 1e-3


@pytest.fixture(scope="module")
def body():
    from hps_core.body.capsule import make_capsule_body

    return make_capsule_body(sections=6)


def forward(body, pose, trans):
    out = body.forward(torch.as_tensor(pose, dtype=torch.float64), torch.as_tensor(trans, dtype=torch.float64))
    return out.joints.numpy(), out.rotations.numpy()


def imu_motion(n=40, seed=5):
    rng = np.random.default_rng(seed)
    pose = rng.normal(0, 0.3, (n, 24, 3))
    pose[:, 0] = Rotation.from_euler("z", rng.uniform(-np.pi, np.pi, (n, 1))).as_rotvec()
    pose[:, 0] = (Rotation.from_rotvec(rng.normal(0, 0.2, (n, 3))) * Rotation.from_rotvec(pose[:, 0])).as_rotvec()
    trans = np.cumsum(rng.normal(0, 0.03, (n, 3)), axis=0) + [0.0, 0.0, 0.9]
    return pose, trans


def alignment(yaw=YAW, tau=TAU):
    return Alignment(
        yaw=yaw,
        rotation=rot_z(yaw),
        translation=np.asarray(tau, float),
        offset_rotation=R_OFF,
        offset_translation=P_OFF,
        rms_position_m=0.0,
        rms_rotation_deg=0.0,
    )


def test_initial_motion_puts_the_camera_at_t_f(body):
    pose, trans = imu_motion()
    joints, rots = forward(body, pose, trans)
    h = JOINT_INDEX["head"]
    rng = np.random.default_rng(6)
    t_f = rng.normal(0, 3, (len(pose), 3))
    new_pose, new_trans = initial_motion(pose, trans, rots[:, h], joints[:, h], alignment(), t_f)
    new_joints, new_rots = forward(body, new_pose, new_trans)
    np.testing.assert_allclose(new_joints[:, h] + new_rots[:, h] @ P_OFF, t_f, atol=1e-9)
    # The body is the IMU's, turned by the yaw about its pelvis.
    np.testing.assert_allclose(new_rots, rot_z(YAW) @ rots, atol=1e-9)
    np.testing.assert_allclose(new_joints - new_trans[:, None], (joints - trans[:, None]) @ rot_z(YAW).T, atol=1e-9)
    np.testing.assert_allclose(new_pose[:, 1:], pose[:, 1:])


def test_initial_motion_of_a_consistent_recording_is_the_scene_motion(body):
    # When the localization is exact, the initialization is the aligned IMU motion itself.
    pose, trans = imu_motion(seed=7)
    joints, rots = forward(body, pose, trans)
    h = JOINT_INDEX["head"]
    a = alignment()
    scene_pose, scene_trans = apply_alignment(pose, trans, a)
    _, cam_pos = camera(rots[:, h], joints[:, h])
    new_pose, new_trans = initial_motion(pose, trans, rots[:, h], joints[:, h], a, cam_pos)
    np.testing.assert_allclose(new_trans, scene_trans, atol=1e-9)
    np.testing.assert_allclose(
        Rotation.from_rotvec(new_pose[:, 0]).as_matrix(), Rotation.from_rotvec(scene_pose[:, 0]).as_matrix(), atol=1e-9
    )


def test_apply_alignment_moves_the_body_rigidly_and_inverts(body):
    pose, trans = imu_motion(seed=8)
    joints, rots = forward(body, pose, trans)
    a = alignment()
    scene_pose, scene_trans = apply_alignment(pose, trans, a)
    scene_joints, scene_rots = forward(body, scene_pose, scene_trans)
    np.testing.assert_allclose(scene_joints, joints @ rot_z(YAW).T + TAU, atol=1e-9)
    np.testing.assert_allclose(scene_rots, rot_z(YAW) @ rots, atol=1e-9)
    back_pose, back_trans = apply_alignment(scene_pose, scene_trans, alignment(-YAW, -rot_z(-YAW) @ TAU))
    np.testing.assert_allclose(back_trans, trans, atol=1e-12)
    np.testing.assert_allclose(
        Rotation.from_rotvec(back_pose[:, 0]).as_matrix(), Rotation.from_rotvec(pose[:, 0]).as_matrix(), atol=1e-12
    )
    np.testing.assert_array_equal(back_pose[:, 1:], pose[:, 1:])
    f32_pose, f32_trans = apply_alignment(pose.astype(np.float32), trans.astype(np.float32), a)
    assert f32_pose.dtype == np.float32 and f32_trans.dtype == np.float32
