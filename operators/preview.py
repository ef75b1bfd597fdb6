"""Preview operators: build/update the preview object, visualise amplitude/phase/singularities."""

from __future__ import annotations

import bpy
from bpy.props import EnumProperty

from ..cwf_addon import preview, redraw
from ..cwf_addon.properties import PREVIEW_COLOR_ITEMS
from ._common import USER_ERRORS, fail, object_mode, poll_keyframe


class CWF_OT_preview_update(bpy.types.Operator):
    """Show the wrinkles of the current frame (or the edit being made) on a low-resolution preview object"""

    bl_idname = "cwf.preview_update"
    bl_label = "Update Wrinkle Preview"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return poll_keyframe(cls, context)

    def execute(self, context: bpy.types.Context) -> set[str]:
        obj = context.active_object
        try:
            with object_mode(obj):
                info = preview.update_preview(obj, context.scene)
        except USER_ERRORS as exc:
            return fail(self, exc)
        levels = f"{info['levels']} level" + ("" if info["levels"] == 1 else "s")
        self.report({"INFO"}, f"Preview: {info['label']}, {levels}, {info['n_vertices']:,} vertices, "
                    f"{info['n_singular']} singular faces")
        redraw.sidebars()  # what the panels show changed: at once
        return {"FINISHED"}


class CWF_OT_preview_remove(bpy.types.Operator):
    """Delete the preview object (the wrinkle data is kept)"""

    bl_idname = "cwf.preview_remove"
    bl_label = "Remove Wrinkle Preview"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        obj = context.active_object
        if obj is None or obj.type != "MESH" or obj.cwf.preview_object is None:
            cls.poll_message_set("The active object has no wrinkle preview")
            return False
        return True

    def execute(self, context: bpy.types.Context) -> set[str]:
        obj = context.active_object
        prev = obj.cwf.preview_object
        obj.cwf.preview_object = None
        me = prev.data
        bpy.data.objects.remove(prev)
        if me.users == 0:
            bpy.data.meshes.remove(me)
        redraw.sidebars()  # what the panels show changed: at once
        return {"FINISHED"}


class CWF_OT_visualize(bpy.types.Operator):
    """Colour the preview by wrinkle amplitude, phase or singularities (viewport Solid shading, Attribute colour)"""

    bl_idname = "cwf.visualize"
    bl_label = "Visualise Wrinkle Field"
    bl_options = {"REGISTER", "UNDO"}

    kind: EnumProperty(name="Show", items=PREVIEW_COLOR_ITEMS, default="cwf_phase")  # type: ignore[valid-type]

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return poll_keyframe(cls, context)

    def execute(self, context: bpy.types.Context) -> set[str]:
        obj = context.active_object
        obj.cwf.preview_color = self.kind
        try:
            with object_mode(obj):
                info = preview.update_preview(obj, context.scene)
        except USER_ERRORS as exc:
            return fail(self, exc)
        for area in (context.screen.areas if context.screen else []):
            if area.type == "VIEW_3D":
                shading = area.spaces.active.shading
                if shading.type in {"SOLID", "WIREFRAME"}:
                    shading.type = "SOLID"
                    shading.color_type = "VERTEX"  # labelled "Attribute" in the UI
        if self.kind == "cwf_singularities":
            self.report({"INFO"}, f"{info['n_singular']} faces with a phase singularity")
        redraw.sidebars()  # what the panels show changed: at once
        return {"FINISHED"}


CLASSES = (CWF_OT_preview_update, CWF_OT_preview_remove, CWF_OT_visualize)
