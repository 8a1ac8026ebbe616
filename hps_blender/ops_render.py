"""Operators: render the capture's result video in the background, and cancel it.

The renderer (``hps_blender.video``) starts from an empty Blender file, so it never runs
in the artist's session: ``hps.render_video`` starts ``hps render CAPTURE --out ...`` in a
background process (:class:`hps_blender.jobs.RenderJob`) with the Render section's
settings, and a ``bpy.app.timers`` function (:func:`poll_render_job`) polls it every half
second, showing its progress in the status bar and in ``scene.hps.render_status`` /
``render_progress`` (the Render section). Timers do not run in a background
bpy-module process: there, call :func:`poll_render_job` until it returns None.
"""

from __future__ import annotations

import bpy

from .panels import redraw_ui

POLL_S = 0.5
ENGINE_NAMES = {"BLENDER_WORKBENCH": "workbench", "BLENDER_EEVEE": "eevee", "CYCLES": "cycles"}
_state = {"job": None, "scene": None}  # the RenderJob and the name of the scene it reports to


def current_job():
    """The RenderJob being run, or None."""
    return _state["job"]


def render_request(settings, blend_path: str = ""):
    """(capture folder, output MP4, ``hps render`` arguments) of the Render settings
    ``settings`` (``scene.hps``), checked: InputError naming the file and problem."""
    from pathlib import Path

    from hps_core.errors import InputError
    from hps_core.outputs import SOURCE_FILES, check_mp4, render_output

    if not settings.capture_dir.strip():
        raise InputError("Capture", "no capture folder set (HPS panel > Capture)")
    capture = Path(bpy.path.abspath(settings.capture_dir)).expanduser().resolve()
    if not capture.is_dir():
        raise InputError(capture, "capture folder does not exist")
    source = settings.result_source
    motion = capture / SOURCE_FILES[source][0]  # what `hps render --source` reads
    if not motion.exists():
        raise InputError(motion, f"no {source} motion here (run the fit first)")
    if not any((capture / "scene").glob("mesh.*")) and not (capture / "scene" / "scan.ply").exists():
        raise InputError(capture / "scene", "no scene to render: neither scene/mesh.* nor scene/scan.ply")
    out_text = settings.render_out.strip()
    if not out_text or (out_text.startswith("//") and not blend_path):
        out = render_output(capture, source)  # "//" means beside the .blend file: there is none yet
    else:
        out = Path(bpy.path.abspath(out_text)).expanduser()
    out = check_mp4(out).resolve()
    width, height = settings.render_width, settings.render_height
    if width % 2 or height % 2:
        raise InputError("Render size", f"{width}x{height}: H.264 needs even sizes")
    if settings.render_last >= 0 and settings.render_last < settings.render_first:
        raise InputError("Frames", f"the frame range {settings.render_first}..{settings.render_last} is empty")
    args = [
        "render",
        str(capture),
        "--out",
        str(out),
        "--source",
        source,
        "--width",
        str(width),
        "--height",
        str(height),
        "--engine",
        ENGINE_NAMES.get(settings.render_engine, "workbench"),
        "--first",
        str(settings.render_first),
        "--last",
        str(settings.render_last),
    ]
    if settings.body_model == "smpl":  # the panel's choice; otherwise capture.toml's body model
        args += ["--set", "body.model=smpl", "--set", f"body.smpl_file={bpy.path.abspath(settings.smpl_file)}"]
    if settings.render_split:
        args.append("--split")
    if not settings.render_audio:
        args.append("--no-audio")
    return capture, out, args


def _show(scene, text: str | None, progress: float | None = None) -> None:
    """The job's state in the status bar and, where the properties exist, on the scene."""
    settings = getattr(scene, "hps", None) if scene is not None else None
    if settings is not None:
        settings.render_status = text or ""
        if progress is not None:
            settings.render_progress = progress
    workspace = getattr(bpy.context, "workspace", None)
    if workspace is not None:
        workspace.status_text_set(f"HPS render: {text}" if text else None)
    redraw_ui()


def poll_render_job():
    """Poll the running render and show its state; the timer's next interval (None when
    there is nothing left to poll)."""
    job = _state["job"]
    if job is None:
        return None
    scene = bpy.data.scenes.get(_state["scene"] or "")
    status = job.poll()
    if status == "running":
        _show(scene, f"running: {job.message} ({100 * job.progress:.0f}%)", job.progress)
        return POLL_S
    _state["job"] = None
    text = {"done": f"done: {job.message}", "cancelled": "cancelled", "failed": f"failed: {job.message}"}.get(
        status, status
    )
    print(f"HPS render {text} (log: {job.log_path})")
    _show(scene, None, job.progress)
    if scene is not None:
        scene.hps.render_status = text
    return None


def stop_all_jobs() -> None:
    """Cancel a running render and stop polling (on unregister)."""
    job = _state["job"]
    if job is not None:
        job.cancel(wait=True)
        _state["job"] = None
    if bpy.app.timers.is_registered(poll_render_job):
        bpy.app.timers.unregister(poll_render_job)


class HPS_OT_render_video(bpy.types.Operator):
    bl_idname = "hps.render_video"
    bl_label = "Render video"
    bl_description = (
        "Render the capture's result to an MP4 in the background (hps render): follow camera, "
        "optionally the split screen with the head-camera view"
    )
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        from .preferences import engine_poll

        return engine_poll(cls)

    def execute(self, context):
        from .preferences import EngineMissing, hps_command

        try:
            command = hps_command()
        except EngineMissing as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        from hps_core.errors import InputError

        from .jobs import RenderJob

        if _state["job"] is not None:
            self.report({"ERROR"}, f"a render is already running ({_state['job'].out}): cancel it first")
            return {"CANCELLED"}
        try:
            capture, out, args = render_request(context.scene.hps, bpy.data.filepath)
        except InputError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        from hps_core.outputs import log_file

        log_path = log_file(capture, f"render_{context.scene.hps.result_source}")
        try:
            job = RenderJob([*command, *args], log_path, out).start()
        except OSError as exc:
            self.report({"ERROR"}, f"{command[0]}: cannot start hps render: {exc}")
            return {"CANCELLED"}
        _state["job"], _state["scene"] = job, context.scene.name
        _show(context.scene, "starting", 0.0)
        if not bpy.app.timers.is_registered(poll_render_job):
            bpy.app.timers.register(poll_render_job, first_interval=POLL_S)
        self.report({"INFO"}, f"rendering {out} in the background (log: {log_path})")
        return {"FINISHED"}


class HPS_OT_cancel_render(bpy.types.Operator):
    bl_idname = "hps.cancel_render"
    bl_label = "Cancel render"
    bl_description = "Stop the background render (nothing is written)"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        job = _state["job"]
        if job is None:
            self.report({"ERROR"}, "no render is running")
            return {"CANCELLED"}
        job.cancel()  # the timer sees it end
        self.report({"INFO"}, "cancelling the render")
        return {"FINISHED"}


CLASSES = (HPS_OT_render_video, HPS_OT_cancel_render)
