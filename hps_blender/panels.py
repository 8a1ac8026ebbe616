"""The "HPS" tab in the 3D viewport's sidebar: Scene, Body & contacts, Results, Render."""

from __future__ import annotations

import bpy

from .properties import VERTEX_SET_NAMES


def redraw_ui() -> None:
    """Redraw every area (a background job's progress changed); nothing without a window."""
    wm = bpy.context.window_manager
    if wm is None:
        return
    for window in wm.windows:
        for area in window.screen.areas:
            area.tag_redraw()


def body_mesh(armature):
    """The skinned mesh of an HPS body armature (its child with an HPS vertex count)."""
    if armature is None:
        return None
    for child in armature.children:
        if child.type == "MESH" and "hps_vertex_count" in child:
            return child
    return None


class HPS_PT_main(bpy.types.Panel):
    bl_idname = "HPS_PT_main"
    bl_label = "HPS"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "HPS"

    def draw(self, context):
        self.layout.prop(context.scene.hps, "capture_dir")


class _Section:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "HPS"
    bl_parent_id = "HPS_PT_main"


class HPS_PT_scene(_Section, bpy.types.Panel):
    bl_idname = "HPS_PT_scene"
    bl_label = "Scene"

    def draw(self, context):
        s, layout = context.scene.hps, self.layout
        col = layout.column(align=True)
        col.prop(s, "import_scan")
        sub = col.column(align=True)
        sub.enabled = s.import_scan
        sub.prop(s, "scan_path")
        sub.prop(s, "point_radius")
        sub.prop(s, "max_points")
        col.prop(s, "import_mesh")
        sub = col.column()
        sub.enabled = s.import_mesh
        sub.prop(s, "mesh_path")
        col.prop(s, "import_database")
        layout.operator("hps.import_scene", icon="IMPORT")


class HPS_PT_body(_Section, bpy.types.Panel):
    bl_idname = "HPS_PT_body"
    bl_label = "Body & contacts"

    def draw(self, context):
        s, layout = context.scene.hps, self.layout
        layout.prop(s, "body_model")
        if s.body_model == "smpl":
            layout.prop(s, "smpl_file")
        layout.operator("hps.add_body", icon="ARMATURE_DATA")
        layout.prop(s, "body_object")
        mesh = body_mesh(s.body_object)
        if mesh is None:
            layout.label(text="No HPS body: add one", icon="INFO")
            return
        box = layout.box()
        counts = mesh.get("hps_set_counts", {})
        grid = box.grid_flow(columns=2, even_columns=True)
        for name in VERTEX_SET_NAMES:
            grid.label(text=name)
            grid.label(text=str(counts.get(name, 0)))
        box.prop(s, "vertex_set")
        row = box.row(align=True)
        row.enabled = context.mode == "EDIT_MESH"
        row.operator("hps.assign_vertex_set", text="Assign")
        row.operator("hps.remove_vertex_set", text="Remove")
        row.operator("hps.clear_vertex_set", text="Clear")
        row.operator("hps.select_vertex_set", text="Select")
        if context.mode != "EDIT_MESH":
            box.label(text="Edit Mode on the body mesh to paint", icon="EDITMODE_HLT")
        box.prop(s, "vertex_sets_path")
        row = box.row(align=True)
        row.operator("hps.import_vertex_sets", text="Load JSON", icon="IMPORT")
        row.operator("hps.export_vertex_sets", text="Save JSON", icon="EXPORT")


class HPS_PT_results(_Section, bpy.types.Panel):
    bl_idname = "HPS_PT_results"
    bl_label = "Results"

    def draw(self, context):
        s, layout = context.scene.hps, self.layout
        layout.prop(s, "result_source")
        layout.prop(s, "result_path")
        layout.operator("hps.import_result", icon="ANIM")
        layout.separator()
        layout.prop(s, "fit_algorithm")
        running = bool(s.fit_status) and s.fit_status.startswith("running")
        if running:
            layout.progress(factor=s.fit_progress, text=s.fit_status)
            layout.operator("hps.cancel_fit", icon="CANCEL")
        else:
            layout.operator("hps.run_fit", icon="PLAY")
            if s.fit_status:
                layout.label(text=s.fit_status)


class HPS_PT_render(_Section, bpy.types.Panel):
    bl_idname = "HPS_PT_render"
    bl_label = "Render"

    def draw(self, context):
        s, layout = context.scene.hps, self.layout
        layout.prop(s, "render_out")
        row = layout.row(align=True)
        row.prop(s, "render_width")
        row.prop(s, "render_height")
        layout.prop(s, "render_engine")
        row = layout.row(align=True)
        row.prop(s, "render_first")
        row.prop(s, "render_last")
        layout.prop(s, "render_split")
        layout.prop(s, "render_audio")
        if s.render_status.startswith("running"):
            layout.progress(factor=s.render_progress, text=s.render_status)
            layout.operator("hps.cancel_render", icon="CANCEL")
        else:
            layout.operator("hps.render_video", icon="RENDER_ANIMATION")
            if s.render_status:
                layout.label(text=s.render_status)


CLASSES = (HPS_PT_main, HPS_PT_scene, HPS_PT_body, HPS_PT_results, HPS_PT_render)
