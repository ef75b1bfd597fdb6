"""The "Bake" panel of the Wrinkles sidebar tab."""

from __future__ import annotations

import json

import bpy


class CWF_PT_bake(bpy.types.Panel):
    bl_idname = "CWF_PT_bake"
    bl_label = "Bake"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Wrinkles"
    bl_order = 100  # after the workflow panels

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        obj = context.active_object
        return obj is not None and obj.type == "MESH" and hasattr(obj, "cwf_bake")

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        obj = context.active_object
        rec = obj.cwf_bake
        if rec.is_result:
            self._draw_record(layout, rec, obj)
            return
        col = layout.column()
        col.prop(rec, "mode")
        col.prop(rec, "levels")
        col.prop(rec, "scale")
        col.prop(rec, "use_keyframe_range")
        sub = col.column(align=True)
        sub.enabled = not rec.use_keyframe_range
        sub.prop(rec, "frame_start")
        sub.prop(rec, "frame_end")
        if rec.mode == "PC2":
            col.prop(rec, "output_dir")
            if getattr(obj.cwf, "deforming", False):
                # only meaningful when the base moves: stack the wrinkles on its deformation
                col.prop(rec, "offset_only")
        col.prop(rec, "hide_source")
        row = layout.row()
        row.scale_y = 1.3
        if rec.mode == "PC2":
            row.operator("cwf.bake_pc2", icon="FILE_CACHE")
        else:
            row.operator("cwf.bake_shape_keys", icon="SHAPEKEY_DATA")
        if rec.result is not None or rec.baked_files:
            self._draw_record(layout, rec, rec.result)

    def _draw_record(self, layout: bpy.types.UILayout, rec, result) -> None:
        box = layout.box()
        mode = "Point cache" if rec.baked_mode == "PC2" else "Shape keys"
        box.label(text=f"{mode}: frames {rec.baked_frame_start}-{rec.baked_frame_end}", icon="CHECKMARK")
        box.label(text=f"{rec.baked_vertices:,} vertices, {rec.baked_levels} levels")
        if result is not None and result != bpy.context.active_object:
            box.label(text=f"Object: {result.name}", icon="OBJECT_DATA")
        for f in json.loads(rec.baked_files or "[]"):
            box.label(text=f, icon="FILE")
        box.operator("cwf.remove_bake", icon="TRASH")


CLASSES = (CWF_PT_bake,)
