"""Lifting database keypoints onto the scan, and the perspective camera images are
undistorted onto before features are extracted (the database photos and the queries alike)."""

from __future__ import annotations

import numpy as np

from hps_core.geometry.camera import Camera
from hps_core.geometry.splat import perspective_camera


def lift_keypoints(
    keypoints: np.ndarray,
    index: np.ndarray,
    points: np.ndarray,
    camera: Camera,
    cam_to_world: np.ndarray,
    depth_tolerance: float,
) -> tuple[np.ndarray, np.ndarray]:
    """(N,) keep mask and (N, 3) world points of (N, 2) keypoints of a perspective
    ``camera`` (PINHOLE) through its (H, W) point-index map of the (P, 3) scan."""
    h, w = index.shape
    u = np.clip(np.rint(keypoints[:, 0]).astype(np.int64), 0, w - 1)
    v = np.clip(np.rint(keypoints[:, 1]).astype(np.int64), 0, h - 1)
    d = np.array([-1, 0, 1])
    nv = np.clip(v[:, None, None] + d[None, :, None], 0, h - 1)
    nu = np.clip(u[:, None, None] + d[None, None, :], 0, w - 1)
    neigh = index[nv, nu].reshape(len(keypoints), 9)  # (N, 9), centre at 4
    valid = (neigh >= 0).all(axis=1)
    rot, centre = cam_to_world[:3, :3], cam_to_world[:3, 3]
    local = (points[np.maximum(neigh, 0)] - centre) @ rot  # (N, 9, 3) camera frame
    z = local[..., 2]
    zc = z[:, 4]
    keep = valid & (zc > 0) & ((z.max(axis=1) - z.min(axis=1)) <= depth_tolerance * np.maximum(zc, 1e-9))
    # The keypoint's ray meets the surface through its 3x3 scan points (a least-squares plane),
    # not the visible point itself, which may sit up to half a splat to the side.
    mean = local.mean(axis=1)
    normal = np.linalg.svd(local - mean[:, None], full_matrices=False)[2][:, 2]  # (N, 3)
    fx, fy, cx, cy = camera.params[:4]
    rays = np.stack([(keypoints[:, 0] - cx) / fx, (keypoints[:, 1] - cy) / fy, np.ones(len(keypoints))], axis=1)
    facing = np.einsum("ij,ij->i", normal, rays)
    grazing = np.abs(facing) < 0.1 * np.linalg.norm(rays, axis=1)
    depth = np.where(grazing, zc, np.einsum("ij,ij->i", normal, mean) / np.where(grazing, 1.0, facing))
    keep &= ~grazing & (np.abs(depth - zc) <= depth_tolerance * np.maximum(zc, 1e-9))
    world = (rays * depth[:, None]) @ rot.T + centre
    return keep, world


def perspective_target(camera: Camera, fov_deg: float = 0.0, fisheye_fov_deg: float = 110.0) -> Camera:
    """The fixed perspective camera an image of ``camera`` is undistorted onto: a pinhole of
    ``fov_deg`` at its central focal length when ``fov_deg`` is given; otherwise one of
    ``fisheye_fov_deg`` for a fisheye (or OCam) camera, and for the others the same
    intrinsics without the distortion."""

    if fov_deg > 0:
        return perspective_camera(camera, fov_deg)
    if camera.model in ("OPENCV_FISHEYE", "OCAM"):
        return perspective_camera(camera, fisheye_fov_deg)
    return Camera("PINHOLE", camera.width, camera.height, camera.params[:4])
