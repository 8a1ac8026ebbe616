"""Cameras: the ``camera.json`` format and the projection models.

``camera.json`` holds ``{"model", "width", "height", "params"}`` with COLMAP's model
names and parameter order:

- ``PINHOLE``: fx, fy, cx, cy
- ``OPENCV``: fx, fy, cx, cy, k1, k2, p1, p2
- ``OPENCV_FISHEYE``: fx, fy, cx, cy, k1, k2, k3, k4

Camera axes are OpenCV's: x right, y down, z forward. Pixel centres are at integer
coordinates, as in OpenCV.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from hps_core.errors import InputError, read_json

PARAM_COUNT = {"PINHOLE": 4, "OPENCV": 8, "OPENCV_FISHEYE": 8}


@dataclass
class Camera:
    model: str
    width: int
    height: int
    params: np.ndarray
    extra: dict = field(default_factory=dict)  # e.g. calibration residuals, kept in camera.json

    def __post_init__(self) -> None:
        self.params = np.asarray(self.params, dtype=np.float64)
        if self.model not in PARAM_COUNT:
            raise ValueError(f"unknown camera model {self.model!r} (known: {', '.join(PARAM_COUNT)})")
        if self.params.shape != (PARAM_COUNT[self.model],):
            raise ValueError(f"{self.model} takes {PARAM_COUNT[self.model]} parameters, got {self.params.shape}")

    @property
    def K(self) -> np.ndarray:
        fx, fy, cx, cy = self.params[:4]
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

    @property
    def dist(self) -> np.ndarray:
        """OpenCV distortion coefficients: (k1, k2, p1, p2) or fisheye (k1, k2, k3, k4)."""
        return self.params[4:].copy() if len(self.params) > 4 else np.zeros(4)

    def project(self, points: np.ndarray) -> np.ndarray:
        """(N, 2) pixels of (N, 3) points in camera coordinates (z > 0)."""
        pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 1, 3)
        zero = np.zeros(3)
        if self.model == "OPENCV_FISHEYE":
            px, _ = cv2.fisheye.projectPoints(pts, zero, zero, self.K, self.dist)
        else:
            px, _ = cv2.projectPoints(pts, zero, zero, self.K, self.dist)
        return px.reshape(-1, 2)

    def pixel_rays(self, pixels: np.ndarray) -> np.ndarray:
        """(N, 3) unit rays in camera coordinates through (N, 2) pixels (undistorted)."""
        px = np.ascontiguousarray(pixels, dtype=np.float64).reshape(-1, 1, 2)
        if self.model == "OPENCV_FISHEYE":
            xy = cv2.fisheye.undistortPoints(px, self.K, self.dist).reshape(-1, 2)
        else:
            fx, fy, cx, cy = self.params[:4]
            xd = np.stack([(px[:, 0, 0] - cx) / fx, (px[:, 0, 1] - cy) / fy], axis=1)
            xy = undistort_normalized(xd, *self.dist) if self.model == "OPENCV" else xd
        rays = np.concatenate([xy, np.ones((len(px), 1))], axis=1)
        return rays / np.linalg.norm(rays, axis=1, keepdims=True)

    def to_json(self) -> dict:
        return {"model": self.model, "width": int(self.width), "height": int(self.height),
                "params": [float(p) for p in self.params], **self.extra}

    def save(self, path: Path) -> None:
        from hps_core.capture import write_atomic

        write_atomic(Path(path), json.dumps(self.to_json(), indent=2) + "\n")

    @classmethod
    def load(cls, path: Path) -> "Camera":
        path = Path(path)
        data = read_json(path, "camera")
        try:
            extra = {k: v for k, v in data.items() if k not in ("model", "width", "height", "params")}
            return cls(str(data["model"]), int(data["width"]), int(data["height"]), np.asarray(data["params"], float),
                       extra)
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(path, f"not a camera.json (model, width, height, params): {exc}") from None


def pose_to_json(cam_to_world: np.ndarray, digits: int | None = None) -> dict:
    """A (4, 4) camera-to-world pose as ``{"position": [x, y, z], "quaternion": [w, x, y, z]}``,
    the pose format of DESIGN.md, numbers rounded to ``digits`` decimals when given."""
    from hps_core.rotations import matrix_to_wxyz

    values = {"position": cam_to_world[:3, 3], "quaternion": matrix_to_wxyz(cam_to_world[:3, :3])}
    return {k: [float(v) if digits is None else round(float(v), digits) for v in vec] for k, vec in values.items()}


def pose_from_json(pose: dict) -> np.ndarray:
    """The (4, 4) camera-to-world matrix of a :func:`pose_to_json` pose."""
    from hps_core.rotations import wxyz_to_matrix

    m = np.eye(4)
    m[:3, :3] = wxyz_to_matrix(np.asarray(pose["quaternion"], dtype=np.float64))
    m[:3, 3] = pose["position"]
    return m


def distort_normalized(xy: np.ndarray, k1: float, k2: float, p1: float, p2: float) -> np.ndarray:
    """OpenCV's radial-tangential distortion of (N, 2) normalized coordinates."""
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 * r2
    return np.stack([x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                     y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y], axis=1)


def undistort_normalized(xd: np.ndarray, k1: float, k2: float, p1: float, p2: float,
                         iterations: int = 30) -> np.ndarray:
    """Invert :func:`distort_normalized` by Newton's method. OpenCV's fixed-point
    ``undistortPoints`` diverges near the corners of a wide-angle lens; Newton with the
    analytic Jacobian converges there too, as long as the model is monotonic."""
    xy = xd.copy()
    for _ in range(iterations):
        x, y = xy[:, 0], xy[:, 1]
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 * r2
        d_radial = 2 * k1 + 4 * k2 * r2  # d(radial)/d(r2) * 2
        err = distort_normalized(xy, k1, k2, p1, p2) - xd
        j11 = radial + x * d_radial * x + 2 * p1 * y + 6 * p2 * x
        j12 = x * d_radial * y + 2 * p1 * x + 2 * p2 * y
        j21 = y * d_radial * x + 2 * p1 * x + 2 * p2 * y
        j22 = radial + y * d_radial * y + 6 * p1 * y + 2 * p2 * x
        det = j11 * j22 - j12 * j21
        step = np.stack([(j22 * err[:, 0] - j12 * err[:, 1]) / det, (-j21 * err[:, 0] + j11 * err[:, 1]) / det], 1)
        xy = xy - step
        if np.abs(step).max() < 1e-12:
            break
    return xy


def gopro_like(width: int, height: int) -> Camera:
    """A GoPro-like wide head camera (strong barrel distortion, modelled with OPENCV's
    k1, k2, p1, p2, as GoPro calibrations usually are), at any resolution."""
    f = 0.42 * width  # about 110 degrees across the image through the barrel distortion
    return Camera("OPENCV", width, height,
                  np.array([f, f, (width - 1) / 2 + 0.004 * width, (height - 1) / 2 - 0.003 * height,
                            -0.25, 0.065, 0.0006, -0.0004]))
