"""Patch operators: a patch of the active keyframe from selected faces or from a vertex group."""

from __future__ import annotations

import bpy
import numpy as np
from bpy.props import FloatProperty, IntProperty, StringProperty

from ..cwf_addon import bridge, state, workflow
from ..pipeline.errors import SelectionError
from ._common import USER_ERRORS, active_keyframe, fail, object_mode, poll_keyframe, poll_not_solving


def _next_patch_attr(me: bpy.types.Mesh) -> str:
    i = 0
    while me.attributes.get(f".cwf_patch{i}") is not None:
        i += 1
    return f".cwf_patch{i}"


class _PatchOp:
    rotate_deg: FloatProperty(name="Rotate", description="Rotate the wrinkle direction (degrees)", default=90.0, min=-360.0, max=360.0)  # type: ignore[valid-type]
    freq_scale: FloatProperty(name="Frequency Scale", default=1.0, min=0.05, max=20.0)  # type: ignore[valid-type]
    amp_scale: FloatProperty(name="Amplitude Scale", default=1.0, min=0.0, max=20.0)  # type: ignore[valid-type]
    radius: IntProperty(name="Radius", description="Edge-neighbour rings added to the patch", default=0, min=0, max=64)  # type: ignore[valid-type]
    interface: IntProperty(name="Interface Width", description="Rings of faces blending the edit", default=2, min=0, max=64)  # type: ignore[valid-type]

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return poll_keyframe(cls, context) and poll_not_solving(cls, context)

    def _fill(self, p) -> None:
        p.rotate_deg, p.freq_scale, p.amp_scale = self.rotate_deg, self.freq_scale, self.amp_scale
        p.radius, p.interface = self.radius, self.interface


class CWF_OT_patch_from_selection(_PatchOp, bpy.types.Operator):
    """Add a patch to the active keyframe from the faces selected in Edit Mode, grown by a radius"""

    bl_idname = "cwf.patch_from_selection"
    bl_label = "Patch from Selected Faces"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context: bpy.types.Context) -> set[str]:
        obj = context.active_object
        try:
            with object_mode(obj):
                snap = bridge.snapshot(obj)
                state.check_fingerprint(obj, snap)
                kf = active_keyframe(obj)
                faces = bridge.selected_faces(obj)
                workflow.check_patch_faces(snap, faces, self.radius)
                name = _next_patch_attr(obj.data)
                a = obj.data.attributes.new(name, "BOOLEAN", "FACE")
                a.data.foreach_set("value", faces)
                p = kf.patches.add()
                p.source, p.face_attribute, p.n_seed_faces = "FACES", name, int(faces.sum())
                p.name = f"{int(faces.sum())} faces"
                self._fill(p)
                kf.active_patch = len(kf.patches) - 1
        except USER_ERRORS as exc:
            return fail(self, exc)
        return {"FINISHED"}


class CWF_OT_patch_from_vertex_group(_PatchOp, bpy.types.Operator):
    """Add a patch to the active keyframe from a vertex group (painted weights are the falloff)"""

    bl_idname = "cwf.patch_from_vertex_group"
    bl_label = "Patch from Vertex Group"
    bl_options = {"REGISTER", "UNDO"}

    vertex_group: StringProperty(name="Vertex Group", description="Vertex group to use (empty: the active one)")  # type: ignore[valid-type]

    def execute(self, context: bpy.types.Context) -> set[str]:
        obj = context.active_object
        try:
            with object_mode(obj):
                vg_name = self.vertex_group or (obj.vertex_groups.active.name if obj.vertex_groups.active else "")
                if not vg_name:
                    raise SelectionError("The object has no vertex group: paint one in Weight Paint mode first")
                w = bridge.vertex_group_weights(obj, vg_name)
                if not (w > 0).any():
                    raise SelectionError(f"Vertex group '{vg_name}' has no weights above 0: paint the patch first")
                if (w >= 1.0 - 1e-6).all():
                    raise SelectionError(f"Vertex group '{vg_name}' covers the whole mesh at full weight: use a global edit")
                kf = active_keyframe(obj)
                p = kf.patches.add()
                p.source, p.vertex_group, p.name = "VERTEX_GROUP", vg_name, vg_name
                p.n_seed_faces = int(np.count_nonzero(w))
                self._fill(p)
                kf.active_patch = len(kf.patches) - 1
        except USER_ERRORS as exc:
            return fail(self, exc)
        return {"FINISHED"}


class CWF_OT_patch_remove(bpy.types.Operator):
    """Remove the active patch of the active keyframe"""

    bl_idname = "cwf.patch_remove"
    bl_label = "Remove Patch"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if not poll_keyframe(cls, context):
            return False
        if not len(active_keyframe(context.active_object).patches):
            cls.poll_message_set("The active keyframe has no patches")
            return False
        return True

    def execute(self, context: bpy.types.Context) -> set[str]:
        obj = context.active_object
        kf = active_keyframe(obj)
        with object_mode(obj):
            p = kf.patches[kf.active_patch]
            a = obj.data.attributes.get(p.face_attribute) if p.face_attribute else None
            if a is not None:
                obj.data.attributes.remove(a)
            kf.patches.remove(kf.active_patch)
            kf.active_patch = max(0, min(kf.active_patch, len(kf.patches) - 1))
        return {"FINISHED"}


CLASSES = (CWF_OT_patch_from_selection, CWF_OT_patch_from_vertex_group, CWF_OT_patch_remove)
