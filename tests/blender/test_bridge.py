"""``cwf_addon.bridge``: the artist's mesh as it is (quads, n-gons and a modifier stack) triangulated inside CWF.

The mesh, its modifiers and its visibility are never changed; keyframes, patches, edits and
solves live on the original object (the diagonals' 1-form and the per-triangle edit flags in ID
properties), and survive save/reload and undo.  The reads, the triangulation, the fingerprint, the
edge map, vertex-group weights and selections one by one.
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


# ------------------------------------------------------------------------------ the reads, one by one
def test_reads_match_the_element_collections_in_object_and_edit_mode(bpy_ext):
    """The attribute copies (``position``, ``.corner_vert``, ``.edge_verts``) and, in Edit Mode, the
    element collections give the same arrays."""
    bpy, ext = bpy_ext
    from complex_wrinkle_fields.cwf_addon import bridge

    obj = _quad_sphere_with_ngon(bpy)
    me = obj.data
    co = np.empty(len(me.vertices) * 3, dtype=np.float32)
    me.vertices.foreach_get("co", co)
    np.testing.assert_array_equal(bridge.read_positions_f32(me), co)
    assert bridge.read_positions(me).shape == (len(me.vertices), 3)
    np.testing.assert_array_equal(bridge.read_corner_verts(me), [lp.vertex_index for lp in me.loops])
    np.testing.assert_array_equal(bridge.read_edges(me), [tuple(e.vertices) for e in me.edges])
    assert bridge.mesh_counts(me) == (len(me.vertices), len(me.edges), len(me.polygons))
    assert bridge.non_triangle_count(me) == sum(p.loop_total != 3 for p in me.polygons) > 0
    snap = bridge.snapshot(obj)
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        in_edit = bridge.snapshot(obj)
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
    np.testing.assert_array_equal(in_edit.mesh.F, snap.mesh.F)
    np.testing.assert_array_equal(in_edit.mesh.V, snap.mesh.V)
    assert in_edit.fingerprint == snap.fingerprint


def test_triangulation_keeps_each_polygon_and_its_winding(bpy_ext):
    bpy, ext = bpy_ext
    from complex_wrinkle_fields.cwf_addon import bridge

    obj = _quad_sphere_with_ngon(bpy)
    me = obj.data
    F, tri_poly = bridge.triangulate(me)
    sizes = np.array([p.loop_total for p in me.polygons])
    np.testing.assert_array_equal(np.bincount(tri_poly, minlength=len(sizes)), sizes - 2)  # n - 2 triangles each
    for t in range(0, len(F), 7):
        assert set(F[t]) <= set(me.polygons[tri_poly[t]].vertices)
    V = bridge.read_positions(me)
    n_tri = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    n_poly = np.array([p.normal for p in me.polygons])[tri_poly]
    assert (np.einsum("td,td->t", n_tri, n_poly) > 0).all()  # the polygon's own orientation
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=1)
    tri = bpy.context.active_object.data
    F2, tp2 = bridge.triangulate(tri)  # a triangle mesh: its faces as they are
    np.testing.assert_array_equal(tp2, np.arange(len(tri.polygons)))
    np.testing.assert_array_equal(F2, bridge.read_faces(tri))
    from complex_wrinkle_fields.pipeline.errors import MeshError

    with pytest.raises(MeshError, match=r"has \d+ faces that are not triangles"):
        bridge.read_faces(me)
    with pytest.raises(MeshError, match="has no faces"):
        bridge.triangulate(bpy.data.meshes.new("Empty"))


def test_the_fingerprint_follows_topology_not_positions(bpy_ext):
    bpy, ext = bpy_ext
    import bmesh
    from complex_wrinkle_fields.cwf_addon import bridge

    obj = _quad_sphere_with_ngon(bpy)
    me = obj.data
    fp = bridge.topology_fingerprint(me)
    me.vertices[3].co.x += 0.5
    assert bridge.topology_fingerprint(me) == fp
    bm = bmesh.new()
    bm.from_mesh(me)
    bmesh.ops.triangulate(bm, faces=[f for f in bm.faces if len(f.verts) == 4][:1])  # the same vertices, other faces
    bm.to_mesh(me)
    bm.free()
    assert bridge.topology_fingerprint(me) != fp


def test_edge_map_round_trip_and_refusals(bpy_ext):
    bpy, ext = bpy_ext
    from complex_wrinkle_fields.cwf_addon import bridge
    from complex_wrinkle_fields.pipeline.errors import MeshError

    obj = _quad_sphere_with_ngon(bpy)
    snap = bridge.snapshot(obj)
    em, E = snap.edges, snap.mesh.E
    assert em.inner.size > 0  # the diagonals inside quads and the n-gon
    rng = np.random.default_rng(0)
    omega = rng.standard_normal((2, em.n_solver))
    back = em.from_blender(em.to_blender(omega), omega[:, em.inner])
    np.testing.assert_array_equal(back, omega)
    Eb = bridge.read_edges(obj.data)
    np.testing.assert_array_equal(np.sort(Eb, axis=1), E[em.to_solver])  # each Blender edge is its solver edge
    np.testing.assert_array_equal(em.sign, np.where(Eb[:, 0] < Eb[:, 1], 1.0, -1.0))
    with pytest.raises(ValueError, match=r"the triangulation has \d+ inner edges"):
        em.from_blender(em.to_blender(omega))
    loose = np.vstack([Eb, [[0, snap.mesh.nV - 1]]])  # an edge no triangle has
    with pytest.raises(MeshError, match="1 loose edges .*Delete Loose"):
        bridge.edge_map(loose, E, snap.mesh.nV)


def test_vertex_group_weights_and_selections(bpy_ext):
    bpy, ext = bpy_ext
    from complex_wrinkle_fields.cwf_addon import bridge
    from complex_wrinkle_fields.pipeline.errors import MeshError

    obj = _quad_sphere_with_ngon(bpy)
    vg = obj.vertex_groups.new(name="Patch")
    vg.add([2, 5], 0.25, "REPLACE")
    vg.add([7], 1.0, "REPLACE")
    other = obj.vertex_groups.new(name="Other")
    other.add([2], 0.9, "REPLACE")
    w = bridge.vertex_group_weights(obj, "Patch")
    want = np.zeros(len(obj.data.vertices))
    want[[2, 5]], want[7] = 0.25, 1.0
    np.testing.assert_allclose(w, want)
    with pytest.raises(MeshError, match="has no vertex group 'Nope'"):
        bridge.vertex_group_weights(obj, "Nope")
    me = obj.data
    for coll in (me.polygons, me.edges, me.vertices):
        coll.foreach_set("select", np.zeros(len(coll), dtype=bool))
    me.polygons[4].select = True
    me.edges[3].select = True
    me.vertices[9].select = True
    assert np.flatnonzero(bridge.selected_faces(obj)).tolist() == [4]
    assert np.flatnonzero(bridge.selected_edges(obj)).tolist() == [3]
    assert np.flatnonzero(bridge.selected_vertices(obj)).tolist() == [9]
    with pytest.raises(MeshError, match="not a mesh"):
        bridge.snapshot(bpy.data.objects.new("Empty", None))
