"""Generate Wrinkles: the first keyframe from a direction, a wavelength and an amplitude."""

from __future__ import annotations

import bpy
from bpy.props import BoolProperty, IntProperty

from ..cwf_addon import api, preview, redraw
from ..cwf_addon.properties import GenerateSettings, auto_size_property
from ..pipeline.errors import SettingError
from ._common import USER_ERRORS, RememberedSettingsOp, fail, follow_new_keyframe, object_mode

# the settings the panel remembers in ``Scene.cwf_generate`` (same definitions as the operator's)
REMEMBERED = {name: name for name in ("direction", "axis", "auto_size", "wavelength", "amplitude", "mask_group", "rest",
                                      "rest_frame", "rest_object", "compression_threshold", "compression_gain",
                                      "compression_smoothing")}


def _view_horizontal(context: bpy.types.Context) -> tuple[float, float, float]:
    """The 3D view's horizontal in world space (the VIEW direction's wave vector)."""
    rv3d = context.region_data if isinstance(context.region_data, bpy.types.RegionView3D) else None
    if rv3d is None:
        for area in (context.screen.areas if context.screen else []):
            if area.type == "VIEW_3D":
                rv3d = area.spaces.active.region_3d
                break
    if rv3d is None:
        raise SettingError("'View' direction needs a 3D viewport; use a world axis instead")
    from mathutils import Vector

    return tuple(rv3d.view_rotation @ Vector((1.0, 0.0, 0.0)))


class CWF_OT_generate(RememberedSettingsOp, GenerateSettings, bpy.types.Operator):
    """Generate a wrinkle keyframe: waves of a given wavelength and amplitude across a chosen direction"""

    bl_idname = "cwf.generate"
    bl_label = "Generate Wrinkles"
    bl_options = {"REGISTER", "UNDO"}
    REMEMBERED = REMEMBERED

    auto_size: auto_size_property(False)  # type: ignore[valid-type]
    frame: IntProperty(name="Frame", description="Timeline frame of the keyframe (-1: the current frame; other negative frames are frames)", default=-1)  # type: ignore[valid-type]
    replace: BoolProperty(  # type: ignore[valid-type]
        name="Regenerate", description="Replace the generated keyframe on this frame (its patches are kept)", default=False,
    )

    def execute(self, context: bpy.types.Context) -> set[str]:
        obj = context.active_object
        try:
            axis = _view_horizontal(context) if self.direction == "VIEW" else tuple(self.axis)
            compression = {}
            if self.direction == "COMPRESSION":
                compression = dict(rest=api.rest_choice(self.rest, self.rest_frame, self.rest_object),
                                   threshold=self.compression_threshold, gain=self.compression_gain,
                                   smoothing=self.compression_smoothing)
            with object_mode(obj):
                info: dict = {}
                kf = api.generate(
                    obj, direction=self.direction, axis=axis, wavelength=self.wavelength, amplitude=self.amplitude,
                    auto_size=self.auto_size, mask_group=self.mask_group, frame=None if self.frame == -1 else self.frame,
                    replace=self.replace, info=info, **compression,
                )
                preview.refresh_safely(obj, context.scene)  # a shown preview follows (Regenerate too)
        except USER_ERRORS as exc:
            return fail(self, exc)
        follow_new_keyframe(context, obj)  # a keyframe made on another frame (frame=)
        verb = "Regenerated" if info["replaced"] else "Keyframe"
        msg = f"{verb} at frame {kf.frame}: wavelength {info['wavelength']:.3g} (about {info['edges_per_wave']:.1f} edges)"
        if "max_compression" in info:
            msg += f", compressed up to {100 * info['max_compression']:.0f}%"
            if info["deforming_set"]:
                msg += "; Deforming Base turned on (the keyframe is made for this frame's shape)"
        if info["flat_share"] > 0.05:
            self.report({"WARNING"}, f"{msg}; no wrinkles on {100 * info['flat_share']:.0f}% of the surface, where the "
                        "direction is across it (perpendicular)")
        else:
            self.report({"INFO"}, msg)
        redraw.sidebars()  # what the panels show changed: at once
        return {"FINISHED"}


CLASSES = (CWF_OT_generate,)
