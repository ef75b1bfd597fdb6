"""Wrinkle-map operators: wire the baked maps into the material(s), take them out again."""

from __future__ import annotations

import bpy

from ..cwf_addon import api, material_maps
from ..cwf_addon.maps import maps_record
from ._common import poll_idle, poll_mesh, run_on_active


class CWF_OT_apply_maps(bpy.types.Operator):
    """Use the baked wrinkle maps in the object's material(s): image sequences into a Normal Map and a Displacement node"""

    bl_idname = "cwf.apply_maps"
    bl_label = "Use Wrinkle Maps"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if not (poll_mesh(cls, context) and poll_idle(cls, context)):
            return False
        if maps_record(context.active_object) is None:
            cls.poll_message_set("The active object has no baked wrinkle maps: bake them first (Bake To: Wrinkle Maps)")
            return False
        return True

    def execute(self, context: bpy.types.Context) -> set[str]:
        return run_on_active(self, context, api.apply_maps)


class CWF_OT_remove_maps(bpy.types.Operator):
    """Take the wrinkle-map nodes out of the object's material(s) again (the map files stay)"""

    bl_idname = "cwf.remove_maps"
    bl_label = "Remove Wrinkle Maps"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if not poll_mesh(cls, context):
            return False
        if not material_maps.has_maps(context.active_object):
            cls.poll_message_set("The active object's materials have no wrinkle maps")
            return False
        return True

    def execute(self, context: bpy.types.Context) -> set[str]:
        return run_on_active(self, context, api.remove_maps)


CLASSES = (CWF_OT_apply_maps, CWF_OT_remove_maps)
