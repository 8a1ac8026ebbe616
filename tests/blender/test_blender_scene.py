"""hps.import_scene with the bpy module: the tiny capture's scan as points with the file's
colours, its mesh and its database cameras; subsampling, re-import, bad input, undo, and the
camera intrinsics against OpenCV's projection."""

import json
import shutil

import numpy as np
import pytest


def write_ply(path, points, colors=None, ascii=False):
    """A PLY of (N, 3) points and optional (N, 3) uint8 colours, written here, not by the
    code under test."""
    n = len(points)
    props = ["property float x", "property float y", "property float z"]
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colors is not None:
        props += ["property uchar red", "property uchar green", "property uchar blue"]
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    fmt = "ascii" if ascii else "binary_little_endian"
    header = "\n".join(["ply", f"format {fmt} 1.0", f"element vertex {n}", *props, "end_header"]) + "\n"
    rec = np.zeros(n, dtype=fields)
    for i, k in enumerate("xyz"):
        rec[k] = points[:, i]
    if colors is not None:
        for i, k in enumerate(("red", "green", "blue")):
            rec[k] = colors[:, i]
    with open(path, "wb") as f:
        f.write(header.encode())
        if ascii:
            for row in rec:
                f.write((" ".join(str(v) for v in row) + "\n").encode())
        else:
            f.write(rec.tobytes())
    return path


def file_points(path):
    """(N, 3) points and (N, 3) uint8 colours of a PLY, by trimesh (an independent reader)."""
    import trimesh

    cloud = trimesh.load(str(path), process=False)
    return np.asarray(cloud.vertices, np.float64), np.asarray(cloud.colors)[:, :3]


def vertex_data(obj):
    mesh = obj.data
    co = np.empty(len(mesh.vertices) * 3, np.float32)
    mesh.vertices.foreach_get("co", co)
    col = np.empty(len(mesh.vertices) * 4, np.float32)
    mesh.color_attributes["Col"].data.foreach_get("color_srgb", col)
    return co.reshape(-1, 3), col.reshape(-1, 4)


def scene_state(bpy):
    return (
        sorted(o.name for o in bpy.data.objects),
        sorted(c.name for c in bpy.data.collections),
        len(bpy.data.meshes),
        len(bpy.data.cameras),
    )


@pytest.fixture(scope="module")
def tiny_scan(tiny_capture):
    return file_points(tiny_capture / "scene" / "scan.ply")


def test_import_scene_scan_mesh_and_cameras(blender, tiny_capture, tiny_scan):
    s = blender.context.scene.hps
    s.capture_dir = str(tiny_capture)
    s.import_database = True
    assert blender.ops.hps.import_scene() == {"FINISHED"}
    coll = blender.data.collections["HPS_scene"]
    scan = blender.data.objects["HPS_scan"]
    assert scan.name in coll.objects
    points, colors = tiny_scan
    co, col = vertex_data(scan)
    assert len(co) == len(points) > 1_000_000
    rng = np.random.default_rng(0)
    sample = rng.choice(len(points), 2000, replace=False)
    np.testing.assert_allclose(co[sample], points[sample], atol=1e-6)
    np.testing.assert_allclose(col[sample, :3] * 255.0, colors[sample], atol=0.05)  # Blender's sRGB curve: 0.03
    assert len(np.unique(colors[sample], axis=0)) > 10  # a real test of colour, not of one grey
    np.testing.assert_array_equal(col[sample, 3], 1.0)
    mod = scan.modifiers["HPS_points"]
    assert mod.type == "NODES" and mod.node_group.name == "HPS_point_display"
    assert any(n.bl_idname == "GeometryNodeMeshToPoints" for n in mod.node_group.nodes)

    mesh = blender.data.objects["HPS_scene_mesh"]
    assert mesh.type == "MESH" and len(mesh.data.polygons) > 100 and mesh.name in coll.objects

    poses = json.loads((tiny_capture / "scene" / "database" / "poses.json").read_text())
    db = blender.data.collections["HPS_database"]
    assert db.name in coll.children
    cams = [o for o in db.objects if o.type == "CAMERA"]
    assert len(cams) == len(poses) == len(db.objects)
    from hps_core.outputs import pose_from_json

    for cam in (cams[0], cams[-1]):
        expected = pose_from_json(poses[cam["hps_image"]])
        expected[:3, :3] = expected[:3, :3] @ np.diag([1.0, -1.0, -1.0])
        np.testing.assert_allclose(np.array(cam.matrix_world), expected, atol=1e-5)
        # The Blender camera looks down its -Z: that is OpenCV's +z (forward) in the world.
        forward = -np.array(cam.matrix_world)[:3, 2]
        np.testing.assert_allclose(forward, pose_from_json(poses[cam["hps_image"]])[:3, 2], atol=1e-5)
        assert cam.data.display_size <= 0.2


def test_max_points_is_an_even_deterministic_subsample(blender, tiny_capture, tiny_scan):
    s = blender.context.scene.hps
    s.capture_dir = str(tiny_capture)
    s.import_mesh = False
    s.max_points = 1000
    blender.ops.hps.import_scene()
    co, _ = vertex_data(blender.data.objects["HPS_scan"])
    points = tiny_scan[0]
    assert len(co) == 1000
    idx = (np.arange(1000) * len(points)) // 1000
    np.testing.assert_allclose(co, points[idx], atol=1e-6)
    assert blender.data.objects["HPS_scan"]["hps_point_count"] == len(points)
    assert [o.name for o in blender.data.objects] == ["HPS_scan"]  # no mesh asked for


def test_reimport_replaces_the_earlier_import(blender, tiny_capture):
    s = blender.context.scene.hps
    s.capture_dir = str(tiny_capture)
    s.import_database = True
    s.max_points = 5000
    blender.ops.hps.import_scene()
    first = scene_state(blender)
    s.max_points = 3000
    assert blender.ops.hps.import_scene("INVOKE_DEFAULT") == {"FINISHED"}  # no event loop here: synchronous
    assert scene_state(blender) == first
    assert "HPS_scan" in first[0] and "HPS_scene_mesh" in first[0]
    assert len(blender.data.objects["HPS_scan"].data.vertices) == 3000
    assert blender.data.objects["HPS_scan"].data.name == "HPS_scan"
    assert not [m for m in blender.data.meshes if m.users == 0]  # the old scan's millions of points are gone


def test_undo_removes_the_import(blender, tiny_capture):
    from hps_blender.ops_scene import HPS_OT_import_scene

    assert {"REGISTER", "UNDO"} <= HPS_OT_import_scene.bl_options
    s = blender.context.scene.hps
    s.capture_dir = str(tiny_capture)
    s.max_points = 100
    blender.ops.ed.undo_push(message="before")
    assert blender.ops.hps.import_scene("EXEC_DEFAULT", True) == {"FINISHED"}  # True: with an undo step
    assert "HPS_scan" in blender.data.objects
    blender.ops.ed.undo()
    assert "HPS_scan" not in blender.data.objects and "HPS_scene" not in blender.data.collections


def test_threaded_load_matches_and_stops(blender, tiny_capture, tiny_scan, tmp_path):
    """The UI path: the read in a worker thread, then the build on the main thread
    (ops_scene.finish_load, what the modal timer calls once the thread is done)."""
    from hps_blender.ops_scene import finish_load
    from hps_blender.scene_import import LoadCancelled, SceneLoad, SceneSources

    sources = SceneSources(scan=tiny_capture / "scene" / "scan.ply")
    load = SceneLoad(sources, max_points=0)
    load.start()
    load.join(60)
    assert load.done and load.error is None and load.fraction == 1.0
    np.testing.assert_allclose(load.data.points, tiny_scan[0], atol=1e-6)
    np.testing.assert_array_equal(load.data.colors, tiny_scan[1])
    reports = []
    assert finish_load(load, blender.context, lambda kind, text: reports.append((kind, text))) == {"FINISHED"}
    assert len(blender.data.objects["HPS_scan"].data.vertices) == len(tiny_scan[0])
    assert reports[-1][0] == {"INFO"} and "2,1" in reports[-1][1]

    stopped = SceneLoad(sources)
    stopped.stop()
    stopped.start()
    stopped.join(60)
    assert stopped.done and isinstance(stopped.error, LoadCancelled) and stopped.data is None
    assert finish_load(stopped, blender.context, lambda kind, text: reports.append((kind, text))) == {"CANCELLED"}
    assert reports[-1] == ({"WARNING"}, "scene import cancelled: nothing changed")

    (tmp_path / "bad.ply").write_bytes(
        b"ply\nformat binary_little_endian 1.0\nelement vertex 99\n"
        b"property float x\nproperty float y\nproperty float z\nend_header\n"
    )
    bad = SceneLoad(SceneSources(scan=tmp_path / "bad.ply"))
    bad.start()
    bad.join(60)
    assert finish_load(bad, blender.context, lambda kind, text: reports.append((kind, text))) == {"CANCELLED"}
    assert reports[-1][0] == {"ERROR"} and "bad.ply" in reports[-1][1] and "truncated" in reports[-1][1]
    assert [o.name for o in blender.data.objects] == ["HPS_scan"]  # the earlier import stays


# ------------------------------------------------------------------ small captures written here


def small_capture(root, colors=True, ascii=False):
    rng = np.random.default_rng(1)
    pts = rng.uniform(-2, 2, (500, 3)).astype(np.float32)
    col = rng.integers(0, 256, (500, 3), dtype=np.uint8) if colors else None
    (root / "scene" / "database").mkdir(parents=True)
    write_ply(root / "scene" / "scan.ply", pts, col, ascii=ascii)
    cameras = {
        "pin": {"model": "PINHOLE", "width": 640, "height": 400, "params": [500.0, 500.0, 350.0, 180.0]},
        "fish": {
            "model": "OPENCV_FISHEYE",
            "width": 300,
            "height": 300,
            "params": [150.0, 150.0, 149.5, 149.5, 0.0, 0.0, 0.0, 0.0],
        },
    }
    from scipy.spatial.transform import Rotation

    poses = {}
    for i in range(6):
        q = Rotation.from_euler("xyz", [100 + 7 * i, 5 * i, 30 * i], degrees=True).as_quat()  # x, y, z, w
        poses[f"img_{i:02d}.jpg"] = {
            "camera": "pin" if i % 2 == 0 else "fish",
            "position": [0.3 * i, -1.0, 1.5],
            "quaternion": [q[3], q[0], q[1], q[2]],
        }
    (root / "scene" / "database" / "cameras.json").write_text(json.dumps(cameras))
    (root / "scene" / "database" / "poses.json").write_text(json.dumps(poses))
    return root, pts, col, cameras, poses


def test_camera_intrinsics_project_like_opencv(blender, tmp_path):
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector

    from hps_core.outputs import pose_from_json

    root, _, _, cameras, poses = small_capture(tmp_path / "cap")
    s = blender.context.scene.hps
    s.capture_dir, s.import_database = str(root), True
    blender.ops.hps.import_scene()
    cam = next(o for o in blender.data.objects if o.get("hps_image") == "img_02.jpg")
    c = cameras["pin"]
    scene = blender.context.scene
    scene.render.resolution_x, scene.render.resolution_y = c["width"], c["height"]
    fx, fy, cx, cy = c["params"]
    cam_to_world = pose_from_json(poses["img_02.jpg"])
    rng = np.random.default_rng(2)
    local = np.c_[rng.uniform(-1, 1, (20, 2)), rng.uniform(2, 6, 20)]  # in front, OpenCV axes
    world = local @ cam_to_world[:3, :3].T + cam_to_world[:3, 3]
    for x, w in zip(local, world):
        u, v = fx * x[0] / x[2] + cx, fy * x[1] / x[2] + cy
        ndc = world_to_camera_view(scene, cam, Vector(w.tolist()))
        # normalized frame coordinates run over the pixels' outer edges (-0.5 .. W - 0.5), y up
        assert ndc.x * c["width"] - 0.5 == pytest.approx(u, abs=1e-3)
        assert (1.0 - ndc.y) * c["height"] - 0.5 == pytest.approx(v, abs=1e-3)
        assert ndc.z == pytest.approx(x[2], rel=1e-5)
    fish = next(o for o in blender.data.objects if o.get("hps_image") == "img_01.jpg")
    assert fish.data.angle_x == pytest.approx(2 * np.arctan(150 / 150.0), abs=1e-6)
    assert len([o for o in blender.data.objects if o.type == "CAMERA"]) == 6
    assert len(blender.data.cameras) == 2  # one camera datablock per database camera


def test_scan_without_colours_is_grey_and_ascii_ply_reads(blender, tmp_path):
    root, pts, _, _, _ = small_capture(tmp_path / "grey", colors=False)
    s = blender.context.scene.hps
    s.capture_dir = str(root)
    blender.ops.hps.import_scene()
    co, col = vertex_data(blender.data.objects["HPS_scan"])
    np.testing.assert_allclose(co, pts, atol=1e-6)
    assert np.ptp(col[:, :3]) < 1e-6 and 0.3 < col[0, 0] < 0.9

    root, pts, colors, _, _ = small_capture(tmp_path / "ascii", ascii=True)
    s.capture_dir = str(root)
    blender.ops.hps.import_scene()
    co, col = vertex_data(blender.data.objects["HPS_scan"])
    np.testing.assert_allclose(co, pts, atol=1e-5)
    np.testing.assert_allclose(col[:, :3] * 255.0, colors, atol=0.05)


def _break(root, case):
    scene = root / "scene"
    if case == "missing scan":
        (scene / "scan.ply").unlink()
        return "scan.ply", "missing scan input"
    if case == "not a PLY":
        (scene / "scan.ply").write_bytes(b"this is no point cloud\n" * 10)
        return "scan.ply", "not a PLY"
    if case == "no vertices":
        write_ply(scene / "scan.ply", np.zeros((0, 3), np.float32))
        return "scan.ply", "no points"
    if case == "truncated PLY":
        data = (scene / "scan.ply").read_bytes()
        (scene / "scan.ply").write_bytes(data[: len(data) // 2])
        return "scan.ply", "truncated"
    if case == "broken poses.json":
        (scene / "database" / "poses.json").write_text('{"img_00.jpg": {"camera": ')
        return "poses.json", "not valid JSON"
    if case == "pose of an unknown camera":
        poses = json.loads((scene / "database" / "poses.json").read_text())
        poses["img_00.jpg"]["camera"] = "nope"
        (scene / "database" / "poses.json").write_text(json.dumps(poses))
        return "poses.json", "'nope'"
    if case == "garbage mesh":
        (scene / "mesh.glb").write_bytes(b"not a glb at all")
        return "mesh.glb", "cannot import the mesh"
    if case == "OBJ without a mesh":
        (scene / "mesh.obj").write_text("# nothing here\n")
        return "mesh.obj", "no mesh"
    raise AssertionError(case)


@pytest.mark.parametrize(
    "case",
    [
        "missing scan",
        "not a PLY",
        "no vertices",
        "truncated PLY",
        "broken poses.json",
        "pose of an unknown camera",
        "garbage mesh",
        "OBJ without a mesh",
    ],
)
def test_bad_input_cancels_and_leaves_the_earlier_import(blender, tmp_path, case):
    good, _, _, _, _ = small_capture(tmp_path / "good")
    s = blender.context.scene.hps
    s.capture_dir, s.import_database = str(good), True
    blender.ops.hps.import_scene()
    before = scene_state(blender)
    assert "HPS_scan" in before[0] and len(before[0]) == 7

    bad = tmp_path / "bad"
    shutil.copytree(good, bad)
    name, problem = _break(bad, case)
    s.capture_dir = str(bad)
    with pytest.raises(RuntimeError) as err:
        blender.ops.hps.import_scene()
    assert name in str(err.value) and problem in str(err.value)
    assert scene_state(blender) == before
    assert len(blender.data.objects["HPS_scan"].data.vertices) == 500


def test_no_capture_and_no_file_cancels(blender):
    with pytest.raises(RuntimeError, match="capture folder"):
        blender.ops.hps.import_scene()
    assert len(blender.data.objects) == 0 and len(blender.data.collections) == 0


def test_modal_steps_show_progress_then_build(blender, tiny_capture):
    """The modal handler's steps, driven by hand (a bpy-module process has no event loop):
    timer ticks pass through while the thread reads, Esc stops it, the last tick builds."""
    import types

    from hps_blender.ops_scene import HPS_OT_import_scene as Op
    from hps_blender.scene_import import SceneLoad, SceneSources

    ctx = blender.context
    reports, statuses = [], []

    def operator(load):
        op = types.SimpleNamespace(_load=load, report=lambda kind, text: reports.append((kind, text)))
        op._timer = ctx.window_manager.event_timer_add(0.1, window=ctx.window)
        op._status = lambda context, text: statuses.append(text)
        op._finish = types.MethodType(Op._finish, op)
        return op

    tick = types.SimpleNamespace(type="TIMER", value="NOTHING")
    load = SceneLoad(SceneSources(scan=tiny_capture / "scene" / "scan.ply"), max_points=2000)
    op = operator(load)
    Op._busy = True
    assert Op.modal(op, ctx, types.SimpleNamespace(type="MOUSEMOVE", value="NOTHING")) == {"PASS_THROUGH"}
    load.start()
    results = []
    while not results or results[-1] == {"PASS_THROUGH"}:
        results.append(Op.modal(op, ctx, tick))
    assert results[-1] == {"FINISHED"} and not Op._busy
    assert len(blender.data.objects["HPS_scan"].data.vertices) == 2000
    assert statuses[-1] is None and all(s.startswith("HPS: ") for s in statuses[:-1])
    assert reports[-1][0] == {"INFO"}

    load = SceneLoad(SceneSources(scan=tiny_capture / "scene" / "scan.ply"))
    op = operator(load)
    assert Op.modal(op, ctx, types.SimpleNamespace(type="ESC", value="PRESS")) == {"RUNNING_MODAL"}
    load.start()
    while Op.modal(op, ctx, tick) == {"PASS_THROUGH"}:
        pass
    assert reports[-1][0] == {"WARNING"} and len(blender.data.objects["HPS_scan"].data.vertices) == 2000
