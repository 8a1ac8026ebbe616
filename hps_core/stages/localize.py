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
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from hps_core.atomic import write_atomic
from hps_core.config import LocalizeSection
from hps_core.errors import InputError
from hps_core.geometry.camera import Camera
from hps_core.localization.database import FeatureDatabase
from hps_core.localization.localizer import Localizer
from hps_core.media.audio import open_media, video_frame_times
from hps_core.media.images import list_images, read_rgb
from hps_core.outputs import pose_to_json
from hps_core.progress import Progress

FLUSH_EVERY = 25


# ---------------------------------------------------------------- frame sources


def video_frames(path: Path, wanted) -> Iterator[tuple[str, np.ndarray]]:
    """(frame index as str, (H, W, 3) RGB) of the frames ``wanted(i)`` accepts."""

    with open_media(path) as container:
        if not container.streams.video:
            raise InputError(path, "has no video stream")
        for i, frame in enumerate(container.decode(video=0)):
            if wanted(i):
                yield str(i), frame.to_ndarray(format="rgb24")


def image_frames(folder: Path, wanted) -> Iterator[tuple[str, np.ndarray]]:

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
    blob = json.dumps(
        [str(Path(db_path).resolve()), st.st_size, st.st_mtime_ns, camera.to_json(), settings],
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def stats_path(out: Path) -> Path:
    return Path(out).with_name(Path(out).stem + "_stats.json")


def run_localize(
    db_path: Path,
    camera_path: Path,
    out: Path,
    conf: LocalizeSection,
    video: Path | None = None,
    images: Path | None = None,
    log=print,
) -> dict:
    global _WORKER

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
    if video is not None:
        count = len(video_frame_times(video)[0])
    else:
        count = len(list_images(images))
    total = (
        sum(wanted(i) and str(i) not in results for i in range(count))
        if video is not None
        else sum(wanted(i) for i in range(count)) - resumed
    )

    def todo():
        for key, rgb in source:
            if rgb.shape[:2] != (camera.height, camera.width):
                where = video if video is not None else images
                raise InputError(
                    where,
                    f"frame {key} is {rgb.shape[1]}x{rgb.shape[0]}, but {camera_path} is "
                    f"{camera.width}x{camera.height}",
                )
            if key not in results:
                yield key, rgb

    _WORKER = Localizer(db, camera, conf)

    def flush():
        ordered = dict(sorted(results.items(), key=lambda kv: (len(kv[0]), kv[0])))
        write_atomic(Path(out), json.dumps(ordered, indent=1) + "\n")
        write_atomic(
            stats_path(out),
            json.dumps({"inputs": digest, "database": str(db_path), "frames": {k: frame_stats[k] for k in ordered}})
            + "\n",
        )

    Path(out).parent.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    done = 0
    bar = Progress("localize", total=max(total, 0), unit="frame", log=log)
    pool = None
    try:
        import torch  # an optional import  # noqa: PLC0415

        if conf.workers > 1:
            import multiprocessing as mp  # an optional import  # noqa: PLC0415

            # fork shares the loaded database; each worker gets its share of the cores. The thread
            # count is set here, before the fork: changing it inside a forked child can hang
            # (GNU OpenMP is not fork-safe once its pool exists).
            threads = torch.get_num_threads()
            torch.set_num_threads(max(1, (os.cpu_count() or 2) // conf.workers))
            pool = mp.get_context("fork").Pool(conf.workers)
            torch.set_num_threads(threads)
            stream = pool.imap(_work, todo(), chunksize=1)
        else:
            stream = map(_work, todo())
        for key, pose, stats in stream:
            results[key] = None if pose is None else pose_to_json(pose, digits=8)
            frame_stats[key] = stats
            done += 1
            bar.set_postfix(f"localized {sum(v is not None for v in results.values())}")
            bar.update()
            if done % FLUSH_EVERY == 0:
                flush()
        if pool is not None:  # a clean exit: terminate() would make pycolmap's signal handler print traces
            pool.close()
            pool.join()
            pool = None
    finally:
        # Keep what was done (an interrupted run resumes from it); a run that failed before
        # its first frame leaves no output.
        bar.close(finished=done > 0)
        if pool is not None:
            pool.terminate()  # on success the pool is already closed and joined
        if done:
            flush()
    if not done and not Path(out).exists():
        flush()
    elapsed = time.perf_counter() - started
    localized = sum(v is not None for v in results.values())
    summary = {
        "frames": len(results),
        "localized": localized,
        "new": done,
        "resumed": resumed,
        "fps": round(done / elapsed, 2) if done else None,
    }
    log(
        f"wrote {out}: {localized}/{len(results)} frames localized ({done} new, {resumed} from the last run"
        + (f", {done / elapsed:.2f} frames/s" if done else "")
        + ")"
    )
    return summary


def run_capture(capture, log=print) -> Path:
    db = capture.output("map")
    camera = capture.output("calibrate")
    if not camera.exists():
        raise InputError(camera, "no calibrated camera: run `hps calibrate CAPTURE` first")
    out = capture.output("localize")
    run_localize(db, camera, out, capture.config.localize, video=capture.input("headcam"), log=log)
    return out
