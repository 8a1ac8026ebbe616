"""Synthetic Azure Kinects for ``hps synth --kinects``: three RGB-D cameras on tripods
around the subject, their depth and colour recordings, an empty-scene recording, and the
ground truth (the layout is the contract of ``sensors/rgbd``).

Written into an existing synthetic capture (``scene/mesh.glb``, ``scene/scan.ply``,
``gt/motion.npz``, ``gt/scene.json``)::

    sensors/rgbd/rig.json                          intrinsics, colour_from_depth, fps, start time
    sensors/rgbd/<cam>/depth/000000.png ...        uint16 depth along z in mm, 0 = invalid
    sensors/rgbd/<cam>/colour.mp4                  colour of the same frames
    sensors/rgbd/<cam>/empty/depth/000000.png ...  the empty scene, fresh noise per frame
    sensors/rgbd/<cam>/empty/colour.png            the empty scene in colour
    gt/rgbd.json                                   true poses, frame times, the noise model, the placement
    gt/rgbd/<cam>_body_mask.npz                    "mask" (N, 576, 640) bool: the pixel's depth is the body's

**Cameras.** Depth: 640x576 (the NFOV unbinned mode), OPENCV with a small distortion,
fx ~ 504 px (about 65 x 59 degrees). Colour: 1920x1080, a centred PINHOLE with fx ~ 915 px
(principal point ((W-1)/2, (H-1)/2), Blender's, so the Workbench render matches the camera
exactly). ``colour_from_depth`` is like an Azure Kinect's factory calibration: the colour
camera 32 mm beside the depth camera, the depth camera tilted 6 degrees down against it.
Every camera draws its own small deviations from these values (deterministic per seed).

**Window.** Unless the caller gives the start time, the recording is the centred window of
the motion if three Kinects can be placed around it (below), else the first of the windows
ever farther from it, alternately earlier and later (:func:`window_starts`), that leaves
room for three: a subject by a wall or in a corner at mid-capture does not fail it. Where no
window does, the same search runs again by each of ``PLACEMENT_FALLBACKS`` in turn (cameras
1.5 to 3 m away, eight candidates a bin; then also only 45 degrees apart), for a small room
whose subject keeps to a wall. Only when none of them finds room is it an input error (a
start time given is tried by the first rules alone, as it was). ``rig.json`` and
``gt/rgbd.json`` carry the chosen ``start_time_s``; ``gt/rgbd.json`` also the window's index,
the rules used (``placement``) and their ``placement_tier``.

**Placement.** The region's centre is the body's mean pelvis position over the recording;
the cameras look at the point 1 m above the floor there (the lowest body vertex over the
window). Candidates: 36 azimuth bins, four random (distance 2 to 3 m, height 1.5 to 2.2 m
above the floor) each, a small random roll. A candidate must stand in the room that holds
the region, at least 0.3 m from every surface of the scene mesh (exact point-to-triangle
distance), see the target without an occluder, see at least 90 % of a body-vertex sample
unoccluded by the scene, and hold 97 % of the body's vertices in its depth image over the
whole window. Among those, each azimuth bin keeps the candidate whose empty-scene view best
constrains point-to-plane ICP: the smallest eigenvalue of the information matrix
``sum_i [p_i x n_i, n_i] [p_i x n_i, n_i]^T`` (p, n in the depth camera's coordinates, metres)
over the valid scene hits of every 16th pixel (a 40 x 36 ray grid). Then the triple of bins at
least 60 degrees apart with the largest minimum of that eigenvalue wins (ties: the largest sum).

**Depth** is ray-cast with Embree (``trimesh.ray.ray_pyembree``): the scene once per camera,
the posed body per frame (only the rays of its projected bounding box); the nearer hit wins.
The noise model (``NOISE``, also written to ``gt/rgbd.json``):

- Gaussian noise along z of sigma = 1 mm + 0.3 mm * z^2 (z in metres), then rounded to mm;
- invalid (0): no hit, the measured z outside 0.25 to 3.86 m, incidence beyond 80 degrees
  from the surface normal, a depth-edge band (any of the 8 neighbours' true depth differs
  by more than 5 cm: both sides of a jump, as the Kinect's own filter drops them), and
  random dropouts (0.5 % of the pixels);
- flying pixels: 0.02 % of the pixels, valid, at a uniformly random depth in the range.

The body mask is True where the body was the nearer hit, the pixel is valid in the PNG, and
it is not a flying pixel.

**Colour**: the empty scene rendered once per camera by Blender Workbench
(the :class:`hps_core.render.renderer.Renderer` it is handed), saved as
``empty/colour.png``; each video frame composites the body over it where the body is nearer
than the scene (rays of the body's bounding box only), in flat clothing and skin colours
shaded by the normal.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np
import trimesh
from trimesh.ray.ray_pyembree import RayMeshIntersector
from trimesh.triangles import closest_point

from hps_core.atomic import current_umask, write_atomic
from hps_core.body import load_body_model
from hps_core.body.skeleton import JOINT_NAMES
from hps_core.config import load_config
from hps_core.errors import InputError, require_file
from hps_core.geometry.camera import Camera, look_at
from hps_core.geometry.scene_io import load_scene
from hps_core.imu.resample import resample_motion
from hps_core.outputs import log_file
from hps_core.render.renderer import Renderer, find_renderer
from hps_core.synth.headcam import write_video
from hps_core.synth.scene import SceneLayout

CAMERA_NAMES = ("kinect_0", "kinect_1", "kinect_2")
FPS = 30.0
DEPTH_SIZE = (640, 576)
COLOUR_SIZE = (1920, 1080)
DEPTH_F = 504.0
COLOUR_F = 915.0
BASELINE_M = 0.032
TILT_DEG = 6.0

NOISE = {
    "model": "z_measured = round_mm(z_true + N(0, sigma)), sigma = sigma_base_mm + sigma_quadratic_mm_per_m2 * z_m^2",
    "sigma_base_mm": 1.0,
    "sigma_quadratic_mm_per_m2": 0.3,
    "quantization_mm": 1.0,
    "range_m": [0.25, 3.86],
    "max_incidence_deg": 80.0,
    "edge_jump_m": 0.05,
    "edge_neighbourhood": "8 neighbours, both sides of a jump",
    "dropout_fraction": 0.005,
    "flying_pixel_fraction": 0.0002,
    "flying_pixel_depth": "uniform in range_m",
}

PLACEMENT = {
    "distance_m": [2.0, 3.0],
    "height_m": [1.5, 2.2],
    "target_height_m": 1.0,
    "min_clearance_m": 0.3,
    "min_separation_deg": 60.0,
    "azimuth_bins": 36,
    "candidates_per_bin": 4,
    "max_roll_deg": 1.5,
    "information_grid_step_px": 16,
    "min_body_visible": 0.9,
    "min_body_in_view": 0.97,
}

# What place_recording() changes of PLACEMENT, in turn, where no window of the motion has room
# for three views by PLACEMENT itself (a small room whose subject keeps to a wall or a corner):
# closer cameras, sampled twice as densely; then also only 45 degrees apart.
PLACEMENT_FALLBACKS = (
    {"distance_m": [1.5, 3.0], "candidates_per_bin": 8},
    {"distance_m": [1.5, 3.0], "candidates_per_bin": 8, "min_separation_deg": 45.0},
)


# --------------------------------------------------------------------------- geometry


def sigma_mm(z_m: np.ndarray) -> np.ndarray:
    """The depth noise's standard deviation (mm) at depth ``z_m`` (m), before quantization."""
    z = np.asarray(z_m, dtype=np.float64)
    return NOISE["sigma_base_mm"] + NOISE["sigma_quadratic_mm_per_m2"] * z * z


def rot_x(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[1.0, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])


def make_intrinsics(rng: np.random.Generator) -> tuple[Camera, Camera, np.ndarray]:
    """One Kinect's (depth camera, colour camera, colour_from_depth (4, 4)), near the factory values."""
    w, h = DEPTH_SIZE
    fx = DEPTH_F * (1 + rng.uniform(-0.006, 0.006))
    fy = fx * (1 + rng.uniform(-0.001, 0.001))
    depth = Camera(
        "OPENCV",
        w,
        h,
        [
            fx,
            fy,
            (w - 1) / 2 + rng.uniform(-4, 4),
            (h - 1) / 2 + rng.uniform(-4, 4),
            rng.uniform(-0.03, -0.01),
            rng.uniform(0.0, 0.01),
            rng.uniform(-2e-4, 2e-4),
            rng.uniform(-2e-4, 2e-4),
        ],
    )
    cw, ch = COLOUR_SIZE
    f = COLOUR_F * (1 + rng.uniform(-0.005, 0.005))
    colour = Camera("PINHOLE", cw, ch, [f, f, (cw - 1) / 2, (ch - 1) / 2])
    m = np.eye(4)
    # The depth camera pitched down against the colour camera: its axis has +y (down) in colour axes.
    m[:3, :3] = rot_x(-(TILT_DEG + rng.uniform(-0.3, 0.3)))
    yaw = np.radians(rng.uniform(-0.2, 0.2))
    m[:3, :3] = m[:3, :3] @ np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
    m[:3, 3] = [
        -BASELINE_M + rng.uniform(-0.0005, 0.0005),
        -0.002 + rng.uniform(-0.0005, 0.0005),
        0.004 + rng.uniform(-0.0005, 0.0005),
    ]
    return depth, colour, m


def pixel_grid(camera: Camera, step: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(P, 2) pixel centres (every ``step``-th, row-major) and their (P, 3) unit rays."""
    u, v = np.meshgrid(
        np.arange(0, camera.width, step, dtype=np.float64), np.arange(0, camera.height, step, dtype=np.float64)
    )
    px = np.stack([u.ravel(), v.ravel()], axis=1)
    return px, camera.pixel_rays(px)


class Caster:
    """Embree ray casting against one triangle mesh: distance along unit rays and the hit face."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):

        self.mesh = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), process=False)
        self.normals = np.asarray(self.mesh.face_normals, np.float64)
        self._ray = RayMeshIntersector(self.mesh)

    def cast(self, origin: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N,) distance (inf where nothing is hit) and (N,) face index (-1) along (N, 3) unit rays."""
        d = np.ascontiguousarray(directions, dtype=np.float64).reshape(-1, 3)
        t = np.full(len(d), np.inf)
        tri = np.full(len(d), -1, np.int64)
        if len(d) == 0:
            return t, tri
        o = np.broadcast_to(np.asarray(origin, np.float64), d.shape)
        index_tri, index_ray, loc = self._ray.intersects_id(o, d, multiple_hits=False, return_locations=True)
        if len(index_ray):
            t[index_ray] = np.einsum("ij,ij->i", loc - o[index_ray], d[index_ray])
            tri[index_ray] = index_tri
        return t, tri


def surface_distance(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, chunk: int = 2_000_000) -> np.ndarray:
    """(N,) exact distance of (N, 3) points to the nearest triangle of a mesh."""

    tris = np.asarray(vertices, np.float64)[np.asarray(faces)]
    points = np.asarray(points, np.float64).reshape(-1, 3)
    out = np.full(len(points), np.inf)
    per = max(1, chunk // max(len(tris), 1))
    for s in range(0, len(points), per):
        p = points[s : s + per]
        q = closest_point(np.tile(tris, (len(p), 1, 1)), np.repeat(p, len(tris), axis=0))
        out[s : s + per] = np.linalg.norm(q - np.repeat(p, len(tris), axis=0), axis=1).reshape(len(p), -1).min(axis=1)
    return out


def information_matrix(points_cam: np.ndarray, normals_cam: np.ndarray) -> np.ndarray:
    """(6, 6) point-to-plane ICP information matrix sum [p x n, n][p x n, n]^T."""
    j = np.concatenate([np.cross(points_cam, normals_cam), normals_cam], axis=1)
    return j.T @ j


def scene_hits(caster: Caster, depth_to_world: np.ndarray, rays_cam: np.ndarray) -> dict:
    """The noise-free scene as the depth camera sees it along (P, 3) camera rays: z (P,) (inf
    where nothing is hit), cos_incidence (P,), face (P,), normals (P, 3) in camera axes."""
    R, c = depth_to_world[:3, :3], depth_to_world[:3, 3]
    t, tri = caster.cast(c, rays_cam @ R.T)
    hit = tri >= 0
    n_cam = np.zeros_like(rays_cam)
    n_cam[hit] = caster.normals[tri[hit]] @ R
    cos_inc = np.zeros(len(t))
    cos_inc[hit] = np.abs(np.einsum("ij,ij->i", n_cam[hit], rays_cam[hit]))
    return {"z": t * rays_cam[:, 2], "cos_incidence": cos_inc, "face": tri, "normals": n_cam, "t": t}


def geometric_valid(z: np.ndarray, cos_inc: np.ndarray) -> np.ndarray:
    lo, hi = NOISE["range_m"]
    return np.isfinite(z) & (z >= lo) & (z <= hi) & (cos_inc >= np.cos(np.radians(NOISE["max_incidence_deg"])))


def edge_band(z: np.ndarray) -> np.ndarray:
    """(H, W) bool: pixels with a neighbour (8-neighbourhood) whose true depth differs by more
    than the edge jump (no hit counts as far away)."""
    zz = np.where(np.isfinite(z), z, 1e3)
    pad = np.pad(zz, 1, mode="edge")
    h, w = z.shape
    band = np.zeros(z.shape, bool)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dy or dx:
                band |= np.abs(pad[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w] - zz) > NOISE["edge_jump_m"]
    return band


def measure(z: np.ndarray, cos_inc: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The Kinect's depth image (H, W) uint16 mm of a noise-free (H, W) z map (m, inf = no hit)
    and its (H, W) cosines of incidence; and the (H, W) flying-pixel mask."""
    finite = np.isfinite(z)
    zt = np.where(finite, z, 0.0)
    noisy = np.round((zt + rng.standard_normal(z.shape) * sigma_mm(zt) * 1e-3) * 1000.0)
    lo, hi = NOISE["range_m"]
    valid = geometric_valid(z, cos_inc) & (noisy >= lo * 1000) & (noisy <= hi * 1000)
    valid &= ~edge_band(z)
    valid &= rng.random(z.shape) >= NOISE["dropout_fraction"]
    depth = np.where(valid, noisy, 0.0)
    flying = rng.random(z.shape) < NOISE["flying_pixel_fraction"]
    depth[flying] = np.round(rng.uniform(lo, hi, int(flying.sum())) * 1000.0)
    return depth.astype(np.uint16), flying


# --------------------------------------------------------------------------- inputs


def _load_inputs(root: Path) -> dict:

    files = {
        k: root / p
        for k, p in (
            ("glb", "scene/mesh.glb"),
            ("scan", "scene/scan.ply"),
            ("motion", "gt/motion.npz"),
            ("layout", "gt/scene.json"),
        )
    }
    for path in files.values():
        require_file(path)
    try:
        with np.load(files["motion"], allow_pickle=False) as z:
            motion = {k: z[k] for k in ("pose", "trans", "frame_times", "body_model")}
    except Exception as exc:  # a damaged or foreign npz
        raise InputError(
            files["motion"], f"not a synthetic motion (pose, trans, frame_times, body_model): {exc}"
        ) from None
    try:
        layout = SceneLayout.from_json(files["layout"].read_text(encoding="utf-8"))
    except Exception as exc:
        raise InputError(files["layout"], f"not a scene layout: {exc}") from None
    try:
        loaded = load_scene(files["glb"])
        mesh = loaded.to_mesh() if hasattr(loaded, "to_mesh") else loaded.dump(concatenate=True)
    except Exception as exc:
        raise InputError(files["glb"], f"cannot read the scene mesh: {exc}") from None
    return {
        "files": files,
        "motion": motion,
        "layout": layout,
        "scene_vertices": np.asarray(mesh.vertices, np.float64),
        "scene_faces": np.asarray(mesh.faces, np.int64),
    }


def _room_of(layout, xy) -> dict:
    def gap(room):
        (x0, y0), (x1, y1) = room.box
        return max(x0 - xy[0], xy[0] - x1, y0 - xy[1], xy[1] - y1)

    return min(layout.rooms, key=gap)


# --------------------------------------------------------------------------- placement


class NoFreeViews(InputError):
    """:func:`place_cameras` found no three views around the subject (for one recording window)."""


def place_cameras(
    inputs: dict,
    scene: Caster,
    body_frames: np.ndarray,
    pelvis: np.ndarray,
    depth_cams: list[Camera],
    rng: np.random.Generator,
    log=print,
    rules: dict | None = None,
) -> list[dict]:
    """Three depth-camera poses around the body (see the module docstring; ``rules``: the
    placement's rules, None: ``PLACEMENT``), from the inputs
    of :func:`_load_inputs`, the (N, V, 3) posed body and (N, 3) pelvis positions over the
    recording: a list of {"depth_to_world", "azimuth_deg", "distance_m", "height_m",
    "min_eigenvalue", ...}, sorted by azimuth."""
    P = PLACEMENT if rules is None else rules
    trans_mean = np.asarray(pelvis, np.float64).mean(axis=0)
    floor = float(body_frames[..., 2].min())
    room = _room_of(inputs["layout"], trans_mean[:2])
    (x0, y0), (x1, y1) = room.box
    target = np.array([trans_mean[0], trans_mean[1], floor + P["target_height_m"]])
    sample = body_frames[np.linspace(0, len(body_frames) - 1, min(3, len(body_frames))).round().astype(int)]
    sample = sample[:, rng.permutation(body_frames.shape[1])[:40]].reshape(-1, 3)
    all_verts = body_frames[:, ::7].reshape(-1, 3)
    nb, per = P["azimuth_bins"], P["candidates_per_bin"]
    width = 360.0 / nb
    offset = rng.uniform(0, width)
    cands = []
    for b in range(nb):
        for _ in range(per):
            az = offset + width * (b + rng.uniform(0, 1))
            d = rng.uniform(*P["distance_m"])
            h = rng.uniform(*P["height_m"])
            roll = np.radians(rng.uniform(-P["max_roll_deg"], P["max_roll_deg"]))
            a = np.radians(az)
            eye = np.array([target[0] + d * np.cos(a), target[1] + d * np.sin(a), room.floor_z + h])
            cands.append(
                {"bin": b, "azimuth_deg": az % 360.0, "distance_m": d, "height_m": h, "roll_rad": roll, "eye": eye}
            )
    margin = P["min_clearance_m"]
    eyes = np.array([c["eye"] for c in cands])
    inside = (
        (eyes[:, 0] > x0 + margin)
        & (eyes[:, 0] < x1 - margin)
        & (eyes[:, 1] > y0 + margin)
        & (eyes[:, 1] < y1 - margin)
        & (eyes[:, 2] < room.ceiling_z - margin)
    )
    clearance = np.full(len(cands), -1.0)
    clearance[inside] = surface_distance(inputs["scene_vertices"], inputs["scene_faces"], eyes[inside])
    step = P["information_grid_step_px"]
    grids = [pixel_grid(cam, step)[1] for cam in depth_cams]
    rejected = {"room": int((~inside).sum()), "clearance": 0, "line_of_sight": 0, "body_visible": 0, "in_view": 0}
    ok = []
    for k, c in enumerate(cands):
        if not inside[k]:
            continue
        if clearance[k] < margin:
            rejected["clearance"] += 1
            continue
        eye = c["eye"]
        to_target = target - eye
        dist = np.linalg.norm(to_target)
        t, _ = scene.cast(eye, (to_target / dist)[None])
        if t[0] < dist:
            rejected["line_of_sight"] += 1
            continue
        rays = sample - eye
        rd = np.linalg.norm(rays, axis=1)
        t, _ = scene.cast(eye, rays / rd[:, None])
        if np.mean(t > rd - 0.02) < P["min_body_visible"]:
            rejected["body_visible"] += 1
            continue
        pose = look_at(eye, target, c["roll_rad"])
        local = (all_verts - eye) @ pose[:3, :3]
        inview = 1.0
        for cam in depth_cams:  # which Kinect stands where is decided after the choice: all must do
            u, v = cam.project(local).T
            inview = min(
                inview,
                float(
                    np.mean((local[:, 2] > 0.3) & (u >= 2) & (u <= cam.width - 3) & (v >= 2) & (v <= cam.height - 3))
                ),
            )
        if inview < P["min_body_in_view"]:
            rejected["in_view"] += 1
            continue
        # The information criterion, on the worst-case of the three Kinects' ray grids (they differ a little).
        lam = np.inf
        for rays_cam in grids:
            hits = scene_hits(scene, pose, rays_cam)
            good = geometric_valid(hits["z"], hits["cos_incidence"])
            p = rays_cam[good] * hits["t"][good, None]
            lam = min(lam, float(np.linalg.eigvalsh(information_matrix(p, hits["normals"][good]))[0]))
        ok.append({**c, "pose": pose, "min_eigenvalue": lam, "clearance_m": float(clearance[k])})
    best: dict[int, dict] = {}
    for c in ok:
        if c["bin"] not in best or c["min_eigenvalue"] > best[c["bin"]]["min_eigenvalue"]:
            best[c["bin"]] = c
    bins = sorted(best)
    choice, score = None, (-np.inf, -np.inf)
    for i in range(len(bins)):
        for j in range(i + 1, len(bins)):
            for k in range(j + 1, len(bins)):
                trio = [best[bins[i]], best[bins[j]], best[bins[k]]]
                az = [c["azimuth_deg"] for c in trio]
                if min(_angle_gap(a, b) for n, a in enumerate(az) for b in az[n + 1 :]) < P["min_separation_deg"]:
                    continue
                lams = [c["min_eigenvalue"] for c in trio]
                s = (min(lams), sum(lams))
                if s > score:
                    choice, score = trio, s
    log(
        f"kinects: {len(ok)} of {len(cands)} candidate views usable around ({target[0]:.2f}, {target[1]:.2f}) "
        f"in room {room.id} (rejected: {', '.join(f'{k} {v}' for k, v in rejected.items())})"
    )
    if choice is None:
        raise NoFreeViews(
            inputs["files"]["layout"],
            f"no three free views {P['min_separation_deg']:.0f} degrees apart around the subject at "
            f"({target[0]:.2f}, {target[1]:.2f}) in room {room.id}: try another start time",
        )
    choice.sort(key=lambda c: c["azimuth_deg"])
    return [
        {
            "depth_to_world": c["pose"],
            "azimuth_deg": float(c["azimuth_deg"]),
            "distance_m": float(c["distance_m"]),
            "height_m": float(c["height_m"]),
            "roll_deg": float(np.degrees(c["roll_rad"])),
            "clearance_m": c["clearance_m"],
            "min_eigenvalue": c["min_eigenvalue"],
            "target": target.tolist(),
            "room": int(room.id),
        }
        for c in choice
    ]


def _angle_gap(a: float, b: float) -> float:
    d = abs(a - b) % 360.0
    return min(d, 360.0 - d)


# --------------------------------------------------------------------------- body


def _body_colours(model) -> np.ndarray:
    """(F, 3) float RGB in [0, 1] per body face, by the joint that moves its vertices most:
    skin for the head, hands and forearms, a shirt for the torso and upper arms, jeans for
    the legs, shoes for the feet."""

    dominant = model.skin_joints[np.arange(model.num_vertices), np.argmax(model.skin_weights, axis=1)]
    names = np.array(JOINT_NAMES)[dominant]
    colour = np.tile([0.20, 0.35, 0.65], (model.num_vertices, 1))  # shirt
    legs = np.isin(names, ["pelvis", "left_hip", "right_hip", "left_knee", "right_knee"])
    colour[legs] = [0.30, 0.34, 0.48]  # jeans
    colour[np.isin(names, ["left_ankle", "right_ankle", "left_foot", "right_foot"])] = [0.08, 0.08, 0.08]
    colour[
        np.isin(
            names, ["head", "neck", "left_wrist", "right_wrist", "left_hand", "right_hand", "left_elbow", "right_elbow"]
        )
    ] = [0.86, 0.66, 0.53]
    return colour[np.asarray(model.faces)].mean(axis=1)  # blended across the seams


def _bbox_pixels(camera: Camera, local: np.ndarray, pad: int = 3) -> np.ndarray | None:
    """Flat pixel indices of the bounding box of (V, 3) camera-frame points, clipped to the image."""
    front = local[:, 2] > 0.05
    if not front.any():
        return None
    u, v = camera.project(local[front]).T
    ok = np.isfinite(u) & np.isfinite(v)
    if not ok.any():
        return None
    u0, u1 = int(max(np.floor(u[ok].min()) - pad, 0)), int(min(np.ceil(u[ok].max()) + pad, camera.width - 1))
    v0, v1 = int(max(np.floor(v[ok].min()) - pad, 0)), int(min(np.ceil(v[ok].max()) + pad, camera.height - 1))
    if u0 > u1 or v0 > v1:
        return None
    uu, vv = np.meshgrid(np.arange(u0, u1 + 1), np.arange(v0, v1 + 1))
    return (vv * camera.width + uu).ravel()


# --------------------------------------------------------------------------- writing


def _publish_dir(tmp: Path, dst: Path) -> None:
    """Rename the finished ``tmp`` folder over ``dst`` (the old one removed afterwards)."""
    os.chmod(tmp, 0o777 & ~current_umask())
    old = None
    if dst.exists():
        old = dst.with_name(f".{dst.name}.old-{os.getpid()}")
        if old.exists():
            shutil.rmtree(old)
        dst.rename(old)
    tmp.rename(dst)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _write_png(path: Path, image: np.ndarray) -> None:
    if not cv2.imwrite(str(path), image):
        raise OSError(f"cannot write {path}")


def _matrix(m: np.ndarray) -> list:
    return [[float(v) for v in row] for row in np.asarray(m)]


@dataclass(frozen=True)
class _Kinect:
    """One placed Kinect: its depth and colour cameras, where it stands, and the seed of its noise."""

    name: str
    depth: Camera
    colour: Camera
    colour_from_depth: np.ndarray  # (4, 4)
    depth_to_world: np.ndarray  # (4, 4)
    colour_to_world: np.ndarray  # (4, 4)
    placement: dict  # an entry of place_cameras()
    seed: np.random.SeedSequence


@dataclass(frozen=True)
class _Subject:
    """What every Kinect records: the scene's caster and the posed body over the recording."""

    scene: Caster
    body: np.ndarray  # (N, V, 3) posed vertices, one row per frame
    faces: np.ndarray  # (F, 3) the body's triangles
    face_colours: np.ndarray  # (F, 3) RGB in [0, 1], from _body_colours()


@dataclass(frozen=True)
class _EmptyView:
    """The empty scene as one Kinect sees it: noise-free depth along the depth camera's rays, and colour."""

    rays: np.ndarray  # (H * W, 3) unit rays of the depth pixels, row-major, in camera axes
    z: np.ndarray  # (H, W) depth along z in m, inf where nothing is hit
    cos_incidence: np.ndarray  # (H, W)
    colour: np.ndarray  # (h, w, 3) uint8 RGB of the colour camera


def _recording_window(
    motion: dict, motion_file: Path, seconds: float, empty_frames: int, start_s: float | None
) -> tuple[int, float, np.ndarray]:
    """The recording's frame count, start time and (N,) video times: ``seconds`` at ``FPS`` from
    video time ``start_s`` (None: centred in the motion, rounded to the millisecond, the first
    of :func:`window_starts`). Raises :class:`InputError` for an empty recording, no
    empty-scene frame, or a window outside the motion."""
    n_frames = int(round(float(seconds) * FPS))
    if n_frames < 1:
        raise InputError("seconds", f"{seconds} s holds no frame at {FPS:g} fps")
    if int(empty_frames) < 1:
        raise InputError("empty_frames", f"the empty-scene recording needs at least one frame, got {empty_frames}")
    t0, t1 = float(motion["frame_times"][0]), float(motion["frame_times"][-1])
    span = (n_frames - 1) / FPS
    if start_s is None:
        start_s = round(0.5 * (t0 + t1 - span), 3)
    start_s = float(start_s)
    if start_s < t0 - 1e-9 or start_s + span > t1 + 1e-9:
        raise InputError(
            motion_file,
            f"the recording {start_s:.3f} to {start_s + span:.3f} s lies outside the motion's {t0:.3f} to {t1:.3f} s",
        )
    return n_frames, start_s, start_s + np.arange(n_frames) / FPS


WINDOW_STEP_S = 0.5  # the least step between the start times window_starts() tries


def window_starts(t0: float, t1: float, n_frames: int) -> list[float]:
    """The start times (s) that :func:`place_recording` tries, in order, for a recording of
    ``n_frames`` at ``FPS`` within the motion's ``t0`` to ``t1`` s: the centred one (rounded to
    the millisecond, as :func:`_recording_window` has it), then ever farther from it,
    alternately earlier and later, in steps of ``WINDOW_STEP_S`` or half the recording's
    length, whichever is longer (each rounded to the millisecond and kept within the motion),
    and last the motion's first and last possible start when no step landed there. Empty when
    the recording is longer than the motion."""
    span = (int(n_frames) - 1) / FPS
    lo, hi = float(t0), float(t1) - span
    if hi < lo - 1e-9:
        return []
    centre = round(0.5 * (t0 + t1 - span), 3)
    lo_ms, hi_ms = np.ceil(lo * 1000 - 1e-6) / 1000 + 0.0, np.floor(hi * 1000 + 1e-6) / 1000 + 0.0
    if hi_ms < lo_ms:  # no whole millisecond within: the motion's own bounds
        lo_ms, hi_ms = lo, hi
    step = max(WINDOW_STEP_S, 0.5 * span)
    starts = [centre]
    for k in range(1, int((hi - lo) / step) + 2):
        for s in (centre - k * step, centre + k * step):
            if lo - 1e-9 <= s <= hi + 1e-9:
                starts.append(float(min(max(round(s, 3), lo_ms), hi_ms)))
    for s in (lo_ms, hi_ms):
        if min(abs(s - x) for x in starts) > 1e-6:
            starts.append(float(s))
    return starts


def _body_model(root: Path, motion: dict, motion_file: Path, model=None):
    """The body model of the motion (None: loaded as the capture's configuration says); it
    must be the motion's."""
    if model is None:
        model = load_body_model(load_config(root / "capture.toml").body)
    if str(motion["body_model"]) != model.name:
        raise InputError(motion_file, f"the motion is of body model {str(motion['body_model'])!r}, not {model.name!r}")
    return model


def _posed_body(model, motion: dict, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The (N, 3) pelvis positions and the (N, V, 3) float64 posed vertices of the body
    ``model`` in the ``motion`` at the video ``times``."""
    res = resample_motion(
        motion["frame_times"], motion["pose"].astype(np.float64), motion["trans"].astype(np.float64), times
    )
    _, _, body = model.posed(res.pose, res.trans, np.arange(model.num_vertices))
    return res.trans, body.astype(np.float64)


def _place_kinects(
    inputs: dict, scene: Caster, body: np.ndarray, pelvis: np.ndarray, seed: int, log=print, rules: dict | None = None
) -> list[_Kinect]:
    """Place the cameras: draw the three Kinects' intrinsics (:func:`make_intrinsics`), place
    them around the body (:func:`place_cameras`, by ``rules``; None: ``PLACEMENT``) and give
    each its own noise seed, all from ``seed``; logs where each one stands."""
    ss = np.random.SeedSequence([int(seed), 8008])
    intr_seed, place_seed, *cam_seeds = ss.spawn(2 + len(CAMERA_NAMES))
    intr_rng = np.random.default_rng(intr_seed)
    intrinsics = [make_intrinsics(intr_rng) for _ in CAMERA_NAMES]
    placed = place_cameras(
        inputs, scene, body, pelvis, [d for d, _, _ in intrinsics], np.random.default_rng(place_seed), log, rules
    )
    for name, p in zip(CAMERA_NAMES, placed):
        log(
            f"{name}: azimuth {p['azimuth_deg']:.0f} deg, {p['distance_m']:.2f} m away, {p['height_m']:.2f} m high, "
            f"{p['clearance_m']:.2f} m from the nearest surface, ICP information min eigenvalue "
            f"{p['min_eigenvalue']:.1f}"
        )
    kinects = []
    for name, (dcam, ccam, c_from_d), p, cseed in zip(CAMERA_NAMES, intrinsics, placed, cam_seeds):
        d2w = p["depth_to_world"]
        kinects.append(_Kinect(name, dcam, ccam, c_from_d, d2w, d2w @ np.linalg.inv(c_from_d), p, cseed))
    return kinects


@dataclass(frozen=True)
class Recording:
    """When the Kinects record and where they stand (:func:`place_recording`)."""

    start_s: float  # the video time of the first frame
    times: np.ndarray  # (N,) video times of the frames
    pelvis: np.ndarray  # (N, 3) the body's pelvis positions at those times
    body: np.ndarray  # (N, V, 3) float64 posed body vertices at those times
    kinects: list  # the three _Kinect, in CAMERA_NAMES order
    window: int  # the start's place in window_starts() (0: the centred window, or the start given)
    tier: int  # 0: placed by PLACEMENT; k: by the k-th of PLACEMENT_FALLBACKS
    rules: dict  # the placement's rules: PLACEMENT, or PLACEMENT updated by the fallback


def placement_rules(tier: int) -> dict:
    """The placement's rules of ``tier``: ``PLACEMENT`` (0), or ``PLACEMENT`` updated by the
    ``tier``-th of ``PLACEMENT_FALLBACKS``."""
    return dict(PLACEMENT) if tier == 0 else {**PLACEMENT, **PLACEMENT_FALLBACKS[tier - 1]}


def place_recording(
    inputs: dict, scene: Caster, model, n_frames: int, seed: int, start_s: float | None = None, log=print
) -> Recording:
    """The recording's window and the three Kinects' placement (:func:`_place_kinects`),
    deterministic per ``seed``, from the inputs of :func:`_load_inputs` (``motion``, ``layout``,
    ``scene_vertices``, ``scene_faces``, ``files``), the ``scene``'s caster and the motion's
    body ``model``: ``n_frames`` at ``FPS`` from video time ``start_s``, placed by
    ``PLACEMENT``. None: the first start of :func:`window_starts` (the centred window first)
    around which three Kinects can be placed by ``PLACEMENT``; where no window has room, the
    same search by each of ``PLACEMENT_FALLBACKS`` in turn. So a subject by a wall or in a
    corner of a small room at mid-capture does not fail the capture. Raises
    :class:`NoFreeViews` (an :class:`InputError`) when the given window, or no window by any
    of the rules, leaves room for three views."""
    motion = inputs["motion"]
    t0, t1 = float(motion["frame_times"][0]), float(motion["frame_times"][-1])
    starts = [float(start_s)] if start_s is not None else window_starts(t0, t1, n_frames)
    tiers = 1 if start_s is not None else 1 + len(PLACEMENT_FALLBACKS)
    span = (int(n_frames) - 1) / FPS
    for tier in range(tiers):
        rules = placement_rules(tier)
        if tier:
            log(
                f"kinects: no window of the motion has room for three views; trying again with fallback {tier} "
                f"of the placement rules ({', '.join(f'{k} {v}' for k, v in PLACEMENT_FALLBACKS[tier - 1].items())})"
            )
        for k, s in enumerate(starts):
            times = s + np.arange(int(n_frames)) / FPS
            pelvis, body = _posed_body(model, motion, times)
            try:
                kinects = _place_kinects(inputs, scene, body, pelvis, seed, log, rules)
            except NoFreeViews:
                if start_s is not None:
                    raise
                log(f"kinects: no three free views for the recording {s:.3f} to {s + span:.3f} s")
                continue
            if k or tier:
                log(f"kinects: the recording starts at {s:.3f} s, window {k + 1} of {len(starts)}")
            return Recording(s, times, pelvis, body, kinects, k, tier, rules)
    raise NoFreeViews(
        inputs["files"]["layout"],
        f"no three free views around the subject in any of the {len(starts)} recording windows of "
        f"{n_frames / FPS:.2f} s over the motion's {t0:.3f} to {t1:.3f} s, by the placement rules or their "
        f"{len(PLACEMENT_FALLBACKS)} fallbacks: the Kinects cannot be placed in this capture (try another seed)",
    )


def _rig_entry(kinect: _Kinect) -> dict:
    """The Kinect's entry in ``sensors/rgbd/rig.json``: what its factory calibration tells."""
    return {
        "depth_camera": kinect.depth.to_json(),
        "colour_camera": kinect.colour.to_json(),
        "colour_from_depth": _matrix(kinect.colour_from_depth),
    }


def _gt_entry(kinect: _Kinect) -> dict:
    """The Kinect's entry in ``gt/rgbd.json``: its true poses and how it was placed."""
    return {
        "depth_to_world": _matrix(kinect.depth_to_world),
        "colour_to_world": _matrix(kinect.colour_to_world),
        "placement": {k: v for k, v in kinect.placement.items() if k != "depth_to_world"},
    }


def _temporary_folders(sensors: Path, gt: Path) -> tuple[Path, Path]:
    """Fresh hidden folders under ``sensors`` and ``gt`` for the recording and its masks until
    they are complete; the old ``gt/rgbd.json`` is removed first, as it goes with the old
    recording."""
    sensors.mkdir(parents=True, exist_ok=True)
    gt.mkdir(parents=True, exist_ok=True)
    (gt / "rgbd.json").unlink(missing_ok=True)
    tmp_s = Path(tempfile.mkdtemp(prefix=".rgbd.", suffix=".tmp", dir=sensors))
    tmp_g = Path(tempfile.mkdtemp(prefix=".rgbd.", suffix=".tmp", dir=gt))
    return tmp_s, tmp_g


def _render_empty_colour(renderer: Renderer, glb: Path, kinect: _Kinect, out: Path, log_path: Path) -> np.ndarray:
    """Render the empty scene's colour: one view of ``glb`` through the Kinect's colour camera
    drawn by ``renderer``, saved as ``out/empty/colour.png``; returns it as (h, w, 3) RGB."""
    ccam = kinect.colour
    background = next(
        iter(
            renderer.pinhole_views(
                glb, kinect.colour_to_world[None], ccam.width, ccam.height, float(ccam.params[0]), log_path=log_path
            )
        )
    )
    _write_png(out / "empty" / "colour.png", cv2.cvtColor(background, cv2.COLOR_RGB2BGR))
    return background


def _empty_view(scene: Caster, kinect: _Kinect, colour: np.ndarray) -> _EmptyView:
    """Ray-cast the empty scene through every pixel of the Kinect's depth camera (noise-free)."""
    W, H = DEPTH_SIZE
    _, rays = pixel_grid(kinect.depth)
    hits = scene_hits(scene, kinect.depth_to_world, rays)
    return _EmptyView(rays, hits["z"].reshape(H, W), hits["cos_incidence"].reshape(H, W), colour)


def _write_empty_depth(out: Path, empty: _EmptyView, frames: int, rng: np.random.Generator) -> None:
    """The empty-scene depth recording: ``frames`` depth PNGs of the empty scene under
    ``out/empty/depth/``, each with fresh noise from ``rng``."""
    for k in range(frames):
        depth, _ = measure(empty.z, empty.cos_incidence, rng)
        _write_png(out / "empty" / "depth" / f"{k:06d}.png", depth)


def _frame_depth(
    kinect: _Kinect, empty: _EmptyView, caster: Caster, verts: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One frame's noise-free depth: the empty scene's (H * W,) z and cosines of incidence with
    the posed body (``caster``, its (V, 3) ``verts``) where it is nearer, cast along the rays
    of the body's bounding box only; and the (H * W,) mask of the pixels the body won."""
    W, H = DEPTH_SIZE
    R, c = kinect.depth_to_world[:3, :3], kinect.depth_to_world[:3, 3]
    z = empty.z.ravel().copy()
    cos = empty.cos_incidence.ravel().copy()
    from_body = np.zeros(H * W, bool)
    idx = _bbox_pixels(kinect.depth, (verts - c) @ R)
    if idx is not None:
        tb, tri = caster.cast(c, empty.rays[idx] @ R.T)
        zb = tb * empty.rays[idx, 2]
        nearer = zb < z[idx]
        sel = idx[nearer]
        z[sel] = zb[nearer]
        n_cam = caster.normals[tri[nearer]] @ R
        cos[sel] = np.abs(np.einsum("ij,ij->i", n_cam, empty.rays[sel]))
        from_body[sel] = True
    return z, cos, from_body


def _frame_colour(
    kinect: _Kinect, empty: _EmptyView, subject: _Subject, caster: Caster, verts: np.ndarray
) -> np.ndarray:
    """One frame's colour: the body over the empty scene's colour where it is nearer than the
    scene (rays of the body's bounding box only), its face colours shaded by the normal."""
    ccam = kinect.colour
    cR, cc = kinect.colour_to_world[:3, :3], kinect.colour_to_world[:3, 3]
    image = empty.colour.copy()
    cidx = _bbox_pixels(ccam, (verts - cc) @ cR)
    if cidx is not None:
        dirs = ccam.pixel_rays(np.stack([cidx % ccam.width, cidx // ccam.width], axis=1)) @ cR.T
        tb, tri = caster.cast(cc, dirs)
        hit = tri >= 0
        ts, _ = subject.scene.cast(cc, dirs[hit])
        front = np.flatnonzero(hit)[tb[hit] < ts]
        n = caster.normals[tri[front]]
        shade = 0.35 + 0.65 * np.abs(np.einsum("ij,ij->i", n, dirs[front]))
        rgb = np.clip(subject.face_colours[tri[front]] * shade[:, None] * 255.0, 0, 255).astype(np.uint8)
        image.reshape(-1, 3)[cidx[front]] = rgb
    return image


def _body_frames(
    kinect: _Kinect, out: Path, subject: _Subject, empty: _EmptyView, masks: np.ndarray, rng: np.random.Generator
):
    """Write each frame's depth PNG under ``out/depth/`` and its body mask into ``masks``
    (N, H, W), yielding its colour frame: the video is encoded as they come, never held in
    memory."""
    W, H = DEPTH_SIZE
    for k, verts in enumerate(subject.body):
        caster = Caster(verts, subject.faces)
        z, cos, from_body = _frame_depth(kinect, empty, caster, verts)
        depth, flying = measure(z.reshape(H, W), cos.reshape(H, W), rng)
        _write_png(out / "depth" / f"{k:06d}.png", depth)
        masks[k] = from_body.reshape(H, W) & (depth > 0) & ~flying
        yield _frame_colour(kinect, empty, subject, caster, verts)


def _record_body(
    kinect: _Kinect, out: Path, subject: _Subject, empty: _EmptyView, rng: np.random.Generator
) -> np.ndarray:
    """The recording with the body: the depth PNGs (``out/depth/``) and the colour video
    (``out/colour.mp4``) of every frame; returns the (N, H, W) body masks."""
    W, H = DEPTH_SIZE
    masks = np.zeros((len(subject.body), H, W), bool)
    write_video(out / "colour.mp4", _body_frames(kinect, out, subject, empty, masks, rng), Fraction(int(FPS), 1))
    return masks


def _write_rig(folder: Path, start_s: float, rig_cams: dict) -> None:
    """``rig.json`` of the recording in ``folder``: the cameras' intrinsics and
    colour_from_depth, the frame rate, the start time and the depth unit."""
    rig = {
        "format": "hps-rgbd/1",
        "fps": FPS,
        "start_time_s": float(start_s),
        "depth_unit_m": 0.001,
        "cameras": rig_cams,
    }
    write_atomic(folder / "rig.json", json.dumps(rig, indent=2) + "\n")


def _write_ground_truth(path: Path, gt_cams: dict, recording: Recording, seed: int, counts: dict) -> None:
    """``gt/rgbd.json``: the true poses, the start time (and its place in
    :func:`window_starts`), the frame times, the noise model, the placement's rules (and
    their tier: 0 for ``PLACEMENT``, k for its k-th fallback), the seed and each camera's body
    pixels per frame."""
    write_atomic(
        path,
        json.dumps(
            {
                "cameras": gt_cams,
                "start_time_s": float(recording.start_s),
                "window": int(recording.window),
                "frame_times_s": [float(v) for v in recording.times],
                "noise": NOISE,
                "placement": recording.rules,
                "placement_tier": int(recording.tier),
                "seed": int(seed),
                "body_pixels": counts,
            },
            indent=1,
        )
        + "\n",
    )


def write_kinects(
    root: Path,
    seed: int,
    seconds: float = 1.0,
    empty_frames: int = 10,
    start_s: float | None = None,
    model=None,
    log=print,
    renderer: Renderer | None = None,
) -> dict:
    """Write three synthetic Kinects' recordings (``sensors/rgbd``) and their ground truth
    (``gt/rgbd.json``, ``gt/rgbd/``) into the synthetic capture ``root``; deterministic per
    ``seed``. ``seconds`` at 30 fps from video time ``start_s`` (None: the first window of
    :func:`window_starts`, the centred one first, around which three Kinects can be placed; see
    :func:`place_recording`), plus ``empty_frames`` frames of the empty scene. ``model``: the
    body model of ``gt/motion.npz`` (None: loaded as the capture's configuration says).
    Returns a summary with the seconds each part took (and the window and placement tier
    chosen). ``renderer`` draws the empty scene's colour (default:
    :func:`find_renderer`)."""
    renderer = renderer or find_renderer()

    root = Path(root)
    timings: dict[str, float] = {}
    t_start = time.perf_counter()
    inputs = _load_inputs(root)
    files = inputs["files"]
    n_frames, first_s, _ = _recording_window(inputs["motion"], files["motion"], seconds, empty_frames, start_s)
    model = _body_model(root, inputs["motion"], files["motion"], model)
    faces = np.asarray(model.faces, np.int64)
    scene = Caster(inputs["scene_vertices"], inputs["scene_faces"])
    timings["inputs"] = time.perf_counter() - t_start

    t = time.perf_counter()
    recording = place_recording(inputs, scene, model, n_frames, seed, None if start_s is None else first_s, log)
    start_s, body, kinects = recording.start_s, recording.body, recording.kinects
    timings["placement"] = time.perf_counter() - t

    sensors, gt = root / "sensors", root / "gt"
    tmp_s, tmp_g = _temporary_folders(sensors, gt)
    subject = _Subject(scene, body, faces, _body_colours(model))

    rig_cams, gt_cams, counts = {}, {}, {}
    t_frames = 0.0
    t_render = 0.0
    try:
        for kinect in kinects:
            name = kinect.name
            rng = np.random.default_rng(kinect.seed)
            rig_cams[name] = _rig_entry(kinect)
            gt_cams[name] = _gt_entry(kinect)
            out = tmp_s / name
            (out / "depth").mkdir(parents=True)
            (out / "empty" / "depth").mkdir(parents=True)

            t = time.perf_counter()
            background = _render_empty_colour(renderer, files["glb"], kinect, out, log_file(root, "synth_blender"))
            t_render += time.perf_counter() - t

            t = time.perf_counter()
            empty = _empty_view(scene, kinect, background)
            _write_empty_depth(out, empty, int(empty_frames), rng)
            masks = _record_body(kinect, out, subject, empty, rng)
            counts[name] = masks.reshape(n_frames, -1).sum(axis=1).tolist()
            np.savez_compressed(tmp_g / f"{name}_body_mask.npz", mask=masks)
            t_frames += time.perf_counter() - t
            log(
                f"{name}: {n_frames} frames + {empty_frames} empty, body pixels per frame "
                f"{min(counts[name])} to {max(counts[name])}"
            )
        _write_rig(tmp_s, start_s, rig_cams)
        _publish_dir(tmp_s, sensors / "rgbd")
        _publish_dir(tmp_g, gt / "rgbd")
        _write_ground_truth(gt / "rgbd.json", gt_cams, recording, seed, counts)
    finally:
        for d in (tmp_s, tmp_g):
            if d.exists():
                shutil.rmtree(d, ignore_errors=True)
    timings["colour_render"] = t_render
    timings["frames"] = t_frames
    per = t_frames / (len(CAMERA_NAMES) * n_frames)
    timings["total"] = time.perf_counter() - t_start
    log(
        f"kinects: {len(CAMERA_NAMES)} x {n_frames} frames, {per:.3f} s per camera-frame "
        f"(with the empty scene; Blender renders {t_render:.1f} s), {timings['total']:.1f} s in all"
    )
    return {
        "cameras": list(CAMERA_NAMES),
        "frames": n_frames,
        "empty_frames": int(empty_frames),
        "start_time_s": float(start_s),
        "window": recording.window,
        "placement_tier": recording.tier,
        "seconds_per_camera_frame": per,
        "timings": timings,
        "placement": {k.name: {n: v for n, v in k.placement.items() if n != "depth_to_world"} for k in kinects},
    }
