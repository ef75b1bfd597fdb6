"""The "Bake" panel of the Wrinkles sidebar tab: the settings on a source, the record on a bake.

Three modes (the ``mode`` setting): a point cache, shape keys, or wrinkle maps; the last has its
own settings (resolution, which maps, UV map, margin, convention, bit depth, precision) and,
once baked, its record on the object itself with Use / Remove Wrinkle Maps.
"""

from __future__ import annotations

import json
import os

import bpy

from ..cwf_addon import jobs, state
from ..cwf_addon.jobs import JobKind
from .progress import draw_progress

#: the bake button of each mode (the ``mode`` setting's choices)
BAKE_BUTTONS = {"PC2": ("cwf.bake_pc2", {"icon": "FILE_CACHE"}), "SHAPE_KEYS": ("cwf.bake_shape_keys", {"icon": "SHAPEKEY_DATA"}),
                "MAPS": ("cwf.bake_maps", {"icon": "TEXTURE"})}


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
            self._draw_record(layout, rec, source=rec.source)
            layout.operator("cwf.select_source", icon="RESTRICT_SELECT_OFF")
            layout.operator("cwf.remove_bake", icon="TRASH")
            return
        job = context.window_manager.cwf_job
        if jobs.busy(JobKind.BAKE):
            draw_progress(layout, job, cancel_text="Cancel")
            layout.label(text=job.message)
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
        if rec.mode == "MAPS":
            _draw_map_settings(col, rec, obj)
        else:  # the maps are on the object itself: nothing to hide
            col.prop(rec, "hide_source")
        if state.is_provisional(obj):  # only then does the switch change anything: shown only then
            box = layout.box()
            box.label(text="The solve is provisional", icon="ERROR")
            box.prop(rec, "allow_provisional")
        row = layout.row()
        row.scale_y = 1.3
        op, kw = BAKE_BUTTONS[rec.mode]
        row.operator(op, **kw)
        if rec.baked_mode == "MAPS" and rec.baked_files:
            _draw_maps_record(layout.box(), rec)
        elif rec.result is not None or rec.baked_files:
            box = layout.box()
            box.label(text=f"Baked to {rec.result.name}" if rec.result else "Baked", icon="CHECKMARK")
            box.operator("cwf.remove_bake", icon="TRASH")

    def _draw_record(self, layout: bpy.types.UILayout, rec, source) -> None:
        col = layout.column(align=True)
        col.use_property_split = False
        col.label(text=f"From {source.name}" if source else "Source deleted", icon="MESH_DATA")
        col.label(text=f"Frames {rec.baked_frame_start}-{rec.baked_frame_end}", icon="TIME")
        col.label(text=f"{rec.baked_levels} levels, {rec.baked_vertices:,} vertices", icon="MOD_SUBSURF")
        if rec.baked_mode == "PC2":
            for f in json.loads(rec.baked_files or "[]"):
                col.label(text=os.path.basename(f), icon="FILE_CACHE")
                col.label(text=f"in {os.path.dirname(f) or '.'}")
        else:
            col.label(text="Shape keys in the .blend", icon="SHAPEKEY_DATA")


def _draw_map_settings(col: bpy.types.UILayout, rec, obj: bpy.types.Object) -> None:
    """The MAPS bake's settings (``CWF_PG_bake``'s ``MapSettings``)."""
    col.prop(rec, "maps_dir")
    col.prop(rec, "map_resolution")
    row = col.row(align=True)
    row.prop(rec, "maps")  # an enum of flags: one toggle per map
    col.prop_search(rec, "uv_map", obj.data, "uv_layers", text="UV Map")
    if not len(obj.data.uv_layers):
        col.label(text="No UV map: unwrap the mesh first", icon="ERROR")
    col.prop(rec, "map_margin")
    col.prop(rec, "normal_convention")
    col.prop(rec, "normal_depth")
    col.prop(rec, "height_precision")
    col.prop(rec, "use_maps")


def _draw_maps_record(box: bpy.types.UILayout, rec) -> None:
    """A MAPS bake on this object: what the maps are, Use/Remove Wrinkle Maps, Remove Bake."""
    col = box.column(align=True)
    col.use_property_split = False
    col.label(text=f"Wrinkle maps {rec.baked_resolution} x {rec.baked_resolution}", icon="CHECKMARK")
    col.label(text=f"{rec.baked_maps.replace(',', ', ')}, UV map {rec.baked_uv_map}", icon="UV")
    col.label(text=f"Frames {rec.baked_frame_start}-{rec.baked_frame_end}, {rec.baked_levels} levels", icon="TIME")
    files = json.loads(rec.baked_files or "[]")
    if files:
        col.label(text=os.path.basename(files[-1]), icon="FILE")
        col.label(text=f"in {os.path.dirname(files[-1]) or '.'}")
    row = box.row(align=True)
    row.operator("cwf.apply_maps", icon="MATERIAL")
    row.operator("cwf.remove_maps", icon="X")
    box.operator("cwf.remove_bake", icon="TRASH")


CLASSES = (CWF_PT_bake,)
