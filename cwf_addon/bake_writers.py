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

__all__ = ["new_mesh", "fill_mesh", "copy_surface", "read_evaluated_positions", "add_shape_keys", "copy_modifiers"]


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
    # through the generic attributes, not Polygon.material_index / MeshUVLoop.uv: their foreach_set
    # is read item by item (measured at 1.25M faces: 0.93 s and 0.50 s, against 0.001 s and 0.06 s)
    material = np.empty(len(src.polygons), dtype=np.int32)
    src.polygons.foreach_get("material_index", material)
    if material.any():
        index = me.attributes.get("material_index") or me.attributes.new("material_index", "INT", "FACE")
        index.data.foreach_set("value", np.repeat(material[snap.tri_poly], 4 ** int(levels)))
    if not len(src.uv_layers):
        return []
    loops = maps.corner_loops(src, snap)
    for layer in src.uv_layers:
        fine = fine_corner_uvs(maps.corner_uvs(src, loops, layer.name), levels).astype(np.float32)
        me.uv_layers.new(name=layer.name)
        me.attributes[layer.name].data.foreach_set("vector", fine.ravel())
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



# --------------------------------------------------------------------------- kept modifiers
#: RNA properties not copied: identity (``name``/``type`` are given to ``modifiers.new``), the
#: UI's active modifier (the last copy would take it from the Mesh Cache), and bookkeeping
_NOT_COPIED = frozenset({"rna_type", "name", "type", "is_active", "persistent_uid", "is_override_data_editable"})
#: vertex-group names a modifier *writes* (Solidify's shell and rim groups): not inputs to check
_OUTPUT_GROUPS = frozenset({"shell_vertex_group", "rim_vertex_group"})


def _copy_rna(src: Any, dst: Any, what: str, failed: list[str], depth: int = 0) -> None:
    """Copy every writable RNA property of ``src`` onto ``dst`` (same struct type), and the
    writable ones of its nested, non-ID structs (e.g. a falloff curve's settings) one level down.
    ID pointers (a Mirror's mirror object, an Array's offset object, a curve) are assigned, so
    the copy references the same datablocks.  Collections are not copied (a custom curve's
    points); a value Blender refuses is named in ``failed``."""
    for prop in src.bl_rna.properties:
        ident = prop.identifier
        if ident in _NOT_COPIED:
            continue
        if prop.type == "POINTER" and prop.is_readonly:
            sub_src, sub_dst = getattr(src, ident, None), getattr(dst, ident, None)
            if depth < 1 and sub_src is not None and sub_dst is not None and not isinstance(sub_src, bpy.types.ID):
                _copy_rna(sub_src, sub_dst, f"{what}.{ident}", failed, depth + 1)
            continue
        if prop.is_readonly or prop.type == "COLLECTION":
            continue
        try:
            setattr(dst, ident, getattr(src, ident))
        except (AttributeError, TypeError, ValueError, RuntimeError) as exc:
            failed.append(f"{what}.{ident} ({exc})")


def copy_modifiers(source: bpy.types.Object, target: bpy.types.Object, names: Iterable[str]) -> list[str]:
    """Append copies of ``source``'s modifiers ``names`` (in that order) to ``target``'s stack,
    with all their settings and switches (``show_viewport``, ``show_render``, ...); returns the
    warnings about what a copy could not carry (one sentence each; empty: none).

    A generic copy over the modifiers' RNA properties (``bl_rna.properties``, skipping read-only
    ones), plus a Geometry Nodes modifier's inputs (its ID properties), rather than Blender's
    ``object.modifier_copy_to_selected``: that operator needs a view-layer context with the
    result linked, selected and the source active, changes the selection and pushes its own
    undo step, none of which a headless farm finish or a bake on an unlinked object can give;
    ``modifiers.new`` and property writes are the documented data API and work on any object.
    What it cannot copy is said, never dropped in silence: a vertex group the modifier reads that
    ``target``'s mesh lacks (a bake makes no vertex groups), a binding (Surface/Mesh/Laplacian
    Deform: bind again on the baked object), a value Blender refused.
    """
    warnings: list[str] = []
    for name in names:
        src = source.modifiers[name]
        dst = target.modifiers.new(src.name, src.type)
        failed: list[str] = []
        _copy_rna(src, dst, src.name, failed)
        if src.type == "NODES":
            for key in src.keys():  # the node group's inputs (set once node_group is)
                try:
                    dst[key] = src[key]
                except (TypeError, ValueError, KeyError) as exc:
                    failed.append(f"{src.name}['{key}'] ({exc})")
        where = f"the copy of modifier '{src.name}' of '{source.name}'"
        if failed:
            warnings.append(f"{where} lacks settings Blender refused: {', '.join(failed)}")
        warnings.extend(_missing_groups(src, target, where))
        if getattr(src, "is_bound", False) and not getattr(dst, "is_bound", False):
            warnings.append(f"{where} is not bound (a binding is not copied): bind the copy again")
        if src.type == "MIRROR" and src.use_mirror_merge:
            # measured in the real UI (tests/gui/stack_session.py): 2 of 54 seam vertices merged
            warnings.append(f"{where} merges the seam, but the wrinkles move the seam's vertices along the half "
                            "mesh's normals, off the mirror plane, so the baked seam may stay open: apply the "
                            "Mirror before generating the wrinkles (they then run across the seam)")
    for w in warnings:
        log.warning("%s", w)
    return warnings


def _missing_groups(mod: bpy.types.Modifier, target: bpy.types.Object, where: str) -> list[str]:
    """Warnings for the vertex groups ``mod`` reads that ``target``'s mesh does not have."""
    have = set(target.vertex_groups.keys())
    out = []
    for prop in mod.bl_rna.properties:
        ident = prop.identifier
        if prop.type != "STRING" or "vertex_group" not in ident or ident in _OUTPUT_GROUPS:
            continue
        group = getattr(mod, ident)
        if group and group not in have:
            out.append(f"{where} reads vertex group '{group}' ({ident}), which the baked mesh does not have (a bake "
                       "makes no vertex groups), so it acts without it: remove the group from the modifier on the "
                       "source, or edit the copy")
    if mod.type == "ARMATURE" and mod.use_vertex_groups and len(mod.id_data.vertex_groups):
        out.append(f"{where} deforms by the bones' vertex groups, which the baked mesh does not have (a bake makes "
                   "no vertex groups)")
    return out
