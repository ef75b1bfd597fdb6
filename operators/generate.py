"""Generate Wrinkles: the first keyframe from a direction, a wavelength and an amplitude."""

from __future__ import annotations

import bpy
import numpy as np
from bpy.props import (
    BoolProperty,
    EnumProperty,
    FloatProperty,
    FloatVectorProperty,
    IntProperty,
    StringProperty,
)

from ..cwf_addon import bridge, state, workflow
from ..pipeline.errors import KeyframeError, SelectionError, SettingError
from ._common import USER_ERRORS, fail, object_mode, poll_mesh, poll_not_solving


def _object_scale(obj: bpy.types.Object) -> float:
    """Mean scale of the object: scene-unit lengths / this = object-space lengths."""
    s = np.abs(np.array(obj.matrix_world.to_scale()))
    return float(s.mean()) if s.mean() > 0 else 1.0


class CWF_OT_generate(bpy.types.Operator):
    """Generate a wrinkle keyframe: waves of a given wavelength and amplitude across a chosen direction"""

    bl_idname = "cwf.generate"
    bl_label = "Generate Wrinkles"
    bl_options = {"REGISTER", "UNDO"}

    direction: EnumProperty(  # type: ignore[valid-type]
        name="Direction",
        items=[
            ("AXIS", "World Axis", "Wave vector along a world axis (crests across it)"),
            ("VIEW", "View", "Wave vector along the view's horizontal (crests vertical on screen)"),
            ("CURVATURE", "Principal Curvature", "Wave vector along the maximal principal curvature direction"),
            ("PICKED", "Picked Directions", "Smooth field through the selected edges' directions"),
        ],
        default="AXIS",
    )
    axis: FloatVectorProperty(name="Axis", size=3, default=(0.0, 0.0, 1.0), subtype="XYZ")  # type: ignore[valid-type]
    wavelength: FloatProperty(  # type: ignore[valid-type]
        name="Wavelength", description="Distance between wrinkle crests (scene units)", default=0.25, min=1e-4,
        subtype="DISTANCE", unit="LENGTH",
    )
    amplitude: FloatProperty(  # type: ignore[valid-type]
        name="Amplitude", description="Wrinkle height (scene units)", default=0.02, min=0.0, subtype="DISTANCE",
        unit="LENGTH",
    )
    auto_size: BoolProperty(  # type: ignore[valid-type]
        name="Size from Mesh", description="Wavelength of a few of the mesh's edges and an amplitude of a tenth of it "
        "(instead of the values given)", default=False,
    )
    mask_group: StringProperty(name="Mask", description="Optional vertex group: its weights scale the amplitude")  # type: ignore[valid-type]
    frame: IntProperty(name="Frame", description="Timeline frame of the keyframe (-1: current frame)", default=-1)  # type: ignore[valid-type]
    replace: BoolProperty(  # type: ignore[valid-type]
        name="Regenerate", description="Replace the generated keyframe on this frame (its patches are kept)", default=False,
    )

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return poll_mesh(cls, context) and poll_not_solving(cls, context)

    def invoke(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        g = getattr(context.scene, "cwf_generate", None)
        if g is not None:  # the panel's remembered settings
            for name in ("direction", "axis", "auto_size", "wavelength", "amplitude", "mask_group"):
                if not self.properties.is_property_set(name):
                    setattr(self, name, getattr(g, name))
        return self.execute(context)

    def _axis_object_space(self, context: bpy.types.Context, obj: bpy.types.Object) -> np.ndarray:
        if self.direction == "VIEW":
            rv3d = context.region_data if isinstance(context.region_data, bpy.types.RegionView3D) else None
            if rv3d is None:
                for area in (context.screen.areas if context.screen else []):
                    if area.type == "VIEW_3D":
                        rv3d = area.spaces.active.region_3d
                        break
            if rv3d is None:
                raise SettingError("'View' direction needs a 3D viewport; use a world axis instead")
            from mathutils import Vector

            world = rv3d.view_rotation @ Vector((1.0, 0.0, 0.0))
        else:
            from mathutils import Vector

            world = Vector(self.axis)
        if world.length == 0:
            raise SettingError("The direction axis has zero length")
        local = obj.matrix_world.to_3x3().inverted_safe() @ world
        return np.array(local, dtype=np.float64)

    def _picks(self, obj: bpy.types.Object, snap: bridge.MeshSnapshot) -> tuple[np.ndarray, np.ndarray]:
        me = obj.data
        sel = np.zeros(len(me.edges), dtype=bool)
        me.edges.foreach_get("select", sel)
        if not sel.any():
            raise SelectionError("'Picked Directions': select a few edges in Edit Mode along the wave direction")
        E = bridge.read_edges(me)[sel]
        V = snap.mesh.V
        d = V[E[:, 1]] - V[E[:, 0]]
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        vids = E.ravel()
        dirs = np.repeat(d, 2, axis=0)
        # a vertex on two picked edges: average (sign-aligned to the first)
        uniq, inv = np.unique(vids, return_inverse=True)
        acc = np.zeros((uniq.size, 3))
        ref = np.zeros((uniq.size, 3))
        ref[inv[::-1]] = dirs[::-1]
        sgn = np.where(np.sum(dirs * ref[inv], axis=1) < 0, -1.0, 1.0)
        np.add.at(acc, inv, dirs * sgn[:, None])
        acc /= np.linalg.norm(acc, axis=1, keepdims=True)
        return uniq, acc

    def _check_direction(self, obj: bpy.types.Object, snap, axis: np.ndarray | None) -> float:
        """Share of the surface without wrinkles; refuse a direction that gives none anywhere."""
        if axis is None:
            return 0.0
        share = workflow.no_wrinkle_share(snap.mesh, axis)
        if share > 0.999:
            what = "the view direction" if self.direction == "VIEW" else f"the axis ({', '.join(f'{c:g}' for c in self.axis)})"
            raise SettingError(
                f"Direction: {what} is perpendicular to the surface of '{obj.name}' everywhere, so it would make no "
                "wrinkles: pick an axis along the surface (for a flat XY grid: X or Y)"
            )
        return share

    def _replaced(self, obj: bpy.types.Object, frame: int):
        """The keyframe on ``frame`` that this generate replaces (Regenerate), or None."""
        kf = next((k for k in obj.cwf.keyframes if k.frame == frame), None)
        if kf is None:
            return None
        if not self.replace:
            raise KeyframeError(f"There is already a keyframe at frame {frame}: Regenerate replaces it, or pick another frame")
        if kf.source_uid >= 0:
            raise KeyframeError(
                f"The keyframe at frame {frame} ('{kf.name}') is an edited keyframe: remove it first, or go to a generated one"
            )
        return kf

    def execute(self, context: bpy.types.Context) -> set[str]:
        obj = context.active_object
        frame = context.scene.frame_current if self.frame < 0 else self.frame
        try:
            with object_mode(obj):
                snap = bridge.snapshot(obj)
                state.check_fingerprint(obj, snap)
                old = self._replaced(obj, frame)
                scale = _object_scale(obj)
                wavelength, amplitude = (workflow.auto_size(snap.mesh, scale) if self.auto_size
                                         else (self.wavelength, self.amplitude))
                mask = bridge.vertex_group_weights(obj, self.mask_group) if self.mask_group else None
                axis = self._axis_object_space(context, obj) if self.direction in ("AXIS", "VIEW") else None
                flat = self._check_direction(obj, snap, axis)
                picks = self._picks(obj, snap) if self.direction == "PICKED" else None
                key = workflow.generate_keyframe(
                    snap.mesh, self.direction, wavelength / scale, amplitude / scale,
                    axis=axis, mask=mask, picks=picks,
                )
                if old is not None:
                    state.write_keyframe_data(obj, snap, old.uid, key)
                else:
                    state.add_keyframe(obj, snap, key, frame=frame, name=f"Wrinkles @{frame}")
        except USER_ERRORS as exc:
            return fail(self, exc)
        edges = wavelength / scale / workflow.median_edge_length(snap.mesh)
        verb = "Regenerated" if old is not None else "Keyframe"
        msg = f"{verb} at frame {frame}: wavelength {wavelength:.3g} (about {edges:.1f} edges)"
        if flat > 0.05:
            self.report({"WARNING"}, f"{msg}; no wrinkles on {100 * flat:.0f}% of the surface, where the direction "
                        "is across it (perpendicular)")
        else:
            self.report({"INFO"}, msg)
        return {"FINISHED"}


CLASSES = (CWF_OT_generate,)
