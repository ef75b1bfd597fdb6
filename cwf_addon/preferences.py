"""Add-on preferences, with defaults when the add-on is imported as a plain package."""

from __future__ import annotations

import bpy
from bpy.props import EnumProperty, IntProperty

from .. import __package__ as _base_package

ADDON_ID = _base_package


class CWF_AddonPreferences(bpy.types.AddonPreferences):
    bl_idname = ADDON_ID

    preview_levels: IntProperty(  # type: ignore[valid-type]
        name="Preview Levels",
        description="Upsampling levels of the viewport preview object",
        default=2,
        min=0,
        max=4,
    )
    worker_mode: EnumProperty(  # type: ignore[valid-type]
        name="Solver Worker",
        description="Where interactive solves run",
        items=[
            ("PROCESS", "Process", "A separate Python process (safest; can be stopped at once)"),
            ("THREAD", "Thread", "A numpy-only thread in Blender's process"),
        ],
        default="PROCESS",
    )

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        layout.prop(self, "preview_levels")
        layout.prop(self, "worker_mode")


class _DefaultPreferences:
    """Stand-in with the declared defaults when ``context.preferences.addons`` lacks us."""

    preview_levels = 2
    worker_mode = "PROCESS"


def get_preferences(context: bpy.types.Context | None = None) -> CWF_AddonPreferences | _DefaultPreferences:
    """The add-on preferences, or defaults when not installed as an add-on/extension."""
    context = context or bpy.context
    addon = context.preferences.addons.get(ADDON_ID)
    if addon is None or addon.preferences is None:
        return _DefaultPreferences()
    return addon.preferences


CLASSES = (CWF_AddonPreferences,)
