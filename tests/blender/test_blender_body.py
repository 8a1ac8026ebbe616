"""The body in Blender: the rigged mesh, contact sets painted in Edit Mode, their JSON round
trip (into the fit), and the panel settings surviving a save and reload. bpy module, in-process."""

import json

import numpy as np
import pytest
from helpers import run_hps

from hps_core.body.skeleton import JOINT_NAMES, VERTEX_SET_NAMES


def _add_body(bpy):
    assert bpy.ops.hps.add_body() == {"FINISHED"}
    arm = bpy.context.scene.hps.body_object
    from hps_blender.panels import body_mesh

    return arm, body_mesh(arm)


def _enter_edit_mode_with_selection(bpy, mesh, ids):
    """Edit Mode on ``mesh`` with exactly the vertices ``ids`` selected, as an artist leaves it."""
    import bmesh

    view_layer = bpy.context.view_layer
    view_layer.objects.active = mesh
    mesh.select_set(True)
    if mesh.mode != "EDIT":
        bpy.ops.object.mode_set(mode="EDIT")
    bm = bmesh.from_edit_mesh(mesh.data)
    for face in bm.faces:
        face.select_set(False)
    wanted = set(int(i) for i in ids)
    bm.verts.ensure_lookup_table()
    for i in wanted:
        bm.verts[i].select_set(True)
    bm.select_flush_mode()
    bmesh.update_edit_mesh(mesh.data)


def _members(mesh):
    from hps_blender.rig import group_members

    return group_members(mesh, VERTEX_SET_NAMES)


def test_add_body_builds_the_rigged_anny_mesh(blender, anny_body):
    bpy = blender
    arm, mesh = _add_body(bpy)
    assert arm.type == "ARMATURE" and sorted(b.name for b in arm.data.bones) == sorted(JOINT_NAMES)
    for j, name in enumerate(JOINT_NAMES):
        parent = arm.data.bones[name].parent
        expected = anny_body.parents[j]
        assert (parent.name if parent else None) == (JOINT_NAMES[expected] if expected >= 0 else None)
        assert np.allclose(arm.data.bones[name].head_local, anny_body.rest_joints[j], atol=1e-6)
    assert len(mesh.data.vertices) == anny_body.num_vertices and len(mesh.data.polygons) == len(anny_body.faces)
    assert mesh.modifiers["HPS_armature"].object == arm
    # The skin weights as vertex groups, exactly.
    weights = np.zeros((anny_body.num_vertices, 24))
    for v in mesh.data.vertices:
        for g in v.groups:
            name = mesh.vertex_groups[g.group].name
            if name in JOINT_NAMES:
                weights[v.index, JOINT_NAMES.index(name)] = g.weight
    assert np.abs(weights - anny_body.dense_weights()).max() < 1e-6
    sets = _members(mesh)
    for name in VERTEX_SET_NAMES:
        assert np.array_equal(sets[name], np.sort(anny_body.vertex_sets[name]))
    assert mesh["hps_set_counts"].to_dict() == {n: len(anny_body.vertex_sets[n]) for n in VERTEX_SET_NAMES}


def test_painted_sets_round_trip_through_vertex_groups_and_json(blender, anny_body, tmp_path):
    bpy = blender
    from hps_core.body.vertex_sets import load_vertex_sets

    _, mesh = _add_body(bpy)
    settings = bpy.context.scene.hps
    rng = np.random.default_rng(3)
    painted = {
        n: np.sort(rng.choice(anny_body.num_vertices, size=17 + 5 * k, replace=False))
        for k, n in enumerate(VERTEX_SET_NAMES)
    }
    _enter_edit_mode_with_selection(bpy, mesh, [])
    for name in VERTEX_SET_NAMES:
        settings.vertex_set = name
        assert bpy.ops.hps.clear_vertex_set() == {"FINISHED"}
        _enter_edit_mode_with_selection(bpy, mesh, painted[name])
        assert bpy.ops.hps.assign_vertex_set() == {"FINISHED"}
    assert mesh.mode == "EDIT"
    # Remove a few again, in Edit Mode, from one set.
    _enter_edit_mode_with_selection(bpy, mesh, painted["hips"][:4])
    assert bpy.ops.hps.remove_vertex_set(set_name="hips") == {"FINISHED"}
    painted["hips"] = painted["hips"][4:]
    assert mesh["hps_set_counts"].to_dict() == {n: len(ids) for n, ids in painted.items()}

    path = tmp_path / "sets.json"
    settings.vertex_sets_path = str(path)
    assert bpy.ops.hps.export_vertex_sets() == {"FINISHED"}
    loaded = load_vertex_sets(path, "anny", anny_body.num_vertices)
    assert all(np.array_equal(loaded[n], painted[n]) for n in VERTEX_SET_NAMES)

    # Select shows exactly a set.
    settings.vertex_set = "left_toe"
    assert bpy.ops.hps.select_vertex_set() == {"FINISHED"}
    mesh.update_from_editmode()
    sel = np.zeros(len(mesh.data.vertices), dtype=bool)
    mesh.data.vertices.foreach_get("select", sel)
    assert np.array_equal(np.flatnonzero(sel), painted["left_toe"])

    # Into a fresh body, from the file.
    bpy.ops.object.mode_set(mode="OBJECT")
    _, other = _add_body(bpy)
    assert bpy.ops.hps.import_vertex_sets() == {"FINISHED"}
    assert all(np.array_equal(_members(other)[n], painted[n]) for n in VERTEX_SET_NAMES)


def test_bad_vertex_set_files_and_empty_sets_are_refused(blender, tmp_path):
    bpy = blender
    _, mesh = _add_body(bpy)
    settings = bpy.context.scene.hps
    before = _members(mesh)
    wrong = tmp_path / "wrong.json"
    wrong.write_text(
        json.dumps({"body_model": "smpl", "vertex_count": 6890, "sets": {n: [1, 2] for n in VERTEX_SET_NAMES}})
    )
    settings.vertex_sets_path = str(wrong)
    # An operator's error report reaches a Python caller as a RuntimeError with its text.
    with pytest.raises(RuntimeError, match="wrong.json: vertex sets are for body model 'smpl'"):
        bpy.ops.hps.import_vertex_sets()
    (tmp_path / "broken.json").write_text("{not json")
    settings.vertex_sets_path = str(tmp_path / "broken.json")
    with pytest.raises(RuntimeError, match="broken.json: not valid JSON"):
        bpy.ops.hps.import_vertex_sets()
    assert all(np.array_equal(_members(mesh)[n], before[n]) for n in VERTEX_SET_NAMES)

    _enter_edit_mode_with_selection(bpy, mesh, [])
    settings.vertex_set = "hips"
    assert bpy.ops.hps.clear_vertex_set() == {"FINISHED"}
    out = tmp_path / "out.json"
    settings.vertex_sets_path = str(out)
    with pytest.raises(RuntimeError, match="empty contact sets: hips"):
        bpy.ops.hps.export_vertex_sets()
    assert not out.exists()


def test_painting_needs_edit_mode_on_an_hps_body(blender):
    bpy = blender
    _add_body(bpy)
    assert not bpy.ops.hps.assign_vertex_set.poll()
    with pytest.raises(RuntimeError):
        bpy.ops.hps.assign_vertex_set()


def test_settings_and_the_body_survive_save_and_reload(blender, tmp_path):
    bpy = blender
    arm, _ = _add_body(bpy)
    arm_name = arm.name
    settings = bpy.context.scene.hps
    settings.capture_dir = "/data/capture_07"
    settings.result_source = "camera_only"
    settings.render_width, settings.render_split = 1280, True
    settings.vertex_set = "right_toe"
    path = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.read_homefile(use_empty=True)
    assert bpy.context.scene.hps.capture_dir == ""
    bpy.ops.wm.open_mainfile(filepath=str(path))
    s = bpy.context.scene.hps
    assert (s.capture_dir, s.result_source, s.render_width, s.render_split, s.vertex_set) == (
        "/data/capture_07",
        "camera_only",
        1280,
        True,
        "right_toe",
    )
    assert s.body_object is not None and s.body_object.name == arm_name


@pytest.mark.slow
def test_the_fit_uses_exactly_the_painted_sets(blender, fitted_capture, anny_body, tmp_path):
    """Paint, save the JSON, fit with body.vertex_sets pointing at it: the fit's record of its
    contact sets is the painted one."""
    import shutil

    from hps_core.stages.fit import vertex_sets_digest

    bpy = blender
    cap, _, _ = fitted_capture
    clone = tmp_path / "capture"
    shutil.copytree(cap, clone, ignore=shutil.ignore_patterns("fit", "result.*", ".result*"))
    _, mesh = _add_body(bpy)
    rng = np.random.default_rng(5)
    painted = {}
    for name in VERTEX_SET_NAMES:
        # Each set moved a little: the shipped set plus a few random vertices.
        painted[name] = np.union1d(anny_body.vertex_sets[name], rng.choice(anny_body.num_vertices, 3, replace=False))
        _enter_edit_mode_with_selection(bpy, mesh, painted[name])
        bpy.context.scene.hps.vertex_set = name
        assert bpy.ops.hps.assign_vertex_set() == {"FINISHED"}
    path = tmp_path / "painted.json"
    bpy.context.scene.hps.vertex_sets_path = str(path)
    assert bpy.ops.hps.export_vertex_sets() == {"FINISHED"}
    result = run_hps(
        "fit", str(clone), "--algorithm", "main", "--set", "fit.steps=3", "--set", f"body.vertex_sets={path}"
    )
    assert result.returncode == 0, result.stderr
    record = json.loads((clone / "work" / "result.json").read_text())["vertex_sets"]
    assert record["source"] == str(path)
    assert record["counts"] == {n: len(painted[n]) for n in VERTEX_SET_NAMES}
    assert record["digest"] == vertex_sets_digest(painted)
    assert record["digest"] != vertex_sets_digest(anny_body.vertex_sets)
