"""Checkerboard calibration photos taken with a distorted camera, rendered exactly
by inverse mapping: every output pixel is undistorted into a ray, intersected with
the board's plane and coloured by the pattern there, supersampled for
anti-aliasing. No GL, no Blender: the distortion is the camera model's own.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy.spatial.transform import Rotation

from hps_core.calibration.board import board_corners
from hps_core.geometry.camera import Camera


@functools.lru_cache(maxsize=2)
def _subpixel_rays(model: str, width: int, height: int, params: tuple, s: int) -> np.ndarray:
    """(N, 3) camera-frame rays of the s x s subpixels of every pixel: the same for every
    photo of one camera, and most of a photo's time (the lens is undistorted iteratively)."""
    u, v = np.meshgrid((np.arange(width * s) + 0.5) / s - 0.5, (np.arange(height * s) + 0.5) / s - 0.5)
    rays = Camera(model, width, height, np.asarray(params)).pixel_rays(np.stack([u.ravel(), v.ravel()], axis=1))
    rays.setflags(write=False)
    return rays


def render_checkerboard(
    camera: Camera,
    rvec: np.ndarray,
    tvec: np.ndarray,
    cols: int,
    rows: int,
    square: float,
    supersample: int = 3,
    rng: np.random.Generator | None = None,
    noise: float = 2.0,
) -> np.ndarray:
    """(H, W) uint8 photo of a board with (cols, rows) inner corners and ``square``-metre
    squares, posed by ``rvec``, ``tvec`` (board -> camera, OpenCV convention), on a grey
    background, with a white margin of one square around the pattern."""
    s = supersample
    w, h = camera.width, camera.height
    rays = _subpixel_rays(camera.model, w, h, tuple(np.asarray(camera.params, float).tolist()), s)
    r = Rotation.from_rotvec(rvec).as_matrix()
    # Board plane: points r @ [x, y, 0] + t. Ray origin at 0: lambda ray = r @ p + t.
    normal = r[:, 2]
    denom = rays @ normal
    lam = (tvec @ normal) / np.where(np.abs(denom) < 1e-12, np.nan, denom)
    hit = (rays * lam[:, None] - tvec) @ r  # board coordinates (x, y, ~0)
    bx, by = hit[:, 0] / square, hit[:, 1] / square
    # Inner corners sit at integer board coordinates 0..cols-1; squares span -1..cols.
    inside = (bx > -1) & (bx < cols) & (by > -1) & (by < rows) & (lam > 0)
    margin = (bx > -2) & (bx < cols + 1) & (by > -2) & (by < rows + 1) & (lam > 0)
    dark = (np.floor(bx).astype(np.int64) + np.floor(by).astype(np.int64)) % 2 == 0
    value = np.full(len(rays), 90.0)
    value[margin] = 235.0
    value[inside & dark] = 25.0
    image = value.reshape(h, s, w, s).mean(axis=(1, 3))
    if rng is not None and noise > 0:
        image = image + rng.normal(0, noise, image.shape)
    return np.clip(image, 0, 255).astype(np.uint8)


def random_board_poses(
    camera: Camera,
    cols: int,
    rows: int,
    square: float,
    count: int,
    rng: np.random.Generator,
    distance=(1.4, 2.6),
    max_tilt_deg: float = 40.0,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """``count`` board poses that keep the whole board in view, tilted up to
    ``max_tilt_deg`` and spread over the image (corners and edges too, where distortion is
    strongest), at ``distance`` times the board's size (in focal lengths of 0.42 width)."""
    corners = board_corners(cols, rows, square)
    centre = corners.mean(axis=0)
    poses = []
    while len(poses) < count:
        tilt = Rotation.from_euler("xyz", rng.uniform(-1, 1, 3) * [max_tilt_deg, max_tilt_deg, 20], degrees=True)
        rot = tilt * Rotation.from_euler("x", 180, degrees=True)  # board facing the camera
        dist = rng.uniform(*distance) * square * max(cols, rows) * (0.42 * camera.width / camera.params[0])
        target = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.35, 0.35), 1.0]) * dist
        t = target - rot.apply(centre)
        cam_pts = rot.apply(corners) + t
        if (cam_pts[:, 2] < 0.1).any():
            continue
        px = camera.project(cam_pts)
        margin = 0.04 * camera.width
        if (
            (px[:, 0] > margin).all()
            and (px[:, 0] < camera.width - margin).all()
            and (px[:, 1] > margin).all()
            and (px[:, 1] < camera.height - margin).all()
        ):
            poses.append((rot.as_rotvec(), t))
    return poses
