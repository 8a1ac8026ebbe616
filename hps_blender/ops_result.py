"""Import a result (``work/result.npz``, a baseline, or the ground truth) as animation."""

from __future__ import annotations

import bpy


def camera_entry(capture):
    """The head camera's camera.json entry: the calibrated one, else the ground truth's."""
    from hps_core.outputs import capture_camera

    data, _ = capture_camera(capture)
    if isinstance(data, dict) and {"model", "width", "height", "params"} <= set(data):
        return data
    return None  # no camera file: the head camera keeps Blender's default lens


def import_result(context, settings):
    """Load the panel's result and show it on the panel's body (a new one when it has none
    or one of another body model). Returns (armature, playback, created objects)."""
    import time
    from pathlib import Path

    from hps_core.errors import InputError
    from hps_core.render.playback import load_playback, trajectories

    from .animation import import_playback
    from .ops_body import load_model
    from .panels import body_mesh
    from .rig import build_body

    path = Path(bpy.path.abspath(settings.result_path)) if settings.result_path else None
    if settings.capture_dir:
        capture = Path(bpy.path.abspath(settings.capture_dir))
    elif path is not None:
        capture = path.parent.parent if path.parent.name in ("work", "gt") else path.parent
    else:
        raise InputError("capture", "set the capture folder (or a result file) first")
    if not capture.is_dir():
        raise InputError(capture, "capture folder does not exist")
    t0 = time.perf_counter()
    model = load_model(settings)
    playback = load_playback(capture, model, settings.result_source, path)
    tracks = trajectories(capture, playback.frames, playback.first_frame)
    if context.mode != "OBJECT":
        bpy.ops.object.mode_set(mode="OBJECT")
    arm = settings.body_object
    if arm is None or arm.type != "ARMATURE" or arm.get("hps_body_model") != model.name or body_mesh(arm) is None:
        arm = build_body(model, name=f"HPS_body_{model.name}")
        settings.body_object = arm
    created = import_playback(playback, arm, tracks, camera_entry(capture), context.scene)
    context.scene.frame_set(context.scene.frame_start)
    return arm, playback, created, time.perf_counter() - t0


class HPS_OT_import_result(bpy.types.Operator):
    """Animate the body with a result (HPS fit, IMU only, camera only, or the ground truth),
    with the head camera and the IMU, camera and fit trajectories"""

    bl_idname = "hps.import_result"
    bl_label = "Import Result"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        from .ops_body import _errors

        settings = context.scene.hps
        try:
            arm, playback, created, seconds = import_result(context, settings)
        except _errors() as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report(
            {"INFO"},
            f"{playback.source}: {playback.frames} frames at {playback.fps:.3f} fps on "
            f"{arm.name} in {seconds:.1f} s ({', '.join(created) or 'body only'})",
        )
        return {"FINISHED"}


CLASSES = (HPS_OT_import_result,)
