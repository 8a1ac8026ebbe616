"""Import a capture's scene: the scan as coloured points, the optional scene mesh and the
optional database cameras, all in one collection ``HPS_scene``.

Two halves, so that the UI never waits on a file:

- **load** (:func:`load_scene_data`, :class:`SceneLoad`): bpy-free reading of the scan PLY,
  the database JSON and the checks of every path; safe in a worker thread (numpy copies
  and file reads release the GIL).
- **build** (:func:`build_scene`): the Blender objects, on the main thread, in bulk. It
  builds into a fresh collection and only then replaces the earlier ``HPS_scene``, so a
  failure leaves the file as it was.

Scan colours are sRGB bytes in the PLY; the ``Col`` attribute holds linear floats (what a
FLOAT_COLOR attribute means to the shaders), so its ``color_srgb`` reads back the file's
bytes / 255.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from pathlib import Path

import bpy
import numpy as np

from hps_core.errors import InputError, read_json, require_file

from .points import add_point_cloud
from .render import _CV_TO_BLENDER, camera_settings, import_scene_file, remove_objects

COLLECTION = "HPS_scene"
DATABASE_COLLECTION = "HPS_database"
SCAN_OBJECT = "HPS_scan"
MESH_OBJECT = "HPS_scene_mesh"
MESH_FILES = ("scene/mesh.glb", "scene/mesh.gltf", "scene/mesh.ply", "scene/mesh.obj")
MESH_SUFFIXES = (".glb", ".gltf", ".ply", ".obj")
GREY_SRGB = 160  # the points of a scan without colours
CAMERA_DISPLAY_SIZE = 0.1  # m: hundreds of frusta must not hide the scan
CHUNK = 1 << 20  # points per copy step of the reader: its progress and cancel granularity
_COLOUR_NAMES = (("red", "green", "blue"), ("r", "g", "b"), ("diffuse_red", "diffuse_green", "diffuse_blue"))


class LoadCancelled(Exception):
    pass


@dataclass
class SceneSources:
    """The files one import reads (None: not imported)."""

    scan: Path | None = None
    mesh: Path | None = None
    poses: Path | None = None
    cameras: Path | None = None
    notes: list[str] = field(default_factory=list)


@dataclass
class DatabaseView:
    """One posed database photo: ``cam_to_world`` (4, 4), OpenCV camera axes."""

    image: str
    camera: str
    cam_to_world: np.ndarray


@dataclass
class SceneData:
    sources: SceneSources
    points: np.ndarray | None = None  # (N, 3) float32
    colors: np.ndarray | None = None  # (N, 3) uint8 sRGB, None when the file has none
    scan_total: int = 0  # points in the file (before max_points)
    views: list[DatabaseView] = field(default_factory=list)
    cameras: dict = field(default_factory=dict)  # name -> hps_core.geometry.camera.Camera


# --------------------------------------------------------------------------- sources


def scene_sources(
    capture_dir: str = "",
    scan_path: str = "",
    mesh_path: str = "",
    import_scan: bool = True,
    import_mesh: bool = True,
    import_database: bool = False,
) -> SceneSources:
    """The files to read, from the settings (absolute paths, "" where unset): an explicit
    path wins, else the capture's input (capture.toml, else the conventional place).
    An :class:`InputError` for a file that is asked for but missing; a missing default
    mesh only adds a note."""
    from hps_core.capture import Capture

    capture = Capture.open(capture_dir) if capture_dir else None
    src = SceneSources()
    if import_scan:
        if scan_path:
            src.scan = Path(scan_path)
        elif capture is not None:
            src.scan = capture.input("scan")
        else:
            raise InputError("Scan", "set the capture folder or the scan file")
        require_file(src.scan)
    if import_mesh:
        if mesh_path:
            src.mesh = Path(mesh_path)
            require_file(src.mesh)
        elif capture is not None:
            found = capture.find_input("mesh")
            found = found or next((capture.root / m for m in MESH_FILES if (capture.root / m).is_file()), None)
            if found is None:
                src.notes.append(f"no scene mesh in {capture.root / 'scene'}")
            src.mesh = found
        if src.mesh is not None and src.mesh.suffix.lower() not in MESH_SUFFIXES:
            raise InputError(
                src.mesh, f"cannot import {src.mesh.suffix or 'extension-less'} meshes (GLB, GLTF, PLY or OBJ)"
            )
    if import_database:
        if capture is None:
            raise InputError("Capture", "the database cameras come from the capture folder: set it")
        database = capture.find_input("database") or capture.root / "scene" / "database"
        src.poses, src.cameras = database / "poses.json", database / "cameras.json"
    if src.scan is None and src.mesh is None and src.poses is None:
        raise InputError(capture_dir or "Scene", "nothing to import" + (f" ({src.notes[0]})" if src.notes else ""))
    return src


# --------------------------------------------------------------------------- loading (bpy-free)


def even_indices(total: int, count: int) -> np.ndarray:
    """(count,) int64 indices spread evenly over range(total), first one 0; deterministic."""
    return (np.arange(count, dtype=np.int64) * total) // count


def _as_uint8(values: np.ndarray) -> np.ndarray:
    if values.dtype == np.uint8:
        return values
    if values.dtype.kind == "f":  # 0..1 float colours
        return np.clip(np.rint(values * 255.0), 0, 255).astype(np.uint8)
    return (values.astype(np.uint32) >> (8 * (values.dtype.itemsize - 1))).astype(np.uint8)  # 16-bit: high byte


def read_scan(path, max_points: int = 0, progress=None, should_stop=None) -> tuple[np.ndarray, np.ndarray | None, int]:
    """(N, 3) float32 points and (N, 3) uint8 colours (None when the PLY has none) of a scan,
    at most ``max_points`` of them (0: all) spread evenly over the file, and the file's
    point count. Points with a non-finite coordinate are dropped.

    A binary PLY is read straight from the file (``hps_core.geometry.scene_field.read_ply_vertices``)
    in chunks of :data:`CHUNK` points: ``progress(fraction)`` after each, and
    :class:`LoadCancelled` when ``should_stop()`` turns true. Other PLYs go through trimesh."""
    from hps_core.geometry.scene_field import read_ply_vertices

    path = Path(path)
    require_file(path)
    props = read_ply_vertices(path)
    if props is None:  # ASCII, or vertices after another element: the core's trimesh reader
        from hps_core.geometry.scene_io import load_scan

        points, colors = load_scan(path)
        props = {"x": points[:, 0], "y": points[:, 1], "z": points[:, 2]}
        props.update(red=colors[:, 0], green=colors[:, 1], blue=colors[:, 2])
    if not all(k in props for k in "xyz"):
        raise InputError(path, "the scan has no x, y, z vertex coordinates")
    total = len(props["x"])
    if total == 0:
        raise InputError(path, "the scan has no points")
    names = next((n for n in _COLOUR_NAMES if all(k in props for k in n)), None)
    index = even_indices(total, max_points) if 0 < max_points < total else None
    count = total if index is None else len(index)
    points = np.empty((count, 3), np.float32)
    colors = np.empty((count, 3), np.uint8) if names else None
    for start in range(0, count, CHUNK):
        stop = min(start + CHUNK, count)
        rows = slice(start, stop) if index is None else index[start:stop]
        for i, k in enumerate("xyz"):
            points[start:stop, i] = props[k][rows]
        if names:
            for i, k in enumerate(names):
                colors[start:stop, i] = _as_uint8(np.asarray(props[k][rows]))
        if progress is not None:
            progress(stop / count)
        if should_stop is not None and should_stop():
            raise LoadCancelled()
    keep = np.isfinite(points).all(axis=1)
    if not keep.all():
        points = points[keep]
        colors = None if colors is None else colors[keep]
    if len(points) == 0:
        raise InputError(path, "the scan has no finite points")
    return points, colors, total


def read_database(poses_path, cameras_path) -> tuple[list[DatabaseView], dict]:
    """The posed photos of ``poses.json`` ({image: {camera, position, quaternion}},
    camera-to-world, OpenCV axes) sorted by name, and the cameras of ``cameras.json``
    ({name: camera.json entry}) they use."""
    from hps_core.geometry.camera import Camera
    from hps_core.outputs import pose_from_json

    poses_json = read_json(poses_path, "poses")
    cameras_json = read_json(cameras_path, "cameras")
    if not isinstance(poses_json, dict) or not isinstance(cameras_json, dict):
        bad = poses_path if not isinstance(poses_json, dict) else cameras_path
        raise InputError(bad, "not a JSON object")
    try:
        cameras = {
            k: Camera(v["model"], int(v["width"]), int(v["height"]), v["params"]) for k, v in cameras_json.items()
        }
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(cameras_path, f"not a cameras.json ({{name: camera.json entry}}): {exc}") from None
    views = []
    for name in sorted(poses_json):
        p = poses_json[name]
        try:
            if p["camera"] not in cameras:
                raise InputError(poses_path, f"{name}: camera {p['camera']!r} is not in {cameras_path}")
            pose = pose_from_json(p)
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(poses_path, f"{name}: not a pose ({{camera, position, quaternion}}): {exc}") from None
        if not np.isfinite(pose).all():
            raise InputError(poses_path, f"{name}: the pose is not finite")
        views.append(DatabaseView(name, p["camera"], pose))
    if not views:
        raise InputError(poses_path, "no posed images")
    return views, cameras


def load_scene_data(sources: SceneSources, max_points: int = 0, progress=None, should_stop=None) -> SceneData:
    """Everything :func:`build_scene` needs, read and checked; no bpy. ``progress(fraction,
    what)`` as it goes."""
    data = SceneData(sources)
    report = progress or (lambda fraction, what: None)
    if sources.poses is not None:
        report(0.0, "reading the database cameras")
        data.views, data.cameras = read_database(sources.poses, sources.cameras)
    if sources.scan is not None:
        report(0.0, f"reading {sources.scan.name}")
        data.points, data.colors, data.scan_total = read_scan(
            sources.scan, max_points, lambda f: report(f, f"reading {sources.scan.name}"), should_stop
        )
    report(1.0, "read")
    return data


class SceneLoad(threading.Thread):
    """:func:`load_scene_data` in a daemon thread: poll ``done``; then ``data`` or ``error``
    (an InputError, or LoadCancelled after :meth:`stop`). ``fraction`` and ``what`` tell the
    progress."""

    def __init__(self, sources: SceneSources, max_points: int = 0):
        super().__init__(name="HPS scene load", daemon=True)
        self.sources, self.max_points = sources, max_points
        self.fraction, self.what = 0.0, "starting"
        self.data: SceneData | None = None
        self.error: BaseException | None = None
        self._stop_event = threading.Event()

    def run(self):
        def progress(fraction, what):
            self.fraction, self.what = fraction, what

        try:
            self.data = load_scene_data(self.sources, self.max_points, progress, self._stop_event.is_set)
        except BaseException as exc:  # handed to the main thread, which reports it
            self.error = exc

    def stop(self):
        self._stop_event.set()

    @property
    def done(self) -> bool:
        return not self.is_alive() and (self.data is not None or self.error is not None)


# --------------------------------------------------------------------------- building (main thread)

_SRGB_TO_LINEAR = np.where(
    np.arange(256) / 255.0 <= 0.04045, np.arange(256) / 255.0 / 12.92, ((np.arange(256) / 255.0 + 0.055) / 1.055) ** 2.4
).astype(np.float32)


def linear_rgba(colors: np.ndarray | None, count: int) -> np.ndarray:
    """(N, 4) float32 linear RGBA of (N, 3) uint8 sRGB colours (grey when None)."""
    out = np.ones((count, 4), np.float32)
    if colors is None:
        out[:, :3] = _SRGB_TO_LINEAR[GREY_SRGB]
    else:
        out[:, :3] = _SRGB_TO_LINEAR[colors]
    return out


def _layer_collection(layer, collection):
    if layer.collection == collection:
        return layer
    for child in layer.children:
        found = _layer_collection(child, collection)
        if found is not None:
            return found
    return None


def _import_mesh(path: Path, collection, view_layer) -> list:
    """The objects of a scene mesh file, imported into ``collection``."""
    before = {o.as_pointer() for o in bpy.data.objects}
    layer = _layer_collection(view_layer.layer_collection, collection)
    active = view_layer.active_layer_collection
    if layer is not None:
        view_layer.active_layer_collection = layer
    try:
        import_scene_file(path)
    except (RuntimeError, ValueError) as exc:
        remove_objects([o for o in bpy.data.objects if o.as_pointer() not in before])
        problem = str(exc).strip().removeprefix("Error:").strip().splitlines()
        raise InputError(path, f"cannot import the mesh: {problem[0] if problem else exc}") from None
    finally:
        view_layer.active_layer_collection = active
    created = [o for o in bpy.data.objects if o.as_pointer() not in before]
    if not any(o.type == "MESH" for o in created):
        remove_objects(created)
        raise InputError(path, "no mesh in the file")
    for obj in created:  # an importer that ignores the active collection
        if collection not in obj.users_collection:
            collection.objects.link(obj)
        for other in list(obj.users_collection):
            if other != collection:
                other.objects.unlink(obj)
    return created


def _add_database_cameras(views: list[DatabaseView], cameras: dict, collection) -> list:
    """One camera object per view (sharing one camera datablock per database camera);
    (datablock, intended name) pairs of all it made."""
    from mathutils import Matrix

    data, made = {}, []
    for name in sorted({v.camera for v in views}):
        cam = bpy.data.cameras.new(f"HPS_db_{name}")
        for key, value in camera_settings(cameras[name]).items():
            setattr(cam, key, value)
        cam.display_size = CAMERA_DISPLAY_SIZE
        cam.clip_start = 0.01
        data[name] = cam
        made.append((cam, f"HPS_db_{name}"))
    for view in views:
        name = f"HPS_db_{Path(view.image).stem}"
        obj = bpy.data.objects.new(name, data[view.camera])
        m = view.cam_to_world.copy()
        m[:3, :3] = m[:3, :3] @ _CV_TO_BLENDER
        obj.matrix_world = Matrix(m.tolist())
        obj["hps_image"] = view.image
        obj["hps_camera"] = view.camera
        collection.objects.link(obj)
        made.append((obj, name))
    return made


def remove_collection(collection) -> None:
    """Delete a collection, its child collections and their objects."""
    children = list(collection.children_recursive)
    remove_objects(list(collection.all_objects))
    bpy.data.batch_remove([*children, collection])


def build_scene(data: SceneData, point_radius: float = 0.006, scene=None, view_layer=None) -> dict:
    """Build ``HPS_scene`` in ``scene`` from loaded data, replacing an earlier one only once
    the new one is complete. Returns counts of what was made."""
    scene = scene or bpy.context.scene
    view_layer = view_layer or bpy.context.view_layer
    old = bpy.data.collections.get(COLLECTION)
    new = bpy.data.collections.new(COLLECTION)
    scene.collection.children.link(new)
    names = []  # (datablock, name): the names to take once the old objects are gone
    summary = {"points": 0, "scan_total": data.scan_total, "mesh_objects": 0, "cameras": 0}
    try:
        if data.points is not None:
            obj = add_point_cloud(
                SCAN_OBJECT,
                data.points,
                linear_rgba(data.colors, len(data.points)),
                radius=point_radius,
                collection=new,
            )
            obj["hps_source"] = str(data.sources.scan)
            obj["hps_point_count"] = int(data.scan_total)
            names += [(obj, SCAN_OBJECT), (obj.data, SCAN_OBJECT)]
            summary["points"] = len(data.points)
        if data.sources.mesh is not None:
            created = _import_mesh(data.sources.mesh, new, view_layer)
            meshes = [o for o in created if o.type == "MESH"]
            for o in created:
                names.append((o, MESH_OBJECT if len(meshes) == 1 and o.type == "MESH" else f"{MESH_OBJECT}_{o.name}"))
                o["hps_source"] = str(data.sources.mesh)
            summary["mesh_objects"] = len(meshes)
        if data.views:
            db = bpy.data.collections.new(DATABASE_COLLECTION)
            new.children.link(db)
            names += [(db, DATABASE_COLLECTION), *_add_database_cameras(data.views, data.cameras, db)]
            summary["cameras"] = len(data.views)
    except BaseException:
        remove_collection(new)
        raise
    if old is not None:
        remove_collection(old)
    new.name = COLLECTION
    for thing, name in names:  # the earlier import's datablocks held these names
        thing.name = name
    return summary


def summary_text(summary: dict, sources: SceneSources) -> str:
    parts = []
    if summary["points"]:
        shown = f"{summary['points']:,} scan points"
        if summary["points"] < summary["scan_total"]:
            shown += f" of {summary['scan_total']:,}"
        parts.append(shown)
    if summary["mesh_objects"]:
        parts.append(f"{summary['mesh_objects']} mesh object(s) from {sources.mesh.name}")
    if summary["cameras"]:
        parts.append(f"{summary['cameras']} database cameras")
    return "HPS_scene: " + ", ".join(parts) + "".join(f"; {n}" for n in sources.notes)


def import_scene(
    sources: SceneSources, max_points: int = 0, point_radius: float = 0.006, scene=None, view_layer=None
) -> dict:
    """Load and build in one go (scripts, tests, no window)."""
    return build_scene(load_scene_data(sources, max_points), point_radius, scene, view_layer)
