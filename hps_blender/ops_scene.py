"""Operator: import the capture's scene (scan points, scene mesh, database cameras).

From the UI (invoke) the files are read in a worker thread while a modal timer shows the
progress in the status bar, so the UI keeps drawing; the objects are then built in bulk on
the main thread. Scripts, tests and window-less sessions go through execute(), which does
the same synchronously.
"""

from __future__ import annotations

import bpy


def _settings_sources(context):
    """The SceneSources of the scene's settings (an InputError for a missing file)."""
    from .scene_import import scene_sources

    s = context.scene.hps
    absolute = lambda p: bpy.path.abspath(p).strip() if p.strip() else ""  # noqa: E731
    return scene_sources(
        absolute(s.capture_dir),
        absolute(s.scan_path),
        absolute(s.mesh_path),
        s.import_scan,
        s.import_mesh,
        s.import_database,
    )


def finish_load(load, context, report) -> set:
    """After a threaded SceneLoad has ended: build the scene here, on the main thread, or
    ``report`` why not. The operator's return value."""
    from hps_core.errors import InputError

    from . import scene_import

    if isinstance(load.error, scene_import.LoadCancelled):
        report({"WARNING"}, "scene import cancelled: nothing changed")
        return {"CANCELLED"}
    if isinstance(load.error, InputError):
        report({"ERROR"}, str(load.error))
        return {"CANCELLED"}
    if load.error is not None:
        raise load.error
    s = context.scene.hps
    try:
        summary = scene_import.build_scene(load.data, s.point_radius, context.scene, context.view_layer)
    except InputError as exc:
        report({"ERROR"}, str(exc))
        return {"CANCELLED"}
    report({"INFO"}, scene_import.summary_text(summary, load.data.sources))
    return {"FINISHED"}


class HPS_OT_import_scene(bpy.types.Operator):
    """Import the capture's scan as coloured points, the scene mesh and the database cameras
    into the collection HPS_scene (replacing an earlier import)"""

    bl_idname = "hps.import_scene"
    bl_label = "Import scene"
    bl_options = {"REGISTER", "UNDO"}

    _busy = False  # one threaded import at a time

    def execute(self, context):
        from hps_core.errors import InputError

        from . import scene_import

        s = context.scene.hps
        try:
            sources = _settings_sources(context)
            summary = scene_import.import_scene(
                sources, s.max_points, s.point_radius, context.scene, context.view_layer
            )
        except InputError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, scene_import.summary_text(summary, sources))
        return {"FINISHED"}

    def invoke(self, context, event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        if HPS_OT_import_scene._busy:
            self.report({"ERROR"}, "a scene import is already running")
            return {"CANCELLED"}
        from hps_core.errors import InputError

        from .scene_import import SceneLoad

        try:
            sources = _settings_sources(context)
        except InputError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}

        self._load = SceneLoad(sources, context.scene.hps.max_points)
        self._load.start()
        HPS_OT_import_scene._busy = True
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.1, window=context.window)
        wm.modal_handler_add(self)
        wm.progress_begin(0, 100)
        self._status(context, "HPS: reading the scene (Esc cancels)")
        return {"RUNNING_MODAL"}

    def _status(self, context, text):
        if context.workspace is not None:
            context.workspace.status_text_set(text)

    def _finish(self, context):
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        self._status(context, None)
        HPS_OT_import_scene._busy = False
        for window in wm.windows:
            for area in window.screen.areas if window.screen else ():
                area.tag_redraw()

    def modal(self, context, event):
        if event.type == "ESC" and event.value == "PRESS":
            self._load.stop()
            return {"RUNNING_MODAL"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        load = self._load
        if not load.done:  # PASS_THROUGH: other operators' timers tick in this window too
            context.window_manager.progress_update(int(100 * load.fraction))
            self._status(context, f"HPS: {load.what} {100 * load.fraction:.0f} % (Esc cancels)")
            return {"PASS_THROUGH"}
        self._finish(context)
        return finish_load(load, context, self.report)

    def cancel(self, context):  # the window closed while reading
        self._load.stop()
        self._finish(context)


CLASSES = (HPS_OT_import_scene,)
