"""Bake operators: shape keys, PC2 point cache, remove bake (blocking; work headless too)."""

from __future__ import annotations

import bpy

from ..cwf_addon import api, bake_scene
from ..cwf_addon.properties import BakeSettings, CacheFolderSetting
from ..pipeline.errors import BakeCancelled
from ._common import USER_ERRORS, object_mode, poll_mesh, poll_not_solving


def _poll_solved(cls, context: bpy.types.Context) -> bool:
    if not (poll_mesh(cls, context) and poll_not_solving(cls, context)):
        return False
    obj = context.active_object
    if obj.cwf_bake.is_result:
        cls.poll_message_set("This is a baked object: select its source to bake again")
        return False
    if not getattr(getattr(obj, "cwf", None), "solved_digest", ""):
        cls.poll_message_set("No solved frames: run Solve first")
        return False
    return True


class _BakeOp(BakeSettings):
    """The bake settings, with the same definitions and defaults as ``CWF_PG_bake``; ``invoke``
    takes the object's ``cwf_bake`` values for the ones the caller did not set."""

    bl_options = {"REGISTER", "UNDO"}
    MODE = "PC2"
    SETTINGS = ("levels", "use_keyframe_range", "frame_start", "frame_end", "scale", "hide_source")

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return _poll_solved(cls, context)

    def invoke(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        s = context.active_object.cwf_bake
        for name in self.SETTINGS:
            if not self.properties.is_property_set(name):
                setattr(self, name, getattr(s, name))
        return self.execute(context)

    def execute(self, context: bpy.types.Context) -> set[str]:
        obj = context.active_object
        frames = None if self.use_keyframe_range else (self.frame_start, self.frame_end)
        wm = context.window_manager
        wm.progress_begin(0, 1)

        def progress(i: int, n: int) -> None:
            wm.progress_update(i / max(n, 1))
            if bpy.app.background and (i == n or i % 25 == 0):
                print(f"cwf bake: frame {i}/{n}", flush=True)

        try:
            with object_mode(obj):
                res = api.bake(
                    obj, mode=self.MODE, levels=self.levels, frames=frames, out=getattr(self, "output_dir", ""),
                    scale=self.scale, hide_source=self.hide_source, progress=progress,
                )
        except (*USER_ERRORS, BakeCancelled) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        finally:
            wm.progress_end()
        s = obj.cwf_bake
        s.mode = self.MODE
        for name in self.SETTINGS:
            setattr(s, name, getattr(self, name))
        self.report(
            {"INFO"},
            f"Baked {res.n_frames} frames x {res.n_vertices:,} vertices to '{res.object.name}' in {res.seconds:.1f} s",
        )
        return {"FINISHED"}


class CWF_OT_bake_shape_keys(_BakeOp, bpy.types.Operator):
    """Bake the solved wrinkles to one shape key per frame on a generated upsampled object (small meshes)"""

    bl_idname = "cwf.bake_shape_keys"
    bl_label = "Bake to Shape Keys"
    MODE = "SHAPE_KEYS"


class CWF_OT_bake_pc2(_BakeOp, CacheFolderSetting, bpy.types.Operator):
    """Bake the solved wrinkles to a PC2 point cache played by a Mesh Cache modifier (large meshes)"""

    bl_idname = "cwf.bake_pc2"
    bl_label = "Bake to Point Cache"
    MODE = "PC2"
    SETTINGS = (*_BakeOp.SETTINGS, "output_dir")

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if not _poll_solved(cls, context):
            return False
        if not bpy.data.filepath and context.active_object.cwf_bake.output_dir.startswith("//"):
            cls.poll_message_set("Save the .blend first: the cache folder is relative to it")
            return False
        return True


class CWF_OT_remove_bake(bpy.types.Operator):
    """Delete the baked object, its modifier/shape keys and the cache files it wrote"""

    bl_idname = "cwf.remove_bake"
    bl_label = "Remove Bake"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if not poll_mesh(cls, context):
            return False
        obj = context.active_object
        if bake_scene.find_result(obj) is None and not obj.cwf_bake.baked_files:
            cls.poll_message_set("This object has no bake")
            return False
        return True

    def execute(self, context: bpy.types.Context) -> set[str]:
        obj = context.active_object
        try:
            source = obj.cwf_bake.source if obj.cwf_bake.is_result else obj
            with object_mode(obj):
                removed = api.remove_bake(obj)
        except USER_ERRORS as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        if source is not None and source.name in context.view_layer.objects:
            context.view_layer.objects.active = source
        self.report({"INFO"}, f"Removed bake ({len(removed)} file(s) deleted)")
        return {"FINISHED"}


CLASSES = (CWF_OT_bake_shape_keys, CWF_OT_bake_pc2, CWF_OT_remove_bake)
