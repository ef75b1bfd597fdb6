"""CWF state on the mesh: edge order/orientation, fingerprint, and bad input (clear error, scene unchanged)."""

from __future__ import annotations

import numpy as np
import pytest
from workflow_helpers import assert_same, cwf_snapshot, faces_near, select_faces, working_sphere


@pytest.fixture
def bpy_ext(factory_scene, registered_extension):
    return factory_scene, registered_extension


def _mod(ext):
    from complex_wrinkle_fields.cwf_addon import bridge, state

    return bridge, state


def test_edge_map_orientation_and_roundtrip(bpy_ext):
    bpy, ext = bpy_ext
    bridge, state = _mod(ext)
    obj = working_sphere(bpy)
    snap = bridge.snapshot(obj)
    Eb = bridge.read_edges(obj.data)
    rng = np.random.default_rng(0)
    om = rng.normal(size=snap.mesh.nE)
    ob = snap.edges.to_blender(om)
    lookup = {tuple(e): i for i, e in enumerate(snap.mesh.E.tolist())}
    for b, (v0, v1) in enumerate(Eb.tolist()):  # per-edge check of the vectorised map
        i = lookup[(min(v0, v1), max(v0, v1))]
        assert ob[b] == (om[i] if v0 < v1 else -om[i])
    np.testing.assert_array_equal(snap.edges.from_blender(ob), om)
    # a gradient 1-form d0(f) stored on Blender's edges equals f[v1] - f[v0] per Blender edge
    f = snap.mesh.V[:, 0] ** 2 + snap.mesh.V[:, 2]
    np.testing.assert_allclose(snap.edges.to_blender(snap.mesh.d0 @ f), f[Eb[:, 1]] - f[Eb[:, 0]], atol=1e-12)


def test_keyframe_attribute_roundtrip(bpy_ext):
    bpy, ext = bpy_ext
    bridge, state = _mod(ext)
    from complex_wrinkle_fields.solver.keyframe import Keyframe

    obj = working_sphere(bpy)
    snap = bridge.snapshot(obj)
    rng = np.random.default_rng(1)
    amp = rng.uniform(0.1, 1, snap.mesh.nV)
    key = Keyframe(omega=rng.normal(size=snap.mesh.nE), amp=amp, z=amp * np.exp(1j * rng.uniform(0, 6, snap.mesh.nV)))
    state.add_keyframe(obj, snap, key, frame=3)
    back = state.read_keyframe(obj, snap, obj.cwf.keyframes[0].uid)
    # float32 storage
    np.testing.assert_allclose(back.omega, key.omega, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(back.z, key.z, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(back.amp, key.amp, rtol=1e-6)


def test_non_manifold_refused(bpy_ext):
    bpy, ext = bpy_ext
    me = bpy.data.meshes.new("fin")
    # three triangles sharing the edge 0-1: non-manifold
    V = [(0, 0, 0), (1, 0, 0), (0.5, 1, 0), (0.5, -1, 0), (0.5, 0, 1)]
    me.from_pydata(V, [], [(0, 1, 2), (1, 0, 3), (0, 1, 4)])
    obj = bpy.data.objects.new("fin", me)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    before = cwf_snapshot(bpy, "fin")
    with pytest.raises(RuntimeError, match="non-manifold"):
        bpy.ops.cwf.generate()
    assert_same(before, cwf_snapshot(bpy, "fin"))


def test_empty_and_all_selected_patch(bpy_ext):
    bpy, ext = bpy_ext
    obj = working_sphere(bpy)
    assert bpy.ops.cwf.generate(wavelength=0.6, amplitude=0.05, frame=1) == {"FINISHED"}
    select_faces(obj, [])
    before = cwf_snapshot(bpy, obj.name)
    with pytest.raises(RuntimeError, match="No faces are selected"):
        bpy.ops.cwf.patch_from_selection()
    assert_same(before, cwf_snapshot(bpy, obj.name))
    select_faces(obj, np.arange(len(obj.data.polygons)))
    with pytest.raises(RuntimeError, match="covers the whole mesh"):
        bpy.ops.cwf.patch_from_selection()
    # a selection that only the radius grows to everything
    select_faces(obj, faces_near(obj, (1, 0, 0), len(obj.data.polygons) // 2))
    with pytest.raises(RuntimeError, match="covers the whole mesh"):
        bpy.ops.cwf.patch_from_selection(radius=20)
    assert_same(before, cwf_snapshot(bpy, obj.name))
    vg = obj.vertex_groups.new(name="empty")
    with pytest.raises(RuntimeError, match="no weights above 0"):
        bpy.ops.cwf.patch_from_vertex_group(vertex_group=vg.name)
    vg.add(list(range(len(obj.data.vertices))), 1.0, "REPLACE")
    with pytest.raises(RuntimeError, match="whole mesh"):
        bpy.ops.cwf.patch_from_vertex_group(vertex_group=vg.name)
    assert_same(before, cwf_snapshot(bpy, obj.name))


def test_vertex_group_patch_falloff(bpy_ext):
    bpy, ext = bpy_ext
    bridge, state = _mod(ext)
    obj = working_sphere(bpy)
    assert bpy.ops.cwf.generate(wavelength=0.6, amplitude=0.05, frame=1) == {"FINISHED"}
    V = bridge.read_positions(obj.data)
    w = np.clip(1.5 - 2.0 * np.linalg.norm(V - [1, 0, 0], axis=1), 0, 1)  # 1 at +X, falling to 0
    vg = obj.vertex_groups.new(name="patch")
    for i in np.flatnonzero(w > 0):
        vg.add([int(i)], float(w[i]), "REPLACE")
    np.testing.assert_allclose(bridge.vertex_group_weights(obj, "patch"), w, atol=1e-6)
    assert bpy.ops.cwf.patch_from_vertex_group(vertex_group="patch", rotate_deg=90, interface=1) == {"FINISHED"}
    assert bpy.ops.cwf.edit_keyframe(frame=9) == {"FINISHED"}
    assert len(obj.cwf.keyframes) == 2 and not obj.cwf.keyframes[1].is_global


def test_solve_needs_two_keyframes(bpy_ext):
    bpy, ext = bpy_ext
    obj = working_sphere(bpy)
    assert bpy.ops.cwf.generate(wavelength=0.6, amplitude=0.05, frame=1) == {"FINISHED"}
    before = cwf_snapshot(bpy, obj.name)
    assert not bpy.ops.cwf.solve.poll()
    with pytest.raises(RuntimeError, match="at least two keyframes"):
        bpy.ops.cwf.solve()
    assert_same(before, cwf_snapshot(bpy, obj.name))


def test_topology_change_refuses_stale_data(bpy_ext):
    bpy, ext = bpy_ext
    bridge, state = _mod(ext)
    import bmesh

    obj = working_sphere(bpy)
    assert bpy.ops.cwf.generate(wavelength=0.6, amplitude=0.05, frame=1) == {"FINISHED"}
    assert bpy.ops.cwf.edit_keyframe(frame=9) == {"FINISHED"}
    # an edit that keeps a valid triangle mesh but changes its topology
    bm = bmesh.new()
    bm.from_mesh(obj.data)
    bm.edges.ensure_lookup_table()
    bmesh.ops.subdivide_edges(bm, edges=[bm.edges[5]], cuts=1)
    bmesh.ops.triangulate(bm, faces=bm.faces[:])
    bm.to_mesh(obj.data)
    bm.free()
    before = cwf_snapshot(bpy, obj.name)
    for op, kw in ((bpy.ops.cwf.solve, {}), (bpy.ops.cwf.generate, {"frame": 20}), (bpy.ops.cwf.edit_keyframe, {"frame": 30}),
                   (bpy.ops.cwf.preview_update, {}), (bpy.ops.cwf.keyframe_add, {"frame": 40})):
        with pytest.raises(RuntimeError, match="was edited"):
            op(**kw)
        assert_same(before, cwf_snapshot(bpy, obj.name))


def test_second_solve_while_running_refused(bpy_ext):
    bpy, ext = bpy_ext
    from complex_wrinkle_fields.pipeline.solve_jobs import RUNNER

    obj = working_sphere(bpy)
    assert bpy.ops.cwf.generate(wavelength=0.6, amplitude=0.05, frame=1) == {"FINISHED"}
    assert bpy.ops.cwf.edit_keyframe(frame=9) == {"FINISHED"}
    before = cwf_snapshot(bpy, obj.name)
    job = RUNNER.start({"task": np.array("selftest"), "n_frames": np.array(3), "iters": np.array(200), "delay": np.array(0.02)}, mode="THREAD")
    try:
        with pytest.raises(RuntimeError, match="already running"):
            bpy.ops.cwf.solve()
        assert not bpy.ops.cwf.generate.poll()  # editing is disabled while solving
    finally:
        job.cancel()
    assert job.state == "cancelled"
    assert_same(before, cwf_snapshot(bpy, obj.name))
    assert bpy.ops.cwf.solve(frames=5) == {"FINISHED"}
