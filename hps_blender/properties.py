"""The extension's settings: one PropertyGroup on the scene (``scene.hps``), saved with
the .blend file."""

from __future__ import annotations

import bpy

# The contact sets of hps_core.body.skeleton.VERTEX_SET_NAMES (kept literal here: the
# registration must not import the core).
VERTEX_SET_NAMES = ("left_heel", "left_toe", "right_heel", "right_toe", "hips")


def addon_package() -> str:
    """The add-on's module name: ``hps_blender`` from a checkout, ``bl_ext.<repo>.hps``
    once installed as an extension (whose top-level ``__init__.py`` registers this
    package, ``bl_ext.<repo>.hps.hps_blender``)."""
    parent, _, leaf = __package__.rpartition(".")
    return parent if parent and leaf == "hps_blender" else __package__


class HPS_PG_settings(bpy.types.PropertyGroup):
    # -- Scene
    capture_dir: bpy.props.StringProperty(
        name="Capture",
        subtype="DIR_PATH",
        description="capture folder (scene/, sensors/, work/); the default source of every file below",
    )
    scan_path: bpy.props.StringProperty(
        name="Scan", subtype="FILE_PATH", description="the scan's PLY point cloud (default: CAPTURE/scene/scan.ply)"
    )
    mesh_path: bpy.props.StringProperty(
        name="Mesh",
        subtype="FILE_PATH",
        description="optional scene mesh, GLB/GLTF, PLY or OBJ (default: CAPTURE/scene/mesh.*)",
    )
    import_scan: bpy.props.BoolProperty(name="Scan points", default=True)
    import_mesh: bpy.props.BoolProperty(name="Scene mesh", default=True)
    import_database: bpy.props.BoolProperty(
        name="Database cameras",
        default=False,
        description="the database photos' camera poses (scene/database/poses.json)",
    )
    point_radius: bpy.props.FloatProperty(
        name="Point radius", default=0.006, min=0.0005, max=0.2, unit="LENGTH", subtype="DISTANCE"
    )
    max_points: bpy.props.IntProperty(
        name="Max points",
        default=0,
        min=0,
        description="show at most this many scan points, an even subsample (0: all)",
    )

    # -- Body & contacts
    body_model: bpy.props.EnumProperty(
        name="Body model",
        items=[
            ("anny", "Anny", "the free default body model"),
            ("smpl", "SMPL", "your own SMPL model file (.pkl or .npz)"),
        ],
        default="anny",
    )
    smpl_file: bpy.props.StringProperty(name="SMPL file", subtype="FILE_PATH")
    body_object: bpy.props.PointerProperty(
        name="Body", type=bpy.types.Object, description="the HPS body armature the panel works on"
    )
    vertex_set: bpy.props.EnumProperty(
        name="Set",
        items=[(n, n.replace("_", " ").title(), f"the {n} contact set") for n in VERTEX_SET_NAMES],
        default="left_heel",
    )
    vertex_sets_path: bpy.props.StringProperty(
        name="Vertex sets", subtype="FILE_PATH", description="vertex-set JSON (the format of hps_core.body.vertex_sets)"
    )

    # -- Results
    result_source: bpy.props.EnumProperty(
        name="Motion",
        items=[
            ("fit", "HPS fit", "work/result.npz"),
            ("imu_only", "IMU only", "the IMU motion aligned once at the start (work/init.npz)"),
            ("camera_only", "Camera only", "the camera-only initialization (work/init.npz)"),
            ("gt", "Ground truth", "gt/motion.npz (synthetic captures, RGB-D rigs)"),
        ],
        default="fit",
    )
    result_path: bpy.props.StringProperty(
        name="Result", subtype="FILE_PATH", description="a result .npz (default: from the capture's work/)"
    )
    fit_algorithm: bpy.props.EnumProperty(
        name="Algorithm",
        items=[
            ("modified", "Modified", "with the interpenetration term"),
            ("main", "Main", "the main paper's energies"),
        ],
        default="modified",
    )
    fit_status: bpy.props.StringProperty(name="Fit status", options={"SKIP_SAVE"})
    fit_progress: bpy.props.FloatProperty(
        name="Fit progress", min=0.0, max=1.0, subtype="FACTOR", options={"SKIP_SAVE"}
    )

    # -- Render
    render_out: bpy.props.StringProperty(
        name="Output", subtype="FILE_PATH", default="//hps_result.mp4", description="the MP4 to write"
    )
    render_width: bpy.props.IntProperty(name="Width", default=640, min=16, max=7680)
    render_height: bpy.props.IntProperty(name="Height", default=360, min=16, max=4320)
    render_engine: bpy.props.EnumProperty(
        name="Engine",
        items=[
            ("BLENDER_WORKBENCH", "Workbench", "fast, no GPU needed (default)"),
            ("BLENDER_EEVEE", "EEVEE", "needs a GPU to be fast"),
            ("CYCLES", "Cycles", "path traced; about 1 s per frame on a CPU"),
        ],
        default="BLENDER_WORKBENCH",
    )
    render_split: bpy.props.BoolProperty(
        name="Split screen",
        default=False,
        description="beside the follow camera: the head-camera video and the scan seen from the estimated camera",
    )
    render_audio: bpy.props.BoolProperty(
        name="Audio", default=True, description="mux the head-camera video's sound into the MP4"
    )
    render_status: bpy.props.StringProperty(name="Render status", options={"SKIP_SAVE"})
    render_progress: bpy.props.FloatProperty(
        name="Render progress", min=0.0, max=1.0, subtype="FACTOR", options={"SKIP_SAVE"}
    )
    render_first: bpy.props.IntProperty(name="First frame", default=0, min=0)
    render_last: bpy.props.IntProperty(name="Last frame", default=-1, min=-1, description="-1: the last frame")


CLASSES = (HPS_PG_settings,)


def register_properties():
    bpy.types.Scene.hps = bpy.props.PointerProperty(type=HPS_PG_settings)


def unregister_properties():
    del bpy.types.Scene.hps
