"""Operators: run ``hps fit`` on the capture in the background, and cancel it.

One fit at a time. A ``bpy.app.timers`` function (:func:`poll_jobs`) polls the job every
half second, writes ``scene.hps.fit_status`` ("running: window 3/19", then "done: ...",
"failed: FILE: PROBLEM" or "cancelled: ...") and ``fit_progress``, redraws the UI, and
imports the result with ``hps.import_result`` when the fit is done. Timers do not run in a
background bpy-module process: there, call :func:`poll_jobs` directly until it returns None.
"""

from __future__ import annotations

import bpy

from .panels import redraw_ui

POLL_S = 0.5
_state = {"job": None, "scene": None}  # the FitJob and the name of the scene it reports to


def current_job():
    """The FitJob being run, or None."""
    return _state["job"]


def _import_result(scene, job) -> str:
    """Import the fitted result with ``hps.import_result`` (if that operator exists); what
    to add to the status ("" when it worked)."""
    if "import_result" not in dir(bpy.ops.hps):
        return ""
    op = bpy.ops.hps.import_result
    kwargs = {}
    try:
        if "filepath" in op.get_rna_type().properties.keys():
            from hps_core.outputs import fit_result

            kwargs["filepath"] = str(fit_result(job.capture, job.algorithm))
    except KeyError:
        return ""
    override = {"scene": scene}
    window = next((w for w in bpy.context.window_manager.windows if w.scene == scene), None)
    if window is not None:
        override["window"] = window
    try:
        with bpy.context.temp_override(**override):
            result = op(**kwargs)
    except RuntimeError as exc:  # the operator's error report
        problem = str(exc).strip().removeprefix("Error:").strip()
        print(f"HPS: the fit finished, importing its result failed: {problem}")
        return f"; importing the result failed: {problem}"
    if "FINISHED" not in result:
        return "; the result was not imported"
    return ""


def poll_jobs():
    """Poll the running fit and show its state on its scene; the timer's next interval
    (seconds), or None once the fit has ended (the timer then stops)."""
    job = _state["job"]
    if job is None:
        return None
    status = job.poll()
    scene = bpy.data.scenes.get(_state["scene"] or "")
    if scene is not None:
        scene.hps.fit_status = job.describe()
        scene.hps.fit_progress = job.progress
    if status == "running":
        redraw_ui()
        return POLL_S
    _state["job"] = None
    if status == "done" and scene is not None:
        note = _import_result(scene, job)
        if note:
            scene.hps.fit_status = job.describe() + note
    redraw_ui()
    return None


def stop_all_jobs() -> None:
    """Cancel a running fit (waiting for it to end) and stop the timer: for unregister."""
    job = _state["job"]
    if job is not None:
        job.cancel(wait=True)
    _state.update(job=None, scene=None)
    if bpy.app.timers.is_registered(poll_jobs):
        bpy.app.timers.unregister(poll_jobs)


class HPS_OT_run_fit(bpy.types.Operator):
    """Run `hps fit` on the capture in the background; the result is imported when it is done"""

    bl_idname = "hps.run_fit"
    bl_label = "Run fit"
    bl_options = {"REGISTER", "UNDO"}

    steps: bpy.props.IntProperty(
        name="Steps", default=0, min=0, description="Adam steps per window (0: the capture's config, 300 by default)"
    )

    @classmethod
    def poll(cls, context):
        from .preferences import engine_poll

        return engine_poll(cls)

    def execute(self, context):
        import os

        from .jobs import FitJob
        from .preferences import EngineMissing, hps_command

        s = context.scene.hps
        job = _state["job"]
        if job is not None and job.poll() == "running":
            self.report({"ERROR"}, f"a fit is already running on {job.capture} (cancel it first)")
            return {"CANCELLED"}
        if not s.capture_dir.strip():
            self.report({"ERROR"}, "set the Capture folder first")
            return {"CANCELLED"}
        capture = bpy.path.abspath(s.capture_dir.strip())
        if not os.path.isdir(capture):
            self.report({"ERROR"}, f"{capture}: capture folder does not exist")
            return {"CANCELLED"}
        try:
            command = hps_command()
        except EngineMissing as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        extra = ["--steps", str(self.steps)] if self.steps else []
        sets = bpy.path.abspath(s.vertex_sets_path) if s.vertex_sets_path else ""
        if sets and os.path.isfile(sets):
            extra += ["--set", f"body.vertex_sets={sets}"]  # the sets painted in the panel, not the shipped ones
        job = FitJob(capture, s.fit_algorithm, command, extra_args=extra)
        try:
            job.start()
        except OSError as exc:
            self.report({"ERROR"}, f"{command[0]}: cannot start the fit: {exc}")
            return {"CANCELLED"}
        _state.update(job=job, scene=context.scene.name)
        s.fit_status, s.fit_progress = job.describe(), 0.0
        if not bpy.app.timers.is_registered(poll_jobs):
            bpy.app.timers.register(poll_jobs, first_interval=POLL_S, persistent=True)
        self.report({"INFO"}, f"fit ({s.fit_algorithm}) started; log: {job.log_path}")
        return {"FINISHED"}


class HPS_OT_cancel_fit(bpy.types.Operator):
    """Stop the running fit (its finished windows are kept; a rerun resumes there)"""

    bl_idname = "hps.cancel_fit"
    bl_label = "Cancel fit"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        job = _state["job"]
        if job is None or job.poll() != "running":
            self.report({"WARNING"}, "no fit is running")
            return {"CANCELLED"}
        job.cancel()
        scene = bpy.data.scenes.get(_state["scene"] or "")
        if scene is not None:
            scene.hps.fit_status = job.describe()
        self.report({"INFO"}, "cancelling the fit")
        return {"FINISHED"}


CLASSES = (HPS_OT_run_fit, HPS_OT_cancel_fit)
