"""``hps localize``: the camera-to-world pose of every head-camera frame in the scan.

Per frame (:class:`Localizer`): undistort with the calibrated camera onto a perspective
camera, shrink to ``max_side``, extract features, retrieve the ``top_k`` most similar
database images (VLAD, or the database's retrieval), match against each (ratio test and
mutual check, or LightGlue), pool the 2D-3D matches, and solve with
``pycolmap.estimate_and_refine_absolute_pose`` (LO-RANSAC, then non-linear refinement).
A pose is accepted with at least ``min_inliers`` inliers spread over the frame, inside
the mapped scene; otherwise the frame is ``null``. With ``localize.track = K`` the frames
go in runs of K + 1 consecutive ones: the first localized in full, the next K tracked
(:mod:`hps_core.localization.tracking`), each run one task of a worker. At the end of a
run over a video, the temporal check (:mod:`hps_core.localization.temporal`) rejects the
poses that jump against the frames around them.

Outputs: ``localization.json`` in the HPS format ``{"<frame>": {"position",
"quaternion"} | null}`` (camera-to-world, OpenCV camera axes) and, beside it,
``localization_stats.json``: ``{"inputs": <digest>, "frames": {"<frame>": {matches,
unique_matches, inliers, reprojection_error_px, inlier_cells, support_views,
retrieval_agreement, ambiguity (when ``max_ambiguity`` is on), rejected (why, when
null), retrieved, seconds: {undistort, features, retrieval, matching, pose}}}}``. Both
are rewritten atomically every few frames, so an interrupted run resumes: frames
already in the files are skipped when the inputs (database, camera, settings) are
unchanged.
"""

from __future__ import annotations

import collections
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
from hps_core.localization.temporal import temporal_outliers
from hps_core.localization.tracking import FrameTracker
from hps_core.media.audio import open_media, video_frame_times
from hps_core.media.images import list_images, read_rgb
from hps_core.media.video import frames_at, video_pts
from hps_core.outputs import pose_from_json, pose_to_json
from hps_core.progress import Progress

FLUSH_EVERY = 25


# ---------------------------------------------------------------- frame sources


def video_frames(path: Path, wanted) -> Iterator[tuple[int, str, np.ndarray]]:
    """(frame index, the index as str, (H, W, 3) RGB) of the frames ``wanted(i)`` accepts."""

    with open_media(path) as container:
        if not container.streams.video:
            raise InputError(path, "has no video stream")
        for i, frame in enumerate(container.decode(video=0)):
            if wanted(i):
                yield i, str(i), frame.to_ndarray(format="rgb24")


def image_frames(folder: Path, wanted) -> Iterator[tuple[int, str, np.ndarray]]:
    """(position in name order, file stem, (H, W, 3) RGB) of the images ``wanted(i)`` accepts."""
    for i, name in enumerate(list_images(folder)):
        if wanted(i):
            yield i, Path(name).stem, read_rgb(Path(folder) / name)


# ---------------------------------------------------------------- the stage

_WORKER: Localizer | None = None


def _work(run):
    """One run of consecutive (index, key, frame) items: [(key, pose or None, stats)]. A
    single frame is localized in full; in a longer run (``localize.track``) the first is,
    and the rest are tracked (FrameTracker)."""
    if len(run) == 1:
        _, key, rgb = run[0]
        return [(key, *_WORKER.localize(rgb))]
    tracker = FrameTracker(_WORKER)
    return [(key, *tracker.localize(rgb, keyframe=i == 0)) for i, (_, key, rgb) in enumerate(run)]


def _runs_of(frames, size: int, step: int):
    """Lists of at most ``size`` consecutive (index, key, frame) items; a gap in the indices
    (frames done by an earlier run) starts a new list."""
    run, last = [], None
    for item in frames:
        if run and (len(run) == size or item[0] != last + step):
            yield run
            run = []
        run.append(item)
        last = item[0]
    if run:
        yield run


# Settings that change how the work is spread, never its results: a rerun with other values resumes.
_SAME_RESULTS = ("every", "first", "last", "workers", "ray", "ray_chunk", "ray_actors", "ray_cpus_per_actor")


def _inputs_digest(db_path: Path, camera: Camera, conf: LocalizeSection) -> str:
    st = Path(db_path).stat()
    settings = {k: v for k, v in vars(conf).items() if k not in _SAME_RESULTS}
    blob = json.dumps(
        [str(Path(db_path).resolve()), st.st_size, st.st_mtime_ns, camera.to_json(), settings],
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _temporal_check(results: dict, frame_stats: dict, time_of, conf: LocalizeSection) -> int:
    """Reject (set to null, with the reason in the stats) the localized frames that disagree
    with most localized frames around them (:func:`temporal_outliers`); how many."""
    keys = [k for k, v in results.items() if v is not None]
    if len(keys) < 3 or conf.temporal_window_s <= 0:
        return 0
    outlier, chain = temporal_outliers(
        np.array([time_of(k) for k in keys]),
        np.stack([pose_from_json(results[k]) for k in keys]),
        window_s=conf.temporal_window_s,
    )
    sizes = np.bincount(chain)
    for key, bad, c in zip(keys, outlier, chain):
        if bad:
            results[key] = None
            frame_stats[key]["rejected"] = (
                f"temporal check: a jump, {sizes[c]} frame(s) against a longer run of frames "
                f"within {conf.temporal_window_s:g} s"
            )
    return int(outlier.sum())


def _require_size(rgb: np.ndarray, key: str, camera: Camera, camera_path: Path, where: Path) -> None:
    if rgb.shape[:2] != (camera.height, camera.width):
        raise InputError(
            where,
            f"frame {key} is {rgb.shape[1]}x{rgb.shape[0]}, but {camera_path} is {camera.width}x{camera.height}",
        )


def _local_stream(db: FeatureDatabase, camera: Camera, conf: LocalizeSection, runs):
    """The results of ``_work`` on each run, in order: in this process, or on ``workers``
    forked processes (closing the stream early terminates them). The Localizer and the
    pool are made here, before the first result is asked for (and before the run's clock
    starts)."""
    global _WORKER
    import torch  # torch: heavy  # noqa: PLC0415

    faiss_threads = None
    if conf.search == "ivf" and conf.workers > 1:
        import faiss  # faiss: heavy  # noqa: PLC0415

        # Each worker searches with its share of the cores; set before the index is built and
        # the workers fork, so that no OpenMP pool of the parent's size is inherited (restored
        # once the workers exist).
        faiss_threads = faiss.omp_get_max_threads()
        faiss.omp_set_num_threads(max(1, (os.cpu_count() or 2) // conf.workers))
    _WORKER = Localizer(db, camera, conf)
    if conf.workers <= 1:
        return (result for result in map(_work, runs))
    import multiprocessing as mp  # an optional import  # noqa: PLC0415

    # fork shares the loaded database; each worker gets its share of the cores. The thread
    # count is set here, before the fork: changing it inside a forked child can hang (GNU
    # OpenMP is not fork-safe once its pool exists).
    threads = torch.get_num_threads()
    torch.set_num_threads(max(1, (os.cpu_count() or 2) // conf.workers))
    pool = mp.get_context("fork").Pool(conf.workers)
    torch.set_num_threads(threads)
    if faiss_threads is not None:
        faiss.omp_set_num_threads(faiss_threads)
    return _pooled(pool, runs)


def _pooled(pool, runs):
    finished = False
    try:
        yield from pool.imap(_work, runs, chunksize=1)
        finished = True
    finally:
        if finished:  # a clean exit: terminate() would make pycolmap's signal handler print traces
            pool.close()
            pool.join()
        else:
            pool.terminate()


class LocalizerActor:
    """A Ray actor (``hps localize --ray``): one Localizer over the database, built once,
    that localizes chunks of frames it reads itself from the video or the image folder (a
    path every node sees), each stretch of a video decoded from its keyframe on."""

    def __init__(self, db_path, camera_path, conf: LocalizeSection, video=None, images=None):
        global _WORKER
        import torch  # torch: heavy  # noqa: PLC0415

        threads = max(1, conf.ray_cpus_per_actor)
        torch.set_num_threads(threads)
        if conf.search == "ivf":
            import faiss  # faiss: heavy  # noqa: PLC0415

            faiss.omp_set_num_threads(threads)
        self.camera_path, self.camera = Path(camera_path), Camera.load(camera_path)
        _WORKER = Localizer(FeatureDatabase.load(db_path), self.camera, conf)
        self.video, self.images = video, images
        self.names = list_images(images) if images is not None else None
        self.pts = video_pts(video) if video is not None else None

    def localize(self, runs: list[list[tuple[int, str]]]) -> list:
        """[(key, pose or None, stats)] of each run of (index, key) (``_work``)."""
        indices = [i for run in runs for i, _ in run]
        if self.video is not None:
            frames = frames_at(self.video, indices, self.pts)
        else:
            frames = ((i, read_rgb(Path(self.images) / self.names[i])) for i in indices)
        out = []
        for run in runs:
            items = []
            for i, key in run:
                index, rgb = next(frames, (None, None))
                if index != i:
                    raise RuntimeError(f"frame {i} ({key}) could not be read")
                _require_size(rgb, key, self.camera, self.camera_path, self.video or self.images)
                items.append((i, key, rgb))
            out += _work(items)
        return out


def _chunks(runs: list[list], size: int) -> list[list[list]]:
    """Consecutive runs packed into chunks of at least ``size`` frames (the last one less)."""
    chunks, chunk, frames = [], [], 0
    for run in runs:
        chunk.append(run)
        frames += len(run)
        if frames >= size:
            chunks.append(chunk)
            chunk, frames = [], 0
    return chunks + ([chunk] if chunk else [])


def _ray_stream(runs, db_path, camera_path, conf: LocalizeSection, video, images, failed: list, log):
    """The results of the runs, chunk by chunk as they finish, from a pool of Localizer
    actors on the Ray cluster ``conf.ray`` (``hps_core.cluster``). An actor that dies is
    restarted and its chunk retried (twice); a chunk that still fails is appended to
    ``failed`` and logged, and the rest go on. Bad input inside a chunk (a frame of the
    wrong size) stops the run as an InputError. Closing the stream stops the actors."""
    import ray  # ray: heavy, only with --ray  # noqa: PLC0415

    from hps_core.cluster import ray_cluster, require_shared_paths  # noqa: PLC0415

    chunks = collections.deque(_chunks(runs, max(1, conf.ray_chunk)))
    if not chunks:  # every frame done already: no cluster needed
        return
    with ray_cluster(conf.ray, log):
        require_shared_paths([p for p in (db_path, camera_path, video, images) if p is not None])
        cpus, per_actor = ray.cluster_resources().get("CPU", 0), max(1, conf.ray_cpus_per_actor)
        if per_actor > cpus:
            raise InputError("localize.ray_cpus_per_actor", f"{per_actor} CPUs per actor, but the cluster has {cpus:g}")
        # No more actors than the cluster holds at once: a chunk sent to an actor that cannot start would wait forever.
        count = min(len(chunks), conf.ray_actors or int(cpus // per_actor), int(cpus // per_actor))
        remote = ray.remote(num_cpus=per_actor, max_restarts=2, max_task_retries=2)(LocalizerActor)
        actors = [
            remote.options(name=f"hps-localize-{os.getpid()}-{i}").remote(db_path, camera_path, conf, video, images)
            for i in range(count)
        ]
        log(f"ray: {count} Localizer actor(s), {len(chunks)} chunk(s) of up to {conf.ray_chunk} frames")
        pending, finished, total = {}, 0, len(chunks)

        def submit(actor) -> None:
            if chunks:
                chunk = chunks.popleft()
                pending[actor.localize.remote(chunk)] = (actor, chunk)

        def span(chunk) -> tuple[str, str]:  # the keys of a chunk's first and last frames
            return chunk[0][0][1], chunk[-1][-1][1]

        def give_up(chunk, error: str) -> None:
            first, last = span(chunk)
            failed.append({"frames": [first, last], "error": error})
            log(f"ray: the chunk of frames {first} to {last} failed: {error}")

        try:
            for actor in actors * 2:  # two chunks in flight per actor: no wait between them
                submit(actor)
            while pending:
                (ref,), _ = ray.wait(list(pending), num_returns=1)
                actor, chunk = pending.pop(ref)
                try:
                    items = ray.get(ref)
                except ray.exceptions.RayTaskError as exc:
                    if isinstance(exc.cause, InputError):
                        raise exc.cause from None
                    give_up(chunk, f"{type(exc.cause).__name__}: {exc.cause}")
                    items = []
                except ray.exceptions.RayActorError as exc:  # its restarts used up
                    give_up(chunk, f"its actor died: {str(exc).strip().splitlines()[0]}")
                    items = []
                    if actor in actors:
                        actors.remove(actor)
                    if not actors:
                        while chunks:
                            give_up(chunks.popleft(), "no Localizer actor left")
                if items:
                    finished += 1
                    first, last = span(chunk)
                    log(f"ray: frames {first} to {last} done ({finished}/{total} chunks)")
                if actor in actors:
                    submit(actor)
                yield items
        finally:
            for actor in actors:
                ray.kill(actor, no_restart=True)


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

    if (video is None) == (images is None):
        raise InputError("localize", "give exactly one of --video and --images")
    if conf.every < 1:
        raise InputError("localize.every", f"must be at least 1, got {conf.every}")
    if conf.track < 0:
        raise InputError("localize.track", f"must be 0 (off) or more, got {conf.track}")
    camera = Camera.load(camera_path)
    db = FeatureDatabase.load(db_path)
    for key, asked, recorded, what in (
        ("extractor", conf.extractor, db.extractor.get("name"), "the database holds {} features"),
        ("retrieval", conf.retrieval, db.retrieval.get("name"), "the database's images are described by {}"),
    ):
        if asked and asked != recorded:
            raise InputError(
                db_path,
                f"{what.format(recorded)}, but localize.{key} is {asked}: "
                f"rebuild it with `hps map --set map.{key}={asked}`, or leave localize.{key} unset",
            )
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
    names = list_images(images) if images is not None else None
    if video is not None:
        frame_times = video_frame_times(video)[0]
        count = len(frame_times)
    else:
        count = len(names)
    total = (
        sum(wanted(i) and str(i) not in results for i in range(count))
        if video is not None
        else sum(wanted(i) for i in range(count)) - resumed
    )

    def todo():
        for index, key, rgb in source:
            _require_size(rgb, key, camera, camera_path, video if video is not None else images)
            if key not in results:
                yield index, key, rgb

    failed: list[dict] = []  # the chunks of frames that failed on the cluster (--ray)

    def flush():
        ordered = dict(sorted(results.items(), key=lambda kv: (len(kv[0]), kv[0])))
        write_atomic(Path(out), json.dumps(ordered, indent=1) + "\n")
        record = {"inputs": digest, "database": str(db_path), "frames": {k: frame_stats[k] for k in ordered}}
        write_atomic(stats_path(out), json.dumps({**record, **({"failed_chunks": failed} if failed else {})}) + "\n")

    # In this process or forked workers: the Localizer is built before the clock starts.
    stream = None if conf.ray else _local_stream(db, camera, conf, _runs_of(todo(), conf.track + 1, conf.every))
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    done = 0
    bar = Progress("localize", total=max(total, 0), unit="frame", log=log)
    try:
        if conf.ray:  # Localizer actors on a Ray cluster, each reading its own frames

            def key_of(i: int) -> str:
                return str(i) if names is None else Path(names[i]).stem

            pending = ((i, key_of(i), None) for i in range(count) if wanted(i) and key_of(i) not in results)
            runs = [[(i, key) for i, key, _ in run] for run in _runs_of(pending, conf.track + 1, conf.every)]
            stream = _ray_stream(runs, db_path, camera_path, conf, video, images, failed, log)
        for key, pose, stats in (item for done_task in stream for item in done_task):
            results[key] = None if pose is None else pose_to_json(pose, digits=8)
            frame_stats[key] = stats
            done += 1
            bar.set_postfix(f"localized {sum(v is not None for v in results.values())}")
            bar.update()
            if done % FLUSH_EVERY == 0:
                flush()
    finally:
        # Keep what was done (an interrupted run resumes from it); a run that failed before
        # its first frame leaves no output.
        bar.close(finished=done > 0)
        if stream is not None:
            stream.close()  # the workers' pool terminated, or the cluster's actors stopped
        if done or failed:
            flush()
    if not done and not Path(out).exists():
        flush()
    elapsed = time.perf_counter() - started
    if video is not None:
        rejected = _temporal_check(results, frame_stats, lambda key: float(frame_times[int(key)]), conf)
    elif conf.frame_rate > 0 and all(k.isdigit() for k in results):
        rejected = _temporal_check(results, frame_stats, lambda key: int(key) / conf.frame_rate, conf)
    else:
        rejected = 0
    if rejected:
        flush()
    localized = sum(v is not None for v in results.values())
    summary = {
        "frames": len(results),
        "localized": localized,
        "temporal_rejected": rejected,
        "new": done,
        "resumed": resumed,
        "fps": round(done / elapsed, 2) if done else None,
        "failed_chunks": failed,
    }
    log(
        f"wrote {out}: {localized}/{len(results)} frames localized ({done} new, {resumed} from the last run"
        + (f", {done / elapsed:.2f} frames/s" if done else "")
        + (f"; {rejected} rejected by the temporal check" if rejected else "")
        + ")"
        + (
            f"; {len(failed)} chunk(s) of frames failed on the cluster (named in {stats_path(out)}; "
            "a rerun retries them)"
            if failed
            else ""
        )
    )
    return summary


def run_capture(capture, log=print) -> Path:
    db = capture.output("map")
    camera = capture.output("calibrate")
    if not camera.exists():
        raise InputError(camera, "no calibrated camera: run `hps calibrate CAPTURE` first")
    out = capture.output("localize")
    summary = run_localize(db, camera, out, capture.config.localize, video=capture.input("headcam"), log=log)
    if summary["failed_chunks"]:
        raise ChunksFailed(out, summary["failed_chunks"])
    return out


class ChunksFailed(RuntimeError):
    """Chunks of frames failed on the Ray cluster; the rest of the run was kept."""

    def __init__(self, out: Path, failed: list[dict]):
        frames = ", ".join(f"{c['frames'][0]} to {c['frames'][1]}" for c in failed)
        super().__init__(
            f"{out}: {len(failed)} chunk(s) of frames failed on the cluster ({frames}); rerun to retry them"
        )
