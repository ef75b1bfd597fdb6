"""Sidebar panels of the "Wrinkles" tab, in workflow order."""

from __future__ import annotations

import bpy


class CWF_PT_main(bpy.types.Panel):
    bl_idname = "CWF_PT_main"
    bl_label = "Complex Wrinkle Fields"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Wrinkles"

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        obj = context.active_object
        if obj is None or obj.type != "MESH":
            layout.label(text="Select a mesh object", icon="INFO")
            return
        layout.label(text=obj.name, icon="MESH_DATA")


CLASSES = (CWF_PT_main,)
