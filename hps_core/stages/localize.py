"""``hps localize``: the camera-to-world pose of every head-camera frame in the scan.

Per frame (:class:`Localizer`): undistort with the calibrated camera onto a perspective
camera, shrink to ``max_side``, extract features, retrieve the ``top_k`` most similar
database images (VLAD), match against each (ratio test and mutual check), pool the
2D-3D matches, and solve with ``pycolmap.estimate_and_refine_absolute_pose``
(LO-RANSAC, then non-linear refinement). A pose is accepted with at least
``min_inliers`` inliers; otherwise the frame is ``null``.

Outputs: ``localization.json`` in the HPS format ``{"<frame>": {"position",
"quaternion"} | null}`` (camera-to-world, OpenCV camera axes) and, beside it,
``localization_stats.json``: ``{"inputs": <digest>, "frames": {"<frame>": {matches,
inliers, reprojection_error_px, retrieved, seconds: {undistort, features, retrieval,
matching, pose}}}}``. Both are rewritten atomically every few frames, so an
interrupted run resumes: frames already in the files are skipped when the inputs
(database, camera, settings) are unchanged.
"""
from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path
from typing import Iterator

import numpy as np

from hps_core.camera import Camera, pose_to_json
from hps_core.capture import write_atomic
from hps_core.config import LocalizeSection
from hps_core.errors import InputError
from hps_core.feature_db import FeatureDatabase
from hps_core.features import make_extractor, resize_max_side, to_gray

FLUSH_EVERY = 25


class Localizer:
    def __init__(self, db: FeatureDatabase, camera: Camera, conf: LocalizeSection):
        import torch

        from hps_core.splat import undistortion_maps

        self.db, self.camera, self.conf = db, camera, conf
        from hps_core.stages.map import perspective_target

        self.target = perspective_target(camera, conf.fov_deg)
        self.maps = None if camera.model == "PINHOLE" and conf.fov_deg <= 0 else undistortion_maps(camera, self.target)
        ex = dict(db.extractor)
        name = ex.pop("name")
        ex["max_keypoints"] = conf.max_keypoints
        self.extractor = make_extractor(name, **ex)
        from hps_core.matching import make_matcher

        self.match = make_matcher(conf.matcher, conf.ratio, conf.match_precision)
        self.globals = db.global_descriptors.astype(np.float32)
        from hps_core.matching import match_dtype

        dtype = match_dtype(conf.match_precision)
        self.descriptors = [torch.from_numpy(im.descriptors.astype(np.float32)).to(dtype) for im in db.images]
        # A head camera is inside the mapped scene: a pose far outside every database point is a
        # degenerate solution (e.g. all inliers on one distant plane), not a localization.
        points = np.concatenate([im.points3d for im in db.images if len(im.points3d)])
        lo, hi = np.percentile(points, [0.5, 99.5], axis=0)
        margin = 0.25 * float(np.max(hi - lo))
        self.bounds = (lo - margin, hi + margin)

    def localize(self, rgb: np.ndarray) -> tuple[np.ndarray | None, dict]:
        """(4, 4) camera-to-world pose (or None) of one (H, W, 3) frame, and its stats."""
        import pycolmap

        from hps_core.features import to_colmap_pixels
        from hps_core.retrieval import top_k, vlad
        from hps_core.splat import undistort_image

        if rgb.shape[:2] != (self.camera.height, self.camera.width):
            raise InputError("frame", f"is {rgb.shape[1]}x{rgb.shape[0]}, the camera is "
                                      f"{self.camera.width}x{self.camera.height}")
        times = {}
        t = time.perf_counter()
        flat = undistort_image(rgb, self.maps) if self.maps is not None else rgb
        small, factor = resize_max_side(flat, self.conf.max_side)
        times["undistort"] = time.perf_counter() - t
        t = time.perf_counter()
        feats = self.extractor(to_gray(small))
        times["features"] = time.perf_counter() - t
        t = time.perf_counter()
        retrieved = top_k(vlad(feats.descriptors, self.db.codebook), self.globals, self.conf.top_k)
        times["retrieval"] = time.perf_counter() - t
        t = time.perf_counter()
        import torch

        q = torch.from_numpy(feats.descriptors)
        p2d, p3d = [], []
        for j in retrieved:
            m = self.match(q, self.descriptors[j])
            p2d.append(feats.keypoints[m[:, 0]])
            p3d.append(self.db.images[j].points3d[m[:, 1]])
        p2d = np.concatenate(p2d) if p2d else np.zeros((0, 2), np.float32)
        p3d = np.concatenate(p3d) if p3d else np.zeros((0, 3), np.float32)
        times["matching"] = time.perf_counter() - t
        stats = {"keypoints": len(feats), "matches": int(len(p2d)), "inliers": 0, "reprojection_error_px": None,
                 "retrieved": [self.db.images[j].name for j in retrieved[:5]]}
        t = time.perf_counter()
        pose = None
        if len(p2d) >= max(4, self.conf.min_inliers):
            h, w = small.shape[:2]
            fx, fy, cx, cy = self.target.params[:4]
            params = [fx / factor, fy / factor, (cx + 0.5) / factor - 0.5, (cy + 0.5) / factor - 0.5]
            cam = pycolmap.Camera(model="PINHOLE", width=w, height=h, params=[params[0], params[1],
                                                                             params[2] + 0.5, params[3] + 0.5])
            options = pycolmap.AbsolutePoseEstimationOptions()
            options.ransac.max_error = self.conf.max_error_px * max(h, w) / 1024.0
            result = pycolmap.estimate_and_refine_absolute_pose(to_colmap_pixels(p2d), p3d.astype(np.float64), cam,
                                                                 options)
            stats["inliers"] = int(result["num_inliers"]) if result is not None else 0
            if result is None or result["num_inliers"] < self.conf.min_inliers:
                stats["rejected"] = f"fewer than {self.conf.min_inliers} inliers"
            else:
                cam_from_world = result["cam_from_world"].matrix()
                rot, trans = cam_from_world[:3, :3], cam_from_world[:3, 3]
                centre = -rot.T @ trans
                inl = np.asarray(result["inlier_mask"], bool)
                xc = p3d[inl] @ rot.T + trans
                uv = xc[:, :2] / xc[:, 2:3] * params[:2] + params[2:]
                stats["reprojection_error_px"] = round(float(np.linalg.norm(uv - p2d[inl], axis=1).mean() * factor), 3)
                if ((centre < self.bounds[0]) | (centre > self.bounds[1])).any():
                    stats["rejected"] = "outside the mapped scene"
                else:
                    pose = np.eye(4)
                    pose[:3, :3] = rot.T
                    pose[:3, 3] = centre
        else:
            stats["rejected"] = "too few matches"
        times["pose"] = time.perf_counter() - t
        stats["seconds"] = {k: round(v, 4) for k, v in times.items()}
        return pose, stats


# ---------------------------------------------------------------- frame sources

def video_frames(path: Path, wanted) -> Iterator[tuple[str, np.ndarray]]:
    """(frame index as str, (H, W, 3) RGB) of the frames ``wanted(i)`` accepts."""
    from hps_core.audio import open_media

    with open_media(path) as container:
        if not container.streams.video:
            raise InputError(path, "has no video stream")
        for i, frame in enumerate(container.decode(video=0)):
            if wanted(i):
                yield str(i), frame.to_ndarray(format="rgb24")


def image_frames(folder: Path, wanted) -> Iterator[tuple[str, np.ndarray]]:
    from hps_core.stages.map import list_images, read_rgb

    for i, name in enumerate(list_images(folder)):
        if wanted(i):
            yield Path(name).stem, read_rgb(Path(folder) / name)


# ---------------------------------------------------------------- the stage

_WORKER: Localizer | None = None


def _work(item):
    key, rgb = item
    pose, stats = _WORKER.localize(rgb)
    return key, pose, stats


def _inputs_digest(db_path: Path, camera: Camera, conf: LocalizeSection) -> str:
    st = Path(db_path).stat()
    settings = {k: v for k, v in vars(conf).items() if k not in ("every", "first", "last", "workers")}
    blob = json.dumps([str(Path(db_path).resolve()), st.st_size, st.st_mtime_ns, camera.to_json(), settings],
                      sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def stats_path(out: Path) -> Path:
    return Path(out).with_name(Path(out).stem + "_stats.json")


def run_localize(db_path: Path, camera_path: Path, out: Path, conf: LocalizeSection, video: Path | None = None,
                 images: Path | None = None, log=print) -> dict:
    global _WORKER
    from tqdm import tqdm

    if (video is None) == (images is None):
        raise InputError("localize", "give exactly one of --video and --images")
    if conf.every < 1:
        raise InputError("localize.every", f"must be at least 1, got {conf.every}")
    camera = Camera.load(camera_path)
    db = FeatureDatabase.load(db_path)
    digest = _inputs_digest(db_path, camera, conf)
    results: dict = {}
    frame_stats: dict = {}
    if Path(out).exists() and stats_path(out).exists():
        try:
            old = json.loads(stats_path(out).read_text())
            if old.get("inputs") == digest:
                results = json.loads(Path(out).read_text())
                frame_stats = {k: v for k, v in old["frames"].items() if k in results}
                results = {k: v for k, v in results.items() if k in frame_stats}
        except (ValueError, KeyError, OSError):
            results, frame_stats = {}, {}
    resumed = len(results)

    def wanted(i: int) -> bool:
        return i >= conf.first and (conf.last < 0 or i <= conf.last) and (i - conf.first) % conf.every == 0

    source = video_frames(video, wanted) if video is not None else image_frames(images, wanted)
    todo = ((k, rgb) for k, rgb in source if k not in results)
    _WORKER = Localizer(db, camera, conf)

    def flush():
        ordered = dict(sorted(results.items(), key=lambda kv: (len(kv[0]), kv[0])))
        write_atomic(Path(out), json.dumps(ordered, indent=1) + "\n")
        write_atomic(stats_path(out), json.dumps({"inputs": digest, "database": str(db_path),
                                                  "frames": {k: frame_stats[k] for k in ordered}}) + "\n")

    Path(out).parent.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    done = 0
    bar = tqdm(desc="localize", unit="frame", dynamic_ncols=True)
    pool = None
    try:
        import torch

        if conf.workers > 1:
            import multiprocessing as mp

            torch.set_num_threads(max(1, (os.cpu_count() or 2) // conf.workers))
            pool = mp.get_context("fork").Pool(conf.workers)
            stream = pool.imap(_work, todo, chunksize=1)
        else:
            stream = map(_work, todo)
        for key, pose, stats in stream:
            results[key] = None if pose is None else pose_to_json(pose, digits=8)
            frame_stats[key] = stats
            done += 1
            bar.update()
            bar.set_postfix(localized=sum(v is not None for v in results.values()), refresh=False)
            if done % FLUSH_EVERY == 0:
                flush()
    finally:
        bar.close()
        if pool is not None:
            pool.terminate()
        if done or not Path(out).exists():
            flush()
    elapsed = time.perf_counter() - started
    localized = sum(v is not None for v in results.values())
    summary = {"frames": len(results), "localized": localized, "new": done, "resumed": resumed,
               "fps": round(done / elapsed, 2) if done else None}
    log(f"wrote {out}: {localized}/{len(results)} frames localized ({done} new, {resumed} from the last run"
        + (f", {done / elapsed:.2f} frames/s" if done else "") + ")")
    return summary


def run_capture(capture, log=print) -> Path:
    db = capture.output("map")
    camera = capture.output("calibrate")
    if not camera.exists():
        raise InputError(camera, "no calibrated camera: run `hps calibrate CAPTURE` first")
    out = capture.output("localize")
    run_localize(db, camera, out, capture.config.localize, video=capture.input("headcam"), log=log)
    return out
