"""The viewport preview (issue 24, items 1 and 4), headless bpy: ``cwf_addon.preview``.

Always the current mesh: two same-topology Suzannes of 1 cm and 100 m, and a mesh whose vertices
move after a preview (in Object Mode, in Edit Mode, then Regenerate), each compared with a fresh
upsampling of the mesh as it is (to 1e-6 of its bounding box).  Light: the level follows the
vertex budget (and the preference's update callback rebuilds the preview), a background refresh
writes what a synchronous one would and drops a stale result, and the handlers are idle while a
solve or bake samples a moving base.
"""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture
def env(factory_scene, registered_extension):
    from complex_wrinkle_fields.cwf_addon import bridge, deform, preview, state

    return factory_scene, preview, bridge, state, deform


@pytest.fixture
def prefs(env):
    """The add-on's real preferences (an enabled add-on entry for the test), removed afterwards."""
    bpy = env[0]
    from complex_wrinkle_fields.cwf_addon import preferences

    addon = bpy.context.preferences.addons.new()
    addon.module = preferences.ADDON_ID
    try:
        yield preferences.get_preferences()
    finally:
        bpy.context.preferences.addons.remove(addon)


def _shown(obj) -> np.ndarray:
    me = obj.cwf.preview_object.data
    co = np.empty(3 * len(me.vertices), dtype=np.float32)
    me.vertices.foreach_get("co", co)
    return co.reshape(-1, 3)


def _fresh(bpy, obj, preview, bridge, levels: int) -> np.ndarray:
    """A fresh upsampling of the mesh as it is now, at the current frame (no cache)."""
    from complex_wrinkle_fields.solver.upsample import Upsampler

    snap = bridge.snapshot(obj)
    om, z, _label = preview.state_at_frame(obj, snap, bpy.context.scene.frame_current)
    return Upsampler(snap.mesh.V, snap.mesh.F, levels).frame(om, z).displaced(obj.cwf.preview_scale)


def _assert_current(bpy, obj, preview, bridge) -> float:
    """The preview is the fresh upsampling of ``obj``'s mesh to 1e-6 of its bounding box."""
    info = preview.preview_info(obj)
    want = _fresh(bpy, obj, preview, bridge, info["levels"])
    got = _shown(obj)
    assert got.shape == want.shape
    size = float(np.ptp(want, axis=0).max())
    err = float(np.abs(got - want).max())
    assert err <= 1e-6 * size, (obj.name, err, size)
    return size


def _generate(bpy, obj, frame: int = 1) -> None:
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.cwf.generate(direction="AXIS", axis=(1, 0, 0), auto_size=True, frame=frame) == {"FINISHED"}


def test_same_topology_meshes_of_different_sizes_each_show_their_own_shape(env):
    bpy, preview, bridge, state, deform = env
    objs = []
    for name, size in (("Small", 0.01), ("Big", 100.0)):
        bpy.ops.mesh.primitive_monkey_add(size=size)
        obj = bpy.context.active_object
        obj.name = name
        _generate(bpy, obj)
        objs.append(obj)
    small, big = objs
    assert bridge.topology_fingerprint(small.data) == bridge.topology_fingerprint(big.data)
    for obj in (small, big, small):
        bpy.context.view_layer.objects.active = obj
        assert bpy.ops.cwf.preview_update() == {"FINISHED"}
    sizes = [_assert_current(bpy, obj, preview, bridge) for obj in (small, big)]
    assert sizes[1] > 5000 * sizes[0]  # 1.4 cm and 137 m heads, not one blob
    assert len({k for k, _lv in preview._FINE}) == 2  # one upsampler each: their positions differ
    # an equal mesh (a linked duplicate's copy) shares the upsampler: everything it depends on is equal
    twin = small.copy()
    twin.data = small.data.copy()
    bpy.context.scene.collection.objects.link(twin)
    assert preview.base(twin).key == preview.base(small).key


def _grid_with_preview(bpy):
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=10, y_subdivisions=10, size=2.0)
    obj = bpy.context.active_object
    _generate(bpy, obj)
    assert bpy.ops.cwf.preview_update() == {"FINISHED"}
    return obj


def test_moving_vertices_after_a_preview_rebuilds_it(env):
    bpy, preview, bridge, state, deform = env
    import bmesh

    obj = _grid_with_preview(bpy)
    _assert_current(bpy, obj, preview, bridge)
    # Object Mode: stretch along x (a script, a sculpt): the depsgraph handler rebuilds the preview
    co = bridge.read_positions(obj.data)
    co[:, 0] *= 3.0
    co[:, 2] += 0.2 * np.sin(co[:, 1] * 2.0)
    obj.data.vertices.foreach_set("co", co.astype(np.float32).ravel())
    obj.data.update()
    bpy.context.view_layer.update()
    _assert_current(bpy, obj, preview, bridge)
    # Edit Mode: the preview is not rebuilt while editing; leaving Edit Mode rebuilds it
    bpy.ops.object.mode_set(mode="EDIT")
    bm = bmesh.from_edit_mesh(obj.data)
    for v in bm.verts:
        v.co.y *= 0.5
    bmesh.update_edit_mesh(obj.data)
    bpy.ops.object.mode_set(mode="OBJECT")
    bpy.context.view_layer.update()
    _assert_current(bpy, obj, preview, bridge)
    # a frame change and Update Preview show the current mesh too (moved without a depsgraph update)
    obj.data.vertices[0].co.z += 0.3
    bpy.context.scene.frame_set(2)
    _assert_current(bpy, obj, preview, bridge)


def test_regenerate_after_an_edit_mode_stretch_shows_the_stretched_mesh(env):
    bpy, preview, bridge, state, deform = env
    import bmesh

    obj = _grid_with_preview(bpy)
    before = _shown(obj).copy()
    bpy.ops.object.mode_set(mode="EDIT")
    bm = bmesh.from_edit_mesh(obj.data)
    for v in bm.verts:
        v.co.x *= 4.0
    bmesh.update_edit_mesh(obj.data)
    assert bpy.ops.cwf.generate(direction="AXIS", axis=(0, 1, 0), auto_size=True, frame=1, replace=True) == {"FINISHED"}
    assert obj.mode == "EDIT"
    bpy.ops.object.mode_set(mode="OBJECT")
    _assert_current(bpy, obj, preview, bridge)
    assert np.ptp(_shown(obj)[:, 0]) > 3.5 * np.ptp(before[:, 0])


def test_level_follows_the_vertex_budget_and_its_preference(env, prefs):
    bpy, preview, bridge, state, deform = env
    from complex_wrinkle_fields.pipeline import settings

    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=4)  # 642 vertices
    obj = bpy.context.active_object
    _generate(bpy, obj)
    assert prefs.preview_vertices == settings.default("preview_vertices") == 50_000
    assert bpy.ops.cwf.preview_update() == {"FINISHED"}
    assert preview.preview_info(obj) == {"levels": 3, "vertices": 40_962, "budget": 50_000}
    prefs.preview_vertices = 10_242  # the update callback rebuilds the shown previews
    assert preview.preview_info(obj) == {"levels": 2, "vertices": 10_242, "budget": 10_242}
    assert len(obj.cwf.preview_object.data.vertices) == 10_242
    _assert_current(bpy, obj, preview, bridge)
    prefs.preview_vertices = 100  # less than the coarse mesh: the coarse mesh itself
    assert preview.preview_info(obj)["levels"] == 0
    prefs.preview_vertices = -1  # out of the domain: refused with the setting's name, nothing shown changes
    assert preview.preview_info(obj)["levels"] == 0
    with pytest.raises(RuntimeError, match=r"Preview Vertices \(preview_vertices\) must be an integer >= 0, got -1"):
        bpy.ops.cwf.preview_update()


def _solved_ball(bpy, subdivisions: int = 4):
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=subdivisions)
    obj = bpy.context.active_object
    _generate(bpy, obj)
    obj.cwf.keyframes[0].edit_rotate_deg = 60.0
    assert bpy.ops.cwf.edit_keyframe(frame=9) == {"FINISHED"}
    assert bpy.ops.cwf.solve(frames=5) == {"FINISHED"}
    return obj


def test_background_refresh_writes_what_a_refresh_would_and_drops_stale_results(env):
    bpy, preview, bridge, state, deform = env
    obj = _solved_ball(bpy)
    scene = bpy.context.scene
    scene.frame_set(4)
    assert bpy.ops.cwf.preview_update() == {"FINISHED"}
    want = _shown(obj).copy()
    obj.cwf.preview_object.data.vertices.foreach_set("co", np.zeros(want.size, dtype=np.float32))
    assert preview.refresh_in_background(obj, scene)
    assert preview.apply_pending(wait=True) == 1
    np.testing.assert_array_equal(_shown(obj), want)
    assert preview.LAST_COST["request_s"] > 0 and preview.LAST_COST["apply_s"] > 0
    # a frame change after the request: its result is stale (the handler showed the new frame)
    assert preview.refresh_in_background(obj, scene)
    scene.frame_set(6)
    at6 = _shown(obj).copy()
    assert preview.apply_pending(wait=True) == 0
    np.testing.assert_array_equal(_shown(obj), at6)
    assert not np.array_equal(at6, want)
    # nothing to do without a timeline preview
    obj.cwf.preview_mode = "EDIT"
    assert not preview.refresh_in_background(obj, scene)


def test_handlers_are_idle_while_a_moving_base_is_sampled(env, monkeypatch):
    """Sampling moves the frame at every sample: the preview used to be rebuilt each time (a
    sleeve bake took 16.4 s with a preview, 8.2 s without); now not at all."""
    bpy, preview, bridge, state, deform = env
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=8, y_subdivisions=8, size=2.0)
    obj = bpy.context.active_object
    twist = obj.modifiers.new("Twist", "SIMPLE_DEFORM")
    twist.deform_method = "TWIST"
    for f, a in ((1, 0.0), (20, 1.0)):
        twist.angle = a
        twist.keyframe_insert("angle", frame=f)
    _generate(bpy, obj)
    obj.cwf.deforming = True
    assert bpy.ops.cwf.preview_update() == {"FINISHED"}
    writes = []
    real_write = preview.write
    monkeypatch.setattr(preview, "write", lambda *a, **kw: writes.append(1) or real_write(*a, **kw))
    frames = np.arange(2.0, 12.0)
    deform.sample_positions(obj, frames)
    assert writes == [] and bpy.context.scene.frame_current == 1
    bpy.context.scene.frame_set(5)
    assert len(writes) == 1  # a real frame change still refreshes it
    # the cause, confirmed: with the handlers not told, every sampled frame (and the restore) rebuilt it
    monkeypatch.setattr(deform, "is_sampling", lambda: False)
    writes.clear()
    deform.sample_positions(obj, frames)
    assert len(writes) >= frames.size


def test_face_winding_is_the_singularity_count(env):
    bpy, preview, bridge, state, deform = env
    from complex_wrinkle_fields.solver.interpolate import singularity_count
    from complex_wrinkle_fields.solver.mesh import TriMesh
    from complex_wrinkle_fields.solver.upsample import Upsampler

    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=3)
    snap = bridge.snapshot(bpy.context.active_object)
    up = Upsampler(snap.mesh.V, snap.mesh.F, 1)
    rng = np.random.default_rng(3)
    z = rng.normal(size=up.n_vertices) + 1j * rng.normal(size=up.n_vertices)
    want = singularity_count(TriMesh(up.positions, up.faces), None, z)
    assert np.count_nonzero(want) > 100
    np.testing.assert_array_equal(preview.face_winding(up.faces, z), want)
    cols = preview.colour_arrays(up.faces, z)
    assert cols["_n_singular"][0] == np.count_nonzero(want)
    red = cols["cwf_singularities"].reshape(-1, 3, 4)[:, :, 1] < 0.1
    np.testing.assert_array_equal(red.all(axis=1), want != 0)
