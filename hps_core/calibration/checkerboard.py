"""A camera's intrinsics from photos or a video of a checkerboard,
written as ``camera.json`` (COLMAP's model names and parameter order)::

    {"model": "OPENCV", "width": W, "height": H, "params": [fx, fy, cx, cy, k1, k2, p1, p2],
     "rms_px": ..., "per_view": [{"image", "rms_px"}], "rejected": [{"image", "reason"}],
     "board": {"cols", "rows", "square_m"}, "flags": ["CALIB_FIX_K3", ...], "source": "..."}

Steps: find the board's inner corners in each view (``cv2.findChessboardCorners``) and
refine them to sub-pixel precision (``cv2.cornerSubPix``); on a video, detect on a stride
of frames and keep a sharp, non-repeating set that covers the image, board scales and
tilts; solve with ``cv2.calibrateCamera``; drop the worst view while its reprojection
error stands out, and solve again. Every view left out is listed with its reason.

Board size is counted in inner corners (a 10 x 7 squares board is ``9x6``).
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
import time
import typing
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from hps_core.calibration.board import board_corners
from hps_core.config import CalibrateSection, CalibrationModel
from hps_core.errors import InputError
from hps_core.geometry.camera import PARAM_COUNT, Camera
from hps_core.media.audio import open_media
from hps_core.media.images import IMAGE_SUFFIXES
from hps_core.progress import EVERY_S

CALIBRATION_MODELS = typing.get_args(CalibrationModel)

# The fields of CalibrateSection that are calibrate()'s own arguments, not options.
_NOT_OPTIONS = ("board", "square_m")

_FLAG_NAMES = (
    "CALIB_USE_INTRINSIC_GUESS",
    "CALIB_FIX_ASPECT_RATIO",
    "CALIB_FIX_PRINCIPAL_POINT",
    "CALIB_ZERO_TANGENT_DIST",
    "CALIB_FIX_K1",
    "CALIB_FIX_K2",
    "CALIB_FIX_K3",
)
_SUBPIX_ITERATIONS = 50


@dataclass
class View:
    """One image's board: ``points`` (M, 2) float32 pixels of board corners ``ids`` (M,)
    (indices into :func:`board_corners`' row-by-row order)."""

    name: str
    points: np.ndarray
    ids: np.ndarray


def options(section: CalibrateSection | None = None, **overrides) -> dict:
    """The settings of a solve, as a dict: the fields of ``section`` (the config's defaults
    when None) but the board and square size, then ``overrides``; a ValueError for an
    unknown key."""
    base = dataclasses.asdict(section if section is not None else CalibrateSection())
    conf = {k: v for k, v in base.items() if k not in _NOT_OPTIONS}
    unknown = set(overrides) - set(conf)
    if unknown:
        raise ValueError(f"unknown calibrate option(s): {', '.join(sorted(unknown))}")
    return {**conf, **overrides}


def parse_board(text: str) -> tuple[int, int]:
    """``"9x6"`` -> (9, 6) inner corners; an input error naming ``--board`` otherwise."""
    parts = text.lower().replace("×", "x").split("x")
    try:
        cols, rows = (int(p) for p in parts)
    except ValueError:
        raise InputError("--board", f"{text!r} is not COLSxROWS (inner corners, e.g. 9x6)") from None
    if cols < 3 or rows < 3:
        raise InputError("--board", f"{text!r}: a board needs at least 3x3 inner corners")
    return cols, rows


def calib_flags(model: str, fix_aspect_ratio: bool = False, zero_tangent: bool = False) -> int:
    """cv2.calibrateCamera flags for a COLMAP ``model``. The rational terms k4..k6 stay off:
    calibrateCamera only frees them with CALIB_RATIONAL_MODEL."""
    if model not in CALIBRATION_MODELS:
        raise InputError("--model", f"unknown model {model!r} (expected {', '.join(CALIBRATION_MODELS)})")
    flags = {
        "OPENCV": cv2.CALIB_FIX_K3,
        "FULL_OPENCV": 0,
        "PINHOLE": cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST,
    }[model]
    if fix_aspect_ratio:
        flags |= cv2.CALIB_FIX_ASPECT_RATIO
    if zero_tangent:
        flags |= cv2.CALIB_ZERO_TANGENT_DIST
    return flags


def flag_names(flags: int) -> list[str]:
    return [name for name in _FLAG_NAMES if flags & getattr(cv2, name)]


# --- detection ------------------------------------------------------------------------------------


def corner_spacing(points: np.ndarray, cols: int, rows: int) -> float:
    """The smallest distance in pixels between neighbouring corners of a full (cols * rows, 2) grid."""
    grid = points.reshape(rows, cols, 2)
    return float(
        min(np.linalg.norm(np.diff(grid, axis=0), axis=-1).min(), np.linalg.norm(np.diff(grid, axis=1), axis=-1).min())
    )


def subpix_window(points: np.ndarray, cols: int, rows: int, fraction: float = CalibrateSection.window_fraction) -> int:
    """The cornerSubPix half-window for a board whose corners are (cols * rows, 2) ``points``:
    large enough to average the noise down, small enough to stay inside the corner's own
    four squares (and off the board's outer edge when its margin is thin)."""
    return int(np.clip(round(fraction * corner_spacing(points, cols, rows)), 3, 11))


def detect_board(gray: np.ndarray, cols: int, rows: int, max_side: int = 0) -> np.ndarray | None:
    """(cols * rows, 2) float32 approximate corners of the board in (H, W) uint8 ``gray``, or
    None. ``max_side`` > 0 detects on a copy downscaled to that size (the corners are scaled
    back to full resolution)."""
    scale = min(1.0, max_side / max(gray.shape)) if max_side else 1.0
    small = cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA) if scale < 1 else gray
    # No CALIB_CB_FAST_CHECK: in H.264 frames of a test board it let through a third of the
    # boards the full search finds. Speed on video comes from the stride and the downscale.
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(small, (cols, rows), flags=flags)
    if not found:
        return None
    # Pixel centres sit at integer coordinates at both resolutions (cv2.resize's convention).
    return ((corners.reshape(-1, 2) + 0.5) / scale - 0.5).astype(np.float32)


def refine_corners(
    gray: np.ndarray, points: np.ndarray, window: int, eps: float = CalibrateSection.subpix_eps
) -> np.ndarray:
    """(N, 2) float32 sub-pixel corners from (N, 2) approximate ``points`` in (H, W) uint8
    ``gray``, with a (2 window + 1)-pixel square search window."""
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, _SUBPIX_ITERATIONS, eps)
    refined = cv2.cornerSubPix(
        gray, points.reshape(-1, 1, 2).astype(np.float32).copy(), (window, window), (-1, -1), criteria
    )
    return refined.reshape(-1, 2)


def find_view(
    gray: np.ndarray, name: str, cols: int, rows: int, conf: dict, max_side: int = 0
) -> tuple[View | None, str | None]:
    """The view of one (H, W) uint8 image, or None and why it has none. Corners whose
    refinement window would leave the image are dropped: cornerSubPix pads the image by
    repeating its border there, which pulls those corners off."""
    coarse = detect_board(gray, cols, rows, max_side=max_side)
    if coarse is None:
        return None, "board not found"
    window = conf["subpix_window"] or subpix_window(coarse, cols, rows, conf["window_fraction"])
    points = refine_corners(gray, coarse, window, conf["subpix_eps"])
    h, w = gray.shape
    inside = (
        (points[:, 0] >= window)
        & (points[:, 0] <= w - 1 - window)
        & (points[:, 1] >= window)
        & (points[:, 1] <= h - 1 - window)
    )
    count, total = int(inside.sum()), cols * rows
    if count < conf["min_corner_fraction"] * total:
        return None, f"too few corners: {count} of {total} away from the image border"
    return View(name, points[inside], np.flatnonzero(inside)), None


def _sample(image: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Bilinear samples (...) of (H, W) float32 ``image`` at (..., 2) pixel ``points``."""
    flat = points.reshape(-1, 1, 2).astype(np.float32)
    values = cv2.remap(image, flat[..., 0], flat[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return values.reshape(points.shape[:-1])


def edge_blur(gray: np.ndarray, points: np.ndarray, cols: int, rows: int) -> float:
    """The blur of a board's edges in pixels: the sigma of the Gaussian that turns a step
    between two squares' levels into the steepest slope seen across the edge between them.
    Levels are read at the squares' centres, slopes along short profiles across the middle
    of every inner edge; the worse of the two edge directions counts, so that motion blur
    along either one shows. ``points`` (cols * rows, 2) are the board's corners."""
    grid = points.reshape(rows, cols, 2).astype(np.float64)
    image = gray.astype(np.float32)
    # The squares between inner corners, (rows - 1, cols - 1): their centres stay on the
    # plateau even when the blur is as wide as a third of a square.
    level = _sample(image, (grid[:-1, :-1] + grid[1:, :-1] + grid[:-1, 1:] + grid[1:, 1:]) / 4)
    # Inner edges only, those with a square on both sides: along the rows (corner j to j + 1
    # of rows 1..rows-2), then along the columns (corner i to i + 1 of columns 1..cols-2).
    edges = (
        ((grid[1:-1, :-1], grid[1:-1, 1:]), np.abs(level[:-1] - level[1:])),
        ((grid[:-1, 1:-1], grid[1:, 1:-1]), np.abs(level[:, :-1] - level[:, 1:])),
    )
    reach = 0.3 * corner_spacing(points, cols, rows)  # inside the two squares either side
    t = np.linspace(-reach, reach, 33)
    blurs = []
    for (a, b), contrast in edges:
        mid, along = ((a + b) / 2).reshape(-1, 2), (b - a).reshape(-1, 2)
        normal = np.stack([-along[:, 1], along[:, 0]], axis=1) / np.linalg.norm(along, axis=1, keepdims=True)
        profile = _sample(image, mid[:, None, :] + t[None, :, None] * normal[:, None, :])  # (E, 33)
        slope = np.abs(np.diff(profile, axis=1)).max(axis=1) / (t[1] - t[0])
        contrast = contrast.ravel()
        ok = (contrast > 10) & (slope > 0)  # grey levels: an edge washed out by glare says nothing
        if ok.any():
            blurs.append(float(np.median(contrast[ok] / (slope[ok] * math.sqrt(2 * math.pi)))))
    return max(blurs) if blurs else float("inf")


# --- choosing video views -------------------------------------------------------------------------


def view_features(view: View, cols: int, rows: int, width: int, height: int) -> np.ndarray:
    """(5,) where a view's board is: centre (u, v) as fractions of the image, size (square
    root of its share of the image area), and tilt (x, y of the board normal), the last
    from a pose under a rough guess of the lens (the choice needs no calibration)."""
    pts = view.points.astype(np.float64)
    centre = pts.mean(axis=0) / [width, height]
    size = math.sqrt(cv2.contourArea(cv2.convexHull(pts.astype(np.float32))) / (width * height))
    f = 0.8 * max(width, height)
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1]])
    obj = board_corners(cols, rows, 1.0)[view.ids]
    ok, rvec, _ = cv2.solvePnP(obj, pts, K, None, flags=cv2.SOLVEPNP_IPPE)
    normal = cv2.Rodrigues(rvec)[0][:, 2] if ok else np.array([0.0, 0.0, 1.0])
    return np.array([centre[0], centre[1], size, normal[0], normal[1]])


def _board_distance(a: View, b: View, total: int) -> float:
    """Mean distance in pixels between the corners two views of a ``total``-corner board
    share. OpenCV may number a board from either end, so the reversed order counts too."""
    full_a = np.full((total, 2), np.nan)
    full_a[a.ids] = a.points
    best = math.inf
    for order in (b.ids, total - 1 - b.ids):
        full_b = np.full((total, 2), np.nan)
        full_b[order] = b.points
        d = np.linalg.norm(full_a - full_b, axis=1)
        if np.isfinite(d).any():
            best = min(best, float(np.nanmean(d)))
    return best


def select_views(
    views: list[View],
    blur: np.ndarray,
    cols: int,
    rows: int,
    width: int,
    height: int,
    max_views: int,
    duplicate_px: float,
) -> tuple[list[int], dict[int, str]]:
    """Indices of up to ``max_views`` of ``views`` (with edge blur (V,)), and why each other
    one was left out. Sharpest first, a view within ``duplicate_px`` of a kept one is a
    near-duplicate; then, greedily, the view that covers the most image cells (8 x 6) and
    board-size and tilt classes not yet covered, ties going to the view farthest from the
    chosen ones in :func:`view_features`."""
    reasons: dict[int, str] = {}
    kept: list[int] = []
    for i in np.argsort(blur, kind="stable"):
        twin = next((j for j in kept if _board_distance(views[i], views[j], cols * rows) < duplicate_px), None)
        if twin is None:
            kept.append(int(i))
        else:
            reasons[int(i)] = f"near-duplicate of {views[twin].name}"
    feats = np.array([view_features(views[i], cols, rows, width, height) for i in kept])
    cells = np.zeros((len(kept), 48), dtype=bool)
    for k, i in enumerate(kept):
        u = np.clip((views[i].points[:, 0] / width * 8).astype(int), 0, 7)
        v = np.clip((views[i].points[:, 1] / height * 6).astype(int), 0, 5)
        cells[k, v * 8 + u] = True
    size_class = np.digitize(feats[:, 2], [0.25, 0.45])  # small, medium, large board
    tilt = np.hypot(feats[:, 3], feats[:, 4])
    quadrant = (np.round(np.arctan2(feats[:, 4], feats[:, 3]) / (np.pi / 2)).astype(int) % 4) + 1
    pose_class = size_class * 5 + np.where(tilt < math.sin(math.radians(15)), 0, quadrant)
    scale = np.array([1.0, 1.0, 2.0, 1.0, 1.0])  # size spans less of its range than the rest

    chosen: list[int] = []
    covered = np.zeros(48, dtype=bool)
    classes: set[int] = set()
    while len(chosen) < min(max_views, len(kept)):
        rest = [k for k in range(len(kept)) if k not in chosen]
        gain = (cells[rest] & ~covered).sum(axis=1) + 4.0 * np.array([pose_class[k] not in classes for k in rest])
        if chosen:
            gap = np.linalg.norm((feats[rest][:, None] - feats[chosen][None]) * scale, axis=-1).min(axis=1)
        else:
            gap = np.zeros(len(rest))
        k = rest[int(np.argmax(gain + np.minimum(gap, 0.99)))]
        chosen.append(k)
        covered |= cells[k]
        classes.add(int(pose_class[k]))
    for k in range(len(kept)):
        if k not in chosen:
            reasons[kept[k]] = f"not needed: {max_views} views cover the image better"
    return sorted(kept[k] for k in chosen), reasons


# --- solving --------------------------------------------------------------------------------------


def solve(
    views: list[View], object_points: np.ndarray, size: tuple[int, int], flags: int
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """cv2.calibrateCamera on ``views`` of a board with (N, 3) ``object_points``, for an
    image of ``size`` (width, height). Returns RMS in pixels, K (3, 3), the distortion
    (k1, k2, p1, p2, k3) (5,) and each view's RMS (V,)."""
    obj = [object_points[v.ids].astype(np.float32) for v in views]
    img = [v.points.reshape(-1, 1, 2).astype(np.float32) for v in views]
    # fx = fy when the aspect ratio is fixed: calibrateCamera keeps the ratio of the K it is given.
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(obj, img, size, np.eye(3), np.zeros(5), flags=flags)
    per_view = np.array(
        [
            np.sqrt(np.mean(np.sum((cv2.projectPoints(o, r, t, K, dist)[0] - p) ** 2, axis=-1)))
            for o, p, r, t in zip(obj, img, rvecs, tvecs)
        ]
    )
    return float(rms), K, dist.ravel()[:5], per_view


def calibrate_views(
    views: list[View],
    size: tuple[int, int],
    cols: int,
    rows: int,
    square: float,
    conf: dict,
    source: str | os.PathLike = "views",
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, list[View], list[tuple[str, str]]]:
    """Solve, then drop the worst view while its RMS is above max(reject_factor x median,
    reject_floor_px), and solve again. Returns RMS, K (3, 3), distortion (5,), per-view RMS
    (V,) of the views kept, those views, and (name, reason) of those dropped. An input error
    naming ``source`` when fewer than ``min_views`` remain."""
    flags = calib_flags(conf["model"], conf["fix_aspect_ratio"], conf["zero_tangent"])
    object_points = board_corners(cols, rows, square)
    views = list(views)
    dropped: list[tuple[str, str]] = []
    while True:
        if len(views) < conf["min_views"]:
            raise InputError(
                source,
                f"only {len(views)} usable view(s) of the {cols}x{rows} board, "
                f"need {conf['min_views']}" + (f" ({len(dropped)} dropped for reprojection error)" if dropped else ""),
            )
        try:
            rms, K, dist, per_view = solve(views, object_points, size, flags)
        except cv2.error as exc:
            raise InputError(source, f"calibration failed (are the views all alike?): {exc.err}") from None
        limit = max(conf["reject_factor"] * float(np.median(per_view)), conf["reject_floor_px"])
        worst = int(np.argmax(per_view))
        if per_view[worst] <= limit:
            break
        dropped.append((views[worst].name, f"reprojection RMS {per_view[worst]:.2f} px > {limit:.2f} px"))
        del views[worst]
    w, h = size
    if not (K[0, 0] > 0 and K[1, 1] > 0 and 0 <= K[0, 2] <= w and 0 <= K[1, 2] <= h):
        raise InputError(
            source,
            f"calibration diverged (fx {K[0, 0]:.1f}, cx {K[0, 2]:.1f}): "
            "give views with the board tilted and in the corners",
        )
    return rms, K, dist, per_view, views, dropped


def camera_params(model: str, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """COLMAP's parameters of ``model`` from K (3, 3) and OpenCV's (k1, k2, p1, p2, k3) (5,)."""
    intr = [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]
    if model == "PINHOLE":
        return np.array(intr)
    if model == "OPENCV":
        return np.array(intr + list(dist[:4]))
    return np.array(intr + list(dist[:5]) + [0.0, 0.0, 0.0])  # FULL_OPENCV: k4..k6 stay off


def _check_model(model: str) -> None:
    calib_flags(model)
    if model not in PARAM_COUNT:
        raise InputError(
            "--model", f"camera.json cannot hold {model} in this version (known: {', '.join(PARAM_COUNT)})"
        )


def make_camera(
    views: list[View],
    rejected: list[tuple[str, str]],
    size: tuple[int, int],
    cols: int,
    rows: int,
    square: float,
    conf: dict,
    source: str | os.PathLike,
) -> Camera:
    """The calibrated camera, with the residuals and every left-out view in ``extra``."""
    rms, K, dist, per_view, used, dropped = calibrate_views(views, size, cols, rows, square, conf, source)
    flags = calib_flags(conf["model"], conf["fix_aspect_ratio"], conf["zero_tangent"])
    extra = {
        "rms_px": round(rms, 5),
        "per_view": [{"image": v.name, "rms_px": round(float(e), 5)} for v, e in zip(used, per_view)],
        "rejected": [{"image": n, "reason": r} for n, r in list(rejected) + dropped],
        "board": {"cols": cols, "rows": rows, "square_m": square},
        "flags": flag_names(flags),
        "source": str(source),
    }
    return Camera(conf["model"], size[0], size[1], camera_params(conf["model"], K, dist), extra)


# --- inputs ---------------------------------------------------------------------------------------


_last_plain = [0.0]


def tty_progress(message: str) -> None:
    """A running status: on a terminal one line on stderr, rewritten in place (an empty
    message clears it); off a terminal (a log, a pipe) the message as a plain line on stdout
    at most every 10 s, so that stderr keeps only an error, the one line scripts look for."""
    if sys.stderr.isatty():
        sys.stderr.write("\r\033[K" + message[:150])
        sys.stderr.flush()
    elif message and time.monotonic() - _last_plain[0] >= EVERY_S:
        _last_plain[0] = time.monotonic()
        print(message, flush=True)


def image_views(
    folder: Path,
    cols: int,
    rows: int,
    conf: dict,
    progress: Callable[[str], None] = tty_progress,
) -> tuple[list[View], list[tuple[str, str]], tuple[int, int]]:
    """The views of every image in ``folder`` (sorted by name), the (name, reason) of those
    without one, and the image size. Input errors for a missing or empty folder, an
    unreadable image, or images of different sizes."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(folder, "image folder does not exist" if not folder.exists() else "is not a folder")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
    if not files:
        raise InputError(folder, f"holds no images ({', '.join(IMAGE_SUFFIXES)})")
    views, rejected, size = [], [], None
    for n, path in enumerate(files):
        gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if gray is None:
            raise InputError(path, "cannot be read as an image")
        if size is None:
            size = (gray.shape[1], gray.shape[0])
        elif (gray.shape[1], gray.shape[0]) != size:
            raise InputError(
                path,
                f"is {gray.shape[1]}x{gray.shape[0]} but {files[0].name} is {size[0]}x{size[1]}: "
                "calibrate one camera mode at a time",
            )
        view, reason = find_view(gray, path.name, cols, rows, conf)
        if view is None:
            rejected.append((path.name, reason))
        else:
            views.append(view)
        progress(f"calibrate: image {n + 1}/{len(files)}, board in {len(views)}")
    return views, rejected, size


def video_views(
    path: Path,
    cols: int,
    rows: int,
    conf: dict,
    progress: Callable[[str], None] = tty_progress,
) -> tuple[list[View], list[tuple[str, str]], tuple[int, int]]:
    """The chosen views of a video's frames (named ``frame N``, N the frame index), the
    (name, reason) of every sampled frame left out, and the frame size."""
    import av  # PyAV: heavy  # noqa: PLC0415

    path = Path(path)
    container = open_media(path)
    views, blur, rejected, size = [], [], [], None
    try:
        if not container.streams.video:
            raise InputError(path, "has no video stream")
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        total = stream.frames  # 0 where the container does not say; then from the duration
        if not total and stream.duration and stream.average_rate:
            total = int(stream.duration * stream.time_base * stream.average_rate)
        stride = conf["stride"] or max(1, total // conf["video_candidates"])
        last_shown = 0.0
        index = -1
        try:
            for index, frame in enumerate(container.decode(stream)):
                if index % stride:
                    continue
                gray = frame.to_ndarray(format="gray")
                size = size or (gray.shape[1], gray.shape[0])
                name = f"frame {index}"
                view, reason = find_view(gray, name, cols, rows, conf, max_side=conf["detect_max_side"])
                if view is None:
                    rejected.append((name, reason))
                elif len(view.ids) < cols * rows:
                    rejected.append((name, "board partly at the image border"))  # blur needs the whole grid
                else:
                    views.append(view)
                    blur.append(edge_blur(gray, view.points, cols, rows))
                if time.monotonic() - last_shown > 0.5:
                    last_shown = time.monotonic()
                    progress(
                        f"calibrate: frame {index + 1}/{total or '?'}, board in {len(views)} of "
                        f"{len(views) + len(rejected)} sampled"
                    )
        except av.FFmpegError as exc:
            raise InputError(path, f"the video cannot be decoded at frame {index + 1}: {exc}") from None
    finally:
        container.close()
    if size is None:
        raise InputError(path, "the video stream holds no frames")
    chosen, left_out = choose_video_views(views, np.array(blur), cols, rows, size, conf)
    return chosen, rejected + left_out, size


def choose_video_views(
    views: list[View], blur: np.ndarray, cols: int, rows: int, size: tuple[int, int], conf: dict
) -> tuple[list[View], list[tuple[str, str]]]:
    """The views worth solving on, of ``views`` of whole boards with edge blur (V,) in an
    image of ``size``: blurry ones skipped (motion blur shifts corners along the motion),
    then near-duplicates and the views not needed for coverage (:func:`select_views`).
    Returns them in frame order, and the (name, reason) of the others."""
    if not views:
        return [], []
    limit = max(conf["blur_factor"] * float(np.median(blur)), conf["blur_floor_px"])
    sharp = np.flatnonzero(blur <= limit)
    left_out = [
        (views[i].name, f"blurry: edge blur {blur[i]:.1f} px > {limit:.1f} px") for i in np.flatnonzero(blur > limit)
    ]
    duplicate_px = conf["duplicate_fraction"] * math.hypot(*size)
    chosen, reasons = select_views(
        [views[i] for i in sharp], blur[sharp], cols, rows, size[0], size[1], conf["max_views"], duplicate_px
    )
    left_out += [(views[sharp[k]].name, r) for k, r in sorted(reasons.items())]
    return [views[sharp[k]] for k in chosen], left_out


def calibrate(
    images: Path | None,
    video: Path | None,
    board: str,
    square: float,
    conf: dict | None = None,
    log: Callable[[str], None] = print,
    progress: Callable[[str], None] = tty_progress,
) -> Camera:
    """The camera calibrated from a folder of ``images`` or a ``video`` of a ``board``
    (``"COLSxROWS"`` inner corners) with ``square``-metre squares. ``log`` gets the
    outcome, ``progress`` a running status (see :func:`tty_progress`)."""
    conf = conf or options()
    cols, rows = parse_board(board)
    if not (square > 0 and math.isfinite(square)):
        raise InputError("--square", f"{square} is not a square size in metres (> 0)")
    _check_model(conf["model"])
    if (images is None) == (video is None):
        raise InputError("calibrate", "give --images DIR or --video FILE")
    if conf["max_views"] < 1 or conf["stride"] < 0 or conf["subpix_window"] < 0:
        raise InputError("calibrate", "--max-views must be 1 or more, --stride and --subpix-window 0 or more")
    source = Path(images if images is not None else video)
    try:
        if images is not None:
            views, rejected, size = image_views(source, cols, rows, conf, progress)
        else:
            views, rejected, size = video_views(source, cols, rows, conf, progress)
    finally:
        progress("")
    if not views:
        raise InputError(
            source,
            f"no {cols}x{rows} checkerboard found in any "
            f"{'image' if images is not None else 'sampled frame'} "
            "(COLSxROWS counts inner corners)",
        )
    camera = make_camera(views, rejected, size, cols, rows, square, conf, source)
    p = camera.params
    log(
        f"calibrate: {camera.model} {camera.width}x{camera.height}: fx {p[0]:.2f} fy {p[1]:.2f} cx {p[2]:.2f} "
        f"cy {p[3]:.2f}, RMS {camera.extra['rms_px']:.3f} px over {len(camera.extra['per_view'])} views "
        f"({len(camera.extra['rejected'])} left out)"
    )
    return camera
