"""Database photos of a synthetic scene, as a mobile scanner takes them.

A scanner with a rig of cameras walks through every room and stops at stations about
``spacing`` apart on the walkable floor; at each station every camera of the rig takes a
photo. The photos are rendered from the **mesh** with Blender (Workbench, studio
lighting and shading), not from the scan, so the mapping stage, which renders the scan
itself, meets the photo-to-rendering gap of real data.

The rig (:func:`scanner_rig`): a forward perspective camera (OPENCV) and two sideways
fisheye cameras (OPENCV_FISHEYE, 112 degrees across, 158 along the diagonal). A fisheye photo is a wide pinhole
render remapped through the fisheye model (:mod:`hps_core.synth.headcam`).

Files, under ``scene/database/``:

- ``images/<camera>_<station>.jpg``;
- ``cameras.json``: ``{"<camera>": {"model", "width", "height", "params"}}`` (camera.json
  entries, COLMAP model names and parameter order);
- ``poses.json``: ``{"<image name>": {"camera": "<camera>", "position": [x, y, z],
  "quaternion": [w, x, y, z]}}``, camera-to-world, OpenCV camera axes, scene frame.
"""

from __future__ import annotations

import json
from collections import deque
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from hps_core.atomic import write_atomic
from hps_core.geometry.camera import Camera
from hps_core.outputs import log_file, pose_from_json, pose_to_json
from hps_core.progress import Progress
from hps_core.render.renderer import Renderer, find_renderer
from hps_core.synth.headcam import covering_pinhole, distort, distortion_maps


def scanner_rig(width: int = 640) -> dict[str, tuple[Camera, np.ndarray]]:
    """name -> (camera, rig-to-camera rotation). The rig frame is the scanner's heading:
    x forward, y left, z up."""
    h = int(round(width * 0.75)) // 2 * 2
    f = 0.5 * width
    front = Camera("OPENCV", width, h, [f, f, (width - 1) / 2, (h - 1) / 2, -0.05, 0.01, 0.0, 0.0])
    side = int(round(width * 0.75)) // 2 * 2
    ff = side / 2 / np.radians(56)  # equidistant: 56 degrees off-axis at the edges, 79 at the corners
    fisheye = Camera("OPENCV_FISHEYE", side, side, [ff, ff, (side - 1) / 2, (side - 1) / 2, 0.02, -0.01, 0.002, 0.0])

    # OpenCV camera axes in the rig frame: z along the view, x right, y down.
    def looking(view, right):
        view, right = np.asarray(view, float), np.asarray(right, float)
        return np.stack([right, np.cross(view, right), view], axis=1)  # columns x, y, z

    return {
        "front": (front, looking([1, 0, 0], [0, -1, 0])),
        "left": (fisheye, looking([0, 1, 0], [1, 0, 0])),
        "right": (fisheye, looking([0, -1, 0], [-1, 0, 0])),
    }


def scanner_stations(
    layout, spacing: float = 1.5, height: float = 1.5, seed: int = 0
) -> list[tuple[np.ndarray, float]]:
    """(position (3,), heading yaw) of each station: a breadth-first walk over the walkable
    grid, keeping cells about ``spacing`` apart, heading towards the next station."""
    grid = layout.grid
    rng = np.random.default_rng(seed)
    walk = grid.walkable
    ny, nx = walk.shape
    centres = grid.centres()
    start = tuple(np.argwhere(walk)[0])
    order, seen, queue = [], {start}, deque([start])
    while queue:
        iy, ix = queue.popleft()
        order.append((iy, ix))
        for dy, dx in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            n = (iy + dy, ix + dx)
            if 0 <= n[0] < ny and 0 <= n[1] < nx and walk[n] and n not in seen:
                seen.add(n)
                queue.append(n)
    picked: list[np.ndarray] = []
    for cell in order:
        xy = centres[cell]
        if all(np.linalg.norm(xy - p[:2]) >= spacing for p in picked):
            picked.append(np.array([xy[0], xy[1], grid.floor_z[cell] + height]))
    stations = []
    for i, p in enumerate(picked):
        nxt = picked[(i + 1) % len(picked)] if len(picked) > 1 else p + [1, 0, 0]
        yaw = float(np.arctan2(nxt[1] - p[1], nxt[0] - p[0]) + rng.normal(0, 0.2))
        stations.append((p, yaw))
    return stations


def write_database(
    root: Path,
    mesh_glb: Path,
    layout,
    seed: int = 0,
    width: int = 640,
    spacing: float = 1.5,
    max_stations: int | None = None,
    quality: int = 92,
    log=print,
    renderer: Renderer | None = None,
) -> dict:
    """Render the rig's photos at every station into ``root/scene/database`` with ``renderer``
    (default: :func:`find_renderer`)."""
    renderer = renderer or find_renderer()

    root = Path(root)
    db = root / "scene" / "database"
    (db / "images").mkdir(parents=True, exist_ok=True)
    stations = scanner_stations(layout, spacing=spacing, seed=seed)[:max_stations]
    rig = scanner_rig(width)
    cameras, poses = {}, {}
    for name, (camera, rig_to_cam) in rig.items():
        cameras[name] = camera.to_json()
        pinhole = covering_pinhole(camera)
        maps = distortion_maps(camera, pinhole)
        cam_to_world = []
        for position, yaw in stations:
            m = np.eye(4)
            m[:3, :3] = Rotation.from_euler("z", yaw).as_matrix() @ rig_to_cam
            m[:3, 3] = position
            cam_to_world.append(m)
        views = renderer.pinhole_views(
            mesh_glb,
            np.stack(cam_to_world),
            pinhole.width,
            pinhole.height,
            pinhole.f,
            log_path=log_file(root, "synth_blender"),
        )
        bar = Progress(f"synth database ({name}, {camera.model})", total=len(stations), unit="photo", log=log)
        for k, (view, m) in enumerate(zip(views, cam_to_world)):
            image_name = f"{name}_{k:04d}.jpg"
            photo = distort(view, maps)
            ok, jpg = cv2.imencode(".jpg", cv2.cvtColor(photo, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
            assert ok
            write_atomic(db / "images" / image_name, jpg.tobytes())
            poses[image_name] = {"camera": name, **pose_to_json(m)}
            bar.update()
        bar.close()
    write_atomic(db / "cameras.json", json.dumps(cameras, indent=2) + "\n")
    write_atomic(db / "poses.json", json.dumps(poses, indent=1, sort_keys=True) + "\n")
    return {"stations": len(stations), "images": len(poses), "cameras": list(cameras)}


def load_database_poses(db: Path) -> tuple[dict[str, Camera], dict[str, tuple[str, np.ndarray]]]:
    """cameras by name, and image name -> (camera name, (4, 4) camera-to-world)."""
    db = Path(db)
    cams = {
        k: Camera(v["model"], v["width"], v["height"], v["params"])
        for k, v in json.loads((db / "cameras.json").read_text()).items()
    }
    poses = {}
    for name, p in json.loads((db / "poses.json").read_text()).items():
        poses[name] = (p["camera"], pose_from_json(p))
    return cams, poses
