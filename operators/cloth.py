"""Keyframes from Cloth: Compression keyframes every few frames of a deforming mesh, then one solve."""

from __future__ import annotations

import bpy
from bpy.props import BoolProperty, IntProperty, StringProperty

from ..cwf_addon import api, redraw
from ..cwf_addon.properties import CompressionSettings, auto_size_property, setting_property
from ._common import USER_ERRORS, RememberedSettingsOp, fail, object_mode

# the Generate panel's remembered settings (``Scene.cwf_generate``) this operator takes when the
# caller did not set them: its own name -> the panel's
REMEMBERED = {name: name for name in ("rest", "rest_frame", "rest_object", "compression_threshold",
                                      "compression_gain", "compression_smoothing", "auto_size", "wavelength",
                                      "amplitude", "mask_group")} | {"every": "keyframe_every"}


class CWF_OT_keyframes_from_cloth(RememberedSettingsOp, CompressionSettings, bpy.types.Operator):
    """Generate Compression keyframes every few frames of the deforming mesh (a baked cloth, an armature, \
shape keys), then solve the wrinkle animation over all of them"""

    bl_idname = "cwf.keyframes_from_cloth"
    bl_label = "Keyframes from Cloth"
    bl_options = {"REGISTER", "UNDO"}
    REMEMBERED = REMEMBERED

    every: setting_property("keyframe_every")  # type: ignore[valid-type]
    use_simulation_range: BoolProperty(  # type: ignore[valid-type]
        name="Simulation Range",
        description="From the first to the last frame of the cloth's cache (else the scene's range); off: Start..End",
        default=True,
    )
    frame_start: IntProperty(name="Start", description="First frame (Simulation Range off)", default=1)  # type: ignore[valid-type]
    frame_end: IntProperty(name="End", description="Last frame (Simulation Range off)", default=100)  # type: ignore[valid-type]
    auto_size: auto_size_property(False)  # type: ignore[valid-type]
    wavelength: setting_property("wavelength")  # type: ignore[valid-type]
    amplitude: setting_property("amplitude")  # type: ignore[valid-type]
    mask_group: StringProperty(name="Mask", description="Optional vertex group: its weights scale the amplitude")  # type: ignore[valid-type]
    replace: BoolProperty(  # type: ignore[valid-type]
        name="Replace", description="Replace generated keyframes already on those frames (their patches are kept)",
        default=False,
    )
    solve: BoolProperty(name="Solve", description="Solve the wrinkle animation over the new keyframes", default=True)  # type: ignore[valid-type]
    guide_frames: IntProperty(  # type: ignore[valid-type]
        name="Guide Frames", description="Solver frames per keyframe pair (0: the object's setting)", default=0,
        soft_min=0, soft_max=400,
    )

    def execute(self, context: bpy.types.Context) -> set[str]:
        # with a window (a click, the redo panel, a script in the UI) the solve runs as a background
        # job (its own undo step, bar and cancel); headless it blocks
        background_solve = not bpy.app.background and context.window is not None
        obj = context.active_object
        info: dict = {}
        try:
            rest = api.rest_choice(self.rest, self.rest_frame, self.rest_object)
            frames = None if self.use_simulation_range else (self.frame_start, self.frame_end)
            with object_mode(obj):
                kfs = api.keyframes_from_deformation(
                    obj, frames=frames, every=self.every, rest=rest, wavelength=self.wavelength,
                    amplitude=self.amplitude, auto_size=self.auto_size, threshold=self.compression_threshold,
                    gain=self.compression_gain, smoothing=self.compression_smoothing, mask_group=self.mask_group,
                    replace=self.replace, solve=False, info=info,
                )
        except USER_ERRORS as exc:
            return fail(self, exc)
        msg = f"{len(kfs)} keyframes from the cloth at frames {', '.join(str(k.frame) for k in kfs)}"
        if info["empty"]:
            msg += f" (no compression on frame {', '.join(map(str, info['empty']))}: no wrinkles there)"
        if info["skipped"]:
            msg += f"; none on {', '.join(map(str, info['skipped']))} (no compression)"
        if not self.solve:
            self.report({"INFO"}, msg)
        elif background_solve:
            self.report({"INFO"}, msg + "; solving")
            bpy.ops.cwf.solve("INVOKE_DEFAULT", frames=self.guide_frames)
        else:
            try:  # the keyframes are made either way: a failed solve is reported, and they stay
                with object_mode(obj):
                    api.solve(obj, guide_frames=self.guide_frames or None)
                self.report({"INFO"}, msg + "; solved")
            except USER_ERRORS as exc:
                self.report({"WARNING"}, f"{msg}; the solve failed: {exc}")
        redraw.sidebars()  # what the panels show changed: at once
        return {"FINISHED"}


CLASSES = (CWF_OT_keyframes_from_cloth,)
