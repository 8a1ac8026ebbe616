"""Blender's implementation of :class:`hps_core.render.renderer.Renderer`, registered as
the ``blender`` entry point of ``hps.renderers``. bpy is imported only when it draws."""

from __future__ import annotations


class BlenderRenderer:
    """Workbench renders in the bpy module (no GPU needed)."""

    name = "blender"

    def pinhole_views(self, scene_file, cam_to_world, width, height, focal_px, log_path=None, **options):
        from .render import render_pinhole_views  # bpy

        return render_pinhole_views(scene_file, cam_to_world, width, height, focal_px, blender_log=log_path, **options)

    def capture_video(self, *args, **kwargs):
        from .video import render_capture_video  # bpy

        return render_capture_video(*args, **kwargs)
