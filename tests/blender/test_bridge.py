"""The artist's mesh as it is: quads, n-gons and a modifier stack, triangulated inside CWF.

The mesh, its modifiers and its visibility are never changed; keyframes, patches, edits and
solves live on the original object (the diagonals' 1-form and the per-triangle edit flags in ID
properties), and survive save/reload and undo.
"""

from __future__ import annotations

import numpy as np
import pytest
from workflow_helpers import assert_same, cwf_snapshot, faces_near, select_faces


@pytest.fixture
def bpy_ext(factory_scene, registered_extension):
    return factory_scene, registered_extension


def _mesh_state(obj) -> tuple:
    me = obj.data
    co = np.empty(len(me.vertices) * 3)
    me.vertices.foreach_get("co", co)
    tot = np.empty(len(me.polygons), dtype=np.int64)
    me.polygons.foreach_get("loop_total", tot)
    return (
        co.tobytes(), tot.tobytes(), len(me.edges), [(m.name, m.type, m.show_viewport, m.show_render) for m in obj.modifiers],
        obj.hide_viewport, obj.hide_render, obj.hide_get(), obj.display_type,
    )


def _quad_sphere_with_ngon(bpy):
    """A UV sphere (quads + triangle fans at the poles) with one pole fan dissolved into an n-gon,
    a Subdivision modifier and shape keys: an artist's mesh."""
    import bmesh

    bpy.ops.mesh.primitive_uv_sphere_add(segments=16, ring_count=8, radius=1.0)
    obj = bpy.context.active_object
    bm = bmesh.new()
    bm.from_mesh(obj.data)
    top = max(bm.verts, key=lambda v: v.co.z)
    bmesh.ops.dissolve_verts(bm, verts=[top])  # the 16 pole triangles -> one 16-gon
    bm.to_mesh(obj.data)
    bm.free()
    obj.modifiers.new("Subdivision", "SUBSURF")
    obj.shape_key_add(name="Basis")
    obj.shape_key_add(name="Puff")
    return obj


def test_quad_ngon_mesh_works_unchanged(bpy_ext, tmp_path):
    bpy, ext = bpy_ext
    from complex_wrinkle_fields.cwf_addon import bridge, state

    obj = _quad_sphere_with_ngon(bpy)
    me = obj.data
    n_sides = sorted({len(p.vertices) for p in me.polygons})
    assert n_sides == [3, 4, 16]
    look = _mesh_state(obj)
    assert bpy.ops.cwf.generate(direction="AXIS", axis=(0, 0, 1), wavelength=0.5, amplitude=0.03, frame=1) == {"FINISHED"}
    snap = bridge.snapshot(obj)
    assert snap.is_triangulated and snap.mesh.nF == len(me.loop_triangles)
    assert snap.edges.inner.size == snap.mesh.nE - len(me.edges) > 0  # the diagonals
    # keyframe data: Blender edges as an EDGE attribute, diagonals as an ID property
    assert me.attributes["cwf_k0_omega"].domain == "EDGE"
    assert len(me["_cwf_k0_inner"]) == snap.edges.inner.size
    # a patch of selected quads, an edit, a solve: all on the original object
    select_faces(obj, faces_near(obj, (1, 0, 0), 6))
    assert bpy.ops.cwf.patch_from_selection(rotate_deg=90, interface=1) == {"FINISHED"}
    assert bpy.ops.cwf.edit_keyframe(frame=9) == {"FINISHED"}
    flag = state.read_face_flag(obj, obj.cwf.keyframes[1].uid)
    assert flag.shape == (snap.mesh.nF,) and (flag == 1).sum() >= 6 * 2  # seeds are quads: 2 triangles each
    assert bpy.ops.cwf.solve(frames=5) == {"FINISHED"}
    assert state.solution_is_current(obj)
    assert _mesh_state(obj) == look  # mesh, modifiers and visibility untouched
    # the stored keyframe is what was written, and the triangulation is kept with the data
    key = state.read_keyframe(obj, snap, 0)
    assert np.isfinite(key.omega).all() and key.omega.shape == (snap.mesh.nE,)
    name = obj.name
    before = cwf_snapshot(bpy, name)
    path = str(tmp_path / "quads.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    obj = bpy.data.objects[name]
    assert_same(before, cwf_snapshot(bpy, name))
    assert state.solution_is_current(obj)
    snap2 = bridge.snapshot(obj)
    np.testing.assert_array_equal(snap2.mesh.F, snap.mesh.F)
    np.testing.assert_array_equal(state.read_keyframe(obj, snap2, 0).omega, key.omega)


def test_stored_triangulation_survives_moved_vertices(bpy_ext):
    """Blender re-tessellates an n-gon when its vertices move; CWF keeps the stored triangles."""
    bpy, ext = bpy_ext
    from complex_wrinkle_fields.cwf_addon import bridge

    obj = _quad_sphere_with_ngon(bpy)
    assert bpy.ops.cwf.generate(wavelength=0.5, amplitude=0.03, frame=1) == {"FINISHED"}
    F0 = bridge.snapshot(obj).mesh.F.copy()
    me = obj.data
    co = np.empty(len(me.vertices) * 3)
    me.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3)
    rng = np.random.default_rng(3)
    top = co[:, 2] > 0.9  # the n-gon's ring: move it unevenly
    co[top] += rng.normal(scale=0.05, size=(int(top.sum()), 3))
    me.vertices.foreach_set("co", co.ravel())
    me.update()
    F_blender, _ = bridge.triangulate(me)
    assert not np.array_equal(np.sort(F_blender, axis=1), np.sort(F0, axis=1)), "the n-gon was re-tessellated"
    np.testing.assert_array_equal(bridge.snapshot(obj).mesh.F, F0)
    assert bpy.ops.cwf.preview_update() == {"FINISHED"}


def test_quad_keyframe_undo(bpy_ext):
    bpy, ext = bpy_ext
    obj = _quad_sphere_with_ngon(bpy)
    name = obj.name
    bpy.ops.ed.undo_push(message="mesh")
    before = cwf_snapshot(bpy, name)
    assert bpy.ops.cwf.generate(wavelength=0.5, amplitude=0.03, frame=1) == {"FINISHED"}
    bpy.ops.ed.undo_push(message="generate")
    after = cwf_snapshot(bpy, name)
    assert "_cwf_k0_inner" in after["props"] and "_cwf_triangles" in after["props"]
    bpy.ops.ed.undo()
    assert_same(before, cwf_snapshot(bpy, name))
    bpy.ops.ed.redo()
    assert_same(after, cwf_snapshot(bpy, name))
