"""Rendering with Blender (the bpy module or a Blender binary).

The core describes what to render as plain arrays; this module builds the
Blender scene in bulk (``foreach_set``, never one vertex at a time) and renders
it with Workbench, which needs no GPU (about 0.1 s per frame at 320x240).
"""

from __future__ import annotations

import contextlib
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass
class MeshSpec:
    """A triangle mesh with per-vertex colours.

    vertices: (V, 3) world coordinates (Z up, metres); faces: (F, 3);
    colors: (V, 3) or (V, 4) in [0, 1].
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray


class BlenderOutput:
    """While open, what Blender itself prints (the EGL warnings of its GPU start, the glTF
    importer's lines, ``Saved: ...`` and ``Video append frame N`` for every frame) goes to
    the file ``log_path`` (appended; /dev/null when None) instead of the terminal, while
    Python's ``sys.stdout`` and ``sys.stderr`` (the stages' own log lines and progress bars)
    still reach the terminal. ``HPS_BLENDER_VERBOSE=1`` leaves the output as it is. Blender
    writes to file descriptors 1 and 2 directly, so they are redirected, and ``sys.stdout``
    and ``sys.stderr`` are pointed at copies of the original descriptors. Blender's Python add-ons print through
    ``sys.stdout`` (the glTF importer's logger takes it when an import starts), so calls
    into them go inside :meth:`python_to_log`. Re-entrant: an inner one does nothing."""

    _depth = 0
    _log_stream = None  # the open one's log, for python_to_log

    def __init__(self, log_path: str | Path | None = None):
        self.log_path = None if log_path is None else Path(log_path)
        self._saved: tuple[int, int] | None = None
        self._streams = None

    def __enter__(self):
        BlenderOutput._depth += 1
        if BlenderOutput._depth > 1 or os.environ.get("HPS_BLENDER_VERBOSE") == "1":
            return self
        try:
            sys.stdout.flush()
            sys.stderr.flush()
            saved = (os.dup(1), os.dup(2))
        except (OSError, ValueError):  # no file descriptors to redirect: keep the output as it is
            return self
        if self.log_path is not None:
            self.log_path.parent.mkdir(parents=True, exist_ok=True)
            target = os.open(self.log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        else:
            target = os.open(os.devnull, os.O_WRONLY)
        os.dup2(target, 1)
        os.dup2(target, 2)
        os.close(target)
        self._saved, self._streams = saved, (sys.stdout, sys.stderr)
        sys.stdout, sys.stderr = (
            os.fdopen(
                os.dup(fd), "w", buffering=1, errors="backslashreplace", encoding=getattr(stream, "encoding", None)
            )
            for fd, stream in zip(saved, self._streams)
        )
        BlenderOutput._log_stream = os.fdopen(os.dup(1), "w", buffering=1, errors="backslashreplace")
        return self

    @staticmethod
    @contextlib.contextmanager
    def python_to_log():
        """Python's ``sys.stdout`` and ``sys.stderr`` into the open BlenderOutput's log for
        the duration (nothing changes when none is open)."""
        stream = BlenderOutput._log_stream
        if stream is None:
            yield
            return
        with contextlib.redirect_stdout(stream), contextlib.redirect_stderr(stream):
            yield

    def __exit__(self, *exc):
        BlenderOutput._depth -= 1
        if self._saved is not None:
            BlenderOutput._log_stream.close()
            BlenderOutput._log_stream = None
            for stream in (sys.stdout, sys.stderr):
                stream.flush()
                stream.close()
            sys.stdout, sys.stderr = self._streams
            os.dup2(self._saved[0], 1)
            os.dup2(self._saved[1], 2)
            os.close(self._saved[0])
            os.close(self._saved[1])
            self._saved = self._streams = None
        return False


def _reset_scene():
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy.context.scene


def triangle_mesh(name: str, vertices: np.ndarray, faces: np.ndarray, smooth: bool = False):
    """A Blender mesh of (V, 3) ``vertices`` and (F, 3) triangle ``faces``, built in bulk."""
    import bpy

    mesh = bpy.data.meshes.new(name)
    verts = np.ascontiguousarray(vertices, dtype=np.float32)
    faces = np.ascontiguousarray(faces, dtype=np.int32)
    mesh.vertices.add(len(verts))
    # The position attribute directly: several times faster than MeshVertex.co.
    mesh.attributes["position"].data.foreach_set("vector", verts.ravel())
    mesh.loops.add(faces.size)
    mesh.loops.foreach_set("vertex_index", faces.ravel())
    mesh.polygons.add(len(faces))
    mesh.polygons.foreach_set("loop_start", np.arange(0, faces.size, 3, dtype=np.int32))
    mesh.polygons.foreach_set("loop_total", np.full(len(faces), 3, dtype=np.int32))
    if smooth:
        mesh.polygons.foreach_set("use_smooth", np.ones(len(faces), dtype=bool))
    mesh.update()
    mesh.validate()
    return mesh


def remove_objects(objects) -> None:
    """Delete objects and the data, materials and images they leave without users (a
    scan's mesh holds millions of points, a scene mesh its textures: they must not linger
    as orphan data after a re-import)."""
    import bpy

    datas = {o.data for o in objects if o.data is not None}
    materials = {m for d in datas for m in getattr(d, "materials", ()) if m is not None}
    images = {
        n.image
        for m in materials
        if m.node_tree is not None
        for n in m.node_tree.nodes
        if n.type == "TEX_IMAGE" and n.image is not None
    }
    bpy.data.batch_remove(list(objects))  # one pass: removing thousands one by one is quadratic
    bpy.data.batch_remove([d for d in datas if d.users == 0])
    bpy.data.batch_remove([m for m in materials if m.users == 0])
    bpy.data.batch_remove([i for i in images if i.users == 0])


def _add_mesh(spec: MeshSpec):
    import bpy

    mesh = triangle_mesh(f"HPS_{spec.name}", spec.vertices, spec.faces)
    colors = np.asarray(spec.colors, dtype=np.float32)
    if colors.shape[1] == 3:
        colors = np.concatenate([colors, np.ones((len(colors), 1), np.float32)], axis=1)
    attr = mesh.color_attributes.new(name="Col", type="FLOAT_COLOR", domain="POINT")
    attr.data.foreach_set("color", colors.ravel())
    mesh.color_attributes.active_color = attr
    obj = bpy.data.objects.new(f"HPS_{spec.name}", mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def _look_at(obj, eye: np.ndarray, target: np.ndarray) -> None:
    from mathutils import Vector

    obj.location = Vector(eye.tolist())
    direction = Vector((target - eye).tolist())
    obj.rotation_euler = direction.to_track_quat("-Z", "Y").to_euler()


def render_still(
    meshes: list[MeshSpec],
    eye,
    target,
    out_path: str | Path,
    width: int = 960,
    height: int = 640,
    lens_mm: float = 30.0,
) -> Path:
    """Render ``meshes`` seen from ``eye`` looking at ``target`` to a PNG (Workbench).

    For headless use: it starts from an empty factory scene, replacing whatever the
    Blender session held.
    """
    import bpy

    scene = _reset_scene()
    for spec in meshes:
        _add_mesh(spec)
    cam_data = bpy.data.cameras.new("HPS_camera")
    cam_data.lens = lens_mm
    cam = bpy.data.objects.new("HPS_camera", cam_data)
    scene.collection.objects.link(cam)
    _look_at(cam, np.asarray(eye, float), np.asarray(target, float))
    scene.camera = cam

    scene.render.engine = "BLENDER_WORKBENCH"
    shading = scene.display.shading
    shading.light = "STUDIO"
    shading.color_type = "VERTEX"
    shading.show_shadows = True
    shading.show_cavity = True
    scene.display.shadow_focus = 0.2
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = False
    scene.view_settings.view_transform = "Standard"  # keep the vertex colours as given
    scene.render.image_settings.file_format = "PNG"
    out_path = Path(out_path).resolve()
    out_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_path.with_name(f".{out_path.stem}.tmp.png")
    scene.render.filepath = str(tmp)
    bpy.ops.render.render(write_still=True)
    tmp.replace(out_path)
    return out_path


def import_scene_file(path: str | Path) -> None:
    """Import a scene mesh (GLB/GLTF with its textures, PLY or OBJ) into the current scene."""
    import addon_utils
    import bpy

    path = Path(path)
    suffix = path.suffix.lower()
    with BlenderOutput.python_to_log():
        if suffix in (".glb", ".gltf"):
            addon_utils.enable("io_scene_gltf2", default_set=False)
            bpy.ops.import_scene.gltf(filepath=str(path))
        elif suffix == ".ply":
            bpy.ops.wm.ply_import(filepath=str(path))
        elif suffix == ".obj":
            bpy.ops.wm.obj_import(filepath=str(path))
        else:
            raise ValueError(f"cannot import {path.suffix} scenes")


# OpenCV camera axes (x right, y down, z forward) to Blender's (x right, y up, -z forward).
_CV_TO_BLENDER = np.diag([1.0, -1.0, -1.0])


def camera_settings(camera) -> dict:
    """Blender camera-data settings of an hps_core Camera: the horizontal angle from the
    focal length and width, and the lens shift that puts the principal point (cx, cy) where
    the pixels have it (pixel centres at integers, so the image centre is ((W-1)/2, (H-1)/2)).
    Fisheye and OCAM cameras get the perspective camera of their central focal length."""
    w, h = camera.width, camera.height
    cx, cy = (camera.params[0], camera.params[1]) if camera.model == "OCAM" else camera.params[2:4]
    # Blender's shift is a fraction of the fitted (horizontal) sensor side; +y moves the frame up.
    return {
        "sensor_fit": "HORIZONTAL",
        "sensor_width": 36.0,
        "angle_x": float(2.0 * np.arctan(w / 2.0 / camera.focal)),
        "shift_x": float(((w - 1) / 2.0 - cx) / w),
        "shift_y": float((cy - (h - 1) / 2.0) / w),
    }


def render_pinhole_views(
    scene_file: str | Path,
    cam_to_world: np.ndarray,
    width: int,
    height: int,
    focal_px: float,
    shading: str = "TEXTURE",
    light: str = "STUDIO",
    clip=(0.02, 200.0),
    antialias: str = "5",
    blender_log: str | Path | None = None,
):
    """Yield (H, W, 3) uint8 RGB Workbench renders of ``scene_file`` from each (4, 4)
    camera-to-world pose in ``cam_to_world`` (N, 4, 4), OpenCV camera axes, through a
    centred pinhole of ``focal_px`` pixels. ``light`` is Workbench's STUDIO (shaded) or
    FLAT (the textures' own colours). ``antialias`` is Workbench's ``render_aa``, the
    main cost of a view: 5 samples (default) take 199 ms a 631x361 frame of the demo scene
    on a CPU, 8 samples 321 ms, FXAA 115 ms and OFF 54 ms
    (``scripts/bench_headcam_render.py``). FXAA's and OFF's frames made the localizer go
    wrong on 15 of 180 demo frames, against 8 with 8 samples and 9 with 5. Starts from an
    empty factory scene. Blender's own output goes to ``blender_log``
    (:class:`BlenderOutput`).

    A GLB is Y up, as glTF requires; Blender's importer turns it into the Z-up world."""
    with BlenderOutput(blender_log):
        yield from _render_pinhole_views(
            scene_file, cam_to_world, width, height, focal_px, shading, light, clip, antialias
        )


def _render_pinhole_views(scene_file, cam_to_world, width, height, focal_px, shading, light, clip, antialias):
    import tempfile

    import bpy
    import cv2
    from mathutils import Matrix

    scene = _reset_scene()
    import_scene_file(scene_file)
    cam_data = bpy.data.cameras.new("HPS_headcam")
    cam_data.sensor_fit = "HORIZONTAL"
    cam_data.angle_x = 2.0 * np.arctan(width / 2.0 / focal_px)
    cam_data.clip_start, cam_data.clip_end = clip
    cam = bpy.data.objects.new("HPS_headcam", cam_data)
    scene.collection.objects.link(cam)
    scene.camera = cam
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.display.shading.light = light
    scene.display.shading.color_type = shading
    scene.display.shading.show_cavity = False
    scene.display.render_aa = antialias
    scene.view_settings.view_transform = "Standard"
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.compression = 0  # the file only carries the pixels back: no time on zlib
    # One render call per view: keying the camera and rendering chunks as an animation was
    # measured no faster (102 against 100 ms a 631x361 frame).
    with tempfile.TemporaryDirectory() as tmp:
        scene.render.filepath = str(Path(tmp) / "view.png")
        for pose in np.asarray(cam_to_world, dtype=np.float64):
            m = np.eye(4)
            m[:3, :3] = pose[:3, :3] @ _CV_TO_BLENDER
            m[:3, 3] = pose[:3, 3]
            cam.matrix_world = Matrix(m.tolist())
            bpy.ops.render.render(write_still=True)
            image = cv2.imread(scene.render.filepath, cv2.IMREAD_COLOR)
            yield cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
