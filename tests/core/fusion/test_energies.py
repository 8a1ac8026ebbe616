"""The energy terms of the fit against values computed by hand."""

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from hps_core.fusion import energies as E


def rot(rotvec):
    return torch.as_tensor(Rotation.from_rotvec(np.asarray(rotvec, float)).as_matrix())


def test_rotation_angle_is_the_geodesic_and_has_a_finite_gradient_at_zero():
    a = rot([[0.1, -0.2, 0.3], [0.0, 0.0, 0.0], [0.0, 0.0, 3.1]])
    b = rot([[0.1, -0.2, 0.3], [0.0, 0.5, 0.0], [0.0, 0.0, -3.1]])
    ang = E.rotation_angle(a, b)
    np.testing.assert_allclose(ang.numpy(), [0.0, 0.5, 2 * math.pi - 6.2], atol=1e-6)
    x = torch.zeros(3, requires_grad=True, dtype=torch.float64)
    import roma

    E.rotation_angle(roma.rotvec_to_rotmat(x), torch.eye(3, dtype=torch.float64)).backward()
    assert torch.isfinite(x.grad).all()


def test_huber_is_quadratic_then_linear():
    r = torch.tensor([0.0, 0.02, 0.05, 0.15])
    np.testing.assert_allclose(E.huber(r, 0.05).numpy(), [0.0, 0.5 * 0.0004 / 0.05, 0.025, 0.125], rtol=1e-6)


def test_self_localization_ignores_invalid_frames_and_averages_the_valid():
    cam_pos = torch.tensor([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0]], dtype=torch.float64)
    loc_pos = torch.tensor([[0.0, 0.02, 0], [9.0, 9, 9], [2.0, 0, 0.2]], dtype=torch.float64)
    cam_rot = rot([[0, 0, 0]] * 3)
    loc_rot = rot([[0, 0, 0], [1, 0, 0], [0, 0.02, 0]])
    weight = torch.tensor([1.0, 0.0, 1.0], dtype=torch.float64)
    value, per_frame = E.self_localization(
        cam_pos, cam_rot, loc_pos, loc_rot, weight, delta_m=0.05, delta_rad=0.05, rot_weight=2.0
    )
    f0 = 0.5 * 0.02**2 / 0.05
    f2 = (0.2 - 0.025) + 2.0 * 0.5 * 0.02**2 / 0.05
    np.testing.assert_allclose(per_frame.numpy(), [f0 / 2, 0.0, f2 / 2], rtol=1e-6)
    assert value.item() == pytest.approx((f0 + f2) / 2)


def test_contact_normalizes_by_set_size_and_KT():
    # Two frames, 5 sets; set 0 has 2 vertices, set 4 one, the others one each.
    set_index = torch.tensor([0, 0, 1, 2, 3, 4])
    v = torch.zeros(2, 6, 3, dtype=torch.float64)
    targets = torch.zeros_like(v)
    v[0, 0, 2] = 0.1  # set 0, frame 0: squared distances 0.01 and 0 -> mean 0.005
    v[1, 5, 2] = 0.2  # hips, frame 1: 0.04
    v[1, 2, 2] = 0.3  # set 1, frame 1, but set 1 is not in contact
    labels = torch.tensor([[1.0, 0, 0, 0, 0], [1.0, 0, 0, 0, 1]], dtype=torch.float64)
    value, per_frame = E.contact(v, targets, labels, set_index, norm="squared")
    np.testing.assert_allclose(per_frame.numpy(), [0.005 / 10, 0.04 / 10], rtol=1e-9)
    assert value.item() == pytest.approx(0.045 / 10)
    # The paper's L2 norm (the default): distances 0.1 and 0 -> mean 0.05; the hips 0.2.
    value, per_frame = E.contact(v, targets, labels, set_index, eps=1e-7)
    np.testing.assert_allclose(per_frame.numpy(), [0.05 / 10, 0.2 / 10], rtol=1e-5)


def test_the_l2_contact_pulls_5_mm_as_hard_as_a_decimetre():
    set_index = torch.zeros(1, dtype=torch.long)
    labels = torch.ones(1, 1, dtype=torch.float64)
    pulls = {}
    for norm in E.NORMS:
        for d in (0.005, 0.1):
            v = torch.tensor([[[0.0, 0.0, d]]], dtype=torch.float64, requires_grad=True)
            E.contact(v, torch.zeros_like(v), labels, set_index, norm=norm, eps=1e-3)[0].backward()
            pulls[norm, d] = v.grad[0, 0, 2].item()
    assert pulls["l2", 0.005] == pytest.approx(1.0, rel=0.03) and pulls["l2", 0.1] == pytest.approx(1.0, rel=1e-4)
    assert pulls["squared", 0.005] == pytest.approx(pulls["squared", 0.1] / 20)
    # At its target the rounded norm has a zero, finite gradient.
    v = torch.zeros(1, 1, 3, dtype=torch.float64, requires_grad=True)
    E.contact(v, torch.zeros_like(v), labels, set_index)[0].backward()
    assert torch.equal(v.grad, torch.zeros_like(v))


def test_slide_counts_consecutive_contact_pairs_only():
    set_index = torch.tensor([0, 1, 2, 3, 4])
    v = torch.zeros(3, 5, 3, dtype=torch.float64)
    v[1, 0, 0] = 0.1  # set 0 moves 0.1 between frames 0-1 and back between 1-2
    v[2, 1, 1] = 0.5  # set 1 moves between frames 1-2, but it is in contact in frame 2 only
    labels = torch.zeros(3, 5, dtype=torch.float64)
    labels[:, 0] = 1
    labels[2, 1] = 1
    value, per_frame = E.slide(v, labels, set_index, norm="squared")
    np.testing.assert_allclose(per_frame.numpy(), [0.0, 0.01 / 15, 0.01 / 15], rtol=1e-9)
    value, per_frame = E.slide(v, labels, set_index, eps=1e-7)
    np.testing.assert_allclose(per_frame.numpy(), [0.0, 0.1 / 15, 0.1 / 15], rtol=1e-5)
    # With the previous window's last frame: its contact vertices 0.2 from frame 0's.
    prev_v = torch.zeros(5, 3, dtype=torch.float64)
    prev_v[0, 0] = -0.2
    prev_l = torch.tensor([1.0, 0, 0, 0, 0], dtype=torch.float64)
    value, per_frame = E.slide(v, labels, set_index, prev_v, prev_l, norm="squared")
    np.testing.assert_allclose(per_frame.numpy(), [0.04 / 15, 0.01 / 15, 0.01 / 15], rtol=1e-9)
    value, per_frame = E.slide(v, labels, set_index, prev_v, prev_l, eps=1e-7)
    np.testing.assert_allclose(per_frame.numpy(), [0.2 / 15, 0.1 / 15, 0.1 / 15], rtol=1e-5)


def test_prior_excludes_the_global_orientation():
    pose = torch.zeros(2, 24, 3, dtype=torch.float64)
    imu = torch.zeros_like(pose)
    pose[:, 0] = 1.0  # the global orientation is free
    pose[1, 5] = torch.tensor([0.1, 0.2, 0.0], dtype=torch.float64)
    value, per_frame = E.prior(pose, imu)
    np.testing.assert_allclose(per_frame.numpy(), [0.0, 0.05 / 2], rtol=1e-9)


def test_smoothness_hinge_and_turn_relative_to_the_imu():
    trans = torch.tensor([[0.0, 0, 0], [0.1, 0, 0], [0.1, 0, 0]], dtype=torch.float64)
    imu_trans = torch.tensor([[5.0, 0, 0], [5.0, 0.04, 0], [5.0, 0.1, 0]], dtype=torch.float64)
    # The body turns 0.2 rad about z between frames 1 and 2; the IMU turns 0.05.
    root = rot([[0, 0, 0], [0, 0, 0], [0, 0, 0.2]])
    imu_root = rot([[0, 0, 1.0], [0, 0, 1.0], [0, 0, 1.05]])
    value, per_frame = E.smoothness(trans, imu_trans, root, imu_root, rot_weight=3.0)
    # pair 0-1: moved 0.1, the IMU 0.04 -> hinge 0.06; no turn. pair 1-2: no move; turn error 0.15.
    np.testing.assert_allclose(per_frame.numpy(), [0.0, 0.06 / 3, 3.0 * 0.15**2 / 3], rtol=1e-6)
    # The tie to a previous frame adds the pair (prev, 0).
    prev = (torch.tensor([-0.5, 0, 0], dtype=torch.float64), rot([0, 0, 0]))
    prev_imu = (torch.tensor([5.0, -0.1, 0], dtype=torch.float64), rot([0, 0, 1.0]))
    value, per_frame = E.smoothness(trans, imu_trans, root, imu_root, rot_weight=3.0, prev=prev, prev_imu=prev_imu)
    np.testing.assert_allclose(per_frame.numpy(), [0.4 / 3, 0.06 / 3, 3.0 * 0.15**2 / 3], rtol=1e-6)


def test_smoothness_absolute_orientation_is_eq6_frame_by_frame():
    trans = torch.zeros(3, 3, dtype=torch.float64)
    # The body turns with the IMU but is 0.1 rad off it in every frame: no relative error.
    root = rot([[0, 0, 0.1], [0, 0, 0.3], [0, 0, 0.5]])
    imu_root = rot([[0, 0, 0.0], [0, 0, 0.2], [0, 0, 0.4]])
    rel, _ = E.smoothness(trans, trans, root, imu_root, rot_weight=2.0)
    assert rel.item() == pytest.approx(0.0, abs=1e-12)
    value, per_frame = E.smoothness(trans, trans, root, imu_root, rot_weight=2.0, rot_form="absolute")
    np.testing.assert_allclose(per_frame.numpy(), [2.0 * 0.01 / 3] * 3, rtol=1e-6)
    prev = (torch.zeros(3, dtype=torch.float64), rot([0, 0, 0]))
    value, per_frame = E.smoothness(
        trans, trans, root, imu_root, rot_weight=2.0, prev=prev, prev_imu=prev, rot_form="absolute"
    )
    np.testing.assert_allclose(per_frame.numpy(), [2.0 * 0.01 / 3] * 3, rtol=1e-6)


def test_interpenetration_points_inside_a_cube_and_the_mean_occupancy():
    # A unit cube's top face (counter-clockwise seen from +z, so its normal is +z).
    verts = torch.tensor([[[0.0, 0, 1], [1.0, 0, 1], [1.0, 1, 1], [0.0, 1, 1]]], dtype=torch.float64)
    faces = torch.tensor([[0, 1, 2], [0, 2, 3]])
    pts = E.inside_points(verts[:, faces], torch.tensor([0.1, 0.4], dtype=torch.float64))
    np.testing.assert_allclose(pts[0].numpy(), [[2 / 3, 1 / 3, 0.9], [1 / 3, 2 / 3, 0.6]], atol=1e-12)
    occupancy = lambda x: (x[..., 2] < 0.8).to(x.dtype)  # noqa: E731  a scene filling z < 0.8
    value, per_frame = E.interpenetration(pts, occupancy)
    assert value.item() == pytest.approx(0.5)


def test_smoothness_acceleration_follows_the_imu_second_differences():
    # The body accelerates by 0.01 m/frame² in x in frame 2; the IMU does not accelerate.
    trans = torch.tensor([[0.0, 0, 0], [0.1, 0, 0], [0.21, 0, 0], [0.32, 0, 0]], dtype=torch.float64)
    imu = torch.tensor([[1.0, 0, 0], [1.1, 0, 0], [1.2, 0, 0], [1.3, 0, 0]], dtype=torch.float64)
    root = rot([[0, 0, 0]] * 4)
    base, _ = E.smoothness(trans, imu, root, root)
    value, per_frame = E.smoothness(trans, imu, root, root, accel_weight=50.0)
    # Second differences: body (0.01, 0), IMU (0, 0) -> one term 50 * 0.01² / 4, at frame 2.
    assert (value - base).item() == pytest.approx(50.0 * 0.01**2 / 4)
    hinge = torch.tensor([0.0, 0.0, 0.01, 0.01], dtype=torch.float64) / 4
    np.testing.assert_allclose(per_frame.numpy(), hinge.numpy() + [0, 0, 50.0 * 1e-4 / 4, 0], atol=1e-12)
