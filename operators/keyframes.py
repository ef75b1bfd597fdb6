"""Keyframe list operators: add, remove, jump; clear."""

from __future__ import annotations

import bpy
from bpy.props import IntProperty

from ..cwf_addon import bridge, state
from ..pipeline.errors import KeyframeError
from ._common import (
    USER_ERRORS,
    active_keyframe,
    fail,
    object_mode,
    poll_keyframe,
    poll_mesh,
    poll_not_solving,
)


class CWF_OT_keyframe_add(bpy.types.Operator):
    """Add a keyframe: a copy of the active keyframe at the given frame (edit it afterwards)"""

    bl_idname = "cwf.keyframe_add"
    bl_label = "Add Wrinkle Keyframe"
    bl_options = {"REGISTER", "UNDO"}

    frame: IntProperty(name="Frame", description="Timeline frame of the new keyframe (-1: current frame)", default=-1)  # type: ignore[valid-type]

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return poll_keyframe(cls, context) and poll_not_solving(cls, context)

    def execute(self, context: bpy.types.Context) -> set[str]:
        obj = context.active_object
        frame = context.scene.frame_current if self.frame < 0 else self.frame
        try:
            with object_mode(obj):
                snap = bridge.snapshot(obj)
                src = active_keyframe(obj)
                if any(k.frame == frame for k in obj.cwf.keyframes):
                    raise KeyframeError(f"There is already a keyframe at frame {frame}: pick another frame")
                key = state.read_keyframe(obj, snap, src.uid)
                state.add_keyframe(obj, snap, key, frame=frame, name=f"Copy @{frame}", source_uid=src.uid)
        except USER_ERRORS as exc:
            return fail(self, exc)
        return {"FINISHED"}


class CWF_OT_keyframe_remove(bpy.types.Operator):
    """Remove the active keyframe and its data"""

    bl_idname = "cwf.keyframe_remove"
    bl_label = "Remove Wrinkle Keyframe"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return poll_keyframe(cls, context) and poll_not_solving(cls, context)

    def execute(self, context: bpy.types.Context) -> set[str]:
        obj = context.active_object
        cwf = obj.cwf
        with object_mode(obj):
            idx = cwf.active_keyframe
            kf = cwf.keyframes[idx]
            for p in kf.patches:
                a = obj.data.attributes.get(p.face_attribute)
                if a is not None:
                    obj.data.attributes.remove(a)
            state.remove_keyframe_data(obj.data, kf.uid)
            cwf.keyframes.remove(idx)
            cwf.jump_on_select, jump = False, cwf.jump_on_select
            cwf.active_keyframe = min(idx, len(cwf.keyframes) - 1) if len(cwf.keyframes) else 0
            cwf.jump_on_select = jump
        return {"FINISHED"}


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


class CWF_OT_clear(bpy.types.Operator):
    """Remove all wrinkle keyframes, patches and solve results from the object"""

    bl_idname = "cwf.clear"
    bl_label = "Clear Wrinkle Data"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return poll_mesh(cls, context) and poll_not_solving(cls, context)

    def execute(self, context: bpy.types.Context) -> set[str]:
        obj = context.active_object
        with object_mode(obj):
            state.clear_all(obj.data)
            obj.cwf.keyframes.clear()
            obj.cwf.fingerprint = ""
            obj.cwf.solved_digest = ""
        return {"FINISHED"}


CLASSES = (CWF_OT_keyframe_add, CWF_OT_keyframe_remove, CWF_OT_keyframe_jump, CWF_OT_clear)
