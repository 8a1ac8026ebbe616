"""Result videos: a capture's motion rendered as an MP4 with Blender.

:func:`render_capture_video` starts from an empty file, imports the scene (the mesh with
its textures, or the scan as coloured splats), builds the body, keys it with a
:class:`hps_core.render.playback.Playback`, adds a third-person follow camera and renders frames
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


def look_at_quaternions(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(T, 4) w, x, y, z rotations of a Blender camera (looking down its -Z, +Y up) at
    ``eye`` (T, 3) looking at ``target`` (T, 3), its horizon level: the OpenCV camera of
    :func:`hps_core.geometry.camera.look_at` turned onto Blender's camera axes."""
    from hps_core.geometry.camera import look_at
    from hps_core.geometry.rotations import matrix_to_wxyz

    from .animation import continuous_quaternions
    from .render import _CV_TO_BLENDER

    rot = look_at(eye, target)[:, :3, :3] @ np.asarray(_CV_TO_BLENDER, np.float64)
    return continuous_quaternions(matrix_to_wxyz(rot))


def add_follow_camera(
    playback, collection, name: str = "HPS_follow_cam", fov_deg: float = FOLLOW_FOV_DEG, margin_m: float = 0.25
):
    """A camera object keyed on every frame of ``playback`` that follows its pelvis from
    behind (:func:`hps_core.render.playback.follow_camera`).

    Indoors the eye is often behind a wall, so the near clip plane is keyed too: it cuts
    everything nearer than ``margin_m`` in front of the body's nearest joint (a dollhouse
    cut; the floor in view lies farther away)."""
    import bpy

    from hps_core.render.playback import body_facing, follow_camera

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
    frames = playback.first_frame + np.arange(playback.frames)
    channels = [("location", i, eye[:, i], "Object Transforms") for i in range(3)] + [
        ("rotation_quaternion", i, quats[:, i], "Object Transforms") for i in range(4)
    ]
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


def frame_range(frames: int, first: int, last: int, start: int = 0) -> tuple[int, int]:
    """``first..last`` (inclusive video frames; ``first`` None: the motion's first, ``last``
    None or -1: its last) checked against a motion of ``frames`` frames from video frame
    ``start`` (a fit starts where the suit's recording does)."""
    from hps_core.errors import InputError

    end = start + frames - 1
    last = end if last is None or last < 0 else min(int(last), end)
    first = start if first is None else max(int(first), start)
    if first < 0 or first > last:
        raise InputError("--first", f"frame range {first}..{last} is empty (the motion has frames {start}..{end})")
    return first, last


def _scene_objects_added(before: set) -> list:
    import bpy

    return [o for o in bpy.data.objects if o.name not in before]


def read_scan_splats(path: Path, max_points: int) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """(N, 3) float32 points, (N, 3) uint8 sRGB colours or None, and (N, 3) unit normals or
    None, of at most ``max_points`` scan points spread evenly over the file."""
    from hps_core.geometry.scene_field import read_ply_vertices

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


def add_scan_splats(
    name: str, points: np.ndarray, colours: np.ndarray | None, normals: np.ndarray | None, collection, seed: int = 0
):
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


def build_render_scene(
    capture_dir: str | os.PathLike,
    source: str = "fit",
    first: int = 0,
    last: int = -1,
    split: bool = False,
    log=print,
    overrides=(),
) -> RenderScene:
    """The Blender scene of a result video, in a new empty file: scene, body, motion, head
    camera (when the motion has one) and the follow camera. ``overrides``: config values
    (``body.model=smpl``) after capture.toml. InputError on bad input."""
    import bpy

    from hps_core.body import load_body_model
    from hps_core.capture import Capture
    from hps_core.errors import InputError
    from hps_core.outputs import CAMERA_FILES, capture_camera
    from hps_core.render.playback import SOURCES, load_playback

    from .animation import colour_material, import_playback
    from .rig import build_body

    if source not in SOURCES:
        raise InputError("--source", f"unknown motion source {source!r} (known: {', '.join(SOURCES)})")
    capture = Capture.open(capture_dir, overrides)
    model = load_body_model(capture.config.body)
    playback = load_playback(capture.root, model, source)
    first, last = frame_range(playback.frames, first, last, playback.first_frame)
    camera, camera_path = capture_camera(capture.root)
    headcam = capture.find_input("headcam")
    if split:
        if playback.cam_poses is None:
            raise InputError(playback.path, "has no head camera (camera mount) for the split screen")
        if camera is None:
            raise InputError(
                capture.root / CAMERA_FILES[0],
                "the split screen needs the head camera's intrinsics (run `hps calibrate`)",
            )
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
    return RenderScene(
        scene=scene,
        playback=playback,
        body=arm,
        body_mesh=mesh,
        follow_cam=follow,
        head_cam=created.get("camera"),
        camera=camera,
        camera_path=camera_path,
        headcam_video=headcam,
        first=first,
        last=last,
        hidden_in_head_view=hidden,
    )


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


def render_capture_video(
    capture_dir: str | os.PathLike,
    out_mp4: str | os.PathLike | None = None,
    source: str = "fit",
    width: int = 640,
    height: int = 360,
    engine: str = "BLENDER_WORKBENCH",
    split: bool = False,
    audio: bool = True,
    first: int = 0,
    last: int = -1,
    log=print,
    progress_every: int = 50,
    overrides=(),
) -> Path:
    """Render the ``source`` motion of a capture to an H.264 MP4 (yuv420p) at ``out_mp4``
    (default ``CAPTURE/work/render_<source>.mp4``): ``width`` x ``height`` per view, three
    views side by side with ``split``, video frames ``first..last`` (-1: the last), with the
    head-camera video's sound under them when ``audio``. A line of progress every
    ``progress_every`` frames; ``overrides``: config values after capture.toml (the body
    model). Replaces the current Blender file's contents.

    InputError, with nothing written, on bad input: unknown source or engine, no result
    for that source, no scene, a bad output suffix, an empty frame range."""
    from hps_core.atomic import atomic_path
    from hps_core.errors import InputError
    from hps_core.media.video import audio_clip, write_mp4
    from hps_core.outputs import check_mp4, log_file, render_output

    out = check_mp4(out_mp4 or render_output(capture_dir, source))
    engine = engine_id(engine)
    width, height = int(width), int(height)
    if width < 16 or height < 16 or width % 2 or height % 2:
        raise InputError("--width/--height", f"{width}x{height}: H.264 (yuv420p) needs even sizes of 16 or more")
    every = max(1, int(progress_every))
    t0 = time.perf_counter()
    from .render import BlenderOutput

    # Nothing is written into a folder that is not a capture (the scene's check names it).
    blender_log = log_file(capture_dir, "render_blender") if Path(capture_dir).is_dir() else None
    with _Interrupt() as interrupt, BlenderOutput(blender_log):
        rs = build_render_scene(capture_dir, source, first, last, split=split, log=log, overrides=overrides)
        configure_engine(rs.scene, engine, width, height)
        clip = None
        if audio and rs.headcam_video is not None:
            clip = audio_clip(rs.headcam_video, rs.first, rs.last, rs.playback.fps)
            if clip is None:
                log(f"render: {rs.headcam_video} has no audio track; the video is silent")
        interrupt.check()
        with (
            atomic_path(out) as tmp,
            tempfile.TemporaryDirectory(prefix=f".{out.stem}.frames.", dir=out.parent) as work,
        ):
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
    log(
        f"render: wrote {out} ({rs.frames} frames, {3 * width if split else width}x{height}, "
        f"{'with' if clip else 'no'} audio, in {time.perf_counter() - t0:.1f} s)"
    )
    return out


# -- split screen ------------------------------------------------------------------------


def _render_split(rs: RenderScene, width: int, height: int, work: Path, log, every: int, interrupt: _Interrupt) -> Path:
    """The split-screen video (no audio) of ``rs``: follow view | real frame | virtual view."""
    from hps_core.geometry.camera import Camera
    from hps_core.media.video import compose_split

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
    compose_split(
        out,
        rs.headcam_video,
        rs.first,
        rs.frames,
        rs.playback.fps,
        width,
        height,
        lambda k: work / f"follow_{k:04d}.png",
        lambda k: work / f"head_{k:04d}.png",
        undistort=None if rs.camera is None else Camera.from_json(rs.camera),
        done=lambda i, t0: (phases.report("compose", i, t0), interrupt.check()),
    )
    return out
