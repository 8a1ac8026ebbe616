"""Synthetic checkerboard photos: OpenCV finds the corners where the camera model
puts them, and calibrating on them gives the camera back."""

import cv2
import numpy as np
import pytest

from hps_core.errors import InputError
from hps_core.geometry.camera import Camera, gopro_like
from hps_core.synth.checkerboard import board_corners, random_board_poses, render_checkerboard

COLS, ROWS, SQUARE = 9, 6, 0.025


def test_corners_land_where_the_model_projects_them():
    cam = gopro_like(640, 360)
    rng = np.random.default_rng(0)
    ((rvec, tvec),) = random_board_poses(cam, COLS, ROWS, SQUARE, 1, rng)
    img = render_checkerboard(cam, rvec, tvec, COLS, ROWS, SQUARE, rng=rng)
    found, corners = cv2.findChessboardCorners(img, (COLS, ROWS))
    assert found
    corners = cv2.cornerSubPix(
        img, corners, (3, 3), (-1, -1), (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)
    ).reshape(-1, 2)
    from scipy.spatial.transform import Rotation

    expected = cam.project(Rotation.from_rotvec(rvec).apply(board_corners(COLS, ROWS, SQUARE)) + tvec)
    # OpenCV may order the corners from either end of the board: compare as sets.
    err = np.linalg.norm(corners[:, None] - expected[None], axis=-1).min(axis=1)
    assert err.max() < 0.3  # pixels


@pytest.mark.slow
def test_calibrating_on_the_photos_recovers_the_camera():
    cam = gopro_like(640, 360)
    rng = np.random.default_rng(1)
    obj, img_pts = [], []
    for rvec, tvec in random_board_poses(cam, COLS, ROWS, SQUARE, 16, rng):
        img = render_checkerboard(cam, rvec, tvec, COLS, ROWS, SQUARE, rng=rng)
        found, corners = cv2.findChessboardCorners(img, (COLS, ROWS))
        if found:
            corners = cv2.cornerSubPix(
                img, corners, (3, 3), (-1, -1), (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)
            )
            obj.append(board_corners(COLS, ROWS, SQUARE).astype(np.float32))
            img_pts.append(corners)
    assert len(obj) >= 10
    rms, K, dist, _, _ = cv2.calibrateCamera(obj, img_pts, (cam.width, cam.height), None, None, flags=cv2.CALIB_FIX_K3)
    assert rms < 0.3
    np.testing.assert_allclose([K[0, 0], K[1, 1], K[0, 2], K[1, 2]], cam.params[:4], rtol=0.01)
    np.testing.assert_allclose(dist.ravel()[:2], cam.params[4:6], atol=0.02)


def test_camera_json_round_trip_and_errors(tmp_path):
    cam = gopro_like(320, 180)
    cam.extra["rms_px"] = 0.2
    path = tmp_path / "camera.json"
    cam.save(path)
    back = Camera.load(path)
    assert (back.model, back.width, back.height) == ("OPENCV", 320, 180)
    np.testing.assert_array_equal(back.params, cam.params)
    assert back.extra == {"rms_px": 0.2}
    # Rays and projection are inverses, distortion included.
    px = np.array([[5.0, 7.0], [160.0, 90.0], [310.0, 170.0]])
    np.testing.assert_allclose(cam.project(cam.pixel_rays(px)), px, atol=1e-6)
    path.write_text('{"model": "OPENCV", "width": 3, "height": 2, "params": [1, 2]}')
    with pytest.raises(InputError, match="takes 8 parameters"):
        Camera.load(path)
    path.write_text("[1,")
    with pytest.raises(InputError, match="not valid JSON"):
        Camera.load(path)
