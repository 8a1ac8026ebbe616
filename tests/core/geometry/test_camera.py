"""Camera models: rays and projection are inverses for every model, the OpenCV models
match OpenCV, and OCAM follows OCamCalib's conventions. (camera.json reading and writing
is tested in test_synth_checkerboard.py.)"""

import cv2
import numpy as np
import pytest

from hps_core.errors import InputError
from hps_core.geometry.camera import Camera, equidistant_ocam, gopro_like, ocam_from_calib_results, remap_maps


def affine_ocam() -> Camera:
    """An equidistant OCAM fisheye with an off-centre centre and a slightly skewed sensor."""
    cam = equidistant_ocam(640, 640, 180.0)
    return Camera("OCAM", 640, 640, [322.3, 317.9, 1.004, 0.002, -0.003, *cam.params[5:]])


CAMERAS = {
    "PINHOLE": Camera("PINHOLE", 320, 240, [300.0, 305.0, 161.0, 118.5]),
    "OPENCV": gopro_like(640, 360),
    "FULL_OPENCV": Camera(
        "FULL_OPENCV", 640, 480, [420.0, 425.0, 322.0, 237.0, -0.28, 0.09, 0.0008, -0.0005, -0.01, 0.05, 0.012, 0.001]
    ),
    "OPENCV_FISHEYE": Camera("OPENCV_FISHEYE", 240, 240, [122.8, 122.8, 119.5, 119.5, 0.02, -0.01, 0.002, 0.0]),
    "OPENCV_FISHEYE_190": Camera(
        "OPENCV_FISHEYE", 600, 600, [300 / np.radians(95)] * 2 + [299.5, 299.5, 0.01, 0, 0, 0]
    ),
    "OCAM": equidistant_ocam(640, 640, 180.0),  # 180 degrees across, 254 along the diagonal
    "OCAM_AFFINE": affine_ocam(),
}


def image_grid(cam: Camera, n: int = 41) -> np.ndarray:
    u, v = np.meshgrid(np.linspace(0, cam.width - 1, n), np.linspace(0, cam.height - 1, n))
    return np.stack([u.ravel(), v.ravel()], axis=1)


@pytest.mark.parametrize("name", CAMERAS)
def test_project_inverts_pixel_rays_over_the_whole_image(name):
    cam = CAMERAS[name]
    px = image_grid(cam)
    rays = cam.pixel_rays(px)
    assert np.isfinite(rays).all()
    np.testing.assert_allclose(np.linalg.norm(rays, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(cam.project(rays), px, atol=1e-6)
    np.testing.assert_allclose(cam.project(rays * 3.7), px, atol=1e-6)  # any point along the ray
    # The float32 path (for big clouds) agrees to a small fraction of a pixel.
    np.testing.assert_allclose(cam.project(rays, dtype=np.float32), px, atol=2e-3)


def random_points(n=2000, seed=0):
    rng = np.random.default_rng(seed)
    return np.concatenate([rng.uniform(-1.2, 1.2, (n, 2)), rng.uniform(0.7, 3.0, (n, 1))], axis=1)


@pytest.mark.parametrize("name", ["PINHOLE", "OPENCV", "FULL_OPENCV"])
def test_perspective_models_project_like_opencv(name):
    cam = CAMERAS[name]
    pts = random_points()
    expected, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), cam.K, cam.dist)
    np.testing.assert_allclose(cam.project(pts), expected.reshape(-1, 2), atol=1e-9, rtol=1e-12)
    x, y, z = pts.T
    u, v = cam.project_xyz(x, y, z)
    np.testing.assert_array_equal(np.stack([u, v], 1), cam.project(pts))


def test_full_opencv_uses_all_eight_coefficients():
    cam = CAMERAS["FULL_OPENCV"]
    pts = random_points(200)
    assert len(cam.dist) == 8
    for i in range(4, 8):  # k3..k6 each move the projection
        other = Camera("FULL_OPENCV", cam.width, cam.height, np.where(np.arange(12) == 4 + i, 0.0, cam.params))
        assert np.abs(other.project(pts) - cam.project(pts)).max() > 0.05
    # Rays agree with OpenCV's own iterative undistortion where it converges.
    px = image_grid(cam, 9)[::3]
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-14)
    xy = cv2.undistortPointsIter(px.reshape(-1, 1, 2), cam.K, cam.dist, None, None, crit).reshape(-1, 2)
    rays = cam.pixel_rays(px)
    np.testing.assert_allclose(rays[:, :2] / rays[:, 2:], xy, atol=1e-7)


def test_fisheye_projects_like_opencv_and_undistorts_like_it():
    cam = CAMERAS["OPENCV_FISHEYE"]
    pts = random_points()
    expected, _ = cv2.fisheye.projectPoints(pts.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K, cam.dist)
    np.testing.assert_allclose(cam.project(pts), expected.reshape(-1, 2), atol=1e-9, rtol=1e-12)
    px = image_grid(cam)
    xy = cv2.fisheye.undistortPoints(px.reshape(-1, 1, 2), cam.K, cam.dist).reshape(-1, 2)
    rays = cam.pixel_rays(px)
    np.testing.assert_allclose(rays[:, :2] / rays[:, 2:], xy, atol=1e-9)


def test_fisheye_beyond_90_degrees():
    cam = CAMERAS["OPENCV_FISHEYE_190"]
    assert np.degrees(cam.max_angle) > 95  # the image corners see behind the lens plane
    theta = np.radians([0, 45, 89, 91, 100])
    f = cam.params[0]
    pts = np.stack([np.sin(theta), np.zeros(5), np.cos(theta)], 1)
    r = cam.project(pts)[:, 0] - cam.params[2]
    np.testing.assert_allclose(r, f * theta * (1 + 0.01 * theta**2), rtol=1e-12)


def test_ocam_resembles_a_180_degree_equidistant_fisheye():
    cam = CAMERAS["OCAM"]
    f = 320 / (np.pi / 2)
    assert cam.focal == pytest.approx(f, rel=0.01)
    # 90 degrees off the axis lands on the 320 px circle (within the fit's error), in the
    # right direction: x right -> u, y down -> v.
    theta = np.radians([10, 45, 80, 90, 95])
    for direction, axis in (([1, 0], 0), ([0, 1], 1), ([-1, 0], 0)):
        pts = np.stack([direction[0] * np.sin(theta), direction[1] * np.sin(theta), np.cos(theta)], 1)
        px = cam.project(pts)
        offset = (px - [cam.params[0], cam.params[1]])[:, axis] * (direction[axis] or 1)
        np.testing.assert_allclose(offset, f * theta, atol=0.5)
    ray = cam.pixel_rays(np.array([[cam.params[0] + 320.0, cam.params[1]]]))[0]
    assert abs(ray[2]) < 0.01 and ray[0] > 0.99  # the circle is 90 degrees out
    assert np.degrees(cam.max_angle) > 120  # the corners see behind the lens plane
    # Directions beyond the model's reach project to NaN, not to a wrapped-round pixel.
    assert np.isnan(cam.project(np.array([[0.0, 0.0, -1.0]]))).all()


def test_ocam_reads_ocamcalib_calib_results(tmp_path):
    cam = CAMERAS["OCAM_AFFINE"]
    cx, cy, c, d, e, *pol = cam.params
    path = tmp_path / "calib_results.txt"
    path.write_text(
        "#polynomial coefficients for the DIRECT mapping function (ocam_model.ss in MATLAB). "
        "These are used by cam2world\n\n"
        f"{len(pol)} " + " ".join(f"{p:.15e}" for p in pol) + " \n\n"
        "#polynomial coefficients for the inverse mapping function (ocam_model.invpol in MATLAB). "
        "These are used by world2cam\n\n"
        "3 300.0 100.0 10.0 \n\n"
        '#center: "row" and "column" coordinates (x and y) of the distortion center in pixels\n\n'
        f"{cy + 1:.15f} {cx + 1:.15f} \n\n"
        '#affine parameters "c", "d", and "e"\n\n'
        f"{c:.15f} {d:.15f} {e:.15f} \n\n"
        '#image size: "height" and "width"\n\n'
        f"{cam.height} {cam.width}\n"
    )
    back = ocam_from_calib_results(path)
    assert (back.model, back.width, back.height) == ("OCAM", cam.width, cam.height)
    np.testing.assert_allclose(back.params, cam.params, rtol=1e-12)
    path.write_text("# nothing\n5 1 2\n")
    with pytest.raises(InputError, match="not an OCamCalib"):
        ocam_from_calib_results(path)


def test_ocam_matches_ocamcalib_world2cam_conventions():
    """OCamCalib's world2cam, transcribed from its C code, on its own axes (x along rows,
    y along columns, z out of the lens) and 0-based (row, column) output."""
    cam = CAMERAS["OCAM_AFFINE"]
    cx, cy, c, d, e, *pol = cam.params
    rng = np.random.default_rng(1)
    pts = np.concatenate([rng.uniform(-1, 1, (50, 2)), rng.uniform(0.2, 1, (50, 1))], 1)
    # theirs: (x_ocam, y_ocam, z_ocam) = (y, x, -z); a brute-force inverse of the polynomial.
    xo, yo, zo = pts[:, 1], pts[:, 0], -pts[:, 2]
    norm = np.hypot(xo, yo)
    rho = np.linspace(0, 500, 2_000_001)
    angle_of_rho = np.arctan(np.polynomial.polynomial.polyval(rho, pol) / rho.clip(1e-12))  # atan(z / norm)
    r = np.interp(np.arctan(zo / norm), angle_of_rho, rho)  # rising: z/norm grows with rho
    x, y = xo / norm * r, yo / norm * r
    row, col = x * c + y * d + cy, x * e + y + cx
    np.testing.assert_allclose(cam.project(pts), np.stack([col, row], 1), atol=1e-3)


def test_bad_parameters_are_rejected():
    with pytest.raises(ValueError, match="takes 12 parameters"):
        Camera("FULL_OPENCV", 10, 10, np.ones(8))
    with pytest.raises(ValueError, match="at least 7"):
        Camera("OCAM", 10, 10, [5, 5, 1, 0, 0, -3])
    with pytest.raises(ValueError, match="singular"):
        Camera("OCAM", 10, 10, [5, 5, 0, 0, 0, -3, 0])
    with pytest.raises(ValueError, match="no intrinsic matrix"):
        _ = CAMERAS["OCAM"].K
    with pytest.raises(ValueError, match="unknown camera model"):
        Camera("SIMPLE_RADIAL", 10, 10, [1, 2, 3, 4])


def test_remap_maps_between_models():
    fisheye = CAMERAS["OPENCV_FISHEYE"]
    pinhole = Camera("PINHOLE", 101, 81, [60.0, 60.0, 50.0, 40.0])
    mx, my = remap_maps(pinhole, fisheye)  # for each pinhole pixel, the fisheye pixel
    assert mx.shape == (81, 101) and mx.dtype == np.float32
    px = np.array([[0, 0], [50, 40], [100, 80]])
    expected = fisheye.project(pinhole.pixel_rays(px))
    np.testing.assert_allclose(np.stack([mx[px[:, 1], px[:, 0]], my[px[:, 1], px[:, 0]]], 1), expected, atol=1e-3)
    # A pinhole wider than the fisheye's view: rays it cannot see map outside (-1).
    wide = Camera("PINHOLE", 801, 801, [60.0, 60.0, 400.0, 400.0])  # 84 degrees out at the corners
    mx, my = remap_maps(wide, fisheye)
    assert mx[0, 0] == -1 and my[0, 0] == -1 and mx[400, 400] == pytest.approx(119.5, abs=1e-3)


def test_colmap_cameras_become_ours_with_the_same_projection():
    """A COLMAP camera and its converted one project the same points to the same pixels, less
    COLMAP's half-pixel offset of pixel centres."""
    points = np.array([[0.1, -0.2, 2.0], [-0.5, 0.3, 3.0], [0.0, 0.0, 1.0]])
    radial = Camera.from_colmap("SIMPLE_RADIAL", 1024, 768, [720.0, 512.0, 384.0, -0.05])
    assert radial.model == "OPENCV"
    np.testing.assert_allclose(radial.params, [720, 720, 511.5, 383.5, -0.05, 0, 0, 0])
    x = points[:, :2] / points[:, 2:]
    r2 = (x * x).sum(1, keepdims=True)
    colmap_pixels = 720.0 * x * (1 - 0.05 * r2) + [512.0, 384.0]  # COLMAP's SIMPLE_RADIAL
    np.testing.assert_allclose(radial.project(points), colmap_pixels - 0.5, atol=1e-6)
    pinhole = Camera.from_colmap("SIMPLE_PINHOLE", 640, 480, [500.0, 320.0, 240.0])
    assert pinhole.model == "PINHOLE" and list(pinhole.params) == [500, 500, 319.5, 239.5]
    with pytest.raises(ValueError, match="no equivalent"):
        Camera.from_colmap("FOV", 10, 10, [1, 2, 3, 4, 5])
    with pytest.raises(ValueError, match="has 4 parameters"):
        Camera.from_colmap("SIMPLE_RADIAL", 10, 10, [1, 2, 3])
