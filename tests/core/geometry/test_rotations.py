"""The numpy rotation conversions (hps_core.geometry.rotations) against scipy's Rotation."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hps_core.geometry.rotations import matrix_to_rotvec, matrix_to_wxyz, rotvec_to_matrix, wxyz_to_matrix


@pytest.fixture(scope="module")
def rotations():
    rotvec = Rotation.random(5000, random_state=0).as_rotvec()
    rotvec[:10] *= 1e-9  # tiny angles
    rotvec[10:20] = 0.0
    rotvec[20:40] *= (np.pi - 1e-9) / np.linalg.norm(rotvec[20:40], axis=1, keepdims=True)  # half turns
    axes = np.eye(3)
    rotvec[40:43] = np.pi / 2 * axes  # quarter turns about each axis: every Shepperd branch
    rotvec[43:46] = np.pi * axes
    return Rotation.from_rotvec(rotvec)


def test_matrices_and_quaternions_agree_with_scipy(rotations):
    m = rotations.as_matrix()
    q = rotations.as_quat()[:, [3, 0, 1, 2]]
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    np.testing.assert_allclose(rotvec_to_matrix(rotations.as_rotvec()), m, atol=1e-14)
    np.testing.assert_allclose(wxyz_to_matrix(q), m, atol=1e-14)
    np.testing.assert_allclose(wxyz_to_matrix(3.0 * q), m, atol=1e-14)  # normalised first
    ours = matrix_to_wxyz(m)
    assert (ours[:, 0] >= 0).all()
    np.testing.assert_allclose(np.abs((ours * q).sum(axis=1)), 1.0, atol=1e-14)  # the same rotation


def test_rotation_vectors_round_trip(rotations):
    rv = rotations.as_rotvec()
    back = matrix_to_rotvec(rotvec_to_matrix(rv))
    # Angles up to pi: a half turn's axis may come back flipped.
    same = np.linalg.norm(back - rv, axis=1) < 1e-7
    flipped = np.linalg.norm(back + rv, axis=1) < 1e-7
    assert (same | (flipped & (np.linalg.norm(rv, axis=1) > np.pi - 1e-6))).all()
    np.testing.assert_allclose(back[:20], rv[:20], atol=1e-20)  # tiny angles keep their digits


def test_shapes_are_kept():
    assert rotvec_to_matrix(np.zeros((2, 5, 3))).shape == (2, 5, 3, 3)
    assert matrix_to_wxyz(np.tile(np.eye(3), (4, 2, 1, 1))).shape == (4, 2, 4)
    assert wxyz_to_matrix(np.array([1.0, 0, 0, 0])).shape == (3, 3)
    assert matrix_to_rotvec(np.eye(3)).shape == (3,)
    np.testing.assert_array_equal(matrix_to_wxyz(np.eye(3)), [1.0, 0, 0, 0])
