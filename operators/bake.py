"""Bake operators: shape keys, PC2 point cache, wrinkle maps, remove bake, select the source.

In the UI (``invoke`` with a window) a bake runs like the solve: :class:`BakeTask` samples a
deforming base on the main thread a few frames per timer tick, a worker process upsamples and
writes the frames (``pipeline.bake_process``: arrays and files only, the same core as
``bake_scene.compute_frames``; a thread would share the interpreter lock with the UI), and the
main thread installs the result; progress in the status bar and the Bake panel, Esc or Cancel stop it and
leave the scene and files as they were.  ``execute`` (scripts, ``-b``) blocks.

After a bake the baked object is selected and active, so its panel (what it is, Remove Bake,
Select Source) is what the sidebar shows; a map bake has no baked object (the maps are on the
object itself), whose Bake panel then shows the maps, Use/Remove Wrinkle Maps and Remove Bake.
"""

from __future__ import annotations

import json
import logging
import os

import bpy
from bpy.props import BoolProperty

from ..cwf_addon import api, bake_scene, jobs, redraw
from ..cwf_addon.bake_session import BakeTask, bake_report
from ..cwf_addon.jobs import JobKind
from ..cwf_addon.modes import select_only
from ..cwf_addon.properties import MAP_SETTING_NAMES, BakeSettings, CacheFolderSetting, MapSettings
from ..pipeline.bake_request import BakeRequest
from ..pipeline.errors import BakeCancelled
from ._common import USER_ERRORS, object_mode, poll_idle, poll_mesh
from .modal import ModalJob

log = logging.getLogger(__name__)



def _poll_solved(cls, context: bpy.types.Context) -> bool:
    if not (poll_mesh(cls, context) and poll_idle(cls, context)):
        return False
    obj = context.active_object
    if obj.cwf_bake.is_result:
        cls.poll_message_set("This is a baked object: select its source to bake again")
        return False
    if not getattr(getattr(obj, "cwf", None), "solved_digest", ""):
        cls.poll_message_set("No solved frames: run Solve first")
        return False
    return True


class _BakeOp(BakeSettings, ModalJob):
    """The bake settings, with the same definitions and defaults as ``CWF_PG_bake``; ``invoke``
    takes the object's ``cwf_bake`` values for the ones the caller did not set.  In the UI the bake
    runs in the background (:class:`BakeTask`); under ``-b`` or without a window it blocks."""

    bl_options = {"REGISTER", "UNDO"}
    MODE = "PC2"
    #: taken from the Bake panel's record (``cwf_bake``) when not set, and remembered there
    SETTINGS = ("levels", "use_keyframe_range", "frame_start", "frame_end", "scale", "hide_source")
    #: taken from the panel too, but not remembered: a decision for one bake (a script's True must not stick)
    ONCE = ("allow_provisional",)

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return _poll_solved(cls, context)

    def invoke(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        s = context.active_object.cwf_bake
        for name in (*self.SETTINGS, *self.ONCE):
            if not self.properties.is_property_set(name):
                setattr(self, name, getattr(s, name))
        if bpy.app.background or context.window is None:
            return self.execute(context)
        obj = context.active_object
        try:
            if obj.mode == "EDIT":  # the bake reads the mesh and adds objects: Object Mode, as a solve
                bpy.ops.object.mode_set(mode="OBJECT")
            task = BakeTask(obj, self._request(obj))
        except USER_ERRORS as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self._remember(obj)
        return self.start_job(context, JobKind.BAKE, task)

    def _request(self, obj: bpy.types.Object) -> BakeRequest:
        """The checked request of this bake from the operator's properties (those of its mode:
        ``_mode_values``); ``offset_only`` is the object's Bake panel setting."""
        frames = None if self.use_keyframe_range else (self.frame_start, self.frame_end)
        return api.bake_request(obj, mode=self.MODE, levels=self.levels, frames=frames, scale=self.scale,
                                allow_provisional=self.allow_provisional, **self._mode_values())

    def _mode_values(self) -> dict:
        """The request's fields only this operator's mode has (the PC2 bake's folder)."""
        folder = {"out": self.output_dir} if isinstance(self, CacheFolderSetting) else {}
        return {"hide_source": self.hide_source, **folder}

    def _remember(self, obj: bpy.types.Object) -> None:
        s = obj.cwf_bake
        s.mode = self.MODE
        for name in self.SETTINGS:
            setattr(s, name, getattr(self, name))

    def execute(self, context: bpy.types.Context) -> set[str]:
        obj = context.active_object
        wm = context.window_manager
        wm.progress_begin(0, 1)

        def progress(i: int, n: int) -> None:
            wm.progress_update(i / max(n, 1))
            if i == n or i % 25 == 0:
                log.info("bake of '%s': frame %d/%d", obj.name, i, n)

        try:
            jobs.require_idle("bake")
            with object_mode(obj):
                res = api.bake(obj, self._request(obj), progress=progress)
        except (*USER_ERRORS, BakeCancelled) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        finally:
            wm.progress_end()
        self._remember(obj)
        select_only(context, res.object)
        self.report({"WARNING"} if res.info.get("warnings") else {"INFO"}, bake_report(res, res.seconds))
        redraw.sidebars()  # what the panels show changed: at once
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


class CWF_OT_bake_maps(_BakeOp, MapSettings, bpy.types.Operator):
    """Bake the solved wrinkles to animated height and normal maps in the mesh's UV map (image sequences), played on the mesh itself"""

    bl_idname = "cwf.bake_maps"
    bl_label = "Bake Wrinkle Maps"
    MODE = "MAPS"
    SETTINGS = (*(n for n in _BakeOp.SETTINGS if n != "hide_source"), *MAP_SETTING_NAMES)

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if not _poll_solved(cls, context):
            return False
        obj = context.active_object
        if not len(obj.data.uv_layers):
            cls.poll_message_set("The mesh has no UV map: unwrap it first (UV > Smart UV Project)")
            return False
        if not bpy.data.filepath and obj.cwf_bake.maps_dir.startswith("//"):
            cls.poll_message_set("Save the .blend first: the maps folder is relative to it")
            return False
        return True

    def _mode_values(self) -> dict:
        return self.map_values()


class CWF_OT_remove_bake(bpy.types.Operator):
    """Delete the baked object, its modifier/shape keys and the cache files it wrote"""

    bl_idname = "cwf.remove_bake"
    bl_label = "Remove Bake"
    bl_options = {"REGISTER", "UNDO"}

    delete_files: BoolProperty(  # type: ignore[valid-type]
        name="Delete Files Now",
        description="Delete the cache files for good (an undo then brings back a bake without its cache: re-bake it). "
        "Off: they are kept aside until you open another file or quit, so an undo brings the whole bake back",
        default=False,
    )

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if not poll_mesh(cls, context):
            return False
        obj = context.active_object
        if bake_scene.find_result(obj) is None and not obj.cwf_bake.baked_files:
            cls.poll_message_set("This object has no bake")
            return False
        return True

    def invoke(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        # the confirmation, with the one choice that cannot be undone
        return context.window_manager.invoke_props_dialog(self, confirm_text="Remove Bake")

    def draw(self, context: bpy.types.Context) -> None:
        col = self.layout.column()
        col.label(text="Remove the baked object?")
        col.prop(self, "delete_files")
        col.label(text="Undo brings the bake back" if not self.delete_files else "Undo cannot bring the files back",
                  icon="INFO" if not self.delete_files else "ERROR")

    def execute(self, context: bpy.types.Context) -> set[str]:
        obj = context.active_object
        try:
            source = obj.cwf_bake.source if obj.cwf_bake.is_result else obj
            with object_mode(obj):
                removed = api.remove_bake(obj, delete_files=self.delete_files)
        except USER_ERRORS as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        if source is not None and source.name in context.view_layer.objects:
            context.view_layer.objects.active = source
        how = "deleted" if self.delete_files else "kept for undo until the file is closed"
        self.report({"INFO"}, f"Removed bake ({len(removed)} cache file(s) {how})")
        redraw.sidebars()  # what the panels show changed: at once
        return {"FINISHED"}


class CWF_OT_rebake(bpy.types.Operator):
    """Bake the source again as it was baked (its levels, frames and cache folder; a bake whose cache file is missing)"""

    bl_idname = "cwf.rebake"
    bl_label = "Re-bake"
    # no undo step of its own: the bake it starts makes one when it finishes
    bl_options = {"REGISTER"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if not (poll_mesh(cls, context) and poll_idle(cls, context)):
            return False
        rec = context.active_object.cwf_bake
        source = rec.source if rec.is_result else context.active_object
        if source is None or rec.baked_mode != "PC2":
            cls.poll_message_set("No point-cache bake with a source to bake again")
            return False
        return True

    def invoke(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        return self._bake(context, "INVOKE_DEFAULT")

    def execute(self, context: bpy.types.Context) -> set[str]:
        return self._bake(context, "EXEC_DEFAULT")

    def _bake(self, context: bpy.types.Context, how: str) -> set[str]:
        obj = context.active_object
        source = obj.cwf_bake.source if obj.cwf_bake.is_result else obj
        rec = source.cwf_bake
        # as recorded: the same levels, frames and folder (so the cache comes back where it was);
        # scale and the source's visibility from the Bake panel (they are not recorded)
        files = json.loads(rec.baked_files or "[]")
        again = dict(levels=rec.baked_levels, use_keyframe_range=False, frame_start=rec.baked_frame_start,
                     frame_end=rec.baked_frame_end, scale=rec.scale, hide_source=rec.hide_source)
        if files:
            again["output_dir"] = os.path.dirname(files[0]) or rec.output_dir
        with context.temp_override(active_object=source, object=source, selected_objects=[source]):
            try:
                res = bpy.ops.cwf.bake_pc2(how, **again)
            except RuntimeError as exc:  # its poll refused (e.g. the solve is out of date): say why
                self.report({"ERROR"}, str(exc).removeprefix("Error: ").strip())
                return {"CANCELLED"}
        return {"FINISHED"} if res & {"FINISHED", "RUNNING_MODAL"} else {"CANCELLED"}


class CWF_OT_select_source(bpy.types.Operator):
    """Select the object this bake was made from (unhidden for editing while the bake stays)"""

    bl_idname = "cwf.select_source"
    bl_label = "Select Source"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        obj = context.active_object
        if obj is None or not obj.cwf_bake.is_result or obj.cwf_bake.source is None:
            cls.poll_message_set("The active object is not a wrinkle bake")
            return False
        if obj.cwf_bake.source.name not in context.view_layer.objects:
            cls.poll_message_set("The source object is not in this view layer")
            return False
        return True

    def execute(self, context: bpy.types.Context) -> set[str]:
        src = context.active_object.cwf_bake.source
        src.hide_viewport = False  # a bake hides its source; to edit it again it must show
        src.hide_set(False)
        select_only(context, src)
        redraw.sidebars()  # what the panels show changed: at once
        return {"FINISHED"}


CLASSES = (CWF_OT_bake_shape_keys, CWF_OT_bake_pc2, CWF_OT_bake_maps, CWF_OT_remove_bake, CWF_OT_rebake,
           CWF_OT_select_source)
