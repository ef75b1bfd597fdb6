"""Handlers that keep the panels' status flags current (``state.refresh_flags``).

After a mesh edit (a depsgraph update with new geometry, outside Edit Mode, where the mesh data is
not written yet) and after a file load, the flags of the objects with CWF data are recomputed
here, once, so the panels' ``draw()`` only reads them.
"""

from __future__ import annotations

import bpy
from bpy.app.handlers import persistent

from . import hints, redraw, state


def _tracked(obj: bpy.types.Object) -> bool:
    """Meshes whose flags a panel may show: not in Edit Mode (its data is not written yet), not
    linked, not a bake result (a baked mesh can be large and is never authored)."""
    return (
        obj.type == "MESH" and obj.mode != "EDIT" and obj.library is None and hasattr(obj, "cwf")
        and not obj.cwf_bake.is_result
    )


def refresh_hints(scene: bpy.types.Scene) -> bool:
    """The Generate panel's hints, for the active object only (the one the panel shows); True
    when they changed."""
    obj = bpy.context.view_layer.objects.active if bpy.context.view_layer else None
    return obj is not None and _tracked(obj) and hints.refresh_generate_hints(obj, scene)


@persistent
def _on_depsgraph_update(scene: bpy.types.Scene, depsgraph: bpy.types.Depsgraph) -> None:
    changed = False
    for update in depsgraph.updates:
        if not update.is_updated_geometry or not isinstance(update.id, bpy.types.Object):
            continue
        obj = update.id.original
        if _tracked(obj):
            changed |= state.refresh_flags(obj, digest=False)
    # the hints' inputs are the active mesh, its transform and the scene's settings: their key is
    # compared first, so an unrelated update costs a few lengths and a matrix
    changed |= refresh_hints(scene)
    if changed:  # the panels show them: now, not at the next unrelated redraw
        redraw.sidebars()


@persistent
def _on_load(*_args) -> None:
    for obj in bpy.data.objects:
        if _tracked(obj):
            state.refresh_flags(obj)
    if bpy.context.scene is not None:
        refresh_hints(bpy.context.scene)
    redraw.sidebars()


_HANDLERS = ((bpy.app.handlers.depsgraph_update_post, _on_depsgraph_update), (bpy.app.handlers.load_post, _on_load))


def register() -> None:
    for handlers, fn in _HANDLERS:
        if fn not in handlers:
            handlers.append(fn)


def unregister() -> None:
    for handlers, fn in _HANDLERS:
        if fn in handlers:
            handlers.remove(fn)
