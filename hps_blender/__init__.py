"""HPS for Blender: the thin Blender face over hps_core.

This package registers an "HPS" tab in the 3D viewport's sidebar. The scene
import, contact-vertex painting, result playback and render operators build on
it. Every registered class carries the ``HPS_`` prefix, and heavy modules are
imported inside operators, never at registration.
"""
from __future__ import annotations

import bpy

VERSION = (0, 1, 0)


class HPS_PT_main(bpy.types.Panel):
    bl_idname = "HPS_PT_main"
    bl_label = "HPS"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "HPS"

    def draw(self, context):
        layout = self.layout
        layout.label(text=f"HPS {'.'.join(map(str, VERSION))}")
        layout.label(text="Human POSEitioning System")


CLASSES = (HPS_PT_main,)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
