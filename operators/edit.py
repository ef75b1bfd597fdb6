"""Edit: a new keyframe from the active one with its patches' operations (or a global edit)."""

from __future__ import annotations

import bpy
from bpy.props import IntProperty

from ..cwf_addon import bridge, state, workflow
from ..pipeline.errors import KeyframeError
from ._common import USER_ERRORS, active_keyframe, fail, object_mode, poll_keyframe, poll_not_solving


class CWF_OT_edit_keyframe(bpy.types.Operator):
    """Create an edited keyframe at a frame: the active keyframe with its patches' edits applied (no patches: the global edit)"""

    bl_idname = "cwf.edit_keyframe"
    bl_label = "Create Edited Keyframe"
    bl_options = {"REGISTER", "UNDO"}

    frame: IntProperty(name="Frame", description="Frame of the new keyframe (-1: source frame + the object's frame offset)", default=-1)  # type: ignore[valid-type]

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return poll_keyframe(cls, context) and poll_not_solving(cls, context)

    def execute(self, context: bpy.types.Context) -> set[str]:
        obj = context.active_object
        try:
            with object_mode(obj):
                snap = bridge.snapshot(obj)
                src = active_keyframe(obj)
                frame = src.frame + obj.cwf.edit_frame_offset if self.frame < 0 else self.frame
                if any(k.frame == frame for k in obj.cwf.keyframes):
                    raise KeyframeError(f"There is already a keyframe at frame {frame}: pick another frame")
                res = workflow.compute_edit(obj, snap, src)
                state.add_keyframe(
                    obj, snap, res.key, frame=frame, name=f"Edit @{frame}", source_uid=src.uid,
                    face_flag=None if res.is_global else res.face_flag, is_global=bool(res.is_global),
                )
                if obj.cwf.preview_mode == "EDIT":
                    obj.cwf.preview_mode = "TIMELINE"
        except USER_ERRORS as exc:
            return fail(self, exc)
        kind = "global" if res.is_global else f"{int((res.face_flag == 1).sum())} patch faces"
        self.report({"INFO"}, f"Edited keyframe at frame {frame} ({kind})")
        return {"FINISHED"}


CLASSES = (CWF_OT_edit_keyframe,)
