"""RGB-D ground truth: body point clouds from static depth cameras registered to
the scan, and their Chamfer distance to a fitted body.

The data contract (``sensors/rgbd/``, ``work/rgbd/``) is in the README's ``hps gt`` part;
in short: ``rig.json`` (format ``hps-rgbd/1``: fps, start_time_s, depth_unit_m, and per
camera its depth and colour :class:`~hps_core.geometry.camera.Camera` and ``colour_from_depth``),
``<cam>/depth/NNNNNN.png`` (uint16, depth along z in ``depth_unit_m``, 0 = invalid),
``<cam>/empty/depth/*.png`` (the empty scene) and ``<cam>/empty/colour.png``.

The algorithms (numpy, scipy, scikit-learn and small_gicp; no bpy):

- **Empty-scene model**: the per-pixel mean of the empty recording's valid depths (0 where
  a pixel is never valid), with the number of frames each pixel was valid in.
- **Background subtraction**: a valid pixel is foreground when it is nearer than the empty
  model by more than ``tolerance_m``, or where the empty model is 0 (nothing was seen there).
- **Unprojection**: each depth pixel's ray (:meth:`Camera.pixel_rays`, scaled to z = 1,
  cached per camera) times its depth, then to the world with the camera's depth_to_world.
- **Clustering** (:func:`largest_cluster`): DBSCAN (scikit-learn) with ``eps`` =
  ``cluster_eps_m``, keeping only the largest cluster (the subject); noise and smaller
  clusters (flying pixels, stray foreground) are dropped. Plain DBSCAN on every point is too
  slow at 30 fps x 3 cameras: a body at 2 to 3 m gives 20,000 to 40,000 points a frame, each
  with about 2,000 neighbours within 12 cm, and scikit-learn materializes every
  neighbourhood (2 to 2.5 s a frame, against 27 ms this way: ``scripts/bench_rgbd.py``). So the points are first
  reduced to the means of a ``cluster_voxel_m`` voxel grid, DBSCAN runs on those with
  ``sample_weight`` = points per voxel (``min_samples`` counts points, as on the full
  cloud), and each point takes its voxel's label. The reduction moves a point by at most
  half a voxel diagonal, so two points are linked when their voxel means are within eps:
  the clusters are those of DBSCAN with an eps blurred by about +-sqrt(3)/2 voxels.
- **Registration** (:func:`register_camera`), per camera, three stages: (1) the empty
  scene's colour frame localized against the map's database (the product's Localizer),
  then depth_to_world = colour_to_world @ colour_from_depth; (2) point-to-plane ICP
  (small_gicp ``PLANE_ICP``) of the unprojected empty-scene depth to the scan, coarse to
  fine; (3) the user's correction (corrections.json: a translation and a rotation about the
  camera centre, in world axes) on stage 2's pose, then a finer final ICP. A correction entry
  may instead give the whole ``depth_to_world`` (a manual initialization, in place of
  stage 1).
- **Chamfer distance** (:func:`chamfer`): GT cloud -> body is the point-to-triangle
  distance to the posed mesh (the closest point on each of the 16 faces with the nearest
  centroids, from a k-d tree: :class:`MeshDistance`, equal to a brute-force search on the
  body meshes in the tests);
  body -> GT is from every mesh vertex to the nearest GT point. Both in cm.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from hps_core.atomic import write_atomic
from hps_core.errors import InputError, read_json
from hps_core.geometry.camera import Camera
from hps_core.geometry.pose_error import pose_errors
from hps_core.media.images import read_rgb

RIG_FORMAT = "hps-rgbd/1"


# ----------------------------------------------------------------------------- the rig


@dataclass
class RgbdCamera:
    name: str
    depth: Camera
    colour: Camera
    colour_from_depth: np.ndarray  # (4, 4): x_colour = R x_depth + t
    _rays: np.ndarray | None = field(default=None, init=False, repr=False)

    @property
    def rays(self) -> np.ndarray:
        """(H * W, 3) float32 rays of every depth pixel (row-major), scaled so that z = 1:
        a pixel's point in depth-camera coordinates is its ray times its depth."""
        if self._rays is None:
            cam = self.depth
            u, v = np.meshgrid(np.arange(cam.width, dtype=np.float64), np.arange(cam.height, dtype=np.float64))
            rays = cam.pixel_rays(np.stack([u.ravel(), v.ravel()], axis=1))
            with np.errstate(divide="ignore", invalid="ignore"):
                rays = rays / rays[:, 2:3]
            rays[~np.isfinite(rays).all(axis=1)] = np.nan  # a ray at or behind 90 degrees: no depth along z
            self._rays = rays.astype(np.float32)
        return self._rays


@dataclass
class Rig:
    path: Path  # rig.json
    fps: float
    start_time_s: float
    depth_unit_m: float
    cameras: dict[str, RgbdCamera]  # sorted by name

    @property
    def folder(self) -> Path:
        return self.path.parent

    @property
    def names(self) -> list[str]:
        return list(self.cameras)

    def frame_times(self, frames: int) -> np.ndarray:
        """Video times (s) of depth frames 0 .. frames - 1."""
        return self.start_time_s + np.arange(frames, dtype=np.float64) / self.fps

    def depth_dir(self, name: str) -> Path:
        return self.folder / name / "depth"

    def empty_depth_dir(self, name: str) -> Path:
        return self.folder / name / "empty" / "depth"

    def empty_colour(self, name: str) -> Path:
        return self.folder / name / "empty" / "colour.png"


def rigid_matrix(value, source, what: str) -> np.ndarray:
    """A (4, 4) rigid transform from nested lists; an input error naming ``source`` unless it
    is 4x4, finite, with an orthonormal right-handed rotation and a last row of 0 0 0 1."""
    try:
        m = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(source, f"{what} is not a 4x4 matrix of numbers") from None
    if m.shape != (4, 4) or not np.isfinite(m).all():
        raise InputError(source, f"{what} must be a finite 4x4 matrix (nested lists), got shape {m.shape}")
    if not np.allclose(m[3], [0, 0, 0, 1], atol=1e-9):
        raise InputError(source, f"{what}: the last row must be 0 0 0 1")
    r = m[:3, :3]
    if not np.allclose(r.T @ r, np.eye(3), atol=1e-5) or np.linalg.det(r) < 0:
        raise InputError(source, f"{what}: the rotation part is not orthonormal and right-handed")
    return m


def _camera(data, source, where: str) -> Camera:
    try:
        return Camera(str(data["model"]), int(data["width"]), int(data["height"]), np.asarray(data["params"], float))
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(source, f"{where} is not a camera (model, width, height, params): {exc}") from None


def load_rig(path: Path) -> Rig:
    """The validated rig.json; an input error naming the file and the problem."""
    path = Path(path)
    data = read_json(path, "RGB-D rig (rig.json)")
    if not isinstance(data, dict):
        raise InputError(path, "expected a JSON object")
    if data.get("format") != RIG_FORMAT:
        raise InputError(path, f"format must be {RIG_FORMAT!r}, got {data.get('format')!r}")
    numbers = {}
    for key in ("fps", "start_time_s", "depth_unit_m"):
        value = data.get(key)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise InputError(path, f"{key} must be a number, got {value!r}")
        numbers[key] = float(value)
    if numbers["fps"] <= 0 or numbers["depth_unit_m"] <= 0:
        raise InputError(path, "fps and depth_unit_m must be positive")
    cams = data.get("cameras")
    if not isinstance(cams, dict) or not cams:
        raise InputError(
            path, "cameras must be a non-empty object {name: {depth_camera, colour_camera, colour_from_depth}}"
        )
    if len(cams) > 255:
        raise InputError(path, f"at most 255 cameras, got {len(cams)}")
    cameras = {}
    for name in sorted(cams):
        entry = cams[name]
        if not name or "/" in name or "\\" in name or name.startswith("."):
            raise InputError(path, f"camera name {name!r} is not a folder name")
        if not isinstance(entry, dict):
            raise InputError(path, f"cameras.{name} must be an object")
        missing = [k for k in ("depth_camera", "colour_camera", "colour_from_depth") if k not in entry]
        if missing:
            raise InputError(path, f"cameras.{name} lacks {', '.join(missing)}")
        depth = _camera(entry["depth_camera"], path, f"cameras.{name}.depth_camera")
        if depth.model not in ("PINHOLE", "OPENCV", "FULL_OPENCV"):
            raise InputError(
                path,
                f"cameras.{name}.depth_camera: a depth camera must be PINHOLE, OPENCV or "
                f"FULL_OPENCV (depth along z), not {depth.model}",
            )
        colour = _camera(entry["colour_camera"], path, f"cameras.{name}.colour_camera")
        cameras[name] = RgbdCamera(
            name, depth, colour, rigid_matrix(entry["colour_from_depth"], path, f"cameras.{name}.colour_from_depth")
        )
    return Rig(path=path, cameras=cameras, **numbers)


# ---------------------------------------------------------------------- depth frames


def list_depth_frames(folder: Path) -> list[Path]:
    """The PNG files of a depth folder, sorted by name; an input error when there are none."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(folder, "depth folder does not exist")
    frames = sorted(p for p in folder.iterdir() if p.suffix.lower() == ".png" and not p.name.startswith("."))
    if not frames:
        raise InputError(folder, "no depth frames (*.png) in the folder")
    return frames


def read_depth(path: Path, camera: Camera) -> np.ndarray:
    """(H, W) uint16 raw depth of one PNG; an input error unless it is a single-channel
    16-bit image of the depth camera's size."""

    path = Path(path)
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InputError(path, "not a readable PNG")
    if image.dtype != np.uint16 or image.ndim != 2:
        channels = 1 if image.ndim == 2 else image.shape[2]
        raise InputError(
            path, f"a depth frame must be a 16-bit single-channel PNG, got {image.dtype} with {channels} channel(s)"
        )
    if image.shape != (camera.height, camera.width):
        raise InputError(
            path,
            f"is {image.shape[1]}x{image.shape[0]}, but the depth camera in rig.json is {camera.width}x{camera.height}",
        )
    return image


def capture_frames(rig: Rig) -> dict[str, list[Path]]:
    """Each camera's depth frames; an input error unless every camera has the same frame names."""
    frames = {name: list_depth_frames(rig.depth_dir(name)) for name in rig.names}
    first = rig.names[0]
    for name in rig.names[1:]:
        if len(frames[name]) != len(frames[first]):
            raise InputError(
                rig.depth_dir(name),
                f"{len(frames[name])} depth frames, but {rig.depth_dir(first)} "
                f"has {len(frames[first])} (the cameras' frames must be the same "
                f"synchronized frames)",
            )
        names = [p.name for p in frames[name]]
        if names != [p.name for p in frames[first]]:
            odd = next(a for a, b in zip(names, (p.name for p in frames[first])) if a != b)
            raise InputError(
                rig.depth_dir(name) / odd,
                f"not a frame of {rig.depth_dir(first)} (the cameras' frame names must agree)",
            )
    return frames


def empty_model(frames, unit_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) float32 mean depth in metres of the valid (non-zero) values of raw depth
    frames (an iterable of (H, W) uint16), 0 where no frame is valid; and (H, W) int32 how
    many frames were valid at each pixel."""
    total = count = None
    for depth in frames:
        d = np.asarray(depth)
        if total is None:
            total, count = np.zeros(d.shape, np.float64), np.zeros(d.shape, np.int32)
        valid = d > 0
        total += d
        count += valid
    if total is None:
        raise ValueError("no empty-scene frames")
    with np.errstate(divide="ignore", invalid="ignore"):
        mean = np.where(count > 0, total / np.maximum(count, 1), 0.0) * unit_m
    return mean.astype(np.float32), count


def foreground(depth_m: np.ndarray, empty_m: np.ndarray, tolerance_m: float) -> np.ndarray:
    """(H, W) bool: valid pixels (depth > 0) nearer than the empty model by more than
    ``tolerance_m``, and valid pixels where the empty model is 0 (never seen empty)."""
    valid = depth_m > 0
    return valid & ((empty_m <= 0) | (depth_m < empty_m - tolerance_m))


def unproject(camera: RgbdCamera, depth_m: np.ndarray, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(M, 3) float32 points in depth-camera coordinates of the pixels in ``mask`` (default:
    every valid pixel) of an (H, W) depth map in metres, and their (M,) flat pixel indices
    (v * W + u)."""
    flat = depth_m.reshape(-1)
    keep = flat > 0 if mask is None else (mask.reshape(-1) & (flat > 0))
    index = np.flatnonzero(keep)
    points = camera.rays[index] * flat[index, None].astype(np.float32)
    good = np.isfinite(points).all(axis=1)
    if not good.all():
        points, index = points[good], index[good]
    return points, index


def transform(points: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """(N, 3) points moved by a (4, 4) transform, in the points' float dtype."""
    m = np.asarray(matrix)
    dtype = points.dtype if points.dtype.kind == "f" else np.float64
    return (points @ m[:3, :3].T.astype(dtype) + m[:3, 3].astype(dtype)).astype(dtype, copy=False)


# ------------------------------------------------------------------------ clustering


def voxel_reduce(points: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The (V, 3) mean of the points in each occupied ``voxel`` cell, the (V,) number of
    points in it, and the (N,) cell of each point."""
    cell = np.floor(points / voxel).astype(np.int64)
    cell -= cell.min(axis=0)
    dims = cell.max(axis=0) + 1
    key = (cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2]
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    sums = np.stack(
        [np.bincount(inverse, weights=points[:, k].astype(np.float64), minlength=len(counts)) for k in range(3)], axis=1
    )
    return sums / counts[:, None], counts, inverse


def largest_cluster(
    points: np.ndarray, eps: float, min_samples: int, voxel: float = 0.0, n_jobs: int = 1
) -> np.ndarray:
    """(N,) bool: the points of the largest DBSCAN cluster (by points), none when every
    point is noise. ``voxel`` > 0 clusters voxel means weighted by their point counts
    (see the module docstring); 0 runs DBSCAN on every point."""
    from sklearn.cluster import DBSCAN  # scikit-learn: heavy, only for clustering  # noqa: PLC0415

    points = np.asarray(points)
    if len(points) == 0:
        return np.zeros(0, bool)
    if voxel > 0:
        centres, counts, inverse = voxel_reduce(points, voxel)
        labels = DBSCAN(eps=eps, min_samples=min_samples, n_jobs=n_jobs).fit(centres, sample_weight=counts).labels_
        point_labels = labels[inverse]
    else:
        point_labels = DBSCAN(eps=eps, min_samples=min_samples, n_jobs=n_jobs).fit(points).labels_
    clustered = point_labels[point_labels >= 0]
    if len(clustered) == 0:
        return np.zeros(len(points), bool)
    return point_labels == np.bincount(clustered).argmax()


# ---------------------------------------------------------------------- registration


@dataclass
class IcpTarget:
    """A target cloud for point-to-plane ICP: a small_gicp cloud with normals and its k-d tree."""

    cloud: object  # small_gicp.PointCloud
    tree: object  # small_gicp.KdTree
    points: np.ndarray  # (M, 3) float64
    normals: np.ndarray  # (M, 3) float64
    _kdtree: object = field(default=None, repr=False)  # scipy's, for the fitness, built on first use

    @classmethod
    def from_points(cls, points: np.ndarray, voxel: float, threads: int = 1) -> IcpTarget:
        import small_gicp  # small_gicp: only for RGB-D registration  # noqa: PLC0415

        pts = np.ascontiguousarray(points, dtype=np.float64)
        cloud = (
            small_gicp.voxelgrid_sampling(pts, voxel, num_threads=threads) if voxel > 0 else small_gicp.PointCloud(pts)
        )
        tree = small_gicp.KdTree(cloud, num_threads=threads)
        small_gicp.estimate_normals(cloud, tree, num_neighbors=20, num_threads=threads)
        return cls(cloud, tree, cloud.points()[:, :3].copy(), cloud.normals()[:, :3].copy())


def crop_box(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    return points[np.all((points >= lo) & (points <= hi), axis=1)]


def _residuals(target: IcpTarget, source_world: np.ndarray, max_distance: float) -> tuple[float, float]:
    """Fitness (share of source points with a target point within ``max_distance``) and the
    RMS point-to-plane distance of those inliers, in metres."""

    if target._kdtree is None:
        target._kdtree = cKDTree(target.points)
    dist, idx = target._kdtree.query(source_world, distance_upper_bound=max_distance, workers=1)
    inl = np.isfinite(dist)
    if not inl.any():
        return 0.0, float("nan")
    plane = np.einsum("ij,ij->i", source_world[inl] - target.points[idx[inl]], target.normals[idx[inl]])
    return float(inl.mean()), float(np.sqrt(np.mean(plane**2)))


def icp(
    source: np.ndarray,
    target: IcpTarget,
    init: np.ndarray,
    distances,
    iterations: int = 30,
    voxel: float = 0.0,
    threads: int = 1,
) -> dict:
    """Point-to-plane ICP (small_gicp ``PLANE_ICP``) of (N, 3) ``source`` points (their own
    frame) to ``target``, from the (4, 4) ``init`` (source-to-target), once per max
    correspondence distance in ``distances`` (coarse to fine). Returns ``{"matrix", "fitness",
    "rmse_m", "iterations", "converged"}``, fitness and RMSE at the last distance."""
    import small_gicp  # small_gicp: only for RGB-D registration  # noqa: PLC0415

    src = np.ascontiguousarray(source, dtype=np.float64)
    cloud = small_gicp.voxelgrid_sampling(src, voxel, num_threads=threads) if voxel > 0 else small_gicp.PointCloud(src)
    if cloud.size() < 10:
        raise ValueError(f"too few source points for ICP ({cloud.size()})")
    pose = np.asarray(init, np.float64).copy()
    total, converged = 0, True
    for d in distances:
        result = small_gicp.align(
            target.cloud,
            cloud,
            target.tree,
            init_T_target_source=pose,
            registration_type="PLANE_ICP",
            max_correspondence_distance=float(d),
            num_threads=threads,
            max_iterations=iterations,
            rotation_epsilon=1e-5,
            translation_epsilon=1e-6,
        )
        pose = np.asarray(result.T_target_source, np.float64)
        total += int(result.iterations)
        converged = bool(result.converged)
    moved = transform(cloud.points()[:, :3], pose)
    fitness, rmse = _residuals(target, moved, float(distances[-1]))
    return {"matrix": pose, "fitness": fitness, "rmse_m": rmse, "iterations": total, "converged": converged}


def rotation_vector_matrix(rotation_deg) -> np.ndarray:

    return Rotation.from_rotvec(np.radians(np.asarray(rotation_deg, np.float64))).as_matrix()


def apply_correction(pose: np.ndarray, translation_m=(0.0, 0.0, 0.0), rotation_deg=(0.0, 0.0, 0.0)) -> np.ndarray:
    """``T(t) * [R about the camera centre] * pose`` of a (4, 4) camera-to-world pose, with
    R the rotation vector ``rotation_deg`` (degrees, world axes): the camera's orientation
    turns by R, its centre stays, then it moves by ``translation_m``."""
    pose = np.asarray(pose, np.float64)
    r = rotation_vector_matrix(rotation_deg)
    out = np.eye(4)
    out[:3, :3] = r @ pose[:3, :3]
    out[:3, 3] = pose[:3, 3] + np.asarray(translation_m, np.float64)
    return out


def pose_difference(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(position difference in m, geodesic rotation difference in degrees) of two (4, 4) poses
    (:func:`hps_core.geometry.pose_error.pose_errors`, whose atan2 keeps its digits near 0)."""

    dp, dr = pose_errors(np.asarray(a, float)[None], np.asarray(b, float)[None])
    return float(dp[0]), float(dr[0])


def read_corrections(path: Path, names) -> dict[str, dict]:
    """corrections.json validated against the rig's camera ``names``: per camera an object
    with ``translation_m`` and ``rotation_deg`` (3 numbers each, both optional) and/or a
    ``depth_to_world`` (4x4, a manual initialization). Returns them with numpy values."""
    path = Path(path)
    data = read_json(path, "corrections")
    if not isinstance(data, dict):
        raise InputError(path, "expected {camera: {translation_m, rotation_deg} or {depth_to_world}}")
    out = {}
    for name, entry in data.items():
        if name not in names:
            raise InputError(path, f"unknown camera {name!r} (the rig has {', '.join(names)})")
        if not isinstance(entry, dict):
            raise InputError(path, f"{name}: expected an object")
        unknown = set(entry) - {"translation_m", "rotation_deg", "depth_to_world"}
        if unknown:
            raise InputError(
                path,
                f"{name}: unknown key(s) {', '.join(sorted(unknown))} (known: translation_m, "
                "rotation_deg, depth_to_world)",
            )
        item = {}
        for key in ("translation_m", "rotation_deg"):
            if key in entry:
                try:
                    vec = np.asarray(entry[key], np.float64)
                except (TypeError, ValueError):
                    vec = np.zeros(0)
                if vec.shape != (3,) or not np.isfinite(vec).all():
                    raise InputError(path, f"{name}.{key} must be 3 numbers, got {entry[key]!r}")
                item[key] = vec
        if "depth_to_world" in entry:
            item["depth_to_world"] = rigid_matrix(entry["depth_to_world"], path, f"{name}.depth_to_world")
        out[name] = item
    return out


def _round(m: np.ndarray, digits: int = 8) -> list:
    return np.round(np.asarray(m, np.float64), digits).tolist()


def _icp_record(result: dict) -> dict:
    return {
        "depth_to_world": _round(result["matrix"]),
        "fitness": round(result["fitness"], 5),
        "rmse_m": None if not math.isfinite(result["rmse_m"]) else round(result["rmse_m"], 6),
        "iterations": result["iterations"],
        "converged": result["converged"],
    }


def register_camera(
    camera: RgbdCamera,
    empty_points: np.ndarray,
    scan_points: np.ndarray,
    conf,
    localize=None,
    colour_path: Path | None = None,
    correction: dict | None = None,
    log=print,
) -> dict:
    """The three-stage registration of one camera (see the module docstring).

    ``empty_points``: (N, 3) the unprojected empty-scene depth in depth-camera coordinates;
    ``scan_points``: (P, 3) the scan; ``conf``: the ``[rgbd]`` section; ``localize``: a
    callable rgb -> (colour_to_world or None, stats) (the Localizer), used unless
    ``correction`` gives a ``depth_to_world``; ``colour_path``: the empty scene's colour
    frame. Returns the registration.json entry of the camera (with ``depth_to_world``).
    Raises an input error when the localization fails or the final fitness is below
    ``conf.min_fitness``."""

    correction = correction or {}
    t0 = time.perf_counter()
    if "depth_to_world" in correction:
        start = correction["depth_to_world"]
        stage1 = {"source": "manual", "depth_to_world": _round(start), "inliers": None}
        log(f"{camera.name}: manual initialization from corrections.json")
    else:
        rgb = read_rgb(colour_path)
        if rgb.shape[:2] != (camera.colour.height, camera.colour.width):
            raise InputError(
                colour_path,
                f"is {rgb.shape[1]}x{rgb.shape[0]}, but the colour camera in rig.json is "
                f"{camera.colour.width}x{camera.colour.height}",
            )
        colour_to_world, stats = localize(rgb)
        if colour_to_world is None:
            raise InputError(
                colour_path,
                f"the localizer could not localize {camera.name}'s empty-scene colour frame "
                f"({stats.get('rejected', 'no pose')}, {stats.get('inliers', 0)} inliers); "
                f"give its depth_to_world in corrections.json (manual initialization)",
            )
        start = colour_to_world @ camera.colour_from_depth
        stage1 = {
            "source": "localizer",
            "depth_to_world": _round(start),
            "inliers": int(stats.get("inliers", 0)),
            "reprojection_error_px": stats.get("reprojection_error_px"),
            "colour_to_world": _round(colour_to_world),
        }
        log(f"{camera.name}: localized the empty-scene colour frame ({stats.get('inliers')} inliers)")
    t1 = time.perf_counter()
    # The scan around where this camera sees it, with room for the coarsest search.
    margin = max([*conf.icp_distances_m, *conf.final_icp_distances_m]) + 0.1
    world = transform(empty_points.astype(np.float64), start)
    lo, hi = world.min(axis=0) - margin, world.max(axis=0) + margin
    near = crop_box(scan_points, lo, hi)
    if len(near) < 100:
        raise InputError(
            colour_path or camera.name,
            f"{camera.name}: the initial pose sees almost none of the scan "
            f"({len(near)} scan points near the view); check the "
            "localization or the manual initialization",
        )
    target = IcpTarget.from_points(near, conf.icp_voxel_m, conf.threads)
    kw = dict(iterations=conf.icp_iterations, voxel=conf.icp_voxel_m, threads=conf.threads)
    stage2 = icp(empty_points, target, start, conf.icp_distances_m, **kw)
    pose = stage2["matrix"]
    applied = None
    if "translation_m" in correction or "rotation_deg" in correction:
        t = correction.get("translation_m", np.zeros(3))
        r = correction.get("rotation_deg", np.zeros(3))
        pose = apply_correction(pose, t, r)
        applied = {
            "translation_m": np.round(t, 6).tolist(),
            "rotation_deg": np.round(r, 6).tolist(),
            "depth_to_world": _round(pose),
        }
        log(f"{camera.name}: correction {applied['translation_m']} m, {applied['rotation_deg']} deg")
    final = icp(empty_points, target, pose, conf.final_icp_distances_m, **kw)
    t2 = time.perf_counter()
    log(
        f"{camera.name}: ICP fitness {stage2['fitness']:.3f}, final {final['fitness']:.3f} "
        f"(RMSE {1000 * final['rmse_m']:.1f} mm, {stage2['iterations']} + {final['iterations']} iterations, "
        f"{t2 - t1:.1f} s)"
    )
    if not final["fitness"] >= conf.min_fitness:
        raise InputError(
            colour_path or camera.name,
            f"registration of {camera.name} failed: final ICP fitness {final['fitness']:.3f} is below "
            f"rgbd.min_fitness {conf.min_fitness} (share of empty-scene points within "
            f"{conf.final_icp_distances_m[-1]} m of the scan); correct it in corrections.json",
        )
    depth_to_world = final["matrix"]
    return {
        "depth_to_world": _round(depth_to_world),
        "colour_to_world": _round(depth_to_world @ np.linalg.inv(camera.colour_from_depth)),
        "stages": {
            "localize": stage1,
            "icp": _icp_record(stage2),
            "correction": applied,
            "final_icp": _icp_record(final),
        },
        "seconds": {"localize": round(t1 - t0, 3), "icp": round(t2 - t1, 3)},
    }


# --------------------------------------------------------------------------- Chamfer


def closest_points_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """(M, 3) the closest point of each triangle (a, b, c) to each point p (all (M, 3)),
    by the Voronoi regions of the triangle (Ericson, Real-Time Collision Detection, 5.1.5),
    vectorized. A degenerate triangle gives the closest of its vertices and edges' ends."""
    ab, ac, ap = b - a, c - a, p - a
    d1 = np.einsum("ij,ij->i", ab, ap)
    d2 = np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3 = np.einsum("ij,ij->i", ab, bp)
    d4 = np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5 = np.einsum("ij,ij->i", ab, cp)
    d6 = np.einsum("ij,ij->i", ac, cp)
    vc = d1 * d4 - d3 * d2
    vb = d5 * d2 - d1 * d6
    va = d3 * d6 - d5 * d4
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        denom = 1.0 / (va + vb + vc)
        v, w = vb * denom, vc * denom
    on_ab = a + t_ab[:, None] * ab
    on_ac = a + t_ac[:, None] * ac
    on_bc = b + t_bc[:, None] * (c - b)
    inside = a + v[:, None] * ab + w[:, None] * ac
    conditions = [
        (d1 <= 0) & (d2 <= 0),
        (d3 >= 0) & (d4 <= d3),
        (vc <= 0) & (d1 >= 0) & (d3 <= 0),
        (d6 >= 0) & (d5 <= d6),
        (vb <= 0) & (d2 >= 0) & (d6 <= 0),
        (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0),
    ]
    choices = [a, b, on_ab, c, on_ac, on_bc]
    out = inside.copy()
    chosen = np.zeros(len(p), bool)
    for cond, choice in zip(conditions, choices):
        take = cond & ~chosen
        out[take] = choice[take]
        chosen |= take
    bad = ~np.isfinite(out).all(axis=1)  # degenerate: fall back to the nearest vertex
    if bad.any():
        verts = np.stack([a[bad], b[bad], c[bad]], axis=1)
        k = np.argmin(((verts - p[bad, None]) ** 2).sum(-1), axis=1)
        out[bad] = verts[np.arange(len(k)), k]
    return out


class MeshDistance:
    """Unsigned distance from points to a triangle mesh: the exact point-to-triangle distance
    to the nearest of ``k`` candidate faces, those with the nearest centroids (a k-d tree).

    The candidates hold the nearest face unless a face whose centroid is farther than the
    k-th candidate's is nearer, which takes a face much larger than its neighbours: on the
    body meshes (faces of a few mm to 3 cm), k = 16 matches a brute-force search over every
    face (see tests/core/evaluation/test_rgbd.py); where it does not, the answer is still the distance to a
    real face, an upper bound off by a fraction of a face."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, k: int = 16):

        self.tri = np.asarray(vertices, np.float64)[np.asarray(faces, np.int64)]  # (F, 3, 3)
        self.tree = cKDTree(self.tri.mean(axis=1))
        self.k = min(k, len(faces))

    def distance(self, points: np.ndarray) -> np.ndarray:
        points = np.asarray(points, np.float64).reshape(-1, 3)
        if len(points) == 0:
            return np.zeros(0)
        _, ids = self.tree.query(points, k=self.k)
        ids = ids.reshape(len(points), -1)
        n, k = ids.shape
        p = np.repeat(points, k, axis=0)
        tri = self.tri[ids.reshape(-1)]
        q = closest_points_on_triangles(p, tri[:, 0], tri[:, 1], tri[:, 2])
        return np.linalg.norm(p - q, axis=1).reshape(n, k).min(axis=1)


def chamfer(gt_points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> tuple[float, float]:
    """(GT -> body, body -> GT) mean distances in cm of one frame: the GT points' exact
    distance to the mesh surface, and the mesh vertices' distance to the nearest GT point.
    NaN for both when the frame has no GT point."""

    gt = np.asarray(gt_points, np.float64).reshape(-1, 3)
    if len(gt) == 0:
        return float("nan"), float("nan")
    to_body = MeshDistance(vertices, faces).distance(gt)
    to_gt, _ = cKDTree(gt).query(np.asarray(vertices, np.float64), workers=1)
    return 100.0 * float(to_body.mean()), 100.0 * float(to_gt.mean())


def read_depth_frames(paths, camera: Camera, unit_m: float):
    """Depth maps in metres (float32) of PNG ``paths``, one at a time."""
    for p in paths:
        yield read_depth(p, camera).astype(np.float32) * np.float32(unit_m)


def frame_cloud(
    rig: Rig,
    poses: dict[str, np.ndarray],
    empties: dict[str, np.ndarray],
    depths: dict[str, np.ndarray],
    tolerance_m: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The foreground of one synchronized frame of every camera, in the world: (P, 3) float32
    points, (P,) uint8 camera index (into rig.names), (P,) uint32 flat pixel index."""
    pts, cams, pix = [], [], []
    for c, name in enumerate(rig.names):
        camera = rig.cameras[name]
        mask = foreground(depths[name], empties[name], tolerance_m)
        local, index = unproject(camera, depths[name], mask)
        pts.append(transform(local, poses[name]).astype(np.float32))
        cams.append(np.full(len(index), c, np.uint8))
        pix.append(index.astype(np.uint32))
    return np.concatenate(pts), np.concatenate(cams), np.concatenate(pix)


def write_json(path: Path, data) -> None:

    write_atomic(Path(path), json.dumps(data, indent=1) + "\n")
