"""``hps gt``: the RGB-D ground truth of a capture, in three steps.

- ``hps gt register CAPTURE [--corrections FILE]`` -> ``work/rgbd/registration.json``: each
  depth camera's depth_to_world in the scan, from its empty-scene recording
  (:func:`hps_core.evaluation.rgbd.register_camera`: the localizer on ``empty/colour.png`` against
  ``work/database.h5``, point-to-plane ICP to ``scene/scan.ply``, the user's corrections,
  a final ICP). Default corrections: ``sensors/rgbd/corrections.json`` when present.
- ``hps gt cloud CAPTURE`` -> ``work/rgbd/clouds.npz``: per synchronized frame, the
  foreground of every camera (background subtraction against the empty-scene mean) in the
  world, reduced to the largest DBSCAN cluster: ``points`` (P, 3) float32, ``offsets`` (N+1,)
  int64 (frame k is ``points[offsets[k]:offsets[k+1]]``), ``times_s`` (N,) video times,
  ``camera`` (P,) uint8 (index into ``camera_names``, the sorted names), ``pixel`` (P,)
  uint32 (the flat pixel index v * W + u in that camera's depth image), ``camera_names``,
  ``count_foreground`` / ``count_kept`` (N,) the points of a frame before and after DBSCAN,
  ``dbscan_ms`` (N,) the clustering time of each frame and ``frame_ms`` (N,) its whole time
  (reading the PNGs to the kept points).
- ``hps gt chamfer CAPTURE`` -> ``work/rgbd/chamfer.json``: per method result present
  (:data:`hps_core.outputs.METHODS`) and, for a synthetic capture, the ground-truth
  motion (``gt``, the floor set by the sensor noise and the body's unseen side):
  ``{method: {"gt_to_body_cm", "body_to_gt_cm", "chamfer_cm", "frames", "per_frame":
  {"times_s", "gt_to_body_cm", "body_to_gt_cm", "chamfer_cm"}}}``, the body posed by
  interpolating the method's motion at the depth frames' video times. Frames the motion
  does not cover, or with no GT point, are null and left out of the means.

Each step is skipped when its output is up to date (the same settings, nothing newer),
writes atomically, and checks every input first.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import numpy as np

from hps_core.atomic import atomic_path
from hps_core.body import load_body_model
from hps_core.body.skeleton import NUM_JOINTS
from hps_core.errors import InputError, read_json
from hps_core.evaluation import rgbd
from hps_core.geometry.scene_field import _read_scan
from hps_core.imu.resample import resample_motion
from hps_core.localization.database import FeatureDatabase
from hps_core.localization.localizer import Localizer
from hps_core.outputs import METHODS, check_shape, load_npz, method_paths
from hps_core.progress import Progress

VERSION = 1  # part of each step's up-to-date digest: bump when an output's meaning changes
CHUNK_FRAMES = 32  # body frames skinned at once for the Chamfer distance


def rgbd_dir(capture) -> Path:
    return capture.root / "sensors" / "rgbd"


def output(capture, name: str) -> Path:
    return capture.work / "rgbd" / name


def check_config(conf) -> None:
    positive = ("tolerance_m", "cluster_eps_m", "icp_voxel_m")
    for key in positive:
        if not getattr(conf, key) > 0:
            raise InputError(f"rgbd.{key}", f"must be positive, got {getattr(conf, key)}")
    if conf.cluster_voxel_m < 0 or conf.cluster_voxel_m > conf.cluster_eps_m:
        raise InputError("rgbd.cluster_voxel_m", f"must be in [0, cluster_eps_m], got {conf.cluster_voxel_m}")
    for key in ("min_samples", "icp_iterations", "threads"):
        if getattr(conf, key) < 1:
            raise InputError(f"rgbd.{key}", f"must be at least 1, got {getattr(conf, key)}")
    for key in ("icp_distances_m", "final_icp_distances_m"):
        values = getattr(conf, key)
        if not values or any(not v > 0 for v in values):
            raise InputError(f"rgbd.{key}", f"must be a non-empty list of positive distances, got {values}")
    if not 0 <= conf.min_fitness <= 1:
        raise InputError("rgbd.min_fitness", f"must be in [0, 1], got {conf.min_fitness}")


def _files(paths) -> list[Path]:
    out = []
    for p in paths:
        p = Path(p)
        out.extend(sorted(q for q in p.rglob("*") if q.is_file()) if p.is_dir() else [p])
    return out


def inputs_digest(config_digest: str, paths) -> str:
    """A hash of the settings and of every input file's path, size and modification time."""
    stamps = [config_digest]
    for p in _files(paths):
        st = p.stat()
        stamps.append([str(p), st.st_size, st.st_mtime_ns])
    return hashlib.sha256(json.dumps(stamps).encode()).hexdigest()[:16]


def _empty_models(rig: rgbd.Rig) -> dict[str, tuple[np.ndarray, np.ndarray, int]]:
    """Per camera: the empty-scene mean depth (m), the valid count per pixel, the frame count."""
    out = {}
    for name in rig.names:
        paths = rgbd.list_depth_frames(rig.empty_depth_dir(name))
        cam = rig.cameras[name].depth
        mean, count = rgbd.empty_model((rgbd.read_depth(p, cam) for p in paths), rig.depth_unit_m)
        out[name] = (mean, count, len(paths))
    return out


def _rig(capture) -> rgbd.Rig:
    return rgbd.load_rig(rgbd_dir(capture) / "rig.json")


# ------------------------------------------------------------------------------- register


def run_register(capture, corrections: Path | None = None, log=print) -> Path:
    """``work/rgbd/registration.json`` (see the module docstring)."""

    conf = capture.config.rgbd
    check_config(conf)
    rig = _rig(capture)
    if corrections is not None:
        corrections = Path(corrections)
        if not corrections.is_file():
            raise InputError(corrections, "corrections file does not exist")
    elif (rgbd_dir(capture) / "corrections.json").exists():
        corrections = rgbd_dir(capture) / "corrections.json"
    fixes = rgbd.read_corrections(corrections, rig.names) if corrections is not None else {}
    need_db = [n for n in rig.names if "depth_to_world" not in fixes.get(n, {})]
    db_path = capture.output("map")
    if need_db and not db_path.exists():
        raise InputError(
            db_path,
            "no localization database to register the depth cameras with: run `hps map "
            "CAPTURE` first (or give every camera a depth_to_world in corrections.json)",
        )
    for name in need_db:
        if not rig.empty_colour(name).is_file():
            raise InputError(rig.empty_colour(name), "empty-scene colour frame does not exist")
    scan = capture.input("scan")
    out = output(capture, "registration.json")
    inputs = [rig.path, scan, *(rig.empty_depth_dir(n) for n in rig.names), *(rig.empty_colour(n) for n in need_db)]
    inputs += ([db_path] if need_db else []) + ([corrections] if corrections is not None else [])
    settings = (
        f"{capture.config.digest('rgbd', 'localize')}-v{VERSION}-"
        + hashlib.sha256(str(corrections or "").encode()).hexdigest()[:8]
    )
    if capture.is_up_to_date(out, inputs, settings):
        log(f"{out} is up to date")
        return out
    empties = _empty_models(rig)
    scan_points = _read_scan(scan)[0].astype(np.float64)
    localizers = {}
    if need_db:
        db = FeatureDatabase.load(db_path)
        for name in need_db:
            localizers[name] = Localizer(db, rig.cameras[name].colour, capture.config.localize).localize
    started = time.perf_counter()
    cameras = {}
    for name in rig.names:
        mean, count, frames = empties[name]
        # The empty scene's points: pixels valid in at least half the frames (a pixel seen once
        # is mostly a flying pixel or an edge), at their mean depth.
        steady = np.where(count >= max(1, (frames + 1) // 2), mean, 0.0).astype(np.float32)
        points, _ = rgbd.unproject(rig.cameras[name], steady)
        if len(points) < 1000:
            raise InputError(
                rig.empty_depth_dir(name),
                f"only {len(points)} pixels are valid in most empty-scene frames: too few to register the camera",
            )
        cameras[name] = rgbd.register_camera(
            rig.cameras[name],
            points,
            scan_points,
            conf,
            localize=localizers.get(name),
            colour_path=rig.empty_colour(name),
            correction=fixes.get(name),
            log=log,
        )
    report = {
        "format": "hps-rgbd-registration/1",
        "cameras": cameras,
        "inputs_digest": inputs_digest(settings, inputs),
        "corrections": None if corrections is None else str(corrections),
        "scan": str(scan),
        "database": str(db_path) if need_db else None,
        "seconds": round(time.perf_counter() - started, 2),
    }
    rgbd.write_json(out, report)
    capture.mark_done(out, settings)
    log(f"wrote {out}: {len(cameras)} cameras registered in {report['seconds']} s")
    return out


def read_registration(path: Path, rig: rgbd.Rig) -> dict[str, np.ndarray]:
    """Each rig camera's depth_to_world from registration.json."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "no registration of the depth cameras: run `hps gt register CAPTURE` first")
    data = read_json(path, "registration")
    cams = data.get("cameras") if isinstance(data, dict) else None
    if not isinstance(cams, dict):
        raise InputError(path, "not a registration.json (no cameras)")
    missing = [n for n in rig.names if n not in cams or not isinstance(cams[n], dict)]
    if missing:
        raise InputError(path, f"no registration of {', '.join(missing)} (rerun `hps gt register`)")
    return {n: rgbd.rigid_matrix(cams[n].get("depth_to_world"), path, f"cameras.{n}.depth_to_world") for n in rig.names}


# ---------------------------------------------------------------------------------- cloud


def run_cloud(capture, log=print) -> Path:
    """``work/rgbd/clouds.npz`` (see the module docstring)."""

    conf = capture.config.rgbd
    check_config(conf)
    rig = _rig(capture)
    reg_path = output(capture, "registration.json")
    poses = read_registration(reg_path, rig)
    frames = rgbd.capture_frames(rig)
    out = output(capture, "clouds.npz")
    inputs = [rig.path, reg_path, *(rig.depth_dir(n) for n in rig.names), *(rig.empty_depth_dir(n) for n in rig.names)]
    settings = f"{capture.config.digest('rgbd')}-v{VERSION}"
    if capture.is_up_to_date(out, inputs, settings):
        log(f"{out} is up to date")
        return out
    empties = {n: m[0] for n, m in _empty_models(rig).items()}
    count = len(frames[rig.names[0]])
    points, cams, pixels = [], [], []
    offsets = np.zeros(count + 1, np.int64)
    before, after, dbscan_ms, frame_ms = (
        np.zeros(count, np.int64),
        np.zeros(count, np.int64),
        np.zeros(count),
        np.zeros(count),
    )
    for name in rig.names:
        rig.cameras[name].rays  # noqa: B018 (the per-pixel rays, computed once before the frames are timed)
    t_total = time.perf_counter()
    bar = Progress("gt cloud", total=count, unit="frame", log=log)
    try:
        for k in range(count):
            t_frame = time.perf_counter()
            depths = {
                n: rgbd.read_depth(frames[n][k], rig.cameras[n].depth).astype(np.float32) * np.float32(rig.depth_unit_m)
                for n in rig.names
            }
            pts, cam, pix = rgbd.frame_cloud(rig, poses, empties, depths, conf.tolerance_m)
            t = time.perf_counter()
            keep = rgbd.largest_cluster(
                pts, conf.cluster_eps_m, conf.min_samples, conf.cluster_voxel_m, n_jobs=conf.threads
            )
            dbscan_ms[k] = 1000 * (time.perf_counter() - t)
            points.append(pts[keep])
            cams.append(cam[keep])
            pixels.append(pix[keep])
            before[k], after[k] = len(pts), int(keep.sum())
            offsets[k + 1] = offsets[k] + after[k]
            frame_ms[k] = 1000 * (time.perf_counter() - t_frame)
            bar.update()
    finally:
        bar.close()
    elapsed = time.perf_counter() - t_total
    arrays = dict(
        points=np.concatenate(points).reshape(-1, 3).astype(np.float32),
        offsets=offsets,
        times_s=rig.frame_times(count),
        camera=np.concatenate(cams).astype(np.uint8),
        pixel=np.concatenate(pixels).astype(np.uint32),
        camera_names=np.array(rig.names),
        count_foreground=before,
        count_kept=after,
        dbscan_ms=dbscan_ms,
        frame_ms=frame_ms,
        fps=np.float64(rig.fps),
        start_time_s=np.float64(rig.start_time_s),
    )
    with atomic_path(out) as tmp:
        np.savez_compressed(tmp, **arrays)
    capture.mark_done(out, settings)
    ms = float(np.median(dbscan_ms))  # the median: the first call also pays scikit-learn's warm-up
    log(
        f"DBSCAN: {ms:.1f} ms per frame of {len(rig.names)} cameras (median; {1000 / max(ms, 1e-9):.0f} frames/s "
        f"against the 30 fps of the recording; {before.mean():.0f} foreground points a frame, {after.mean():.0f} "
        f"kept); cloud extraction {np.median(frame_ms):.1f} ms per frame (median: reading the PNGs, subtraction, "
        f"unprojection, DBSCAN; {elapsed:.1f} s for the {count} frames)"
    )
    log(f"wrote {out}: {count} frames, {int(after.sum())} points")
    return out


def load_clouds(path: Path) -> dict[str, np.ndarray]:
    path = Path(path)
    if not path.exists():
        raise InputError(path, "no RGB-D clouds: run `hps gt cloud CAPTURE` first")

    z = load_npz(path, ("points", "offsets", "times_s", "camera"))
    n = len(z["times_s"])
    if z["offsets"].shape != (n + 1,) or z["points"].ndim != 2 or z["offsets"][-1] != len(z["points"]):
        raise InputError(path, "offsets do not match the points and frames")
    return z


# -------------------------------------------------------------------------------- chamfer


def _motion(path: Path, pose_key: str, trans_key: str, body_model: str, fps: float):
    """(times (F,), pose (F, 24, 3), trans (F, 3)) of a method or ground-truth motion."""

    z = load_npz(path, (pose_key, trans_key, "body_model"), optional=("frame_times", "fps"))
    if str(z["body_model"]) != body_model:
        raise InputError(
            path,
            f"made with body model {str(z['body_model'])!r}, but this capture's is "
            f"{body_model!r} (capture.toml [body] model)",
        )
    frames = len(z[trans_key])
    pose = check_shape(path, pose_key, z[pose_key], (frames, NUM_JOINTS, 3))
    trans = check_shape(path, trans_key, z[trans_key], (frames, 3))
    times = z.get("frame_times")
    if times is None:
        times = np.arange(frames) / float(z.get("fps", fps))
    times = check_shape(path, "frame_times", np.asarray(times, np.float64), (frames,))
    if frames < 2 or np.any(np.diff(times) <= 0):
        raise InputError(path, "needs at least two frames with increasing frame_times")
    return times, pose, trans


def method_motions(capture) -> dict[str, tuple[Path, str, str]]:
    """The motions to score: every method result present, and ``gt`` for a synthetic capture."""

    found = {
        name: (path, METHODS[name][1], METHODS[name][2])
        for name, path in method_paths(capture.work).items()
        if path.exists()
    }
    gt = capture.root / "gt" / "motion.npz"
    if gt.exists():
        found["gt"] = (gt, "pose", "trans")
    return found


def score_motion(model, clouds: dict, times, pose, trans) -> dict:
    """The chamfer.json entry of one motion against the clouds."""

    depth_times = np.asarray(clouds["times_s"], np.float64)
    res = resample_motion(times, pose, trans, depth_times)
    n = len(depth_times)
    to_body, to_gt = np.full(n, np.nan), np.full(n, np.nan)
    offsets, points = clouds["offsets"], clouds["points"]
    frames = np.flatnonzero(res.valid & (np.diff(offsets) > 0))
    ids = np.arange(model.num_vertices)
    for start in range(0, len(frames), CHUNK_FRAMES):
        chunk = frames[start : start + CHUNK_FRAMES]
        _, _, verts = model.posed(res.pose[chunk], res.trans[chunk], ids, chunk=CHUNK_FRAMES)
        for k, f in enumerate(chunk):
            to_body[f], to_gt[f] = rgbd.chamfer(points[offsets[f] : offsets[f + 1]], verts[k], model.faces)
    both = (to_body + to_gt) / 2

    def mean(a):
        return None if not np.isfinite(a).any() else round(float(np.nanmean(a)), 4)

    def listed(a):
        return [None if not np.isfinite(v) else round(float(v), 4) for v in a]

    return {
        "gt_to_body_cm": mean(to_body),
        "body_to_gt_cm": mean(to_gt),
        "chamfer_cm": mean(both),
        "frames": int(np.isfinite(both).sum()),
        "per_frame": {
            "times_s": [round(float(t), 6) for t in depth_times],
            "gt_to_body_cm": listed(to_body),
            "body_to_gt_cm": listed(to_gt),
            "chamfer_cm": listed(both),
        },
    }


def markdown_table(report: dict, title: str = "") -> str:
    lines = [
        f"# RGB-D Chamfer distance{': ' + title if title else ''}",
        "",
        "| motion | GT -> body (cm) | body -> GT (cm) | Chamfer (cm) | frames |",
        "|---|---:|---:|---:|---:|",
    ]
    cell = lambda v: "n/a" if v is None else f"{v:.2f}"  # noqa: E731
    for name, r in report.items():
        lines.append(
            f"| {name} | {cell(r['gt_to_body_cm'])} | {cell(r['body_to_gt_cm'])} | {cell(r['chamfer_cm'])} "
            f"| {r['frames']} |"
        )
    lines += [
        "",
        "GT -> body: each RGB-D point's distance to the posed body surface (exact point-to-triangle); "
        "body -> GT: each body vertex's distance to the nearest RGB-D point (the body's unseen side "
        "counts too); Chamfer: their mean. `gt` is the ground-truth motion: the floor a perfect fit "
        "scores.",
    ]
    return "\n".join(lines) + "\n"


def run_chamfer(capture, log=print) -> Path:
    """``work/rgbd/chamfer.json`` (see the module docstring)."""

    clouds_path = output(capture, "clouds.npz")
    clouds = load_clouds(clouds_path)
    motions = method_motions(capture)
    if not motions:
        raise InputError(capture.work, "no motion to score: run `hps fit CAPTURE` (or `hps run`) first")
    out = output(capture, "chamfer.json")
    which = ",".join(sorted(f"{k}={v[0]}" for k, v in motions.items()))
    settings = f"{capture.config.digest('body', 'capture')}-v{VERSION}-{hashlib.sha256(which.encode()).hexdigest()[:8]}"
    if capture.is_up_to_date(out, [clouds_path, *(v[0] for v in motions.values())], settings):
        log(f"{out} is up to date")
        return out
    model = load_body_model(capture.config.body)
    loaded = {
        name: _motion(path, pk, tk, model.name, capture.config.capture.fps) for name, (path, pk, tk) in motions.items()
    }  # every input checked before the slow part
    report = {}
    for name, (times, pose, trans) in loaded.items():
        t = time.perf_counter()
        report[name] = score_motion(model, clouds, times, pose, trans)
        log(
            f"{name}: Chamfer {report[name]['chamfer_cm']} cm over {report[name]['frames']} frames "
            f"({time.perf_counter() - t:.1f} s)"
        )
    rgbd.write_json(out, report)
    capture.mark_done(out, settings)
    log(f"wrote {out}")
    return out


def run_all(capture, corrections: Path | None = None, log=print) -> Path:
    run_register(capture, corrections, log=log)
    run_cloud(capture, log=log)
    return run_chamfer(capture, log=log)
