"""Query images with known poses for testing and benchmarking localization: frames along
a capture's ground-truth head-camera path, or photos near its database stations, each
rendered from the scene mesh through a GoPro-like lens (:func:`hps_core.geometry.camera.gopro_like`).

Files: ``<out>/images/<key>.png``, ``<out>/query_poses.json`` (HPS format: key ->
camera-to-world pose) and ``<out>/query_camera.json``.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from hps_core.atomic import write_atomic
from hps_core.geometry.camera import Camera, gopro_like, look_at
from hps_core.geometry.pose_error import pose_errors
from hps_core.outputs import log_file, pose_from_json, pose_to_json
from hps_core.render.renderer import Renderer, find_renderer
from hps_core.synth.headcam import covering_pinhole, distort, distortion_maps
from hps_core.synth.realism import HeadcamPlan, MotionBlur, jpeg_quality


def write_queries(
    capture: Path,
    out: Path,
    keys: list[str],
    poses: np.ndarray,
    camera: Camera,
    renderer: Renderer | None = None,
    hard: tuple[HeadcamPlan, list[int]] | None = None,
) -> None:
    """Render (N, 4, 4) camera-to-world ``poses`` of ``camera`` into ``out`` with ``renderer``
    (default: :func:`find_renderer`). ``hard``: the plan of a hard capture's head camera and
    each query's frame in it: every image is blurred, exposed and compressed as that frame."""
    renderer = renderer or find_renderer()

    pinhole = covering_pinhole(camera)
    maps = distortion_maps(camera, pinhole)
    (out / "images").mkdir(parents=True, exist_ok=True)
    views = renderer.pinhole_views(
        Path(capture) / "scene" / "mesh.glb",
        poses,
        pinhole.width,
        pinhole.height,
        pinhole.f,
        log_path=log_file(capture, "synth_blender"),
    )
    rng = np.random.default_rng([len(keys), 5])
    if hard is not None:
        plan, frames = hard
        blur = MotionBlur(plan.cam_to_world, plan.fps, pinhole.K)
        quality = jpeg_quality(plan.effects.crf)
    for i, (key, view) in enumerate(zip(keys, views)):
        if hard is None:
            image = distort(view, maps)
        else:
            image = plan.degrade(view, frames[i], maps, pinhole.K, rng, blur)
            image = cv2.imdecode(cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])[1], cv2.IMREAD_COLOR)
        ok, png = cv2.imencode(".png", cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        write_atomic(out / "images" / f"{key}.png", png.tobytes())
    write_atomic(out / "query_poses.json", json.dumps({k: pose_to_json(m) for k, m in zip(keys, poses)}) + "\n")
    camera.save(out / "query_camera.json")


def headcam_queries(
    capture: Path, out: Path, every: int, width: int, first: int = 0, count: int | None = None
) -> list[str]:
    """Every ``every``-th frame of the capture's true head-camera path (``count`` of them from
    frame ``first``, or all), at ``width`` x 9/16 width; in a hard capture
    (``gt/realism.json``) with that frame's blur, exposure, noise and compression."""
    gt = json.loads((Path(capture) / "gt" / "headcam_poses.json").read_text())
    keys = [k for k in gt if int(k) >= first and (int(k) - first) % every == 0][:count]
    hard = None
    realism = Path(capture) / "gt" / "realism.json"
    if realism.exists():
        report = json.loads(realism.read_text())
        every_pose = np.stack([pose_from_json(gt[str(k)]) for k in range(len(gt))])
        plan = HeadcamPlan.from_report(report["headcam"], every_pose, float(report["clock"]["camera_fps"]))
        hard = (plan, [int(k) for k in keys])
    write_queries(
        capture,
        Path(out),
        [f"{int(k):06d}" for k in keys],
        np.stack([pose_from_json(gt[k]) for k in keys]),
        gopro_like(width, width * 9 // 16 // 2 * 2),
        hard=hard,
    )
    return keys


def near_database_queries(capture: Path, out: Path, count: int, width: int = 320, seed: int = 0) -> list[str]:
    """``count`` photos near the database stations: a database pose moved by 0.1 to 0.3 m and
    turned by up to 15 degrees (yaw) and 5 degrees (tilt), at ``width`` x 3/4 width."""
    rng = np.random.default_rng(seed)
    db = json.loads((Path(capture) / "scene" / "database" / "poses.json").read_text())
    names = sorted(db)
    poses = []
    for _ in range(count):
        m = pose_from_json(db[names[rng.integers(len(names))]])
        step = rng.normal(size=3) * [1.0, 1.0, 0.2]
        step *= rng.uniform(0.1, 0.3) / np.linalg.norm(step)
        yaw = Rotation.from_rotvec(np.radians(rng.uniform(-15, 15)) * np.array([0, 0, 1.0])).as_matrix()
        tilt = Rotation.from_rotvec(np.radians(rng.uniform(-5, 5, 3))).as_matrix()
        m[:3, :3] = yaw @ m[:3, :3] @ tilt
        m[:3, 3] += step
        poses.append(m)
    keys = [f"q{k:03d}" for k in range(count)]
    write_queries(capture, Path(out), keys, np.stack(poses), gopro_like(width, width * 3 // 4))
    return keys


def frame_errors(localization: dict, reference: dict) -> tuple[list[str], np.ndarray, np.ndarray]:
    """The keys of the reference frames that were localized, and their (N,) position and (N,)
    rotation (degrees) errors."""

    found = [k for k in reference if localization.get(k) is not None]
    if not found:
        return found, np.zeros(0), np.zeros(0)
    dp, dr = pose_errors(
        np.stack([pose_from_json(localization[k]) for k in found]),
        np.stack([pose_from_json(reference[k]) for k in found]),
    )
    return found, dp, dr


def localization_errors(localization: dict, reference: dict) -> dict:
    """Accuracy of an HPS localization dict against reference poses (same keys)."""
    keys = [k for k in reference if k in localization]
    found, dp, dr = frame_errors(localization, reference)
    out = {"frames": len(keys), "localized": len(found), "localized_fraction": len(found) / max(len(keys), 1)}
    if found:
        out.update(
            position_median_m=float(np.median(dp)),
            position_p90_m=float(np.percentile(dp, 90)),
            rotation_median_deg=float(np.median(dr)),
            rotation_p90_deg=float(np.percentile(dr, 90)),
            # localized, but somewhere else: what the fit's outlier filter has to catch
            wrong=int(((dp > 0.5) | (dr > 5.0)).sum()),
        )
    return out


def orbit_views(
    capture: Path, out: Path, count: int, radius: float = 1.2, phase: float = 0.0, width: int = 320
) -> list[str]:
    """``count`` pinhole photos from a circle of ``radius`` around the first room's centre at
    1.5 m, each looking across the room (inwards, 17 degrees off the centre, 11 down): an
    SfM-friendly set with wide baselines. ``phase`` (in steps) shifts the circle's start."""
    layout = json.loads((Path(capture) / "gt" / "scene.json").read_text())
    (lo, hi) = np.asarray(layout["rooms"][0]["box"], float)
    centre = (lo + hi) / 2
    poses = np.tile(np.eye(4), (count, 1, 1))
    for k in range(count):
        a = 2 * np.pi * (k + phase) / count
        eye = np.array([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a), 1.5])
        poses[k] = look_at(eye, eye + [-np.cos(a + 0.3), -np.sin(a + 0.3), -0.2])
    height = width * 3 // 4
    f = 0.625 * width
    keys = [f"view_{k:03d}" for k in range(count)]
    write_queries(
        capture, Path(out), keys, poses, Camera("PINHOLE", width, height, [f, f, (width - 1) / 2, (height - 1) / 2])
    )
    return keys
