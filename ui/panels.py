"""Sidebar panels of the "Wrinkles" tab, in workflow order.

Object -> Generate -> Keyframes -> Patches & Edit -> Solve -> Preview (the bake panel follows).
The authoring panels are only offered on a mesh that is not a bake result; a baked object shows
what it is in the main and Bake panels.  Text is kept short enough for the default sidebar width.
"""

from __future__ import annotations

import textwrap

import bpy

from ..cwf_addon import deform, jobs, preview, state, workflow
from ..cwf_addon import hints as hints_mod
from ..cwf_addon.jobs import JobKind
from ..pipeline import solve_cost
from ..pipeline.pair_pool import worker_count
from .progress import draw_progress

#: modifiers whose presence means the base mesh moves over time (hint for Deforming Base)
MOVING = {"CLOTH": "Cloth", "ARMATURE": "Armature", "SOFT_BODY": "Soft Body", "MESH_CACHE": "Mesh Cache",
          "SURFACE_DEFORM": "Surface Deform", "MESH_DEFORM": "Mesh Deform", "LATTICE": "Lattice"}

def wrapped_label(layout: bpy.types.UILayout, context: bpy.types.Context, text: str, icon: str = "NONE") -> None:
    """``text`` as labels wrapped to the region's width (a long line is cut off in a sidebar)."""
    region, prefs = getattr(context, "region", None), getattr(context, "preferences", None)
    px = region.width if region is not None and region.width > 1 else 300
    scale = (prefs.system.ui_scale if prefs is not None else 0.0) or 1.0  # 0 without a window
    col = layout.column(align=True)
    for i, line in enumerate(textwrap.wrap(text, width=max(int(px / (6.5 * scale)) - 4, 20))):
        col.label(text=line, icon=icon if i == 0 else "BLANK1" if icon != "NONE" else "NONE")


def _mesh_obj(context: bpy.types.Context) -> bpy.types.Object | None:
    obj = context.active_object
    return obj if obj is not None and obj.type == "MESH" and hasattr(obj, "cwf") else None


def _author_obj(context: bpy.types.Context) -> bpy.types.Object | None:
    """The active mesh if wrinkles can be authored on it (not a bake result)."""
    obj = _mesh_obj(context)
    return obj if obj is not None and not obj.cwf_bake.is_result else None


class _WrinklesPanel:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Wrinkles"


class _StepPanel(_WrinklesPanel):
    """A step's sub-panel of the Wrinkles tab, shown for a mesh wrinkles can be authored on
    (``NEEDS_KEYFRAMES``: and only once it has a keyframe)."""

    bl_parent_id = "CWF_PT_main"
    NEEDS_KEYFRAMES = False

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        obj = _author_obj(context)
        return obj is not None and (not cls.NEEDS_KEYFRAMES or len(obj.cwf.keyframes) > 0)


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
        if obj.cwf_bake.is_result:
            col.label(text=obj.name, icon="FILE_CACHE")
            col.label(text="A wrinkle bake: see Bake below")
            return
        col.label(text=obj.name, icon="MESH_DATA")
        col.label(text=f"{len(me.vertices):,} vertices, {len(me.polygons):,} faces")
        if obj.mode != "EDIT" and obj.cwf.topology_changed:  # a flag kept by state.refresh_flags
            box = layout.box()
            box.label(text="Mesh edited since the", icon="ERROR")
            box.label(text="keyframes: data is stale")
            box.operator("cwf.clear", icon="TRASH")


class CWF_PT_generate(_StepPanel, bpy.types.Panel):
    bl_idname = "CWF_PT_generate"
    bl_label = "1. Generate"

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        g = context.scene.cwf_generate
        obj = _author_obj(context)
        hints = hints_mod.generate_hints(obj, g) if obj.mode != "EDIT" else None  # kept by status' handlers
        col = layout.column()
        col.prop(g, "direction", text="")
        if g.direction == "AXIS":
            col.prop(g, "axis", text="")
        elif g.direction == "PICKED":
            col.label(text="Select edges along the waves", icon="INFO")
        elif g.direction == "COMPRESSION":
            _draw_compression(col, context, g)
        if hints is not None and hints[2] > 0.05:
            box = col.box()
            box.label(text=f"No wrinkles on {100 * hints[2]:.0f}% of the", icon="ERROR")
            box.label(text="surface: the axis is across it")
        col.prop(g, "auto_size")
        sub = col.column(align=True)
        if g.auto_size and hints is not None:
            sub.label(text=f"Wavelength {bpy.utils.units.to_string('METRIC', 'LENGTH', hints[0], precision=3)}")
            sub.label(text=f"Amplitude {bpy.utils.units.to_string('METRIC', 'LENGTH', hints[1], precision=3)}")
        elif g.auto_size:  # not measured yet (Edit Mode: the mesh data is not written): never the typed values
            sub.label(text="Size: measured from the mesh", icon="INFO")
            if obj.mode == "EDIT":
                sub.label(text="when you leave Edit Mode", icon="BLANK1")
        else:
            sub.prop(g, "wavelength")
            sub.prop(g, "amplitude")
        col.prop_search(g, "mask_group", obj, "vertex_groups", text="Mask")
        here = next((k for k in obj.cwf.keyframes if k.frame == context.scene.frame_current), None)
        edited = here is not None and here.source_uid >= 0  # Generate can neither add nor replace here
        regenerate = here is not None and not edited
        row = layout.row()
        row.enabled = not edited
        op = row.operator("cwf.generate", icon="FILE_REFRESH" if regenerate else "MOD_OCEAN",
                          text="Regenerate Wrinkles" if regenerate else "Generate Wrinkles")
        op.replace = regenerate  # the other settings: its invoke reads them from Scene.cwf_generate
        if edited:
            wrapped_label(layout, context, f"Frame {here.frame} holds the edited keyframe '{here.name}': "
                          "generate on another frame", icon="INFO")
        if g.direction == "COMPRESSION":
            box = layout.box()
            box.label(text="Keyframes from the cloth", icon="MOD_CLOTH")
            box.prop(g, "keyframe_every", text="Every (frames)")
            # generated keyframes already on its frames (Generate tried on one): regenerate them, as
            # Generate's own button does on its frame, rather than offer a click that is refused
            taken = hints_mod.cloth_frames_taken(obj, g.keyframe_every)
            op = box.operator("cwf.keyframes_from_cloth", icon="FILE_REFRESH" if taken else "KEYFRAME",
                              text="Regenerate from Cloth" if taken else "Keyframes from Cloth")
            op.replace = bool(taken)


def _draw_compression(col: bpy.types.UILayout, context: bpy.types.Context, g) -> None:
    """The Compression direction's fields: its rest shape and the amplitude and smoothing settings."""
    col.prop(g, "rest")
    if g.rest == "FRAME":
        col.prop(g, "rest_frame")
    elif g.rest == "OBJECT":
        col.prop_search(g, "rest_object", context.scene, "objects", text="")
    sub = col.column(align=True)
    sub.prop(g, "compression_threshold", text="Threshold")
    sub.prop(g, "compression_gain", text="Gain")
    sub.prop(g, "compression_smoothing")


class CWF_PT_keyframes(_StepPanel, bpy.types.Panel):
    bl_idname = "CWF_PT_keyframes"
    bl_label = "2. Keyframes"

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        cwf = _author_obj(context).cwf
        row = layout.row()
        row.template_list("CWF_UL_keyframes", "", cwf, "keyframes", cwf, "active_keyframe", rows=3)
        col = row.column(align=True)
        col.operator("cwf.keyframe_add", icon="ADD", text="")
        col.operator("cwf.keyframe_remove", icon="REMOVE", text="")
        col.separator()
        col.operator("cwf.keyframe_jump", icon="TIME", text="")
        layout.prop(cwf, "jump_on_select")


class CWF_PT_edit(_StepPanel, bpy.types.Panel):
    bl_idname = "CWF_PT_edit"
    bl_label = "3. Patches & Edit"
    NEEDS_KEYFRAMES = True

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        obj = _author_obj(context)
        cwf = obj.cwf
        if not (0 <= cwf.active_keyframe < len(cwf.keyframes)):
            layout.label(text="Select a keyframe")
            return
        kf = cwf.keyframes[cwf.active_keyframe]
        layout.label(text=f"From '{kf.name}'", icon="KEYFRAME_HLT")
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
                box.prop_search(p, "vertex_group", obj, "vertex_groups", text="")
            box.prop(p, "radius")
            box.prop(p, "interface")
            box.prop(p, "rotate")
            box.prop(p, "freq_scale")
            box.prop(p, "amp_scale")
            box.prop(p, "keep_amp_freq")
        else:
            box.label(text="No patches: edit everywhere")
            box.prop(kf, "edit_rotate")
            box.prop(kf, "edit_freq_scale")
            box.prop(kf, "edit_amp_scale")
            box.prop(kf, "edit_keep_amp_freq")
        layout.row().prop(cwf, "preview_mode", expand=True)
        layout.prop(cwf, "edit_frame_offset")
        sub = layout.column()
        sub.enabled = kf.has_pending_edit()
        sub.operator("cwf.edit_keyframe", icon="KEY_HLT")


class CWF_PT_solve(_StepPanel, bpy.types.Panel):
    bl_idname = "CWF_PT_solve"
    bl_label = "4. Solve"

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        obj = _author_obj(context)
        cwf = obj.cwf
        job = context.window_manager.cwf_job
        layout.prop(cwf, "frames_per_segment")
        layout.prop(cwf, "deforming")
        if cwf.deforming:  # what CWF follows of the modifier stack (names and types; see deform.stack_split)
            split = deform.stack_split(obj)
            box = layout.box() if split.problem else layout
            box.alert = bool(split.problem)
            wrapped_label(box, context, split.describe(), icon="ERROR" if split.problem else "MODIFIER")
        elif kept := deform.stack_split(obj).describe_kept():  # the mesh data is baked; a Mirror stays on
            wrapped_label(layout, context, kept, icon="MODIFIER")
        moving = [MOVING[m.type] for m in obj.modifiers if m.type in MOVING and m.show_viewport]
        if obj.data.shape_keys is not None and obj.data.shape_keys.animation_data is not None:
            moving.append("Shape Keys")
        if moving and not cwf.deforming:
            layout.label(text=f"{moving[0]} moves it: turn on", icon="INFO")
            layout.label(text="Deforming Base to follow")
        if jobs.busy(JobKind.SOLVE):
            draw_progress(layout, job, cancel_text="Cancel")
            layout.label(text=job.message)
            if job.provisional and job.object_name == obj.name:
                layout.label(text="Provisional result (solving…)", icon="SORTTIME")
            return
        layout.operator("cwf.solve", icon="PLAY")
        _draw_estimate(layout, obj)
        sol = state.SOLVE_KEY in obj.data
        if sol and state.is_provisional(obj):  # e.g. saved while a solve was refining it
            layout.label(text="Provisional result: solve again", icon="ERROR")
        elif sol:
            current = cwf.solve_current
            layout.label(text="Solved" if current else "Solve is out of date", icon="CHECKMARK" if current else "ERROR")


def _draw_estimate(layout: bpy.types.UILayout, obj: bpy.types.Object) -> None:
    """What the Solve button will cost here (``pipeline.solve_cost``; the pairs at once of the
    background solve: one process per core), from the redraw after the machine probe ran."""
    probe = solve_cost.measured_probe()
    if probe is None:
        solve_cost.probe_in_background()
        return
    if len(obj.cwf.keyframes) < 2:
        return
    local = workflow.local_pairs(obj)
    cost = solve_cost.estimate(len(obj.data.vertices), obj.cwf.frames_per_segment, local,
                               worker_count(0, len(local)), probe=probe)
    layout.label(text=f"Estimate: {cost.describe()}", icon="TIME")


class CWF_PT_preview(_StepPanel, bpy.types.Panel):
    bl_idname = "CWF_PT_preview"
    bl_label = "5. Preview"
    NEEDS_KEYFRAMES = True

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        cwf = _author_obj(context).cwf
        row = layout.row(align=True)
        row.operator("cwf.preview_update", icon="HIDE_OFF", text="Update Preview")
        row.operator("cwf.preview_remove", icon="TRASH", text="")
        info = preview.preview_info(_author_obj(context))
        if info is not None:  # the level the vertex budget chose (Preferences: Preview Vertices)
            lv = "level" if info["levels"] == 1 else "levels"
            layout.label(text=f"{info['levels']} {lv}, {info['vertices']:,} vertices", icon="MOD_SUBSURF")
            layout.label(text=f"(budget {info['budget']:,})", icon="BLANK1")
        layout.prop(cwf, "preview_scale")
        row = layout.row(align=True)
        for kind, label in (("cwf_amplitude", "Height"), ("cwf_phase", "Phase"), ("cwf_singularities", "Vortices")):
            op = row.operator("cwf.visualize", text=label, depress=cwf.preview_color == kind)
            op.kind = kind


CLASSES = (CWF_PT_main, CWF_PT_generate, CWF_PT_keyframes, CWF_PT_edit, CWF_PT_solve, CWF_PT_preview)
