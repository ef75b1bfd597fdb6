"""Object-mode and selection helpers shared by the operators and the jobs they start (main thread)."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import bpy


@contextlib.contextmanager
def object_mode(obj: bpy.types.Object) -> Iterator[None]:
    """Work in Object Mode (attribute writes in Edit Mode would be lost), then restore the mode
    where it can be: not on an object the block hid (a bake hides its source; Blender refuses to
    edit a hidden object) or that is no longer active."""
    mode = obj.mode
    if mode != "OBJECT":
        bpy.ops.object.mode_set(mode="OBJECT")
    try:
        yield
    finally:
        if mode != "OBJECT" and bpy.context.active_object is obj and obj.visible_get():
            bpy.ops.object.mode_set(mode=mode)


def select_only(context: bpy.types.Context, obj: bpy.types.Object) -> None:
    """Make ``obj`` the selected, active object (after a bake: its panel is what the sidebar shows)."""
    vl = context.view_layer
    vl.update()  # a just-linked object gets its base in the view layer here
    if obj.name not in vl.objects:
        return
    for o in context.selected_objects:
        o.select_set(False)
    obj.select_set(True)
    vl.objects.active = obj
