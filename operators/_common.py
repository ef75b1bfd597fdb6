"""Shared pieces of the CWF operators: polls that explain themselves, error reporting."""

from __future__ import annotations

import bpy

from ..cwf_addon import jobs, redraw
from ..cwf_addon.modes import object_mode  # noqa: F401 (the operators' import of it)
from ..pipeline.errors import CWFError, KeyframeError

# What an operator reports and cancels on: user errors only; anything else is a bug and keeps its
# traceback.
USER_ERRORS = (CWFError,)


def poll_mesh(cls, context: bpy.types.Context) -> bool:
    """Active object is a mesh; sets the disabled-tooltip message otherwise."""
    obj = context.active_object
    if obj is None or obj.type != "MESH":
        cls.poll_message_set("Select a mesh object first")
        return False
    if obj.library is not None or obj.data.library is not None:
        cls.poll_message_set("The object or its mesh is linked from a library: make it local first")
        return False
    return True


def poll_idle(cls, context: bpy.types.Context) -> bool:
    """No solve or bake runs (``cwf_addon.jobs``); sets the disabled-tooltip message otherwise."""
    if jobs.busy():
        cls.poll_message_set(jobs.POLL_MESSAGE)
        return False
    return True


class MeshStepOp:
    """A step on the active mesh, refused while a job runs (its own undo step)."""

    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return poll_mesh(cls, context) and poll_idle(cls, context)


class KeyframeStepOp(MeshStepOp):
    """A step on the active keyframe of the active mesh, refused while a job runs."""

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return poll_keyframe(cls, context) and poll_idle(cls, context)


class RememberedSettingsOp(MeshStepOp):
    """A :class:`MeshStepOp` whose invoke (a click, F3) takes the panel's remembered settings
    (``REMEMBERED``: its name -> the panel's) unless the caller set them
    (``properties.copy_remembered``)."""

    REMEMBERED = {}  # no annotation: Blender reads annotations as properties

    def invoke(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        from ..cwf_addon.properties import copy_remembered

        copy_remembered(self, context, self.REMEMBERED)
        return self.execute(context)


def poll_idle_for(cls, action: str) -> bool:
    """:func:`poll_idle` whose disabled-tooltip names the running job, as the refusal of
    ``action`` would (``jobs.require_idle``): "Cannot solve: a wrinkle bake of 'Ball' is already
    running: ..."."""
    try:
        jobs.require_idle(action)
    except CWFError as exc:
        cls.poll_message_set(str(exc))
        return False
    return True


def poll_keyframe(cls, context: bpy.types.Context) -> bool:
    if not poll_mesh(cls, context):
        return False
    cwf = context.active_object.cwf
    if not (0 <= cwf.active_keyframe < len(cwf.keyframes)):
        cls.poll_message_set("No active keyframe: generate wrinkles first")
        return False
    return True


def follow_new_keyframe(context: bpy.types.Context, obj: bpy.types.Object) -> None:
    """After a step that made a new keyframe (now the active one): with **Jump to Frame** on, the
    playhead goes to it, as picking it in the list does."""
    cwf = obj.cwf
    if cwf.jump_on_select and 0 <= cwf.active_keyframe < len(cwf.keyframes) and context.scene is not None:
        frame = cwf.keyframes[cwf.active_keyframe].frame
        if context.scene.frame_current != frame:
            context.scene.frame_set(frame)


def active_keyframe(obj: bpy.types.Object):
    cwf = obj.cwf
    if not (0 <= cwf.active_keyframe < len(cwf.keyframes)):
        raise KeyframeError("No active keyframe: generate wrinkles first")
    return cwf.keyframes[cwf.active_keyframe]


def fail(op: bpy.types.Operator, exc: BaseException) -> set[str]:
    op.report({"ERROR"}, str(exc))
    return {"CANCELLED"}


def run_on_active(op: bpy.types.Operator, context: bpy.types.Context, step, *args, **kwargs) -> set[str]:
    """Run the API ``step(obj, *args, **kwargs)`` on the active object in Object Mode: FINISHED,
    or the user error reported and CANCELLED (the step changed nothing)."""
    obj = context.active_object
    try:
        with object_mode(obj):
            step(obj, *args, **kwargs)
    except USER_ERRORS as exc:
        return fail(op, exc)
    redraw.sidebars()  # a panel this step made available shows at once
    return {"FINISHED"}
