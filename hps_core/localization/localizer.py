"""One head-camera frame's camera-to-world pose in the scan (:class:`Localizer`):
undistort onto a perspective camera, shrink to ``max_side``, extract features, retrieve
the ``top_k`` most similar database images (VLAD), match against each (ratio test and
mutual check; exactly, or with ``search = "ivf"`` in one faiss search over the database),
pool the 2D-3D matches, and solve with ``pycolmap.estimate_and_refine_absolute_pose``
(LO-RANSAC, then non-linear refinement). A pose is accepted with at least ``min_inliers``
inliers spread over ``min_inlier_cells`` cells of the frame, inside the mapped scene; the
optional checks (off by default: on the bench each costs right poses, see the README) ask
for the inliers' co-visibility (``min_support_views`` database photos holding them), their
agreement with retrieval (``min_retrieval_agreement``) and no second pose elsewhere nearly
as well supported (``max_ambiguity``)."""

from __future__ import annotations

import time

import numpy as np

from hps_core.config import LocalizeSection
from hps_core.geometry.camera import Camera
from hps_core.geometry.pose_error import rotation_angle_deg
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
SUPPORT_INLIERS = 3  # co-visibility: a database photo supports a pose with this many of its inliers
AGREEMENT_TOP = 5  # agreement with retrieval: over this many of the best-retrieved photos
AMBIGUOUS_TURN_DEG = 5.0  # ambiguity: a second pose turned more than this from the first is another
AMBIGUOUS_SHIFT = 0.02  # or moved more than this share of the mapped scene's longest side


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
        self.extent = float(np.max(self.bounds[1] - self.bounds[0])) / 1.5  # without the bounds' margins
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

        rows, p3d, sources = [np.zeros(0, np.int64)], [np.zeros((0, 3), np.float32)], [np.zeros(0, np.int64)]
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
            sources.append(np.full(len(m), j, np.int64))
        rows, p3d, sources = np.concatenate(rows), np.concatenate(p3d), np.concatenate(sources)
        pooled = len(rows)
        # Several database images usually give a keypoint the same scan point: keep one per
        # keypoint and 5 cm cell (the duplicates only slow RANSAC down), but keep a keypoint's
        # distinct 3D hypotheses, which make a wrong pose less likely to win.
        cell = np.floor(p3d / 0.05).astype(np.int64)
        _, first = np.unique(np.column_stack([rows, cell]), axis=0, return_index=True)
        p2d, p3d, sources = feats.keypoints[rows[first]], p3d[first], sources[first]
        times["matching"] = time.perf_counter() - t
        stats = {
            "keypoints": len(feats),
            "matches": pooled,
            "unique_matches": int(len(p2d)),
            "retrieved": [self.db.images[j].name for j in retrieved[:5]],
        }
        t = time.perf_counter()
        pose, inl = self.solve(p2d, p3d, small.shape[:2], factor, stats, sources, np.asarray(retrieved))
        # The accepted pose's correspondences, where tracking (FrameTracker) starts from.
        self.last_inliers = (small, p2d[inl], p3d[inl]) if pose is not None else None
        times["pose"] = time.perf_counter() - t
        stats["seconds"] = {k: round(v, 4) for k, v in times.items()}
        return pose, stats

    def solve(
        self,
        p2d: np.ndarray,
        p3d: np.ndarray,
        shape: tuple[int, int],
        factor: float,
        stats: dict,
        sources: np.ndarray | None = None,
        retrieved: np.ndarray | None = None,
    ) -> tuple[np.ndarray | None, np.ndarray]:
        """The accepted camera-to-world pose (or None) from (N, 2) pixels of the shrunk frame
        of ``shape`` and their (N, 3) points, by LO-RANSAC and refinement, with the inlier mask;
        writes inliers, reprojection error, spread and any rejection into ``stats``.

        With ``sources`` (each match's database image) and ``retrieved`` (the database images
        in retrieval order), the inliers' co-visibility and their agreement with retrieval are
        measured and checked too (``min_support_views``, ``min_retrieval_agreement``)."""
        stats.update(inliers=0, reprojection_error_px=None)
        inl = np.zeros(len(p2d), bool)
        if len(p2d) < max(4, self.conf.min_inliers):
            stats["rejected"] = "too few matches"
            return None, inl
        h, w = shape
        fx, fy, cx, cy = self.target.params[:4]
        params = np.array([fx / factor, fy / factor, (cx + 0.5) / factor - 0.5, (cy + 0.5) / factor - 0.5])
        found = self._estimate(p2d, p3d, shape, params)
        stats["inliers"] = int(found[1].sum()) if found is not None else 0
        if found is None or stats["inliers"] < self.conf.min_inliers:
            stats["rejected"] = f"fewer than {self.conf.min_inliers} inliers"
            return None, inl
        if stats["inliers"] < self.conf.min_inlier_ratio * len(p2d):
            stats["rejected"] = f"inliers below {self.conf.min_inlier_ratio:.0%} of the matches"
            return None, inl
        cam_from_world, inl = found
        rot, trans = cam_from_world[:3, :3], cam_from_world[:3, 3]
        xc = p3d[inl] @ rot.T + trans
        uv = xc[:, :2] / xc[:, 2:3] * params[:2] + params[2:]
        stats["reprojection_error_px"] = round(float(np.linalg.norm(uv - p2d[inl], axis=1).mean() * factor), 3)
        stats["inlier_cells"] = inlier_cells(p2d[inl], w, h)
        if sources is not None and retrieved is not None:
            # Co-visibility: a right pose's inliers are seen by the several database photos
            # around it; a pose found on one patch of repeated texture is held by one or two.
            held = np.bincount(sources[inl], minlength=len(self.db.images)) >= SUPPORT_INLIERS
            stats["support_views"] = int(held.sum())
            # Agreement with retrieval: the photos that look most like the frame should see
            # what its pose sees, so they hold some of its inliers.
            stats["retrieval_agreement"] = round(float(held[retrieved[:AGREEMENT_TOP]].mean()), 3)
        reason = self._rejection(rot, trans, stats)
        if reason is None and self.conf.max_ambiguity > 0:
            reason = self._ambiguity(p2d[~inl], p3d[~inl], shape, params, rot, trans, stats)
        if reason is not None:
            stats["rejected"] = reason
            return None, inl
        pose = np.eye(4)
        pose[:3, :3] = rot.T
        pose[:3, 3] = -rot.T @ trans
        return pose, inl

    def _estimate(
        self, p2d: np.ndarray, p3d: np.ndarray, shape: tuple[int, int], params: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """(cam_from_world (3, 4), inlier mask) of the matches by LO-RANSAC and refinement, or None."""
        import pycolmap  # pycolmap: heavy  # noqa: PLC0415

        h, w = shape
        cam = pycolmap.Camera(
            model="PINHOLE", width=w, height=h, params=[params[0], params[1], params[2] + 0.5, params[3] + 0.5]
        )
        options = pycolmap.AbsolutePoseEstimationOptions()
        options.ransac.max_error = self.conf.max_error_px * max(h, w) / 1024.0
        options.ransac.dyn_num_trials_multiplier = self.conf.ransac_trials_factor
        options.ransac.random_seed = 0  # the same frame, the same pose: reruns and any split of the work agree
        result = pycolmap.estimate_and_refine_absolute_pose(to_colmap_pixels(p2d), p3d.astype(np.float64), cam, options)
        if result is None:
            return None
        return result["cam_from_world"].matrix(), np.asarray(result["inlier_mask"], bool)

    def _rejection(self, rot: np.ndarray, trans: np.ndarray, stats: dict) -> str | None:
        """Why a pose with the measures in ``stats`` is not accepted, or None: its inliers'
        spread, their co-visibility and agreement with retrieval, and the mapped scene."""
        conf = self.conf
        if stats["inlier_cells"] < conf.min_inlier_cells:
            return (
                f"inliers in {stats['inlier_cells']} of the image's {SPREAD_GRID**2} cells "
                f"(fewer than {conf.min_inlier_cells})"
            )
        if stats.get("support_views", conf.min_support_views) < conf.min_support_views:
            return (
                f"inliers held by {stats['support_views']} database photos "
                f"(fewer than {conf.min_support_views} with {SUPPORT_INLIERS} each)"
            )
        if stats.get("retrieval_agreement", 1.0) < conf.min_retrieval_agreement:
            return (
                f"{stats['retrieval_agreement']:.0%} of the {AGREEMENT_TOP} best-retrieved photos hold its "
                f"inliers (below {conf.min_retrieval_agreement:.0%})"
            )
        centre = -rot.T @ trans
        if ((centre < self.bounds[0]) | (centre > self.bounds[1])).any():
            return "outside the mapped scene"
        return None

    def _ambiguity(
        self,
        p2d: np.ndarray,
        p3d: np.ndarray,
        shape: tuple[int, int],
        params: np.ndarray,
        rot: np.ndarray,
        trans: np.ndarray,
        stats: dict,
    ) -> str | None:
        """The second-best pose: LO-RANSAC again on the matches that are not the pose's
        inliers. A second pose that would be accepted on its own, more than
        ``AMBIGUOUS_TURN_DEG`` or ``AMBIGUOUS_SHIFT`` of the mapped scene's extent away, with
        at least ``max_ambiguity`` times the inliers, makes the frame ambiguous (a repeated
        wall, a symmetric room): rejected. Writes ``ambiguity`` (its share) into ``stats``."""
        stats["ambiguity"] = 0.0
        if len(p2d) < max(4, self.conf.min_inliers):
            return None
        found = self._estimate(p2d, p3d, shape, params)
        if found is None or found[1].sum() < self.conf.min_inliers:
            return None
        cam_from_world, inl = found
        rot2, trans2 = cam_from_world[:3, :3], cam_from_world[:3, 3]
        second = {"inlier_cells": inlier_cells(p2d[inl], shape[1], shape[0])}
        if self._rejection(rot2, trans2, second) is not None:
            return None
        turn = float(rotation_angle_deg(rot2[None], rot[None])[0])
        shift = float(np.linalg.norm(rot2.T @ trans2 - rot.T @ trans))
        if turn <= AMBIGUOUS_TURN_DEG and shift <= AMBIGUOUS_SHIFT * self.extent:
            return None  # the same pose again, from matches just outside the threshold
        stats["ambiguity"] = round(float(inl.sum()) / stats["inliers"], 3)
        if stats["ambiguity"] < self.conf.max_ambiguity:
            return None
        return (
            f"ambiguous: a second pose {shift:.2f} scene units away and turned {turn:.0f} degrees holds "
            f"{stats['ambiguity']:.0%} as many inliers (max_ambiguity {self.conf.max_ambiguity:.0%})"
        )
