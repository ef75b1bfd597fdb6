"""Sidebar panels of the "Wrinkles" tab, in workflow order.

Object -> Generate -> Keyframes -> Patches & Edit -> Solve -> Preview (the bake panel follows).
"""

from __future__ import annotations

import bpy

from ..cwf_addon import state
from ..pipeline.solve_jobs import RUNNER


def _mesh_obj(context: bpy.types.Context) -> bpy.types.Object | None:
    obj = context.active_object
    return obj if obj is not None and obj.type == "MESH" and hasattr(obj, "cwf") else None


class _WrinklesPanel:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Wrinkles"


class CWF_PT_main(_WrinklesPanel, bpy.types.Panel):
    bl_idname = "CWF_PT_main"
    bl_label = "Complex Wrinkle Fields"

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        obj = _mesh_obj(context)
        if obj is None:
            layout.label(text="Select a mesh object", icon="INFO")
            return
        me = obj.data
        col = layout.column(align=True)
        col.label(text=f"{obj.name}: {len(me.vertices)} vertices, {len(me.polygons)} faces", icon="MESH_DATA")
        if obj.mode != "EDIT":
            if obj.cwf.non_triangles:
                box = layout.box()
                box.label(text=f"{obj.cwf.non_triangles} faces are not triangles", icon="ERROR")
                box.operator("cwf.make_working_copy", icon="MOD_TRIANGULATE")
            elif obj.cwf.topology_changed:
                box = layout.box()
                box.label(text="Mesh topology changed since the", icon="ERROR")
                box.label(text="keyframes were made: data is stale")
                box.operator("cwf.clear", icon="TRASH")


class CWF_PT_generate(_WrinklesPanel, bpy.types.Panel):
    bl_idname = "CWF_PT_generate"
    bl_label = "1. Generate"
    bl_parent_id = "CWF_PT_main"

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return _mesh_obj(context) is not None

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        g = context.scene.cwf_generate
        obj = _mesh_obj(context)
        col = layout.column()
        col.prop(g, "direction")
        if g.direction == "AXIS":
            col.prop(g, "axis", text="")
        elif g.direction == "PICKED":
            col.label(text="Select edges along the waves", icon="INFO")
        col.prop(g, "wavelength")
        col.prop(g, "amplitude")
        col.prop_search(g, "mask_group", obj, "vertex_groups", text="Mask")
        layout.operator("cwf.generate", icon="MOD_OCEAN")  # its invoke reads these settings


class CWF_PT_keyframes(_WrinklesPanel, bpy.types.Panel):
    bl_idname = "CWF_PT_keyframes"
    bl_label = "2. Keyframes"
    bl_parent_id = "CWF_PT_main"

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return _mesh_obj(context) is not None

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        cwf = _mesh_obj(context).cwf
        row = layout.row()
        row.template_list("CWF_UL_keyframes", "", cwf, "keyframes", cwf, "active_keyframe", rows=3)
        col = row.column(align=True)
        col.operator("cwf.keyframe_add", icon="ADD", text="")
        col.operator("cwf.keyframe_remove", icon="REMOVE", text="")
        col.separator()
        col.operator("cwf.keyframe_jump", icon="TIME", text="")
        layout.prop(cwf, "jump_on_select")


class CWF_PT_edit(_WrinklesPanel, bpy.types.Panel):
    bl_idname = "CWF_PT_edit"
    bl_label = "3. Patches & Edit"
    bl_parent_id = "CWF_PT_main"

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        obj = _mesh_obj(context)
        return obj is not None and len(obj.cwf.keyframes) > 0

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        obj = _mesh_obj(context)
        cwf = obj.cwf
        if not (0 <= cwf.active_keyframe < len(cwf.keyframes)):
            layout.label(text="Select a keyframe")
            return
        kf = cwf.keyframes[cwf.active_keyframe]
        layout.label(text=f"Edit of '{kf.name}'", icon="KEYFRAME_HLT")
        row = layout.row()
        row.template_list("CWF_UL_patches", "", kf, "patches", kf, "active_patch", rows=2)
        col = row.column(align=True)
        col.operator("cwf.patch_from_selection", icon="FACESEL", text="")
        col.operator("cwf.patch_from_vertex_group", icon="GROUP_VERTEX", text="")
        col.operator("cwf.patch_remove", icon="REMOVE", text="")
        box = layout.box()
        if len(kf.patches) and 0 <= kf.active_patch < len(kf.patches):
            p = kf.patches[kf.active_patch]
            box.label(text=f"Patch: {p.name}")
            if p.source == "VERTEX_GROUP":
                box.prop_search(p, "vertex_group", obj, "vertex_groups")
            box.prop(p, "radius")
            box.prop(p, "interface")
            box.prop(p, "rotate_deg")
            box.prop(p, "freq_scale")
            box.prop(p, "amp_scale")
            box.prop(p, "keep_amp_freq")
        else:
            box.label(text="No patches: global edit")
            box.prop(cwf, "global_rotate_deg")
            box.prop(cwf, "global_freq_scale")
            box.prop(cwf, "global_amp_scale")
            box.prop(cwf, "global_keep_amp_freq")
        layout.prop(cwf, "preview_mode", expand=True)
        row = layout.row(align=True)
        row.prop(cwf, "edit_frame_offset")
        layout.operator("cwf.edit_keyframe", icon="KEY_HLT")


class CWF_PT_solve(_WrinklesPanel, bpy.types.Panel):
    bl_idname = "CWF_PT_solve"
    bl_label = "4. Solve"
    bl_parent_id = "CWF_PT_main"

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return _mesh_obj(context) is not None

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        obj = _mesh_obj(context)
        cwf = obj.cwf
        job = context.window_manager.cwf_job
        layout.prop(cwf, "frames_per_segment")
        layout.prop(cwf, "deforming")
        if job.running and RUNNER.active is not None and RUNNER.active.running:
            col = layout.column()
            col.progress(factor=job.progress, type="BAR", text=f"{100 * job.progress:.0f}%  it {job.iteration}  |g| {job.gnorm:.1e}")
            col.label(text=job.message)
            col.operator("cwf.solve_cancel", icon="CANCEL", text="Cancel")
            return
        layout.operator("cwf.solve", icon="PLAY")
        sol = state.SOLVE_KEY in obj.data
        if sol:
            current = cwf.solve_current
            layout.label(text="Solved" if current else "Solve is out of date", icon="CHECKMARK" if current else "ERROR")


class CWF_PT_preview(_WrinklesPanel, bpy.types.Panel):
    bl_idname = "CWF_PT_preview"
    bl_label = "5. Preview"
    bl_parent_id = "CWF_PT_main"

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        obj = _mesh_obj(context)
        return obj is not None and len(obj.cwf.keyframes) > 0

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        cwf = _mesh_obj(context).cwf
        row = layout.row(align=True)
        row.operator("cwf.preview_update", icon="HIDE_OFF")
        row.operator("cwf.preview_remove", icon="TRASH", text="")
        layout.prop(cwf, "preview_scale")
        row = layout.row(align=True)
        for kind, label in (("cwf_amplitude", "Amplitude"), ("cwf_phase", "Phase"), ("cwf_singularities", "Singular")):
            op = row.operator("cwf.visualize", text=label, depress=cwf.preview_color == kind)
            op.kind = kind


CLASSES = (CWF_PT_main, CWF_PT_generate, CWF_PT_keyframes, CWF_PT_edit, CWF_PT_solve, CWF_PT_preview)
