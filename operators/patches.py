"""Patch operators: a patch of the active keyframe from selected faces or from a vertex group."""

from __future__ import annotations

import bpy
from bpy.props import StringProperty

from ..cwf_addon import api
from ..cwf_addon.properties import PatchSettings
from ..pipeline.errors import SelectionError
from ._common import KeyframeStepOp, active_keyframe, poll_keyframe, run_on_active


class _PatchOp(KeyframeStepOp, PatchSettings):
    """The patch's operation, with the same definitions and defaults as ``CWF_PG_patch``."""

    def _ops(self) -> dict:
        return {k: getattr(self, k) for k in ("rotate_deg", "freq_scale", "amp_scale", "radius", "interface")}


class CWF_OT_patch_from_selection(_PatchOp, bpy.types.Operator):
    """Add a patch to the active keyframe from the faces selected in Edit Mode, grown by a radius"""

    bl_idname = "cwf.patch_from_selection"
    bl_label = "Patch from Selected Faces"

    def execute(self, context: bpy.types.Context) -> set[str]:
        return run_on_active(self, context, api.add_patch, **self._ops())


class CWF_OT_patch_from_vertex_group(_PatchOp, bpy.types.Operator):
    """Add a patch to the active keyframe from a vertex group (painted weights are the falloff)"""

    bl_idname = "cwf.patch_from_vertex_group"
    bl_label = "Patch from Vertex Group"

    vertex_group: StringProperty(name="Vertex Group", description="Vertex group to use (empty: the active one)")  # type: ignore[valid-type]

    def execute(self, context: bpy.types.Context) -> set[str]:
        return run_on_active(self, context, self._add)

    def _add(self, obj: bpy.types.Object) -> None:
        vg = self.vertex_group or (obj.vertex_groups.active.name if obj.vertex_groups.active else "")
        if not vg:
            raise SelectionError("The object has no vertex group: paint one in Weight Paint mode first")
        api.add_patch(obj, vertex_group=vg, **self._ops())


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
        return run_on_active(self, context, api.remove_patch)


CLASSES = (CWF_OT_patch_from_selection, CWF_OT_patch_from_vertex_group, CWF_OT_patch_remove)
