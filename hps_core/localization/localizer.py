"""One head-camera frame's camera-to-world pose in the scan (:class:`Localizer`):
undistort onto a perspective camera, shrink to ``max_side``, extract features, retrieve
the ``top_k`` most similar database images (VLAD), match against each (ratio test and
mutual check; exactly, or with ``search = "ivf"`` in one faiss search over the database),
pool the 2D-3D matches, and solve with ``pycolmap.estimate_and_refine_absolute_pose``
(LO-RANSAC, then non-linear refinement). A pose is accepted with at least ``min_inliers``
inliers spread over ``min_inlier_cells`` cells of the frame, inside the mapped scene."""

from __future__ import annotations

import time

import numpy as np

from hps_core.config import LocalizeSection
from hps_core.geometry.camera import Camera
from hps_core.geometry.splat import undistort_image, undistortion_maps
from hps_core.localization.database import FeatureDatabase
from hps_core.localization.features import Features, make_extractor, resize_max_side, to_colmap_pixels
from hps_core.localization.lifting import perspective_target
from hps_core.localization.matching import DatabaseIndex, make_matcher, match_dtype, takes_features
from hps_core.localization.retrieval import frame_describer, top_k


def mapped_scene_bounds(images) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) corners of the box that a localized camera must lie in: the database's points
    (their 0.5-99.5 percentiles) and its cameras' centres, with a margin of a quarter of the
    box's longest side. A pose far outside both is a degenerate solution (all inliers on one
    distant plane, say), not a localization; the centres count because cameras often stand
    outside their points (photos taken around an object, a street seen from its end)."""
    points = np.concatenate([im.points3d for im in images if len(im.points3d)])
    lo, hi = np.percentile(points, [0.5, 99.5], axis=0)
    centres = np.array([np.asarray(im.cam_to_world)[:3, 3] for im in images])
    lo, hi = np.minimum(lo, centres.min(0)), np.maximum(hi, centres.max(0))
    margin = 0.25 * float(np.max(hi - lo))
    return lo - margin, hi + margin


def _db_features(im) -> Features:
    """A database image's keypoints and descriptors, with the size of the image they came from."""
    size = (int(im.camera["width"]), int(im.camera["height"]))
    return Features(im.keypoints, im.descriptors.astype(np.float32), np.zeros(len(im.keypoints), np.float32), size)


SPREAD_GRID = 4  # the inliers' spread: how many cells of a 4x4 grid over the image hold one


def inlier_cells(pixels: np.ndarray, width: int, height: int) -> int:
    """How many cells of a SPREAD_GRID x SPREAD_GRID grid over a (width, height) image hold at
    least one of the (N, 2) pixels. A pose held by inliers bunched in one corner is poorly
    constrained, and a wrong pose found on one patch of repeated texture looks like that."""
    cells = np.floor(np.asarray(pixels, float) / [width, height] * SPREAD_GRID).astype(np.int64)
    cells = cells.clip(0, SPREAD_GRID - 1)
    return int(len(np.unique(cells[:, 0] * SPREAD_GRID + cells[:, 1])))


class Localizer:
    def __init__(self, db: FeatureDatabase, camera: Camera, conf: LocalizeSection):
        import torch  # torch: heavy, only where the fit optimizes  # noqa: PLC0415

        self.db, self.camera, self.conf = db, camera, conf

        self.target = perspective_target(camera, conf.fov_deg)
        self.maps = None if camera.model == "PINHOLE" and conf.fov_deg <= 0 else undistortion_maps(camera, self.target)
        ex = dict(db.extractor)
        name = ex.pop("name")
        ex["max_keypoints"] = conf.max_keypoints
        self.extractor = make_extractor(name, conf.weights_dir, **ex)

        self.match = make_matcher(conf.matcher, conf.ratio, conf.match_precision, name, conf.weights_dir)
        self.globals = db.global_descriptors.astype(np.float32)
        self.describe = frame_describer(db.retrieval, db.codebook, conf.weights_dir)

        self.dtype = match_dtype(conf.match_precision)
        self.index = None
        if takes_features(self.match):  # a learned matcher: keypoints and image size too, per pair
            self.descriptors = [_db_features(im) for im in db.images]
        elif conf.search == "ivf" and sum(len(im.descriptors) for im in db.images) >= DatabaseIndex.MIN_ROWS:
            descriptors = [im.descriptors for im in db.images]
            self.index = DatabaseIndex(descriptors, conf.ivf_probes, conf.ivf_neighbours, self.dtype)
        else:
            self.descriptors = [torch.from_numpy(im.descriptors.astype(np.float32)).to(self.dtype) for im in db.images]
        self.bounds = mapped_scene_bounds(db.images)
        self.last_inliers = None

    def prepare(self, rgb: np.ndarray) -> tuple[np.ndarray, float]:
        """The frame undistorted onto the target camera and shrunk to ``max_side``, and the
        factor from its pixels to the target's."""
        if rgb.shape[:2] != (self.camera.height, self.camera.width):
            raise ValueError(
                f"a {rgb.shape[1]}x{rgb.shape[0]} frame for a {self.camera.width}x{self.camera.height} camera"
            )
        flat = undistort_image(rgb, self.maps) if self.maps is not None else rgb
        return resize_max_side(flat, self.conf.max_side)

    def localize(self, rgb: np.ndarray) -> tuple[np.ndarray | None, dict]:
        """(4, 4) camera-to-world pose (or None) of one (H, W, 3) frame, and its stats."""
        times = {}
        t = time.perf_counter()
        small, factor = self.prepare(rgb)
        times["undistort"] = time.perf_counter() - t
        t = time.perf_counter()
        feats = self.extractor(small)
        times["features"] = time.perf_counter() - t
        t = time.perf_counter()
        retrieved = top_k(self.describe(small, feats), self.globals, self.conf.top_k)
        times["retrieval"] = time.perf_counter() - t
        t = time.perf_counter()
        import torch  # torch: heavy, only where the fit optimizes  # noqa: PLC0415

        rows, p3d = [np.zeros(0, np.int64)], [np.zeros((0, 3), np.float32)]
        if self.index is not None:
            matches = self.index.match(feats.descriptors, retrieved, self.conf.ratio)
        elif takes_features(self.match):
            matches = {j: self.match(feats, self.descriptors[j]) for j in retrieved}
        else:
            q = torch.from_numpy(feats.descriptors).to(self.dtype)  # once, not once per retrieved image
            matches = {j: self.match(q, self.descriptors[j]) for j in retrieved}
        for j, m in matches.items():
            rows.append(m[:, 0])
            p3d.append(self.db.images[j].points3d[m[:, 1]])
        rows, p3d = np.concatenate(rows), np.concatenate(p3d)
        pooled = len(rows)
        # Several database images usually give a keypoint the same scan point: keep one per
        # keypoint and 5 cm cell (the duplicates only slow RANSAC down), but keep a keypoint's
        # distinct 3D hypotheses, which make a wrong pose less likely to win.
        cell = np.floor(p3d / 0.05).astype(np.int64)
        _, first = np.unique(np.column_stack([rows, cell]), axis=0, return_index=True)
        p2d, p3d = feats.keypoints[rows[first]], p3d[first]
        times["matching"] = time.perf_counter() - t
        stats = {
            "keypoints": len(feats),
            "matches": pooled,
            "unique_matches": int(len(p2d)),
            "retrieved": [self.db.images[j].name for j in retrieved[:5]],
        }
        t = time.perf_counter()
        pose, inl = self.solve(p2d, p3d, small.shape[:2], factor, stats)
        # The accepted pose's correspondences, where tracking (FrameTracker) starts from.
        self.last_inliers = (small, p2d[inl], p3d[inl]) if pose is not None else None
        times["pose"] = time.perf_counter() - t
        stats["seconds"] = {k: round(v, 4) for k, v in times.items()}
        return pose, stats

    def solve(
        self, p2d: np.ndarray, p3d: np.ndarray, shape: tuple[int, int], factor: float, stats: dict
    ) -> tuple[np.ndarray | None, np.ndarray]:
        """The accepted camera-to-world pose (or None) from (N, 2) pixels of the shrunk frame
        of ``shape`` and their (N, 3) points, by LO-RANSAC and refinement, with the inlier mask;
        writes inliers, reprojection error, spread and any rejection into ``stats``."""
        import pycolmap  # pycolmap: heavy  # noqa: PLC0415

        stats.update(inliers=0, reprojection_error_px=None)
        inl = np.zeros(len(p2d), bool)
        if len(p2d) < max(4, self.conf.min_inliers):
            stats["rejected"] = "too few matches"
            return None, inl
        h, w = shape
        fx, fy, cx, cy = self.target.params[:4]
        params = [fx / factor, fy / factor, (cx + 0.5) / factor - 0.5, (cy + 0.5) / factor - 0.5]
        cam = pycolmap.Camera(
            model="PINHOLE", width=w, height=h, params=[params[0], params[1], params[2] + 0.5, params[3] + 0.5]
        )
        options = pycolmap.AbsolutePoseEstimationOptions()
        options.ransac.max_error = self.conf.max_error_px * max(h, w) / 1024.0
        options.ransac.dyn_num_trials_multiplier = self.conf.ransac_trials_factor
        options.ransac.random_seed = 0  # the same frame, the same pose: reruns and any split of the work agree
        result = pycolmap.estimate_and_refine_absolute_pose(to_colmap_pixels(p2d), p3d.astype(np.float64), cam, options)
        stats["inliers"] = int(result["num_inliers"]) if result is not None else 0
        if result is None or result["num_inliers"] < self.conf.min_inliers:
            stats["rejected"] = f"fewer than {self.conf.min_inliers} inliers"
            return None, inl
        if result["num_inliers"] < self.conf.min_inlier_ratio * len(p2d):
            stats["rejected"] = f"inliers below {self.conf.min_inlier_ratio:.0%} of the matches"
            return None, inl
        cam_from_world = result["cam_from_world"].matrix()
        rot, trans = cam_from_world[:3, :3], cam_from_world[:3, 3]
        centre = -rot.T @ trans
        inl = np.asarray(result["inlier_mask"], bool)
        xc = p3d[inl] @ rot.T + trans
        uv = xc[:, :2] / xc[:, 2:3] * params[:2] + params[2:]
        stats["reprojection_error_px"] = round(float(np.linalg.norm(uv - p2d[inl], axis=1).mean() * factor), 3)
        stats["inlier_cells"] = inlier_cells(p2d[inl], w, h)
        if stats["inlier_cells"] < self.conf.min_inlier_cells:
            stats["rejected"] = (
                f"inliers in {stats['inlier_cells']} of the image's {SPREAD_GRID**2} cells "
                f"(fewer than {self.conf.min_inlier_cells})"
            )
            return None, inl
        if ((centre < self.bounds[0]) | (centre > self.bounds[1])).any():
            stats["rejected"] = "outside the mapped scene"
            return None, inl
        pose = np.eye(4)
        pose[:3, :3] = rot.T
        pose[:3, 3] = centre
        return pose, inl
