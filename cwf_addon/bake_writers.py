"""Writers into Blender data for a bake: the fine mesh, its shape keys and their F-curves.

Each takes arrays (from ``pipeline.fine_positions``) and makes or fills bpy datablocks with
``foreach_set`` (no per-vertex Python loops).  Main thread only.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import bpy
import numpy as np

from ..pipeline.errors import BakeError
from ..pipeline.fine_positions import tick

log = logging.getLogger(__name__)

__all__ = ["new_mesh", "fill_mesh", "copy_surface", "read_evaluated_positions", "add_shape_keys"]


def new_mesh(name: str, positions: np.ndarray, faces: np.ndarray) -> bpy.types.Mesh:
    """A smooth-shaded mesh datablock ``name`` from ``positions (nV, 3)`` and triangles
    ``faces (nF, 3)`` (see :func:`fill_mesh`)."""
    me = bpy.data.meshes.new(name)
    fill_mesh(me, positions, faces)
    return me


def fill_mesh(me: bpy.types.Mesh, positions: np.ndarray, faces: np.ndarray, *, smooth: bool = True) -> None:
    """Replace ``me``'s geometry by ``positions (nV, 3)`` and triangles ``faces (nF, 3)`` via
    ``foreach_set`` (about 1 s at 1M vertices; ``from_pydata`` goes through Python lists).

    ``smooth``: shade smooth (bakes); the preview keeps Blender's flat default.
    """
    P = np.ascontiguousarray(positions, dtype=np.float32)
    Fc = np.ascontiguousarray(faces, dtype=np.int32)
    nV, nF = P.shape[0], Fc.shape[0]
    if len(me.vertices) or len(me.polygons):  # an existing mesh (preview rebuild); a new one is empty
        me.clear_geometry()
    me.vertices.add(nV)
    me.loops.add(3 * nF)
    me.polygons.add(nF)
    me.vertices.foreach_set("co", P.ravel())
    me.loops.foreach_set("vertex_index", Fc.ravel())
    me.polygons.foreach_set("loop_start", np.arange(0, 3 * nF, 3, dtype=np.int32))
    me.update(calc_edges=True)
    if not smooth:
        return
    if hasattr(me, "shade_smooth"):
        me.shade_smooth()
    else:  # Blender < 4.1
        me.polygons.foreach_set("use_smooth", np.ones(nF, dtype=bool))


def copy_surface(source: bpy.types.Object, me: bpy.types.Mesh, base_faces: np.ndarray, levels: int) -> list[str]:
    """Give the fine mesh ``me`` (a bake's: fine triangle ``f`` lies in base triangle
    ``f // 4**levels``, ``solver.upsample``'s order) the source's material slot per face and its UV
    maps, each corner's UV interpolated as the surface is (``pipeline.maps.uv.fine_corner_uvs``):
    an image-textured material, a UV-based shader and a USD or Alembic export of the result then
    match the source's.  ``base_faces (nF, 3)``: the solve's triangles.  Returns the UV maps
    written.  A source whose triangulation is not the solve's any more is left out (logged)."""
    from ..pipeline.maps.uv import fine_corner_uvs
    from . import bridge, maps

    src = source.data
    snap = bridge.snapshot(source)
    n_fine = base_faces.shape[0] * 4 ** int(levels)
    if not np.array_equal(snap.mesh.F, base_faces) or len(me.polygons) != n_fine:
        log.warning("'%s': its triangles are not the solve's: the baked mesh gets no UV maps or material slots",
                    source.name)
        return []
    material = np.empty(len(src.polygons), dtype=np.int32)
    src.polygons.foreach_get("material_index", material)
    me.polygons.foreach_set("material_index", np.repeat(material[snap.tri_poly], 4 ** int(levels)))
    if not len(src.uv_layers):
        return []
    loops = maps.corner_loops(src, snap)
    for layer in src.uv_layers:
        fine = fine_corner_uvs(maps.corner_uvs(src, loops, layer.name), levels).astype(np.float32)
        me.uv_layers.new(name=layer.name).data.foreach_set("uv", fine.ravel())
    me.uv_layers.active_index = src.uv_layers.active_index
    for layer, own in zip(me.uv_layers, src.uv_layers, strict=True):
        layer.active_render = own.active_render
    return [u.name for u in me.uv_layers]


def read_evaluated_positions(obj: bpy.types.Object, depsgraph: bpy.types.Depsgraph | None = None) -> np.ndarray:
    """``(nV, 3) float32`` object-space positions of ``obj`` after modifiers/shape keys."""
    depsgraph = depsgraph or bpy.context.evaluated_depsgraph_get()
    ev = obj.evaluated_get(depsgraph)
    me = ev.to_mesh()
    try:
        co = np.empty(len(me.vertices) * 3, dtype=np.float32)
        me.vertices.foreach_get("co", co)
    finally:
        ev.to_mesh_clear()
    return co.reshape(-1, 3)


def _fcurves_for(id_data: bpy.types.ID, action: bpy.types.Action) -> Any:
    """The F-curve collection of ``action`` for ``id_data``: a slot's channelbag (Blender 4.4+
    slotted actions; ``Action.fcurves`` is gone in 5.0) or ``action.fcurves`` (4.2-4.3, no slots).
    Feature tests, not version checks: 4.4-4.5 have slots but not ``bpy_extras``' channelbag helper."""
    adt = id_data.animation_data
    slots = getattr(action, "slots", None)
    if slots is None:
        return action.fcurves
    from bpy_extras import anim_utils

    slot = adt.action_slot
    if slot is None:
        slot = slots.new(id_type=id_data.id_type, name=id_data.name)
        adt.action_slot = slot
    ensure = getattr(anim_utils, "action_ensure_channelbag_for_slot", None)  # Blender 5.0+
    if ensure is not None:
        return ensure(action, slot).fcurves
    # Blender 4.4-4.5: slotted actions without that helper: the first keyframe strip's channelbag
    if not action.layers:
        action.layers.new("Layer").strips.new(type="KEYFRAME")
    return action.layers[0].strips[0].channelbag(slot, ensure=True).fcurves


def _key_value_points(frames: np.ndarray, k: int) -> np.ndarray:
    """Flat ``(t, value)`` keyframe coordinates making key ``k`` 1 at ``frames[k]`` and 0 at its
    neighbours; the first/last key stay at 1 before/after the range (constant extrapolation)."""
    f = float(frames[k])
    pts = []
    if k > 0:
        pts.append((float(frames[k - 1]), 0.0))
    pts.append((f, 1.0))
    if k < len(frames) - 1:
        pts.append((float(frames[k + 1]), 0.0))
    return np.asarray(pts, dtype=np.float32).ravel()


def add_shape_keys(
    obj: bpy.types.Object,
    frames: Iterable[np.ndarray],
    scene_frames: Sequence[int],
    *,
    prefix: str = "cwf_",
    progress: Callable[[int, int], None] | None = None,
    cancel: Callable[[], bool] | None = None,
) -> bpy.types.Action:
    """Add one relative shape key per frame (``(nV, 3)`` positions) and animate playback.

    Key ``k`` has value 1 at ``scene_frames[k]`` and 0 at the neighbouring frames (linear
    F-curves built in bulk), so each scene frame shows exactly its key and subframes blend two.
    Returns the action on the mesh's ``Key``.  ``obj`` must have no shape keys yet.
    """
    me = obj.data
    if me.shape_keys is not None:
        raise BakeError(f"Object '{obj.name}' already has shape keys")
    scene_frames = np.asarray(scene_frames, dtype=np.int64)
    n = len(scene_frames)
    obj.shape_key_add(name="Basis", from_mix=False)
    names = []
    for k, P in enumerate(tick(frames, n, progress, cancel)):
        if k >= n:
            raise BakeError(f"more frames than scene frames ({n}) given to add_shape_keys")
        co = np.ascontiguousarray(P, dtype=np.float32)
        finite = np.isfinite(co).all(axis=-1)
        if not finite.all():  # as pc2.PC2Writer refuses them: never a NaN in the scene
            raise BakeError(
                f"shape key for frame {int(scene_frames[k])}: non-finite position at vertex "
                f"{int(np.flatnonzero(~finite)[0])} (is the wrinkle scale finite?)"
            )
        kb = obj.shape_key_add(name=f"{prefix}{int(scene_frames[k]):05d}", from_mix=False)
        kb.points.foreach_set("co", co.ravel())
        kb.value = 0.0  # the default differs between versions (0.0 in 4.1, 1.0 in 5.0)
        kb.slider_max = 1.0
        names.append(kb.name)
    if len(names) != n:
        raise BakeError(f"{len(names)} frames given for {n} scene frames")
    key = me.shape_keys
    key.use_relative = True
    adt = key.animation_data_create()
    action = bpy.data.actions.new(f"{obj.name}_cwf_keys")
    adt.action = action
    fcurves = _fcurves_for(key, action)
    linear = bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items["LINEAR"].value
    for k, name in enumerate(names):
        fc = fcurves.new(f'key_blocks["{name}"].value')
        co = _key_value_points(scene_frames, k)
        m = co.size // 2
        fc.keyframe_points.add(m)
        fc.keyframe_points.foreach_set("co", co)
        fc.keyframe_points.foreach_set("interpolation", np.full(m, linear, dtype=np.int32))
        fc.update()
    return action

