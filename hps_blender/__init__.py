"""HPS for Blender: the thin Blender face over hps_core.

An "HPS" tab in the 3D viewport's sidebar imports a capture's scene (scan points, mesh,
database cameras), adds the body model as a rigged mesh, paints the contact vertex sets in
Edit Mode, runs ``hps fit`` in the background, imports results as animation and renders
result videos. Every registered class carries the ``HPS_`` prefix and every operator the
``hps.`` prefix; heavy modules (numpy, hps_core) are imported inside operators only.
"""

from __future__ import annotations

import bpy

from . import ops_body, ops_fit, ops_render, ops_result, ops_scene, panels, preferences, properties

VERSION = (0, 1, 0)

CLASSES = (
    properties.CLASSES
    + preferences.CLASSES
    + ops_scene.CLASSES
    + ops_body.CLASSES
    + ops_result.CLASSES
    + ops_fit.CLASSES
    + ops_render.CLASSES
    + panels.CLASSES
)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    properties.register_properties()


def unregister():
    ops_fit.stop_all_jobs()
    ops_render.stop_all_jobs()
    properties.unregister_properties()
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
