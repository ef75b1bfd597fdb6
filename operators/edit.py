"""Edit: a new keyframe from the active one with its patches' operations (or a global edit)."""

from __future__ import annotations

import bpy
from bpy.props import IntProperty

from ..cwf_addon import api, redraw, state
from ._common import USER_ERRORS, KeyframeStepOp, fail, follow_new_keyframe, object_mode


class CWF_OT_edit_keyframe(KeyframeStepOp, bpy.types.Operator):
    """Create an edited keyframe at a frame: the active keyframe with its patches' edits applied (no patches: the global edit)"""

    bl_idname = "cwf.edit_keyframe"
    bl_label = "Create Edited Keyframe"

    frame: IntProperty(name="Frame", description="Frame of the new keyframe (-1: the source frame + the object's frame offset; other negative frames are frames)", default=-1)  # type: ignore[valid-type]

    def execute(self, context: bpy.types.Context) -> set[str]:
        obj = context.active_object
        try:
            with object_mode(obj):
                kf = api.edit(obj, frame=None if self.frame == -1 else self.frame)
                if obj.cwf.preview_mode == "EDIT":
                    obj.cwf.preview_mode = "TIMELINE"
        except USER_ERRORS as exc:
            return fail(self, exc)
        follow_new_keyframe(context, obj)
        flag = None if kf.is_global else state.read_face_flag(obj, kf.uid)
        kind = "global" if flag is None else f"{int((flag == 1).sum())} patch faces"
        self.report({"INFO"}, f"Edited keyframe at frame {kf.frame} ({kind})")
        redraw.sidebars()  # what the panels show changed: at once
        return {"FINISHED"}


CLASSES = (CWF_OT_edit_keyframe,)
