"""Result videos: a capture's motion rendered as an MP4 with Blender.

:func:`render_capture_video` starts from an empty file, imports the scene (the mesh with
its textures, or the scan as coloured splats), builds the body, keys it with a
:class:`hps_core.playback.Playback`, adds a third-person follow camera and renders frames
``first..last``:

- plain: Blender renders straight to H.264, in chunks of frames (no Python per frame);
  PyAV joins the chunks without re-encoding;
- split screen: follow view | the real head-camera frame (undistorted with OpenCV, so that
  it lines up with a pinhole) | the scene from the estimated head camera (the body hidden).
  Blender renders the two virtual views as image sequences, numpy puts the three side by
  side and PyAV encodes them.

Chunks, because the bpy module ignores Ctrl-C and Blender's render loop cannot be stopped
from Python: a Ctrl-C is honoured after the chunk at hand. Audio is disabled in the bpy
module, so the head-camera video's sound (trimmed to the rendered frames) is muxed in with
PyAV. The MP4 is written atomically: nothing is left behind on an error or Ctrl-C.
Blender's own output (its EGL warnings, ``Saved:`` and ``Video append`` per frame) goes to
``work/logs/render_blender.log`` (:class:`hps_blender.render.BlenderOutput`).

The extension's operator runs ``hps render`` in a background process
(:class:`hps_blender.jobs.RenderJob`), so that the open Blender file is left alone and the UI
never blocks.
"""
from __future__ import annotations

import os
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ENGINES = {"workbench": "BLENDER_WORKBENCH", "eevee": "BLENDER_EEVEE", "cycles": "CYCLES"}
BODY_COLOUR = (0.85, 0.45, 0.25)
WORLD_COLOUR = (0.62, 0.70, 0.80)
FOLLOW_FOV_DEG = 60.0
SCAN_MAX_POINTS = 400_000  # splats of a scan-only scene: Workbench draws about 10 frames/s of these at 640x360


def engine_id(name: str) -> str:
    """Blender's engine identifier for ``workbench``/``eevee``/``cycles`` or an identifier."""
    from hps_core.errors import InputError

    key = str(name).strip()
    if key.lower() in ENGINES:
        return ENGINES[key.lower()]
    if key.upper() in ENGINES.values():
        return key.upper()
    raise InputError("--engine", f"unknown render engine {name!r} (known: {', '.join(ENGINES)})")


def default_output(capture_dir: str | os.PathLike, source: str) -> Path:
    return Path(capture_dir) / "work" / f"render_{source}.mp4"


def capture_camera(capture_dir: str | os.PathLike) -> tuple[dict | None, Path | None]:
    """The head camera's camera.json entry and its path: ``work/camera.json`` (from ``hps
    calibrate``), else ``gt/camera.json``; (None, None) when there is neither."""
    from hps_core.errors import read_json

    for rel in ("work/camera.json", "gt/camera.json"):
        path = Path(capture_dir) / rel
        if path.exists():
            return read_json(path, "camera"), path
    return None, None


def look_at_quaternions(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """(T, 4) w, x, y, z rotations of a Blender camera (looking down its -Z, +Y up) at
    ``eye`` (T, 3) looking at ``target`` (T, 3), its horizon level."""
    from hps_core.rotations import matrix_to_wxyz

    from .animation import continuous_quaternions

    forward = np.asarray(target, np.float64) - np.asarray(eye, np.float64)
    forward /= np.maximum(np.linalg.norm(forward, axis=1, keepdims=True), 1e-9)
    right = np.cross(forward, np.asarray(up, np.float64))
    # Looking straight up or down: any horizontal right vector will do.
    degenerate = np.linalg.norm(right, axis=1) < 1e-6
    right[degenerate] = (1.0, 0.0, 0.0)
    right /= np.linalg.norm(right, axis=1, keepdims=True)
    cam_up = np.cross(right, forward)
    rot = np.stack([right, cam_up, -forward], axis=2)  # columns: camera x, y, z in the world
    return continuous_quaternions(matrix_to_wxyz(rot))


def add_follow_camera(playback, collection, name: str = "HPS_follow_cam", fov_deg: float = FOLLOW_FOV_DEG,
                      margin_m: float = 0.25):
    """A camera object keyed on every frame of ``playback`` that follows its pelvis from
    behind (:func:`hps_core.playback.follow_camera`).

    Indoors the eye is often behind a wall, so the near clip plane is keyed too: it cuts
    everything nearer than ``margin_m`` in front of the body's nearest joint (a dollhouse
    cut; the floor in view lies farther away)."""
    import bpy
    from hps_core.playback import body_facing, follow_camera

    from .animation import keyframe_channels

    eye, target = follow_camera(playback.trans, playback.fps, facing=body_facing(playback.rotations))
    quats = look_at_quaternions(eye, target)
    data = bpy.data.cameras.new(name)
    data.sensor_fit = "HORIZONTAL"
    data.angle_x = np.radians(fov_deg)
    data.clip_end = 500.0
    obj = bpy.data.objects.new(name, data)
    collection.objects.link(obj)
    obj.rotation_mode = "QUATERNION"
    frames = np.arange(playback.frames)
    channels = ([("location", i, eye[:, i], "Object Transforms") for i in range(3)]
                + [("rotation_quaternion", i, quats[:, i], "Object Transforms") for i in range(4)])
    keyframe_channels(obj, f"{name}_motion", channels, frames)
    forward = target - eye
    forward /= np.maximum(np.linalg.norm(forward, axis=1, keepdims=True), 1e-9)
    depth = np.einsum("tji,ti->tj", np.asarray(playback.joints, np.float64) - eye[:, None], forward).min(axis=1)
    clip = np.maximum(0.05, depth - margin_m)
    keyframe_channels(data, f"{name}_clip", [("clip_start", 0, clip, "Camera")], frames)
    return obj


@dataclass
class RenderScene:
    """What :func:`build_render_scene` made: the Blender scene and its HPS objects."""

    scene: object
    playback: object
    body: object  # the armature
    body_mesh: object
    follow_cam: object
    head_cam: object | None
    camera: dict | None  # the head camera's camera.json entry
    camera_path: Path | None
    headcam_video: Path | None
    first: int
    last: int
    hidden_in_head_view: list = field(default_factory=list)

    @property
    def frames(self) -> int:
        return self.last - self.first + 1


def frame_range(frames: int, first: int, last: int) -> tuple[int, int]:
    """``first..last`` (inclusive, ``last`` -1: the last frame) checked against ``frames``."""
    from hps_core.errors import InputError

    last = frames - 1 if last is None or last < 0 else min(int(last), frames - 1)
    first = int(first or 0)
    if first < 0 or first > last:
        raise InputError("--first", f"frame range {first}..{last} is empty (the motion has frames 0..{frames - 1})")
    return first, last


def _scene_objects_added(before: set) -> list:
    import bpy

    return [o for o in bpy.data.objects if o.name not in before]


def read_scan_splats(path: Path, max_points: int) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """(N, 3) float32 points, (N, 3) uint8 sRGB colours or None, and (N, 3) unit normals or
    None, of at most ``max_points`` scan points spread evenly over the file."""
    from hps_core.scene_field import read_ply_vertices

    from .scene_import import even_indices, read_scan

    points, colours, total = read_scan(path, max_points)
    props = read_ply_vertices(Path(path)) if Path(path).suffix.lower() == ".ply" else None
    if props is None or not all(k in props for k in ("nx", "ny", "nz")):
        return points, colours, None
    index = even_indices(total, max_points) if 0 < max_points < total else np.arange(total)
    if len(index) != len(points):  # the reader dropped non-finite points: the rows no longer line up
        return points, colours, None
    normals = np.stack([np.asarray(props[k][index], np.float32) for k in ("nx", "ny", "nz")], axis=1)
    length = np.linalg.norm(normals, axis=1)
    if not (np.isfinite(length) & (length > 0.5)).all():
        return points, colours, None
    return points, colours, normals / length[:, None]


def add_scan_splats(name: str, points: np.ndarray, colours: np.ndarray | None, normals: np.ndarray | None,
                    collection, seed: int = 0):
    """A mesh of one small triangle per scan point, in the surface's plane where the scan
    has normals (randomly turned where not), coloured by the point (the ``Col`` point
    attribute, linear): unlike point clouds, Workbench draws mesh colours. The triangles'
    size follows the points' spacing. Built in bulk."""
    import bpy
    from scipy.spatial import cKDTree

    from .points import attribute_material
    from .render import triangle_mesh
    from .scene_import import linear_rgba

    points = np.asarray(points, np.float64)
    n = len(points)
    rng = np.random.default_rng(seed)
    if normals is None:
        normals = rng.normal(size=(n, 3))
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    sample = points[rng.choice(n, min(n, 2000), replace=False)]
    spacing = float(np.median(cKDTree(points).query(sample, k=2)[0][:, 1]))
    # Random points leave holes between discs of the nearest-neighbour distance: cover them twice over.
    radius = 3.0 * max(spacing, 1e-4)  # the circumradius; the inscribed circle is half of it
    helper = np.where(np.abs(normals[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    u = np.cross(normals, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(normals, u)
    angle = rng.uniform(0, 2 * np.pi, n)[:, None] + np.array([0.0, 2 * np.pi / 3, 4 * np.pi / 3])
    corners = points[:, None] + radius * (np.cos(angle)[..., None] * u[:, None] + np.sin(angle)[..., None] * v[:, None])
    mesh = triangle_mesh(name, corners.reshape(-1, 3), np.arange(3 * n).reshape(n, 3))
    attr = mesh.color_attributes.new(name="Col", type="FLOAT_COLOR", domain="POINT")
    attr.data.foreach_set("color", np.repeat(linear_rgba(colours, n), 3, axis=0).ravel())
    mesh.color_attributes.active_color = attr
    mesh.materials.append(attribute_material("HPS_point_colours"))  # the colours in EEVEE and Cycles
    obj = bpy.data.objects.new(name, mesh)
    collection.objects.link(obj)
    obj["hps_points"] = n
    return obj


def import_capture_scene(capture, collection, max_points: int = SCAN_MAX_POINTS) -> tuple[list, str]:
    """Import the capture's scene mesh (``scene/mesh.*``) or, without one, its scan as
    coloured splats (at most ``max_points``, an even subsample) into ``collection``. Returns
    the new objects and the Workbench colour mode that shows them (TEXTURE for the mesh's
    textures, VERTEX for the splats' colours); InputError when the capture has neither."""
    import bpy
    from hps_core.errors import InputError

    from .render import import_scene_file

    mesh_path = capture.find_input("mesh")
    if mesh_path is not None:
        before = {o.name for o in bpy.data.objects}
        try:
            import_scene_file(mesh_path)
        except (RuntimeError, ValueError) as exc:
            raise InputError(mesh_path, f"cannot import the scene mesh: {exc}") from None
        added = _scene_objects_added(before)
        if not any(o.type == "MESH" for o in added):
            raise InputError(mesh_path, "the scene mesh holds no mesh")
        for obj in added:
            for coll in list(obj.users_collection):
                coll.objects.unlink(obj)
            collection.objects.link(obj)
        return added, "TEXTURE"
    scan_path = capture.find_input("scan")
    if scan_path is None:
        raise InputError(capture.root / "scene", "no scene to render: neither scene/mesh.* nor scene/scan.ply")
    points, colours, normals = read_scan_splats(scan_path, max_points)
    return [add_scan_splats("HPS_scan", points, colours, normals, collection)], "VERTEX"


def build_render_scene(capture_dir: str | os.PathLike, source: str = "fit", first: int = 0, last: int = -1,
                       split: bool = False, log=print, overrides=()) -> RenderScene:
    """The Blender scene of a result video, in a new empty file: scene, body, motion, head
    camera (when the motion has one) and the follow camera. ``overrides``: config values
    (``body.model=smpl``) after capture.toml. InputError on bad input."""
    import bpy
    from hps_core.body import load_body_model
    from hps_core.capture import Capture
    from hps_core.errors import InputError
    from hps_core.playback import SOURCES, load_playback

    from .animation import colour_material, import_playback
    from .rig import build_body

    if source not in SOURCES:
        raise InputError("--source", f"unknown motion source {source!r} (known: {', '.join(SOURCES)})")
    capture = Capture.open(capture_dir, overrides)
    model = load_body_model(capture.config.body)
    playback = load_playback(capture.root, model, source)
    first, last = frame_range(playback.frames, first, last)
    camera, camera_path = capture_camera(capture.root)
    headcam = capture.find_input("headcam")
    if split:
        if playback.cam_poses is None:
            raise InputError(playback.path, "has no head camera (camera mount) for the split screen")
        if camera is None:
            raise InputError(capture.root / "work" / "camera.json",
                             "the split screen needs the head camera's intrinsics (run `hps calibrate`)")
        if headcam is None:
            raise InputError(capture.root / "sensors", "the split screen needs the head-camera video")

    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    t = time.perf_counter()
    scene_coll = bpy.data.collections.new("HPS_scene")
    scene.collection.children.link(scene_coll)
    _, colour_mode = import_capture_scene(capture, scene_coll)
    body_coll = bpy.data.collections.new("HPS_body")
    scene.collection.children.link(body_coll)
    arm = build_body(model, "HPS_body", body_coll)
    mesh = next(c for c in arm.children if c.type == "MESH")
    mesh.data.materials.append(colour_material("HPS_body_colour", BODY_COLOUR))
    if colour_mode == "VERTEX":  # Workbench then shows colour attributes: give the body its own
        body_colour = mesh.data.color_attributes.new(name="Col", type="FLOAT_COLOR", domain="POINT")
        body_colour.data.foreach_set("color", np.tile((*BODY_COLOUR, 1.0), len(mesh.data.vertices)).astype(np.float32))
    scene["hps_colour_mode"] = colour_mode
    created = import_playback(playback, arm, tracks=None, camera=camera, scene=scene)
    hidden = [mesh]
    if "contacts" in created:  # Workbench draws point clouds grey: not worth showing
        created["contacts"].hide_render = True
    follow = add_follow_camera(playback, body_coll)
    scene.camera = follow
    scene.frame_start, scene.frame_end = first, last
    log(f"render: scene built in {time.perf_counter() - t:.1f} s ({source}, frames {first}..{last})")
    return RenderScene(scene=scene, playback=playback, body=arm, body_mesh=mesh, follow_cam=follow,
                       head_cam=created.get("camera"), camera=camera, camera_path=camera_path, headcam_video=headcam,
                       first=first, last=last, hidden_in_head_view=hidden)


def configure_engine(scene, engine: str, width: int, height: int) -> None:
    """Fast settings for ``engine``: Workbench without shadows, cavity or multisampling,
    EEVEE and Cycles with few samples."""
    import bpy

    render = scene.render
    render.engine = engine
    render.resolution_x, render.resolution_y = int(width), int(height)
    render.resolution_percentage = 100
    render.film_transparent = False
    render.use_compositing = False
    render.use_sequencer = False
    scene.view_settings.view_transform = "Standard"
    world = scene.world or bpy.data.worlds.new("HPS_world")
    scene.world = world
    world.color = WORLD_COLOUR
    if engine == "BLENDER_WORKBENCH":
        shading = scene.display.shading
        shading.light = "STUDIO"
        shading.color_type = scene.get("hps_colour_mode", "TEXTURE")
        shading.show_shadows = False
        shading.show_cavity = False
        shading.show_object_outline = False
        shading.show_specular_highlight = False
        scene.display.render_aa = "OFF"
        return
    # EEVEE and Cycles light the scene: the sky, and a sun without shadows, so that it
    # reaches into closed rooms too.
    background = world.node_tree.nodes.get("Background") if world.node_tree else None
    if background is not None:
        background.inputs["Color"].default_value = (*WORLD_COLOUR, 1.0)
        background.inputs["Strength"].default_value = 0.8
    if "HPS_sun" not in bpy.data.objects:
        sun = bpy.data.lights.new("HPS_sun", "SUN")
        sun.energy = 3.0
        sun.use_shadow = False
        obj = bpy.data.objects.new("HPS_sun", sun)
        obj.rotation_euler = (np.radians(35.0), 0.0, np.radians(30.0))
        scene.collection.objects.link(obj)
    if engine == "CYCLES":
        scene.cycles.samples = 16
        scene.cycles.use_denoising = False
        scene.cycles.device = "CPU"
    else:
        eevee = scene.eevee
        if hasattr(eevee, "taa_render_samples"):
            eevee.taa_render_samples = 8


def _set_h264(scene, path: Path) -> None:
    im = scene.render.image_settings
    im.media_type = "VIDEO"  # Blender 5.0: before file_format = "FFMPEG"
    im.file_format = "FFMPEG"
    ff = scene.render.ffmpeg
    ff.format = "MPEG4"
    ff.codec = "H264"
    ff.constant_rate_factor = "MEDIUM"
    ff.ffmpeg_preset = "REALTIME"
    ff.gopsize = 30
    # No B-frames: presentation order is decode order, so segments join by shifting time.
    ff.use_max_b_frames = True
    ff.max_b_frames = 0
    ff.audio_codec = "NONE"
    scene.render.filepath = str(path)
    scene.render.use_file_extension = False


def _set_png(scene, pattern: Path) -> None:
    im = scene.render.image_settings
    im.media_type = "IMAGE"
    im.file_format = "PNG"
    im.color_mode = "RGB"
    im.color_depth = "8"
    im.compression = 0  # the files only carry pixels to numpy: no time on zlib
    scene.render.filepath = str(pattern)
    scene.render.use_file_extension = True


class _Interrupt:
    """Ctrl-C while Blender renders. The bpy module ignores SIGINT, and Blender's render
    loop cannot be stopped from Python, so the video is rendered in chunks: a Ctrl-C is
    recorded here and raised as KeyboardInterrupt after the chunk (or frame) at hand."""

    def __init__(self):
        self.pending = False
        self._previous = None

    def __enter__(self):
        import signal

        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, signum, frame):
        self.pending = True

    def check(self) -> None:
        if self.pending:
            raise KeyboardInterrupt

    def __exit__(self, *exc):
        import signal

        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
        return False


@dataclass
class _Phases:
    """Overall progress over the render's phases (each a number of frames), for the log."""

    sizes: dict
    log: object
    every: int
    done: dict = field(default_factory=dict)

    def report(self, phase: str, done: int, t0: float) -> None:
        self.done[phase] = done
        total = self.sizes[phase]
        if done % self.every and done != total:
            return
        overall = sum(self.done.values()) / sum(self.sizes.values())
        rate = done / max(time.perf_counter() - t0, 1e-9)
        self.log(f"render: {phase} frame {done}/{total} ({rate:.1f} frames/s) {100 * overall:.0f}%")


def _render_chunks(rs: RenderScene, phase: str, target, phases: _Phases, interrupt: _Interrupt) -> None:
    """Render frames ``rs.first..rs.last`` in chunks of ``phases.every``; ``target(a, b)``
    sets the output of the chunk of frames a..b."""
    import bpy

    scene, t0 = rs.scene, time.perf_counter()
    for a in range(rs.first, rs.last + 1, phases.every):
        b = min(a + phases.every - 1, rs.last)
        scene.frame_start, scene.frame_end = a, b
        target(a, b)
        bpy.ops.render.render(animation=True)
        phases.report(phase, b - rs.first + 1, t0)
        interrupt.check()
    scene.frame_start, scene.frame_end = rs.first, rs.last


def check_output(out_mp4: str | os.PathLike) -> Path:
    from hps_core.errors import InputError

    out = Path(out_mp4).expanduser()
    if out.suffix.lower() != ".mp4":
        raise InputError(out, f"the output must be an .mp4 file, not {out.suffix or 'a name without a suffix'!r}")
    if out.is_dir():
        raise InputError(out, "the output is a folder, not an .mp4 file")
    return out


def render_capture_video(capture_dir: str | os.PathLike, out_mp4: str | os.PathLike | None = None,
                         source: str = "fit", width: int = 640, height: int = 360,
                         engine: str = "BLENDER_WORKBENCH", split: bool = False, audio: bool = True,
                         first: int = 0, last: int = -1, log=print, progress_every: int = 50,
                         overrides=()) -> Path:
    """Render the ``source`` motion of a capture to an H.264 MP4 (yuv420p) at ``out_mp4``
    (default ``CAPTURE/work/render_<source>.mp4``): ``width`` x ``height`` per view, three
    views side by side with ``split``, video frames ``first..last`` (-1: the last), with the
    head-camera video's sound under them when ``audio``. A line of progress every
    ``progress_every`` frames; ``overrides``: config values after capture.toml (the body
    model). Replaces the current Blender file's contents.

    InputError, with nothing written, on bad input: unknown source or engine, no result
    for that source, no scene, a bad output suffix, an empty frame range."""
    from hps_core.capture import atomic_path
    from hps_core.errors import InputError

    out = check_output(out_mp4 or default_output(capture_dir, source))
    engine = engine_id(engine)
    width, height = int(width), int(height)
    if width < 16 or height < 16 or width % 2 or height % 2:
        raise InputError("--width/--height", f"{width}x{height}: H.264 (yuv420p) needs even sizes of 16 or more")
    every = max(1, int(progress_every))
    t0 = time.perf_counter()
    from .render import BlenderOutput

    # Nothing is written into a folder that is not a capture (the scene's check names it).
    blender_log = Path(capture_dir) / "work" / "logs" / "render_blender.log" if Path(capture_dir).is_dir() else None
    with _Interrupt() as interrupt, BlenderOutput(blender_log):
        rs = build_render_scene(capture_dir, source, first, last, split=split, log=log, overrides=overrides)
        configure_engine(rs.scene, engine, width, height)
        clip = None
        if audio and rs.headcam_video is not None:
            clip = audio_clip(rs.headcam_video, rs.first, rs.last, rs.playback.fps)
            if clip is None:
                log(f"render: {rs.headcam_video} has no audio track; the video is silent")
        interrupt.check()
        with atomic_path(out) as tmp, \
                tempfile.TemporaryDirectory(prefix=f".{out.stem}.frames.", dir=out.parent) as work:
            work = Path(work)
            if split:
                segments = [_render_split(rs, width, height, work, log, every, interrupt)]
            else:
                phases = _Phases({"follow": rs.frames}, log, every)
                segments = []

                def target(a, b):
                    segments.append(work / f"segment_{a:06d}.mp4")
                    _set_h264(rs.scene, segments[-1])

                _render_chunks(rs, "follow", target, phases, interrupt)
            write_mp4(segments, tmp, clip)
            interrupt.check()
    log(f"render: wrote {out} ({rs.frames} frames, {3 * width if split else width}x{height}, "
        f"{'with' if clip else 'no'} audio, in {time.perf_counter() - t0:.1f} s)")
    return out


# -- split screen ------------------------------------------------------------------------

def undistort_maps(camera: dict, size: tuple[int, int] | None = None):
    """cv2.remap maps that undistort a frame of the camera.json entry ``camera`` onto the
    pinhole of the same K and size (the one the virtual view uses), or None for a model
    without distortion. ``size``: the frames' (width, height) when they differ from the
    calibration's (K is scaled to them)."""
    import cv2

    model, params = camera["model"], np.asarray(camera["params"], np.float64)
    w0, h0 = int(camera["width"]), int(camera["height"])
    w, h = size or (w0, h0)
    if model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL"):
        fx = fy = params[0]
        cx, cy = params[1], params[2]
        k = list(params[3:5]) + [0.0] * (2 - len(params[3:5]))
        dist = np.array([k[0], k[1], 0.0, 0.0])
    else:
        fx, fy, cx, cy = params[:4]
        dist = params[4:]
    sx, sy = w / w0, h / h0
    K = np.array([[fx * sx, 0, (cx + 0.5) * sx - 0.5], [0, fy * sy, (cy + 0.5) * sy - 0.5], [0, 0, 1.0]])
    if not np.any(dist):
        return None
    if model == "OPENCV_FISHEYE":
        return cv2.fisheye.initUndistortRectifyMap(K, dist[:4], np.eye(3), K, (w, h), cv2.CV_16SC2)
    return cv2.initUndistortRectifyMap(K, dist, None, K, (w, h), cv2.CV_16SC2)


def _video_frames(video: Path, first: int, count: int):
    """Yield ``count`` RGB frames (H, W, 3) uint8 of ``video`` from frame ``first`` on,
    then None past its end."""
    import av

    container = av.open(str(video))
    try:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        index = 0
        for frame in container.decode(stream):
            if count == 0:
                return
            if index >= first:
                yield frame.to_ndarray(format="rgb24")
                count -= 1
            index += 1
    finally:
        container.close()
    for _ in range(count):
        yield None


def _render_split(rs: RenderScene, width: int, height: int, work: Path, log, every: int,
                  interrupt: _Interrupt) -> Path:
    """The split-screen video (no audio) of ``rs``: follow view | real frame | virtual view."""
    import av
    import cv2

    scene = rs.scene
    phases = _Phases({"follow": rs.frames, "head camera": rs.frames, "compose": rs.frames}, log, every)
    _set_png(scene, work / "follow_")
    _render_chunks(rs, "follow", lambda a, b: None, phases, interrupt)
    # The scene from the estimated head camera, the body hidden, at the camera's own aspect
    # (so that its field of view is the real frame's); both are resized to the panel alike.
    cam_w, cam_h = int(rs.camera["width"]), int(rs.camera["height"])
    scene.render.resolution_y = max(16, 2 * int(round(width * cam_h / cam_w / 2)))
    scene.camera = rs.head_cam
    for obj in rs.hidden_in_head_view:
        obj.hide_render = True
    _set_png(scene, work / "head_")
    try:
        _render_chunks(rs, "head camera", lambda a, b: None, phases, interrupt)
    finally:
        for obj in rs.hidden_in_head_view:
            obj.hide_render = False
        scene.camera = rs.follow_cam
        scene.render.resolution_y = height

    out = work / "split.mp4"
    maps = False  # not yet known
    t0 = time.perf_counter()
    container = av.open(str(out), mode="w")
    try:
        stream = container.add_stream("libx264", rate=fps_fraction(rs.playback.fps))
        stream.width, stream.height, stream.pix_fmt = 3 * width, height, "yuv420p"
        stream.options = {"preset": "veryfast", "crf": "20", "bf": "0"}
        canvas = np.zeros((height, 3 * width, 3), np.uint8)
        for i, real in enumerate(_video_frames(rs.headcam_video, rs.first, rs.frames)):
            k = rs.first + i
            canvas[:, :width] = _read_png(work / f"follow_{k:04d}.png", (width, height))
            if real is None:  # the video is shorter than the motion
                canvas[:, width:2 * width] = 0
            else:
                if maps is False:
                    maps = undistort_maps(rs.camera, (real.shape[1], real.shape[0]))
                if maps is not None:
                    real = cv2.remap(real, maps[0], maps[1], cv2.INTER_LINEAR)
                canvas[:, width:2 * width] = cv2.resize(real, (width, height), interpolation=cv2.INTER_AREA)
            canvas[:, 2 * width:] = _read_png(work / f"head_{k:04d}.png", (width, height))
            _label_panels(canvas, width, height)
            for packet in stream.encode(av.VideoFrame.from_ndarray(canvas, format="rgb24")):
                container.mux(packet)
            phases.report("compose", i + 1, t0)
            interrupt.check()
        for packet in stream.encode():
            container.mux(packet)
    finally:
        container.close()
    return out


SPLIT_LABELS = ("follow camera", "head camera (undistorted)", "scene from the estimated camera")


def _label_panels(canvas: np.ndarray, width: int, height: int) -> None:
    """Name the three views in their top-left corners (panels under 200 px high stay bare)."""
    import cv2

    if height < 200:
        return
    scale = height / 720.0
    for i, text in enumerate(SPLIT_LABELS):
        org = (i * width + int(12 * scale) + 4, int(30 * scale) + 8)
        for colour, thick in (((0, 0, 0), 4), ((255, 255, 255), 1)):
            cv2.putText(canvas, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, colour, thick, cv2.LINE_AA)


def _read_png(path: Path, size: tuple[int, int]) -> np.ndarray:
    import cv2

    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise RuntimeError(f"Blender did not write {path}")
    if (image.shape[1], image.shape[0]) != size:
        image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def fps_fraction(fps: float):
    """A frame rate as a Fraction: 30000/1001 for 29.97..., 30 for 30.0."""
    from fractions import Fraction

    for den in (1, 1001):
        num = fps * den
        if abs(num - round(num)) < 1e-3 * den:
            return Fraction(int(round(num)), den)
    return Fraction(fps).limit_denominator(100000)


# -- audio and the MP4 ---------------------------------------------------------------------

@dataclass
class AudioClip:
    """(C, N) float32 planar samples at ``rate`` Hz in the channel ``layout``."""

    samples: np.ndarray
    rate: int
    layout: str

    @property
    def seconds(self) -> float:
        return self.samples.shape[1] / self.rate


def audio_clip(video: Path, first: int, last: int, fps: float) -> AudioClip | None:
    """The sound of ``video`` under its frames ``first..last``, from the first frame's
    time to one frame past the last (silence where the track has none); None when the
    file has no audio stream."""
    import av
    from hps_core.audio import _origin_s, video_frame_times

    times, _ = video_frame_times(video)
    t0 = float(times[first]) if first < len(times) else first / fps
    t1 = t0 + (last - first + 1) / fps
    container = av.open(str(video))
    try:
        if not container.streams.audio:
            return None
        stream = container.streams.audio[0]
        rate = int(stream.codec_context.sample_rate or stream.rate)
        layout = stream.codec_context.layout.name
        resampler = av.AudioResampler(format="fltp", layout=layout, rate=rate)
        origin = _origin_s(container)
        chunks, start, count = [], None, 0
        for frame in container.decode(stream):
            if start is None:
                start = float(frame.time) - origin if frame.time is not None else 0.0
            if start + count / rate > t1 + 0.1:
                break
            frame.pts = None  # one continuous stream for the resampler
            for out in resampler.resample(frame):
                chunks.append(out.to_ndarray())
                count += chunks[-1].shape[1]
        for out in resampler.resample(None):
            chunks.append(out.to_ndarray())
    finally:
        container.close()
    if not chunks:
        return None
    samples = np.concatenate(chunks, axis=1).astype(np.float32)
    a, b = int(round((t0 - start) * rate)), int(round((t1 - start) * rate))
    clip = np.zeros((samples.shape[0], max(0, b - a)), np.float32)
    lo, hi = max(a, 0), min(b, samples.shape[1])
    if hi > lo:
        clip[:, lo - a:hi - a] = samples[:, lo:hi]
    return AudioClip(clip, rate, layout)


def write_mp4(segments: list[Path], out: Path, audio: AudioClip | None = None) -> None:
    """``out``: the video streams of the MP4 ``segments`` one after another (copied, not
    re-encoded; they share their codec settings and have no B-frames) and ``audio``
    encoded as AAC."""
    import av
    from fractions import Fraction

    dst = av.open(str(out), mode="w", format="mp4", options={"movflags": "+faststart"})
    try:
        with av.open(str(segments[0])) as src:  # every stream before the first packet
            vout = dst.add_stream_from_template(src.streams.video[0])
        aout = None
        if audio is not None and audio.samples.shape[1]:
            aout = dst.add_stream("aac", rate=audio.rate, layout=audio.layout)
        offset_s = 0.0
        for seg in segments:
            with av.open(str(seg)) as src:
                vin = src.streams.video[0]
                tb = vin.time_base
                shift = int(round(offset_s / tb))
                end = shift
                for packet in src.demux(vin):
                    if packet.dts is None:  # the demuxer's end-of-stream flush
                        continue
                    packet.pts += shift
                    packet.dts += shift
                    end = max(end, packet.pts + (packet.duration or 0))
                    packet.stream = vout
                    dst.mux(packet)
                offset_s = float(end * tb)
        if aout is not None:
            step = 1024
            for i in range(0, audio.samples.shape[1], step):
                frame = av.AudioFrame.from_ndarray(np.ascontiguousarray(audio.samples[:, i:i + step]),
                                                   format="fltp", layout=audio.layout)
                frame.sample_rate = audio.rate
                frame.pts, frame.time_base = i, Fraction(1, audio.rate)
                for packet in aout.encode(frame):
                    dst.mux(packet)
            for packet in aout.encode():
                dst.mux(packet)
    finally:
        dst.close()


# -- background job (the extension's operator) ---------------------------------------------
