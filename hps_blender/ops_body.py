"""Body operators: add the body model as a rigged mesh, paint its contact vertex sets in
Edit Mode, and load / save them as the vertex-set JSON that hps_core reads."""

from __future__ import annotations

import bpy

from .panels import body_mesh
from .properties import VERTEX_SET_NAMES


def _report_failure(op, exc) -> set:
    op.report({"ERROR"}, str(exc))
    return {"CANCELLED"}


def body_config(settings):
    """The capture's [body] section (the one a fit of it uses), with the panel's model choice."""
    from dataclasses import replace
    from pathlib import Path

    from hps_core.config import BodySection, load_config

    body = BodySection()
    if settings.capture_dir:
        toml = Path(bpy.path.abspath(settings.capture_dir)) / "capture.toml"
        body = load_config(toml if toml.exists() else None).body
    smpl = bpy.path.abspath(settings.smpl_file) if settings.smpl_file else body.smpl_file
    sets = body.vertex_sets
    if settings.vertex_sets_path and Path(bpy.path.abspath(settings.vertex_sets_path)).exists():
        sets = bpy.path.abspath(settings.vertex_sets_path)  # not yet saved: the shipped sets
    return replace(body, model=settings.body_model, smpl_file=smpl, vertex_sets=sets)


def load_model(settings):
    from hps_core.body import load_body_model

    return load_body_model(body_config(settings))


def _errors():
    from hps_core.errors import InputError

    return (InputError, OSError, ValueError)


class HPS_OT_add_body(bpy.types.Operator):
    """Add the body model (Anny, or your SMPL file) as a mesh rigged to the 24 joints, with
    its contact vertex sets as vertex groups"""

    bl_idname = "hps.add_body"
    bl_label = "Add Body"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        settings = context.scene.hps
        try:
            model = load_model(settings)
            from .rig import build_body

            if context.mode != "OBJECT":
                bpy.ops.object.mode_set(mode="OBJECT")
            arm = build_body(model, name=f"HPS_body_{model.name}")
        except _errors() as exc:
            return _report_failure(self, exc)
        settings.body_object = arm
        self.report({"INFO"}, f"added {model.name} body: {model.num_vertices} vertices, 24 joints")
        return {"FINISHED"}


def _edit_body(context):
    """The HPS body mesh in Edit Mode that a painting operator works on, or None."""
    obj = context.edit_object
    if obj is not None and obj.type == "MESH" and "hps_vertex_count" in obj:
        return obj
    return None


class _EditModeSetOperator:
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return _edit_body(context) is not None

    def run(self, obj, name, selected):
        raise NotImplementedError

    def execute(self, context):
        import numpy as np

        obj = _edit_body(context)
        if obj is None:
            self.report({"ERROR"}, "enter Edit Mode on an HPS body mesh first")
            return {"CANCELLED"}
        name = context.scene.hps.vertex_set if self.set_name == "PANEL" else self.set_name
        # The edit mesh's selection, read in bulk from the mesh; the groups are written in
        # Object Mode with one VertexGroup call each.
        obj.update_from_editmode()
        mesh = obj.data
        selected = np.zeros(len(mesh.vertices), dtype=bool)
        mesh.vertices.foreach_get("select", selected)
        bpy.ops.object.mode_set(mode="OBJECT")
        try:
            message = self.run(obj, name, np.flatnonzero(selected))
            from .rig import update_set_counts

            update_set_counts(obj)
        finally:
            bpy.ops.object.mode_set(mode="EDIT")
        self.report({"INFO"}, message)
        return {"FINISHED"}


def _set_group(obj, name):
    group = obj.vertex_groups.get(name)
    return group if group is not None else obj.vertex_groups.new(name=name)


_SET_ITEMS = [("PANEL", "Panel's set", "the set chosen in the panel")] + [(n, n, "") for n in VERTEX_SET_NAMES]


class HPS_OT_assign_vertex_set(_EditModeSetOperator, bpy.types.Operator):
    """Add the selected vertices to the contact set"""

    bl_idname = "hps.assign_vertex_set"
    bl_label = "Assign to Contact Set"
    set_name: bpy.props.EnumProperty(name="Set", items=_SET_ITEMS)

    def run(self, obj, name, selected):
        if len(selected) == 0:
            return f"no vertices selected: {name} unchanged"
        _set_group(obj, name).add(selected.tolist(), 1.0, "REPLACE")
        return f"{len(selected)} vertices assigned to {name}"


class HPS_OT_remove_vertex_set(_EditModeSetOperator, bpy.types.Operator):
    """Take the selected vertices out of the contact set"""

    bl_idname = "hps.remove_vertex_set"
    bl_label = "Remove from Contact Set"
    set_name: bpy.props.EnumProperty(name="Set", items=_SET_ITEMS)

    def run(self, obj, name, selected):
        _set_group(obj, name).remove(selected.tolist())
        return f"{len(selected)} vertices removed from {name}"


class HPS_OT_clear_vertex_set(_EditModeSetOperator, bpy.types.Operator):
    """Empty the contact set"""

    bl_idname = "hps.clear_vertex_set"
    bl_label = "Clear Contact Set"
    set_name: bpy.props.EnumProperty(name="Set", items=_SET_ITEMS)

    def run(self, obj, name, selected):
        group = obj.vertex_groups.get(name)
        if group is not None:
            obj.vertex_groups.remove(group)
        obj.vertex_groups.new(name=name)
        return f"{name} cleared"


class HPS_OT_select_vertex_set(_EditModeSetOperator, bpy.types.Operator):
    """Select the vertices of the contact set (and nothing else)"""

    bl_idname = "hps.select_vertex_set"
    bl_label = "Select Contact Set"
    set_name: bpy.props.EnumProperty(name="Set", items=_SET_ITEMS)

    def run(self, obj, name, selected):
        import numpy as np

        from .rig import group_members

        ids = group_members(obj, [name])[name]
        mask = np.zeros(len(obj.data.vertices), dtype=bool)
        mask[ids] = True
        obj.data.vertices.foreach_set("select", mask)
        return f"{len(ids)} vertices of {name} selected"


def _body_and_json(op, context):
    """(HPS body mesh, vertex-set JSON path) a load / save operator works on: the mesh in
    Edit Mode, else the panel's body; the operator's file, else the panel's. None, with
    the report made, when either is missing."""
    obj = context.edit_object
    if obj is None or "hps_vertex_count" not in obj:
        obj = body_mesh(context.scene.hps.body_object)
    path = op.filepath or context.scene.hps.vertex_sets_path
    if obj is None:
        op.report({"ERROR"}, "no HPS body: add one first")
        return None
    if not path:
        op.report({"ERROR"}, "set the vertex-set JSON path first")
        return None
    return obj, bpy.path.abspath(path)


class HPS_OT_export_vertex_sets(bpy.types.Operator):
    """Save the body's contact sets as a vertex-set JSON (the file body.vertex_sets of a
    capture's config points at)"""

    bl_idname = "hps.export_vertex_sets"
    bl_label = "Save Vertex Sets"
    bl_options = {"REGISTER"}
    filepath: bpy.props.StringProperty(subtype="FILE_PATH", options={"SKIP_SAVE"})

    def execute(self, context):
        settings = context.scene.hps
        target = _body_and_json(self, context)
        if target is None:
            return {"CANCELLED"}
        obj, path = target
        if obj.mode == "EDIT":
            obj.update_from_editmode()
        from .rig import group_members

        sets = group_members(obj, VERTEX_SET_NAMES)
        empty = [n for n, ids in sets.items() if len(ids) == 0]
        if empty:
            self.report({"ERROR"}, f"empty contact sets: {', '.join(empty)} (the fit needs all five)")
            return {"CANCELLED"}
        try:
            from pathlib import Path

            from hps_core.body.vertex_sets import save_vertex_sets

            save_vertex_sets(Path(path), sets, obj["hps_body_model"], int(obj["hps_vertex_count"]))
        except _errors() as exc:
            return _report_failure(self, exc)
        settings.vertex_sets_path = path
        self.report({"INFO"}, f"saved {path}: " + ", ".join(f"{n} {len(ids)}" for n, ids in sets.items()))
        return {"FINISHED"}


class HPS_OT_import_vertex_sets(bpy.types.Operator):
    """Load contact sets from a vertex-set JSON into the body's vertex groups"""

    bl_idname = "hps.import_vertex_sets"
    bl_label = "Load Vertex Sets"
    bl_options = {"REGISTER", "UNDO"}
    filepath: bpy.props.StringProperty(subtype="FILE_PATH", options={"SKIP_SAVE"})

    def execute(self, context):
        settings = context.scene.hps
        target = _body_and_json(self, context)
        if target is None:
            return {"CANCELLED"}
        obj, path = target
        try:
            from pathlib import Path

            from hps_core.body.vertex_sets import load_vertex_sets

            sets = load_vertex_sets(Path(path), obj["hps_body_model"], int(obj["hps_vertex_count"]))
        except _errors() as exc:
            return _report_failure(self, exc)
        was_edit = obj.mode == "EDIT"
        if was_edit:
            bpy.ops.object.mode_set(mode="OBJECT")
        from .rig import write_vertex_sets

        write_vertex_sets(obj, sets)
        if was_edit:
            bpy.ops.object.mode_set(mode="EDIT")
        settings.vertex_sets_path = path
        self.report({"INFO"}, f"loaded {path}")
        return {"FINISHED"}


CLASSES = (
    HPS_OT_add_body,
    HPS_OT_assign_vertex_set,
    HPS_OT_remove_vertex_set,
    HPS_OT_clear_vertex_set,
    HPS_OT_select_vertex_set,
    HPS_OT_export_vertex_sets,
    HPS_OT_import_vertex_sets,
)
