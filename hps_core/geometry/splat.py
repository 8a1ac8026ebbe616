"""Point-cloud surface splatting: the scan as a camera of any model sees it, and images
resampled between cameras.

:func:`render_splats` draws every point of a cloud as a square of pixels with a
z-buffer: each pixel holds the colour, index and depth of the nearest point whose splat
covers it. The mapping stage renders the scan from each database camera this way, so
every photo pixel gets the scan point it sees (the index map), as Figure 1 of the HPS
paper shows.

Splat size. A point stands for a square of the surface ``point_size`` metres wide (the
scan spacing), so its splat is that square's size in pixels at the point's range: a
(2k + 1) x (2k + 1) square around the point's pixel, with
``k = round(point_size / 2 * scale / range)`` clamped to [0, max_radius], where
``scale`` is the camera's pixels per radian at that pixel (the larger of the radial and
the tangential one, so a fisheye's stretched periphery and a pinhole's corners get no
holes). A fixed world size, rather than a fixed pixel size, closes near surfaces (whose
points land several pixels apart) without bloating far ones: once the points are denser
than the pixels, a splat is one pixel (k = 0), and a far surface keeps its own detail
instead of the nearest of each 3 x 3 block. ``max_radius`` bounds the cost of points
right in front of the lens. A square as wide as the spacing leaves pinholes where the
scan's lattice runs diagonal to the pixels; about 1.5 times the nearest-neighbour
spacing (:func:`estimate_spacing`) closes them.

"Nearest" is the smallest range (distance to the camera centre), for every model:
fisheye and OCAM cameras see to 90 degrees and beyond, where z says nothing. The depth
map holds the visible point's camera-frame z (metres), 0 where no point is seen.

The z-buffer needs no sort: a point's key is its float32 range's bits (which order like
the ranges, for positive floats) above its 32-bit index, and ``np.minimum.at`` keeps the
smallest key per pixel (safe with repeated pixels, unlike fancy assignment). It runs in
two passes. The first keeps one point per centre pixel; that loses nothing, because of
two points at one centre pixel the nearer has the larger (or equal) splat and covers
every pixel the farther one would. The second spreads the survivors over their squares,
one batch per splat size: a dense batch by a separable square min filter over the image,
a sparse one by scattering its squares.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import cv2
import numpy as np
from scipy.spatial import cKDTree

from hps_core.geometry.camera import PERSPECTIVE_MODELS, Camera, remap_maps

DEFAULT_POINT_SIZE = 0.01  # m; the synthetic scans' spacing
DEFAULT_MAX_RADIUS = 8  # px; splats of at most 17 x 17 pixels
NEAR = 1e-3  # m; points closer to the camera centre are dropped
EMPTY = np.iinfo(np.int64).max
INDEX_MASK = np.int64(0xFFFFFFFF)
DENSE_FRACTION = 0.25  # a splat size whose squares hold more entries than this share of the buffer is min-filtered


class Splats(NamedTuple):
    rgb: np.ndarray | None  # (H, W, 3) uint8, the background where empty; None without colours
    index: np.ndarray  # (H, W) int32, the visible point's index, -1 where empty
    depth: np.ndarray  # (H, W) float32, the visible point's camera-frame z (m), 0 where empty


def check_rigid(cam_to_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R (3, 3), t (3,)) of a camera-to-world rigid transform, checked: a ValueError
    unless it is a finite (4, 4) rotation plus translation."""
    m = np.asarray(cam_to_world, dtype=np.float64)
    if m.shape != (4, 4):
        raise ValueError(f"cam_to_world must be a (4, 4) matrix, got shape {m.shape}")
    if not np.isfinite(m).all():
        raise ValueError("cam_to_world has non-finite entries")
    if not np.allclose(m[3], [0, 0, 0, 1], atol=1e-9):
        raise ValueError(f"cam_to_world's last row must be [0, 0, 0, 1], got {m[3]}")
    r = m[:3, :3]
    if not np.allclose(r.T @ r, np.eye(3), atol=1e-5) or np.linalg.det(r) < 0:
        raise ValueError("cam_to_world is not a rigid transform (its 3 x 3 block is not a rotation)")
    return r, m[:3, 3]


def pixel_scale(camera: Camera, samples: int = 512) -> tuple[np.ndarray, np.ndarray]:
    """(distance from the image centre in px, pixels per radian there), increasing distance:
    the larger of the radial and the tangential scale, the largest over the four image
    axis directions. Cached on the camera."""

    def compute():
        centre = camera.project(np.array([[0.0, 0.0, 1.0]]))[0]
        top = min(camera.max_angle * 1.05 + 0.02, np.pi * 0.999)
        theta = np.linspace(0.0, top, samples)
        radii, scales = [], []
        for ax, ay in ((1, 0), (0, 1), (-1, 0), (0, -1)):
            rays = np.stack([ax * np.sin(theta), ay * np.sin(theta), np.cos(theta)], axis=1)
            px = camera.project(rays)
            ok = np.isfinite(px).all(axis=1)
            ok &= np.cumprod(ok).astype(bool)  # up to the first direction the model cannot project
            r = np.hypot(*(px[ok] - centre).T)
            radial = np.gradient(r, theta[ok]) if ok.sum() > 1 else np.full(ok.sum(), camera.focal)
            tangential = np.where(theta[ok] > 1e-6, r / np.maximum(np.sin(theta[ok]), 1e-12), radial)
            keep = np.concatenate([[True], np.diff(r) > 0])  # a radius that stops growing ends the table
            keep &= np.cumprod(keep).astype(bool)
            radii.append(r[keep])
            scales.append(np.maximum(radial, tangential)[keep])
        grid = np.linspace(0.0, max(r[-1] for r in radii), samples)
        scale = np.max([np.interp(grid, r, s) for r, s in zip(radii, scales)], axis=0)
        return grid, np.maximum(scale, 1e-6)

    return camera._cached("pixel_scale", compute)


def _scale_image(camera: Camera, pad: int) -> np.ndarray:
    """(H + 2 pad, W + 2 pad) float32 pixels per radian (:func:`pixel_scale`) at each
    pixel of the image padded by ``pad``. Cached on the camera."""

    def compute():
        grid, scale = pixel_scale(camera)
        centre = camera.project(np.array([[0.0, 0.0, 1.0]]))[0]
        u = np.arange(-pad, camera.width + pad) - centre[0]
        v = np.arange(-pad, camera.height + pad) - centre[1]
        return np.interp(np.hypot(u[None, :], v[:, None]), grid, scale).astype(np.float32)

    return camera._cached(f"scale_image_{pad}", compute)


def _radius(scale: np.ndarray, ranges: np.ndarray, point_size: float, max_radius: int) -> np.ndarray:
    k = np.rint(scale * np.float32(0.5 * point_size) / ranges)
    return np.minimum(k, max_radius).astype(np.int32)


def splat_radius(
    camera: Camera,
    pixels: np.ndarray,
    ranges: np.ndarray,
    point_size: float = DEFAULT_POINT_SIZE,
    max_radius: int = DEFAULT_MAX_RADIUS,
) -> np.ndarray:
    """(N,) int32 half-widths k of the splats of points at integer centre ``pixels`` (N, 2),
    within ``max_radius`` of the image, and ``ranges`` (N,) metres: each covers the
    (2k + 1)^2 pixels around its centre (as :func:`render_splats` draws them)."""
    px = np.asarray(pixels, dtype=np.int64).reshape(-1, 2) + max_radius
    image = _scale_image(camera, max_radius)
    if ((px < 0) | (px >= [image.shape[1], image.shape[0]])).any():
        raise ValueError(f"pixels must lie within max_radius={max_radius} of the image")
    return _radius(image[px[:, 1], px[:, 0]], np.asarray(ranges, dtype=np.float32), point_size, max_radius)


def _check_cloud(points, colors) -> tuple[np.ndarray, np.ndarray | None]:
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got shape {pts.shape}")
    if len(pts) == 0:
        raise ValueError("the point cloud is empty")
    if len(pts) >= 2**31:
        raise ValueError(f"at most 2^31 - 1 points, got {len(pts)}")
    if not (np.issubdtype(pts.dtype, np.floating) or np.issubdtype(pts.dtype, np.integer)):
        raise ValueError(f"points must be numbers, got dtype {pts.dtype}")
    pts = np.asarray(pts, dtype=np.float32)
    if not np.isfinite(pts).all():
        raise ValueError("points have non-finite coordinates")
    if colors is not None:
        colors = np.asarray(colors)
        if colors.shape != pts.shape:
            raise ValueError(f"colors must be (N, 3) like points {pts.shape}, got shape {colors.shape}")
        if colors.dtype != np.uint8:
            raise ValueError(f"colors must be uint8, got dtype {colors.dtype}")
    return pts, colors


def _window_min(a: np.ndarray, n: int, axis: int) -> np.ndarray:
    """min over each run of ``n`` along ``axis`` (length L - n + 1), by doubling runs."""

    def cut(x, lo, hi):
        return x[(slice(None),) * axis + (slice(lo, hi),)]

    m, span = a, 1
    while 2 * span <= n:
        m = np.minimum(cut(m, 0, -span), cut(m, span, None))
        span *= 2
    if span < n:
        m = np.minimum(cut(m, 0, m.shape[axis] - (n - span)), cut(m, n - span, None))
    return m


def render_splats(
    points: np.ndarray,
    colors: np.ndarray | None,
    camera: Camera,
    cam_to_world: np.ndarray,
    point_size: float = DEFAULT_POINT_SIZE,
    max_radius: int = DEFAULT_MAX_RADIUS,
    background=(0, 0, 0),
    timings: dict | None = None,
) -> Splats:
    """The cloud as ``camera`` at pose ``cam_to_world`` (4, 4) sees it: (rgb (H, W, 3)
    uint8, index (H, W) int32 with -1 for empty, depth (H, W) float32 camera-frame z).

    ``points`` (N, 3) world coordinates (computed in float32: pass float32 to save a
    copy), ``colors`` (N, 3) uint8 or None (then ``rgb`` is None). ``point_size``: the
    surface width a point stands for, in metres (the scan spacing; see the module
    docstring). ``timings``, when given, gets the seconds of the ``project`` (input
    checks, transform, culling, projection), ``zbuffer`` and ``gather`` stages."""
    t0 = time.perf_counter()
    if not isinstance(camera, Camera):
        raise ValueError(f"camera must be a hps_core.geometry.camera.Camera, got {type(camera).__name__}")
    if not point_size > 0:
        raise ValueError(f"point_size must be positive, got {point_size}")
    if int(max_radius) != max_radius or max_radius < 0:
        raise ValueError(f"max_radius must be a whole number of pixels >= 0, got {max_radius}")
    pad = int(max_radius)
    rot, t = check_rigid(cam_to_world)
    pts, colors = _check_cloud(points, colors)

    # World to camera, X_cam = R^T (X - t), as rows x, y, z (contiguous, so the steps below
    # run at memory speed); float32 is plenty at scan scale.
    xyz = rot.T.astype(np.float32) @ pts.T
    xyz -= (t @ rot).astype(np.float32)[:, None]
    x, y, z = xyz
    ranges = np.sqrt(x * x + y * y + z * z)
    grid, scale = pixel_scale(camera)
    reach = min(camera.max_angle + (pad + 2) / scale.min(), np.pi)
    if camera.model in PERSPECTIVE_MODELS:
        reach = min(reach, np.radians(89.9))  # a pinhole would mirror the points behind it into view
    sel = np.flatnonzero((z >= np.float32(np.cos(reach)) * ranges) & (ranges > NEAR))
    u, v = camera.project_xyz(x[sel], y[sel], z[sel])
    w, h = camera.width, camera.height
    # Centres within ``pad`` of the image, in a buffer padded by 2 pad so that a splat's
    # flat offsets never wrap round a row.
    wp, hp = w + 4 * pad, h + 4 * pad
    u = np.floor(u + np.float32(0.5 + 2 * pad))
    v = np.floor(v + np.float32(0.5 + 2 * pad))
    inside = np.flatnonzero((u >= pad) & (u < w + 3 * pad) & (v >= pad) & (v < h + 3 * pad))  # NaN fails
    sel = sel[inside]
    cell = v[inside].astype(np.int64) * wp + u[inside].astype(np.int64)
    t1 = time.perf_counter()

    # Pass 1: the nearest point per centre pixel.
    keys = (ranges[sel].view(np.int32).astype(np.int64) << 32) | sel
    buf = np.full(hp * wp, EMPTY, dtype=np.int64)
    np.minimum.at(buf, cell, keys)
    cell = np.flatnonzero(buf != EMPTY)
    key = buf[cell]
    k = _radius(
        _scale_image(camera, 2 * pad).ravel()[cell], (key >> 32).astype(np.int32).view(np.float32), point_size, pad
    )
    # Pass 2: each survivor over its (2k + 1)^2 square, in place (a survivor is one of the
    # candidates of its own centre pixel). Dense groups by a square min filter, sparse
    # ones by scattering their squares.
    grid2d = buf.reshape(hp, wp)
    for r in np.unique(k[k > 0]):
        group = np.flatnonzero(k == r)
        n = 2 * r + 1
        if len(group) * n * n > DENSE_FRACTION * buf.size:
            layer = np.full(buf.size, EMPTY, dtype=np.int64)
            layer[cell[group]] = key[group]
            m = _window_min(_window_min(layer.reshape(hp, wp), n, 1), n, 0)
            inner = grid2d[r : hp - r, r : wp - r]
            np.minimum(inner, m, out=inner)
        else:
            d = np.arange(-r, r + 1)
            offsets = (d[:, None] * wp + d[None, :]).ravel()
            np.minimum.at(buf, (cell[group, None] + offsets).ravel(), np.repeat(key[group], n * n))
    t2 = time.perf_counter()

    crop = grid2d[2 * pad : 2 * pad + h, 2 * pad : 2 * pad + w]
    index = (crop & INDEX_MASK).astype(np.int32)  # EMPTY's low word is -1
    empty = index < 0
    depth = np.take(z, index)
    depth[empty] = 0.0
    rgb = None
    if colors is not None:
        rgb = np.take(colors, index, axis=0)
        rgb[empty] = np.asarray(background, dtype=np.uint8)
    t3 = time.perf_counter()
    if timings is not None:
        timings.update(project=t1 - t0, zbuffer=t2 - t1, gather=t3 - t2)
    return Splats(rgb, index, depth)


def estimate_spacing(points: np.ndarray, samples: int = 2000, seed: int = 0) -> float:
    """The scan spacing of a cloud (N, 3): the median distance from ``samples`` random
    points to their nearest neighbour (metres), a ``point_size`` for :func:`render_splats`."""

    pts, _ = _check_cloud(points, None)
    if len(pts) < 2:
        raise ValueError("a spacing needs at least two points")
    pick = np.random.default_rng(seed).choice(len(pts), min(samples, len(pts)), replace=False)
    dist, _ = cKDTree(pts).query(pts[pick], k=2)
    return float(np.median(dist[:, 1]))


# Resampling onto a perspective camera -------------------------------------------------


def perspective_camera(camera: Camera, fov_deg: float = 110.0, focal: float | None = None) -> Camera:
    """A PINHOLE camera to undistort ``camera``'s images onto: the same centre and axes,
    ``fov_deg`` across the wider image side and the same aspect ratio, the principal
    point at the image centre, and ``camera``'s central focal length (so the middle of
    the image keeps its sampling density; towards the edges a pinhole stretches, which
    is why 100 to 120 degrees is about as wide as is worth it, even for a fisheye)."""
    if not 0 < fov_deg < 175:
        raise ValueError(f"a perspective camera's field of view must be in (0, 175) degrees, got {fov_deg}")
    f = float(camera.focal if focal is None else focal)
    span = 2 * f * np.tan(np.radians(fov_deg) / 2)
    long_side, short_side = max(camera.width, camera.height), min(camera.width, camera.height)
    a = int(np.ceil(span)) | 1
    b = int(round(span * short_side / long_side)) | 1
    width, height = (a, b) if camera.width >= camera.height else (b, a)
    return Camera("PINHOLE", width, height, [f, f, (width - 1) / 2, (height - 1) / 2])


def undistortion_maps(camera: Camera, pinhole_camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) float32 ``cv2.remap`` maps, H, W of ``pinhole_camera`` (any model, usually
    PINHOLE): for each of its pixels, where to sample ``camera``'s image (the ray through
    it, projected by ``camera``), -1 where ``camera`` does not see that ray. The inverse
    direction, for rendering distorted images, is :func:`hps_core.synth.headcam.distortion_maps`."""
    return remap_maps(pinhole_camera, camera)


def undistort_image(image: np.ndarray, maps: tuple[np.ndarray, np.ndarray], border_value=0) -> np.ndarray:
    """``image`` resampled through :func:`undistortion_maps` (bilinear), ``border_value``
    where the source camera sees nothing."""
    return cv2.remap(
        image,
        maps[0],
        maps[1],
        interpolation=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=border_value,
    )


def undistort_index_map(index: np.ndarray, maps: tuple[np.ndarray, np.ndarray], fill=-1) -> np.ndarray:
    """An index map (or depth map, any (H, W) array) resampled through
    :func:`undistortion_maps` by nearest neighbour, never mixing values, ``fill`` where
    the sample falls outside the source image."""
    index = np.asarray(index)
    if index.ndim != 2:
        raise ValueError(f"index must be an (H, W) map, got shape {index.shape}")
    h, w = index.shape
    u = np.floor(maps[0] + 0.5)
    v = np.floor(maps[1] + 0.5)
    ok = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    out = np.full(maps[0].shape, fill, dtype=index.dtype)
    out[ok] = index[v[ok].astype(np.intp), u[ok].astype(np.intp)]
    return out
