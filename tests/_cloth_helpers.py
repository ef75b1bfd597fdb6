"""Blender Cloth shots shared by the cloth tests and ``bench/cloth_keyframes.py`` (bpy)."""

from __future__ import annotations

import numpy as np


def bake_simulation(bpy, obj, mod) -> None:
    """Bake the point cache of the simulation modifier ``mod`` of ``obj`` over its frame range."""
    with bpy.context.temp_override(scene=bpy.context.scene, active_object=obj, point_cache=mod.point_cache):
        assert bpy.ops.ptcache.bake(bake=True) == {"FINISHED"}
    assert mod.point_cache.is_baked


def falling_sheet(bpy, subdivisions: int = 24, frames: int = 40, *, bake: bool = True, name: str = "Sheet"):
    """A quad sheet (``subdivisions + 1`` vertices a side, 2 x 2 units) pinned at two corners, falling
    under gravity (Blender Cloth, in-plane compression stiffness 1: the coarse cloth compresses
    where real cloth would wrinkle), cache and scene frames ``1..frames``."""
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=subdivisions, y_subdivisions=subdivisions, size=2.0)
    obj = bpy.context.active_object
    obj.name = name
    co = np.array([v.co[:] for v in obj.data.vertices])
    pins = [int(np.argmin(np.linalg.norm(co[:, :2] - c, axis=1))) for c in ((-1, 1), (1, 1))]
    obj.vertex_groups.new(name="pin").add(pins, 1.0, "REPLACE")
    mod = obj.modifiers.new("Cloth", "CLOTH")
    mod.settings.vertex_group_mass = "pin"
    mod.settings.compression_stiffness = 1.0
    mod.point_cache.frame_start, mod.point_cache.frame_end = 1, frames
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, frames
    if bake:
        bake_simulation(bpy, obj, mod)
    return obj
