"""Keyframe list operators: add, remove, jump; clear."""

from __future__ import annotations

import bpy
from bpy.props import IntProperty

from ..cwf_addon import api
from ._common import (
    KeyframeStepOp,
    MeshStepOp,
    active_keyframe,
    follow_new_keyframe,
    poll_keyframe,
    run_on_active,
)


class CWF_OT_keyframe_add(KeyframeStepOp, bpy.types.Operator):
    """Add a keyframe: a copy of the active keyframe at the given frame (edit it afterwards)"""

    bl_idname = "cwf.keyframe_add"
    bl_label = "Add Wrinkle Keyframe"

    frame: IntProperty(name="Frame", description="Timeline frame of the new keyframe (-1: the current frame; other negative frames are frames)", default=-1)  # type: ignore[valid-type]

    def execute(self, context: bpy.types.Context) -> set[str]:
        res = run_on_active(self, context, api.add_keyframe, None if self.frame == -1 else self.frame)
        if res == {"FINISHED"}:
            follow_new_keyframe(context, context.active_object)
        return res


class CWF_OT_keyframe_remove(KeyframeStepOp, bpy.types.Operator):
    """Remove the active keyframe and its data"""

    bl_idname = "cwf.keyframe_remove"
    bl_label = "Remove Wrinkle Keyframe"

    def execute(self, context: bpy.types.Context) -> set[str]:
        return run_on_active(self, context, api.remove_keyframe)


class CWF_OT_keyframe_jump(bpy.types.Operator):
    """Move the playhead to the active keyframe's frame"""

    bl_idname = "cwf.keyframe_jump"
    bl_label = "Jump to Wrinkle Keyframe"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return poll_keyframe(cls, context)

    def execute(self, context: bpy.types.Context) -> set[str]:
        context.scene.frame_set(active_keyframe(context.active_object).frame)
        return {"FINISHED"}


class CWF_OT_clear(MeshStepOp, bpy.types.Operator):
    """Remove all wrinkle keyframes, patches and solve results from the object"""

    bl_idname = "cwf.clear"
    bl_label = "Clear Wrinkle Data"

    def execute(self, context: bpy.types.Context) -> set[str]:
        return run_on_active(self, context, api.clear)


CLASSES = (CWF_OT_keyframe_add, CWF_OT_keyframe_remove, CWF_OT_keyframe_jump, CWF_OT_clear)
