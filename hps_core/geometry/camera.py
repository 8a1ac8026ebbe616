"""Cameras: the ``camera.json`` format and the projection models.

``camera.json`` holds ``{"model", "width", "height", "params"}`` with COLMAP's model
names and parameter order:

- ``PINHOLE``: fx, fy, cx, cy
- ``OPENCV``: fx, fy, cx, cy, k1, k2, p1, p2
- ``FULL_OPENCV``: fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, k5, k6 (OpenCV's rational
  model; its 8 distortion coefficients in OpenCV's own order)
- ``OPENCV_FISHEYE``: fx, fy, cx, cy, k1, k2, k3, k4
- ``OCAM``: cx, cy, c, d, e, a0, a1, ..., a(n-1) (Scaramuzza's omnidirectional model of
  OCamCalib, n >= 2 polynomial coefficients; see below)

Camera axes are OpenCV's: x right, y down, z forward. Pixel centres are at integer
coordinates, as in OpenCV.

``OCAM`` keeps OCamCalib's own numbers, so a calibration copies over unchanged
(:func:`ocam_from_calib_results` reads its ``calib_results.txt``), with two
differences of convention. OCamCalib's frame has x along the image rows (down), y along
the columns (right) and z = x cross y pointing backwards, out of the lens; here
x_ours = y_ocam, y_ours = x_ocam, z_ours = -z_ocam. And ``cx`` is the centre's
column, ``cy`` its row, 0-based (OCamCalib writes the row first, 1-based). A pixel
(u, v) has the sensor point ``[r, s] = A^-1 [v - cy, u - cx]`` with the affine
``A = [[c, d], [e, 1]]``, and sees the ray (x, y, z) = (s, r, -f(rho)) where
``rho = |(r, s)|`` and ``f(rho) = a0 + a1 rho + ... `` (the cam2world polynomial, a0 < 0
as OCamCalib fits it). :meth:`Camera.project` inverts f through a dense table of the
angle from the axis (like OCamCalib's ``invpol``, but without a fit's ripple: good to
1e-4 px, all that the float32 path uses) and two Newton steps on f itself in float64, so
it matches ``pixel_rays`` to 1e-9 px; directions beyond the table (past the image
corners by half their radius, or where the angle stops rising with rho) give NaN.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hps_core.atomic import write_atomic
from hps_core.errors import InputError, read_json

PARAM_COUNT = {"PINHOLE": 4, "OPENCV": 8, "FULL_OPENCV": 12, "OPENCV_FISHEYE": 8}
OCAM_MIN_PARAMS = 7  # cx, cy, c, d, e and at least a0, a1
MODELS = (*PARAM_COUNT, "OCAM")
PERSPECTIVE_MODELS = ("PINHOLE", "OPENCV", "FULL_OPENCV")  # straight lines through a lens, z > 0


@dataclass
class Camera:
    model: str
    width: int
    height: int
    params: np.ndarray
    extra: dict = field(default_factory=dict)  # e.g. calibration residuals, kept in camera.json
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.params = np.asarray(self.params, dtype=np.float64)
        if self.model not in MODELS:
            raise ValueError(f"unknown camera model {self.model!r} (known: {', '.join(MODELS)})")
        if self.model == "OCAM":
            if self.params.ndim != 1 or len(self.params) < OCAM_MIN_PARAMS:
                raise ValueError(
                    f"OCAM takes at least {OCAM_MIN_PARAMS} parameters (cx, cy, c, d, e, a0, a1, ...), "
                    f"got {self.params.shape}"
                )
            c, d, e = self.params[2:5]
            if abs(c - d * e) < 1e-9:
                raise ValueError("OCAM affine matrix [[c, d], [e, 1]] is singular")
        elif self.params.shape != (PARAM_COUNT[self.model],):
            raise ValueError(f"{self.model} takes {PARAM_COUNT[self.model]} parameters, got {self.params.shape}")
        if not np.isfinite(self.params).all():
            raise ValueError(f"{self.model} parameters are not finite: {self.params}")

    @property
    def K(self) -> np.ndarray:
        if self.model == "OCAM":
            raise ValueError("an OCAM camera has no intrinsic matrix K")
        fx, fy, cx, cy = self.params[:4]
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

    @property
    def dist(self) -> np.ndarray:
        """OpenCV distortion coefficients: (k1, k2, p1, p2), (k1, k2, p1, p2, k3, k4, k5, k6)
        for FULL_OPENCV, or fisheye (k1, k2, k3, k4)."""
        if self.model == "OCAM":
            raise ValueError("an OCAM camera has no OpenCV distortion coefficients")
        return self.params[4:].copy() if len(self.params) > 4 else np.zeros(4)

    @property
    def focal(self) -> float:
        """The horizontal focal length at the image centre, in pixels (fx; -a0 for OCAM)."""
        return float(-self.params[5] if self.model == "OCAM" else self.params[0])

    @property
    def max_angle(self) -> float:
        """The largest angle (radians) between the optical axis and a ray of the image."""

        def compute():
            w, h = self.width - 1.0, self.height - 1.0
            t = np.linspace(0.0, 1.0, 257)
            border = np.concatenate(
                [
                    np.stack([t * w, 0 * t], 1),
                    np.stack([t * w, 0 * t + h], 1),
                    np.stack([0 * t, t * h], 1),
                    np.stack([0 * t + w, t * h], 1),
                ]
            )
            rays = self.pixel_rays(border)
            return float(np.arccos(np.clip(rays[:, 2], -1.0, 1.0)).max())

        return self._cached("max_angle", compute)

    def _cached(self, name: str, compute):
        # Keyed by the parameters too, so a camera whose params are edited recomputes.
        key = (name, self.params.tobytes(), self.width, self.height)
        if key not in self._cache:
            self._cache[key] = compute()
        return self._cache[key]

    def project(self, points: np.ndarray, dtype=np.float64) -> np.ndarray:
        """(N, 2) pixels of (N, 3) points in camera coordinates, computed in ``dtype``
        (float32 halves the time of a big cloud, at about 1e-4 px).

        The same maths as ``cv2.projectPoints`` (PINHOLE, OPENCV, FULL_OPENCV) and
        ``cv2.fisheye.projectPoints`` (OPENCV_FISHEYE), vectorized in numpy, for points
        with z > 0. OPENCV_FISHEYE takes the angle from the axis as atan2(|xy|, z), so a
        point behind the lens plane lands beyond 90 degrees instead of mirrored."""
        p = np.asarray(points, dtype=dtype).reshape(-1, 3)
        return np.stack(self.project_xyz(p[:, 0], p[:, 1], p[:, 2]), axis=1)

    def project_xyz(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`project` of coordinate arrays (N,) each, in their dtype: (u (N,), v (N,))."""
        if self.model == "OCAM":
            return self._project_ocam(x, y, z)
        fx, fy, cx, cy = (float(v) for v in self.params[:4])
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            if self.model == "OPENCV_FISHEYE":
                k1, k2, k3, k4 = (float(v) for v in self.params[4:])
                rxy = np.hypot(x, y)
                theta = np.arctan2(rxy, z)
                t2 = theta * theta
                theta_d = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
                # cv2 keeps the undistorted x/z within 1e-8 of the axis
                scale = np.where(rxy > 1e-8 * np.abs(z), theta_d / rxy, 1 / z)
                xn, yn = x * scale, y * scale
            else:
                inv = 1 / z
                xn, yn = x * inv, y * inv
                if self.model != "PINHOLE":
                    xn, yn = _distort(xn, yn, [float(v) for v in self.params[4:]])
        return fx * xn + cx, fy * yn + cy

    def pixel_rays(self, pixels: np.ndarray) -> np.ndarray:
        """(N, 3) unit rays in camera coordinates through (N, 2) pixels (undistorted)."""
        px = np.ascontiguousarray(pixels, dtype=np.float64).reshape(-1, 2)
        if self.model == "OCAM":
            xs, ys = self._ocam_sensor(px[:, 0], px[:, 1])
            rays = np.stack([ys, xs, -np.polynomial.polynomial.polyval(np.hypot(xs, ys), self.params[5:])], axis=1)
            return rays / np.linalg.norm(rays, axis=1, keepdims=True)
        fx, fy, cx, cy = self.params[:4]
        xd = np.stack([(px[:, 0] - cx) / fx, (px[:, 1] - cy) / fy], axis=1)
        if self.model == "OPENCV_FISHEYE":
            # Solve theta_d(theta) = |xd| by Newton, as cv2.fisheye.undistortPoints does, but
            # returning the ray itself, so that angles past 90 degrees come out right too.
            theta_d = np.hypot(xd[:, 0], xd[:, 1])
            theta = undistort_fisheye_angle(theta_d, *self.dist)
            with np.errstate(divide="ignore", invalid="ignore"):
                s = np.where(theta_d > 1e-12, np.sin(theta) / theta_d, 1.0)
            return np.stack([xd[:, 0] * s, xd[:, 1] * s, np.cos(theta)], axis=1)
        xy = undistort_normalized(xd, *self.dist) if self.model != "PINHOLE" else xd
        rays = np.concatenate([xy, np.ones((len(px), 1))], axis=1)
        return rays / np.linalg.norm(rays, axis=1, keepdims=True)

    # OCAM ------------------------------------------------------------------------------

    def _ocam_sensor(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """OCamCalib's sensor coordinates (x_ocam along rows, y_ocam along columns) of pixels."""
        cx, cy, c, d, e = self.params[:5]
        row, col = v - cy, u - cx
        inv_det = 1.0 / (c - d * e)
        return inv_det * (row - d * col), inv_det * (-e * row + c * col)

    def _ocam_table(self) -> tuple[float, np.ndarray]:
        """(angle step, rho at angles 0, step, 2 step, ...): the inverse of the cam2world
        polynomial on a uniform grid of the angle from the axis (so a lookup is an index,
        not a search), out to 1.5 times the farthest image corner or to where the angle
        stops rising."""

        def compute():
            w, h = self.width - 1.0, self.height - 1.0
            corners = np.array([[0, 0], [w, 0], [0, h], [w, h]])
            xs, ys = self._ocam_sensor(corners[:, 0], corners[:, 1])
            rho = np.linspace(0.0, 1.5 * np.hypot(xs, ys).max(), 16385)
            angle = np.arctan2(rho, -np.polynomial.polynomial.polyval(rho, self.params[5:]))
            falling = np.flatnonzero(np.diff(angle) <= 0)
            stop = falling[0] + 1 if len(falling) else len(rho)
            if stop < 16:
                raise ValueError(
                    "OCAM polynomial does not map the image centre's neighbourhood to rising angles "
                    "(a0 must be negative, as OCamCalib fits it)"
                )
            step = angle[stop - 1] / 8192
            return step, np.interp(np.arange(8193) * step, angle[:stop], rho[:stop])

        return self._cached("ocam_table", compute)

    def _project_ocam(self, x, y, z) -> tuple[np.ndarray, np.ndarray]:
        cx, cy, c, d, e = (float(v) for v in self.params[:5])
        a = self.params[5:]
        da = a[1:] * np.arange(1, len(a))
        step, table = self._ocam_table()
        rxy = np.hypot(x, y)
        s = np.arctan2(rxy, z) * (1.0 / step)
        i = np.clip(s, 0, len(table) - 2).astype(np.int32)
        lo = table[i].astype(s.dtype, copy=False)
        rho = lo + (s - i) * (table[i + 1].astype(s.dtype, copy=False) - lo)
        rho[s > len(table) - 1] = np.nan  # beyond the table: not a direction the model maps
        # Newton on g(rho) = rxy f(rho) + z rho, zero where the ray (rho, f(rho)) meets the point's:
        # the table alone is good to 1e-4 px, all that float32 can hold anyway.
        for _ in range(2 if rho.dtype == np.float64 else 0):
            g = rxy * _horner(a, rho) + z * rho
            dg = rxy * _horner(da, rho) + z
            rho = rho - g / dg
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(rxy > 0, rho / rxy, rho * 0)  # keeps NaN: straight behind is unmapped too
        xs, ys = y * scale, x * scale  # OCamCalib's axes: x along rows, y along columns
        return e * xs + ys + cx, c * xs + d * ys + cy

    # camera.json -----------------------------------------------------------------------

    def to_json(self) -> dict:
        return {
            "model": self.model,
            "width": int(self.width),
            "height": int(self.height),
            "params": [float(p) for p in self.params],
            **self.extra,
        }

    def save(self, path: Path) -> None:

        write_atomic(Path(path), json.dumps(self.to_json(), indent=2) + "\n")

    @classmethod
    def from_json(cls, data: dict, path: Path | str = "camera.json") -> Camera:
        """The camera of a camera.json entry; an input error naming ``path`` when it is not one."""
        try:
            extra = {k: v for k, v in data.items() if k not in ("model", "width", "height", "params")}
            return cls(
                str(data["model"]), int(data["width"]), int(data["height"]), np.asarray(data["params"], float), extra
            )
        except (AttributeError, KeyError, TypeError, ValueError) as exc:
            raise InputError(path, f"not a camera.json (model, width, height, params): {exc}") from None

    @classmethod
    def from_colmap(cls, model: str, width: int, height: int, params) -> Camera:
        """The camera of a COLMAP camera (its model's name and parameters, COLMAP's pixel
        centres at +0.5): SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, FULL_OPENCV
        or OPENCV_FISHEYE, as the PINHOLE, OPENCV, FULL_OPENCV or OPENCV_FISHEYE camera that
        projects the same."""
        p = [float(v) for v in params]
        counts = {"SIMPLE_PINHOLE": 3, "PINHOLE": 4, "SIMPLE_RADIAL": 4, "RADIAL": 5, **PARAM_COUNT}
        if model not in counts:
            raise ValueError(f"COLMAP camera model {model!r} has no equivalent here (known: {', '.join(counts)})")
        if len(p) != counts[model]:
            raise ValueError(f"a COLMAP {model} camera has {counts[model]} parameters, got {len(p)}")
        if model.startswith("SIMPLE_") or model == "RADIAL":
            f, cx, cy, *k = p
            p = [f, f, cx, cy, *k]
        ours = {"SIMPLE_PINHOLE": "PINHOLE", "SIMPLE_RADIAL": "OPENCV", "RADIAL": "OPENCV"}.get(model, model)
        p[2] -= 0.5  # COLMAP's pixel centres are at +0.5, ours (OpenCV's) at integers
        p[3] -= 0.5
        p += [0.0] * (PARAM_COUNT[ours] - len(p))
        return cls(ours, int(width), int(height), p)

    @classmethod
    def load(cls, path: Path) -> Camera:
        path = Path(path)
        return cls.from_json(read_json(path, "camera"), path)


def _horner(coeffs: np.ndarray, x: np.ndarray) -> np.ndarray:
    """sum coeffs[i] x^i, in x's dtype."""
    out = np.full_like(x, float(coeffs[-1]))
    for ci in coeffs[-2::-1]:
        out = out * x + float(ci)
    return out


def ocam_from_calib_results(path: Path, one_based: bool = True) -> Camera:
    """An OCAM camera from OCamCalib's ``calib_results.txt`` (cam2world polynomial,
    inverse polynomial, centre "row column", affine "c d e", size "height width"). The
    inverse polynomial is not kept: :meth:`Camera.project` inverts the cam2world one.
    ``one_based``: OCamCalib's MATLAB toolbox writes 1-based pixel coordinates."""
    path = Path(path)
    try:
        lines = [
            ln.split()
            for ln in path.read_text(encoding="utf-8").splitlines()
            if ln.strip() and not ln.lstrip().startswith("#")
        ]
        pol = [float(v) for v in lines[0][1 : 1 + int(lines[0][0])]]
        row, col = (float(v) for v in lines[2][:2])
        c, d, e = (float(v) for v in lines[3][:3])
        height, width = (int(v) for v in lines[4][:2])
        shift = 1.0 if one_based else 0.0
        return Camera("OCAM", width, height, [col - shift, row - shift, c, d, e, *pol])
    except FileNotFoundError:
        raise InputError(path, "OCamCalib calibration file does not exist") from None
    except (IndexError, ValueError) as exc:
        raise InputError(path, f"not an OCamCalib calib_results.txt: {exc}") from None


def remap_maps(dst: Camera, src: Camera) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) float32 maps for ``cv2.remap``, H, W of ``dst``: for each pixel of ``dst``,
    the pixel of ``src`` that sees the same ray (both cameras at one centre, same axes).
    Rays beyond ``src``'s field of view (past its image border by a few pixels) map to -1,
    outside every image."""
    u, v = np.meshgrid(np.arange(dst.width, dtype=np.float64), np.arange(dst.height, dtype=np.float64))
    rays = dst.pixel_rays(np.stack([u.ravel(), v.ravel()], axis=1))
    px = src.project(rays)
    seen = rays[:, 2] >= np.cos(min(src.max_angle + 4.0 / src.focal, np.pi))
    px[~(seen & np.isfinite(px).all(axis=1))] = -1.0
    return px[:, 0].reshape(u.shape).astype(np.float32), px[:, 1].reshape(u.shape).astype(np.float32)


def look_at(eye, target, roll_rad: float = 0.0) -> np.ndarray:
    """(..., 4, 4) camera-to-world poses in OpenCV axes at ``eye`` (..., 3) looking at
    ``target``, world Z up, rolled by ``roll_rad`` about the optical axis. Looking straight
    up or down, any horizontal x axis will do."""
    eye = np.asarray(eye, float)
    z = np.asarray(target, float) - eye
    z = z / np.maximum(np.linalg.norm(z, axis=-1, keepdims=True), 1e-12)
    x = np.cross(z, [0.0, 0.0, 1.0])
    norm = np.linalg.norm(x, axis=-1, keepdims=True)
    x = np.where(norm < 1e-9, [1.0, 0.0, 0.0], x / np.maximum(norm, 1e-12))
    y = np.cross(z, x)
    c, s = np.cos(roll_rad), np.sin(roll_rad)
    x, y = c * x + s * y, -s * x + c * y
    pose = np.broadcast_to(np.eye(4), (*eye.shape[:-1], 4, 4)).copy()
    pose[..., :3, :3] = np.stack([x, y, z], axis=-1)
    pose[..., :3, 3] = eye
    return pose


def _radial(r2, k):
    """OpenCV's radial factor and its derivative in r2, for 4 or 8 distortion coefficients."""
    k1, k2 = k[0], k[1]
    if len(k) == 4 or not any(k[4:]):
        return 1 + k1 * r2 + k2 * r2 * r2, k1 + 2 * k2 * r2
    k3, k4, k5, k6 = k[4:]
    num = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    den = 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
    d_num = k1 + r2 * (2 * k2 + 3 * k3 * r2)
    d_den = k4 + r2 * (2 * k5 + 3 * k6 * r2)
    return num / den, (d_num * den - num * d_den) / (den * den)


def _distort(x, y, k):
    """OpenCV's distortion of normalized coordinates x, y; k = (k1, k2, p1, p2[, k3, k4, k5, k6])."""
    p1, p2 = k[2], k[3]
    r2 = x * x + y * y
    radial, _ = _radial(r2, k)
    xy2 = 2 * x * y
    return x * radial + p1 * xy2 + p2 * (r2 + 2 * x * x), y * radial + p1 * (r2 + 2 * y * y) + p2 * xy2


def distort_normalized(
    xy: np.ndarray,
    k1: float,
    k2: float,
    p1: float,
    p2: float,
    k3: float = 0.0,
    k4: float = 0.0,
    k5: float = 0.0,
    k6: float = 0.0,
) -> np.ndarray:
    """OpenCV's radial-tangential distortion of (N, 2) normalized coordinates (the rational
    model when any of k3..k6 is set)."""
    return np.stack(_distort(xy[:, 0], xy[:, 1], (k1, k2, p1, p2, k3, k4, k5, k6)), axis=1)


def undistort_normalized(
    xd: np.ndarray,
    k1: float,
    k2: float,
    p1: float,
    p2: float,
    k3: float = 0.0,
    k4: float = 0.0,
    k5: float = 0.0,
    k6: float = 0.0,
    iterations: int = 30,
) -> np.ndarray:
    """Invert :func:`distort_normalized` by Newton's method. OpenCV's fixed-point
    ``undistortPoints`` diverges near the corners of a wide-angle lens; Newton with the
    analytic Jacobian converges there too, as long as the model is monotonic."""
    k = (k1, k2, p1, p2, k3, k4, k5, k6)
    xy = xd.copy()
    for _ in range(iterations):
        x, y = xy[:, 0], xy[:, 1]
        r2 = x * x + y * y
        radial, d_radial = _radial(r2, k)
        d_radial = 2 * d_radial  # d(radial)/dx = d_radial * x
        err = np.stack(_distort(x, y, k), axis=1) - xd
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


def undistort_fisheye_angle(
    theta_d: np.ndarray, k1: float, k2: float, k3: float, k4: float, iterations: int = 30
) -> np.ndarray:
    """The angle from the axis theta (N,) of OPENCV_FISHEYE's distorted radius
    theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8) (N,), by
    Newton's method; NaN where it does not converge to a non-negative angle."""
    theta = np.asarray(theta_d, dtype=np.float64).copy()
    for _ in range(iterations):
        t2 = theta * theta
        f = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - theta_d
        df = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
        step = f / df
        theta = theta - step
        if not np.abs(step).max() > 1e-14:
            break
    t2 = theta * theta
    bad = ~(np.abs(theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - theta_d) < 1e-9) | (theta < 0)
    theta[bad] = np.nan
    return theta


def gopro_like(width: int, height: int) -> Camera:
    """A GoPro-like wide head camera (strong barrel distortion, modelled with OPENCV's
    k1, k2, p1, p2, as GoPro calibrations usually are), at any resolution."""
    f = 0.42 * width  # about 110 degrees across the image through the barrel distortion
    return Camera(
        "OPENCV",
        width,
        height,
        np.array(
            [f, f, (width - 1) / 2 + 0.004 * width, (height - 1) / 2 - 0.003 * height, -0.25, 0.065, 0.0006, -0.0004]
        ),
    )


def equidistant_ocam(width: int, height: int, fov_deg: float = 180.0, degree: int = 4) -> Camera:
    """An OCAM camera like an equidistant fisheye (rho = f theta, centred) that sees
    ``fov_deg`` across the image width: the cam2world polynomial of ``degree`` fitted to
    z(rho) = -rho / tan(rho / f) out to 1.1 times the half width, as OCamCalib fits a
    lens over the part of the image its checkerboards cover (the corners extrapolate)."""
    f = (width / 2) / np.radians(fov_deg / 2)
    rho = np.linspace(0.0, 0.55 * width, 400)
    x = rho / f
    if x[-1] >= np.pi * 0.9:
        raise ValueError(f"an equidistant OCAM sees less than 290 degrees across, not {fov_deg}")
    z = -f * np.where(x > 0, x / np.tan(np.maximum(x, 1e-12)), 1.0)
    poly = np.polynomial.polynomial.polyfit(rho, z, degree)
    return Camera("OCAM", width, height, [(width - 1) / 2, (height - 1) / 2, 1.0, 0.0, 0.0, *poly])
