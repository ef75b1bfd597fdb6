"""Character-stack scenes for the deform, preview and bench scripts (not a test module).

- :func:`sleeve`: a quad tube along x on a two-bone armature (the lower bone bends up to
  ``bend_deg`` over ``frames``), Armature then Subdivision: the usual character stack.
- :func:`cloth`: a quad grid hanging from its top edge (Cloth then Subdivision), its cache baked.
"""

from __future__ import annotations

import math

import numpy as np


def tube(n_around: int = 12, n_along: int = 16, length: float = 2.0, radius: float = 0.25):
    """``(V (n_along*n_around, 3), quads (n_around*(n_along-1), 4))`` of an open tube along x."""
    x = np.linspace(-length / 2, length / 2, n_along)
    a = np.linspace(0.0, 2 * np.pi, n_around, endpoint=False)
    X, A = np.meshgrid(x, a, indexing="ij")
    V = np.stack([X.ravel(), radius * np.cos(A).ravel(), radius * np.sin(A).ravel()], axis=1)
    i, j = np.meshgrid(np.arange(n_along - 1), np.arange(n_around), indexing="ij")
    v0 = (i * n_around + j).ravel()
    v1 = (i * n_around + (j + 1) % n_around).ravel()
    quads = np.stack([v0, v0 + n_around, v1 + n_around, v1], axis=1)  # outward normals
    return V, quads


def sleeve(bpy, name: str = "Sleeve", frames: tuple[int, int] = (1, 25), bend_deg: float = 70.0,
           subdivision: bool = True, subdivision_first: bool = False, **tube_kw):
    """The sleeve object (Armature [+ Subdivision] modifiers, in that order unless
    ``subdivision_first``) and its armature object."""
    V, quads = tube(**tube_kw)
    me = bpy.data.meshes.new(name)
    me.from_pydata(V.tolist(), [], quads.tolist())
    me.update()
    obj = bpy.data.objects.new(name, me)
    scene = bpy.context.scene
    scene.collection.objects.link(obj)
    arm = bpy.data.armatures.new(name + "Rig")
    rig = bpy.data.objects.new(name + "Rig", arm)
    scene.collection.objects.link(rig)
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="EDIT")
    upper = arm.edit_bones.new("Upper")
    upper.head, upper.tail = (-1.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    lower = arm.edit_bones.new("Lower")
    lower.head, lower.tail = (0.0, 0.0, 0.0), (1.0, 0.0, 0.0)
    lower.parent = upper
    bpy.ops.object.mode_set(mode="OBJECT")
    # weights: upper bone for x < -0.2, lower for x > 0.2, blended between (a soft elbow)
    w = np.clip((V[:, 0] + 0.2) / 0.4, 0.0, 1.0)
    for bone, weight in (("Upper", 1.0 - w), ("Lower", w)):
        vg = obj.vertex_groups.new(name=bone)
        for i in np.flatnonzero(weight > 0):
            vg.add([int(i)], float(weight[i]), "REPLACE")
    if subdivision and subdivision_first:
        obj.modifiers.new("Subdivision", "SUBSURF").levels = 1
    mod = obj.modifiers.new("Armature", "ARMATURE")
    mod.object = rig
    if subdivision and not subdivision_first:
        obj.modifiers.new("Subdivision", "SUBSURF").levels = 1
    pb = rig.pose.bones["Lower"]
    pb.rotation_mode = "XYZ"
    for f, ang in ((frames[0], 0.0), (frames[1], math.radians(bend_deg))):
        pb.rotation_euler = (0.0, 0.0, ang)
        pb.keyframe_insert("rotation_euler", frame=f)
    scene.frame_start, scene.frame_end = frames
    scene.frame_set(frames[0])
    bpy.context.view_layer.objects.active = obj
    return obj, rig


def cloth(bpy, name: str = "Cloth", frames: tuple[int, int] = (1, 20), n: int = 12, bake: bool = True):
    """A quad grid hanging from its top edge (y = +1) under gravity: Cloth then Subdivision;
    the cloth cache covers ``frames`` and is baked when ``bake``."""
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=n, y_subdivisions=n, size=2.0, location=(0.0, 0.0, 1.0))
    obj = bpy.context.active_object
    obj.name = name
    pin = obj.vertex_groups.new(name="pin")
    pin.add([v.index for v in obj.data.vertices if v.co.y > 0.99], 1.0, "REPLACE")
    cl = obj.modifiers.new("Cloth", "CLOTH")
    cl.settings.vertex_group_mass = "pin"
    cl.point_cache.frame_start, cl.point_cache.frame_end = frames
    obj.modifiers.new("Subdivision", "SUBSURF").levels = 1
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = frames
    if bake:
        with bpy.context.temp_override(point_cache=cl.point_cache, scene=scene, active_object=obj, object=obj):
            assert bpy.ops.ptcache.bake(bake=True) == {"FINISHED"}
        assert cl.point_cache.is_baked
    scene.frame_set(frames[0])
    return obj
