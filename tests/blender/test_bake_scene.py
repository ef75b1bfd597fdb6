"""Bakes under headless bpy: PC2 + Mesh Cache and shape keys play back the upsampled frames."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from _bake_helpers import (
    bake_modules,
    cache_files_of,
    cache_of,
    coarse_object,
    kept_for_undo,
    listing,
    upsampler_class,
)

KEY_FRAMES = (3, 6, 10)  # 8 output frames over two segments, starting off frame 1
LEVELS = 2


@pytest.fixture
def env(factory_scene, registered_extension):
    from complex_wrinkle_fields.pipeline import pc2

    return factory_scene, bake_modules(), pc2


def _coarse(bpy, m, name="Cloth", n=6, fingerprint=True):
    return coarse_object(bpy, m, name, KEY_FRAMES, n=n, fingerprint=fingerprint)


def _expected(m, src, up, scale=1.0):
    tl = m.timeline.Timeline(list(src.segments), KEY_FRAMES[0], KEY_FRAMES[-1])
    return np.asarray(list(m.fine_positions.iter_fine_positions(up, tl, scale=scale)))


def _played(bpy, m, obj, frames):
    out = []
    for f in frames:
        bpy.context.scene.frame_set(int(f), subframe=float(f) - int(f))
        out.append(m.bake_writers.read_evaluated_positions(obj))
    return np.asarray(out)


def test_pc2_bake_plays_through_mesh_cache(env, tmp_path):
    bpy, m, pc2 = env
    obj, src = _coarse(bpy, m)
    up = upsampler_class()(src.V, src.F, LEVELS)
    res = m.bake_scene.bake(obj, m.bake_scene.BakeRequest(mode="PC2", levels=LEVELS, out=str(tmp_path / "cache")), source=src, upsampler=up)
    expected = _expected(m, src, up)
    n = KEY_FRAMES[-1] - KEY_FRAMES[0] + 1
    assert expected.shape == (n, up.n_vertices, 3)
    assert (res.frame_start, res.frame_end, res.n_vertices) == (KEY_FRAMES[0], KEY_FRAMES[-1], up.n_vertices)
    path = Path(res.files[0])
    header, data = pc2.read_pc2(path)
    assert (header.version, header.n_verts, header.n_frames, header.start) == (1, up.n_vertices, n, KEY_FRAMES[0])
    assert path.stat().st_size == 32 + n * up.n_vertices * 12
    np.testing.assert_array_equal(data, expected.astype(np.float32))
    assert not np.allclose(expected[0], expected[-1], atol=1e-3)  # the animation moves

    result = res.object
    assert result.cwf_bake.is_result and result.cwf_bake.source == obj and obj.cwf_bake.result == result
    mod = result.modifiers["CWF Cache"]
    assert (mod.type, mod.cache_format, mod.frame_start) == ("MESH_CACHE", "PC2", KEY_FRAMES[0])
    frames = np.arange(KEY_FRAMES[0], KEY_FRAMES[-1] + 1)
    np.testing.assert_allclose(_played(bpy, m, result, frames), expected, atol=1e-6)
    # held outside the range, blended on subframes (motion blur)
    np.testing.assert_allclose(_played(bpy, m, result, [1])[0], expected[0], atol=1e-6)
    np.testing.assert_allclose(_played(bpy, m, result, [40])[0], expected[-1], atol=1e-6)
    mid = _played(bpy, m, result, [KEY_FRAMES[0] + 2.5])[0]
    np.testing.assert_allclose(mid, 0.5 * (expected[2] + expected[3]), atol=1e-5)
    assert obj.hide_viewport and obj.hide_render


def test_shape_keys_match_pc2_and_rebake_replaces(env, tmp_path):
    bpy, m, pc2 = env
    obj, src = _coarse(bpy, m)
    up = upsampler_class()(src.V, src.F, LEVELS)
    first = m.bake_scene.bake(obj, m.bake_scene.BakeRequest(mode="PC2", levels=LEVELS, out=str(tmp_path)), source=src, upsampler=up)
    cache = Path(first.files[0])
    _, pc2_data = pc2.read_pc2(cache, mmap=False)
    n_objects = len(bpy.data.objects)

    res = m.bake_scene.bake(obj, m.bake_scene.BakeRequest(mode="SHAPE_KEYS", levels=LEVELS), source=src, upsampler=up)
    assert not cache.exists()  # the replaced bake's file is gone
    assert len(bpy.data.objects) == n_objects
    assert [o.name for o in bpy.data.objects if o.cwf_bake.is_result] == ["Cloth_CWF"] == [res.object.name]
    result = res.object
    keys = result.data.shape_keys.key_blocks
    n = KEY_FRAMES[-1] - KEY_FRAMES[0] + 1
    assert len(keys) == n + 1
    stored = np.empty((n, up.n_vertices * 3), dtype=np.float32)
    for k in range(n):
        keys[k + 1].points.foreach_get("co", stored[k])
    np.testing.assert_array_equal(stored.reshape(n, -1, 3), pc2_data)  # both modes bake the same positions
    frames = np.arange(KEY_FRAMES[0], KEY_FRAMES[-1] + 1)
    np.testing.assert_allclose(_played(bpy, m, result, frames), pc2_data, atol=1e-5)
    np.testing.assert_allclose(_played(bpy, m, result, [0])[0], pc2_data[0], atol=1e-5)
    np.testing.assert_allclose(_played(bpy, m, result, [99])[0], pc2_data[-1], atol=1e-5)
    mid = _played(bpy, m, result, [KEY_FRAMES[0] + 4.5])[0]
    np.testing.assert_allclose(mid, 0.5 * (pc2_data[4] + pc2_data[5]), atol=1e-5)


def test_save_reload_keeps_bakes_playable(env, tmp_path):
    bpy, m, pc2 = env
    blend = tmp_path / "shot.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    a, src_a = _coarse(bpy, m, "A")
    b, src_b = _coarse(bpy, m, "B")
    up = upsampler_class()(src_a.V, src_a.F, LEVELS)
    ra = m.bake_scene.bake(a, m.bake_scene.BakeRequest(mode="PC2", levels=LEVELS, out="//cwf_cache"), source=src_a, upsampler=up)
    rb = m.bake_scene.bake(b, m.bake_scene.BakeRequest(mode="SHAPE_KEYS", levels=LEVELS), source=src_b, upsampler=up)
    cache = cache_of(tmp_path / "cwf_cache", "A")
    assert ra.files == [f"//cwf_cache/{cache.name}"]
    names = (ra.object.name, rb.object.name)
    expected = _expected(m, src_a, up)
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    frames = np.arange(KEY_FRAMES[0], KEY_FRAMES[-1] + 1)
    for name in names:
        obj = bpy.data.objects[name]
        np.testing.assert_allclose(_played(bpy, m, obj, frames), expected, atol=1e-5, err_msg=name)
    assert bpy.data.objects[names[0]].modifiers["CWF Cache"].filepath == f"//cwf_cache/{cache.name}"
    assert json.loads(bpy.data.objects["A"].cwf_bake.baked_files) == [f"//cwf_cache/{cache.name}"]


def test_remove_bake_deletes_object_mesh_action_files(env, tmp_path):
    bpy, m, _ = env
    obj, src = _coarse(bpy, m)
    up = upsampler_class()(src.V, src.F, LEVELS)
    res = m.bake_scene.bake(obj, m.bake_scene.BakeRequest(mode="PC2", levels=LEVELS, out=str(tmp_path)), source=src, upsampler=up)
    mesh_name = res.object.data.name
    raw = Path(res.files[0]).read_bytes()
    removed = m.bake_scene.remove_bake(res.object)  # from the result side
    assert removed == [res.files[0]] and listing(tmp_path) == []  # the cache and its owner record
    (kept,) = kept_for_undo(res.files[0])  # kept aside while an undo can bring the bake back
    assert kept.read_bytes() == raw
    assert f"{obj.name}_CWF" not in bpy.data.objects and mesh_name not in bpy.data.meshes
    assert not obj.hide_viewport and not obj.hide_render and obj.cwf_bake.result is None

    res = m.bake_scene.bake(obj, m.bake_scene.BakeRequest(mode="SHAPE_KEYS", levels=LEVELS), source=src, upsampler=up)
    action = res.object.cwf_bake.baked_action
    assert action in bpy.data.actions
    m.bake_scene.remove_bake(obj)  # from the source side
    assert action not in bpy.data.actions and f"{obj.name}_CWF" not in bpy.data.objects
    with pytest.raises(m.bake_scene.BakeError, match="has no bake"):
        m.bake_scene.remove_bake(obj)
    # a source the artist had hidden from render stays so (it was shown again)
    obj.hide_render = True
    for mode in ("SHAPE_KEYS", "SHAPE_KEYS"):  # a re-bake keeps what the first bake found
        m.bake_scene.bake(obj, m.bake_scene.BakeRequest(mode=mode, levels=LEVELS), source=src, upsampler=up)
        assert obj.hide_viewport and obj.hide_render
    m.bake_scene.remove_bake(obj)
    assert not obj.hide_viewport and obj.hide_render


def _snapshot_ids(bpy):
    return {c: sorted(x.name for x in getattr(bpy.data, c)) for c in ("objects", "meshes", "actions", "shape_keys")}


def test_bad_input_gives_clear_errors_and_leaves_nothing(env, tmp_path):
    bpy, m, _ = env
    obj, src = _coarse(bpy, m)
    up = upsampler_class()(src.V, src.F, LEVELS)
    before = _snapshot_ids(bpy)

    with pytest.raises(m.bake_scene.BakeError, match="No solved frames"):
        m.bake_scene.bake(obj, m.bake_scene.BakeRequest(mode="PC2", out=str(tmp_path)), upsampler=up)
    with pytest.raises(m.bake_scene.BakeError, match="No solved frames"):
        m.bake_scene.bake(obj, m.bake_scene.BakeRequest(out=str(tmp_path)), source=m.timeline.SolvedSource(src.V, src.F, []), upsampler=up)
    with pytest.raises(m.bake_scene.BakeError, match="never been saved"):
        m.bake_scene.bake(obj, m.bake_scene.BakeRequest(mode="PC2", out="//cwf_cache"), source=src, upsampler=up)
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("x")  # root ignores permission bits; a path under a file fails for anyone
    with pytest.raises(m.bake_scene.BakeError, match="Cannot create the output folder"):
        m.bake_scene.bake(obj, m.bake_scene.BakeRequest(mode="PC2", out=str(blocker / "cache")), source=src, upsampler=up)
    with pytest.raises(m.bake_scene.BakeError, match="Unknown bake mode"):
        m.bake_scene.bake(obj, m.bake_scene.BakeRequest(mode="ALEMBIC"), source=src, upsampler=up)

    calls = []

    def cancel():
        calls.append(1)
        return len(calls) > 3

    with pytest.raises(m.bake_scene.BakeCancelled):
        m.bake_scene.bake(obj, m.bake_scene.BakeRequest(mode="PC2", out=str(tmp_path / "c")), source=src, upsampler=up, cancel=cancel)
    with pytest.raises(m.bake_scene.BakeCancelled):
        m.bake_scene.bake(obj, m.bake_scene.BakeRequest(mode="SHAPE_KEYS"), source=src, upsampler=up, cancel=cancel)
    assert list((tmp_path / "c").iterdir()) == []

    def exploding():
        yield from m.fine_positions.iter_fine_positions(up, m.timeline.Timeline(list(src.segments), 3, 5))
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        m.fine_positions.bake_pc2(exploding(), up.n_vertices, tmp_path / "c" / "x.pc2", n_frames=8)
    assert list((tmp_path / "c").iterdir()) == []

    # topology edit after the solve: one more vertex and face
    me = obj.data
    me.vertices.add(1)
    me.vertices[-1].co = (5.0, 5.0, 0.0)
    me.update()
    with pytest.raises(m.bake_scene.BakeError, match="topology of 'Cloth' changed since the solve"):
        m.bake_scene.bake(obj, m.bake_scene.BakeRequest(mode="PC2", out=str(tmp_path / "c")), source=src, upsampler=up)
    assert _snapshot_ids(bpy) == before and not obj.hide_viewport
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c", "not_a_folder"]


@pytest.mark.parametrize("mode", ["PC2", "SHAPE_KEYS"])
@pytest.mark.parametrize("scale", [float("nan"), float("inf")])
def test_non_finite_scale_writes_nothing_in_either_mode(factory_scene, registered_extension, tmp_path, mode, scale):
    from _bake_helpers import bake_modules, grid, plane_wave_segments, upsampler_class

    bpy, m = factory_scene, bake_modules()
    V, F = grid(6)
    obj = bpy.data.objects.new("Cloth", m.bake_writers.new_mesh("Cloth", V, F))
    bpy.context.scene.collection.objects.link(obj)
    segs = [m.timeline.Segment(a, b, m.timeline.guide_frames(z, om)) for a, b, z, om in plane_wave_segments(V, F, (1, 4))]
    src = m.timeline.SolvedSource(V, F, segs)
    before = {c: sorted(x.name for x in getattr(bpy.data, c)) for c in ("objects", "meshes", "actions", "shape_keys")}
    from complex_wrinkle_fields.pipeline.errors import SettingError

    # refused by the bake step's one check of its settings, before any upsampling or writing
    folder = {"out": str(tmp_path)} if mode == "PC2" else {}  # a shape-key bake has no folder
    with pytest.raises(SettingError, match=r"Wrinkle Scale \(scale\) must be a finite number"):
        m.bake_scene.bake(obj, m.bake_scene.BakeRequest(mode=mode, levels=1, scale=scale, **folder), source=src,
                          upsampler=upsampler_class()(V, F, 1))
    after = {c: sorted(x.name for x in getattr(bpy.data, c)) for c in ("objects", "meshes", "actions", "shape_keys")}
    assert after == before and list(tmp_path.iterdir()) == []


def test_failed_rebake_keeps_previous_bake(env, tmp_path):
    bpy, m, pc2 = env
    obj, src = _coarse(bpy, m)
    up = upsampler_class()(src.V, src.F, LEVELS)
    res = m.bake_scene.bake(obj, m.bake_scene.BakeRequest(mode="PC2", levels=LEVELS, out=str(tmp_path)), source=src, upsampler=up)
    raw = Path(res.files[0]).read_bytes()
    with pytest.raises(m.bake_scene.BakeCancelled):
        m.bake_scene.bake(obj, m.bake_scene.BakeRequest(mode="PC2", out=str(tmp_path)), source=src, upsampler=up, cancel=lambda: True)
    assert Path(res.files[0]).read_bytes() == raw and obj.cwf_bake.result == res.object
    assert listing(tmp_path) == cache_files_of(Path(res.files[0]))


# --- a real solved object: the operators and the transform (issue 25 items 4, 6) ----------------
@pytest.fixture(scope="module")
def solved(tmp_path_factory):
    from _bake_helpers import solved_grid_blend

    return solved_grid_blend(tmp_path_factory.mktemp("bake_solved"), n=8, last=9, guide=5)


def _open(bpy, solved, tmp_path):
    blend = tmp_path / "shot.blend"
    blend.write_bytes(solved.read_bytes())
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    return bpy.data.objects["Cloth"]


def test_a_bake_right_after_a_scripted_move_is_placed_where_the_object_is(env, solved, tmp_path):
    bpy, m, pc2 = env
    from complex_wrinkle_fields.cwf_addon import api

    obj = _open(bpy, solved, tmp_path)
    obj.location = (5.0, 1.0, 0.0)  # a script moves it and bakes at once: no depsgraph evaluation between
    obj.rotation_euler = (0.0, 0.0, 0.5)
    res = api.bake(obj, levels=1, out=str(tmp_path / "cache"))
    bpy.context.view_layer.update()
    np.testing.assert_allclose(np.array(res.object.matrix_world), np.array(obj.matrix_world), atol=1e-6)
    np.testing.assert_allclose(np.array(res.object.matrix_world.translation), (5.0, 1.0, 0.0), atol=1e-6)


def test_the_bake_operator_on_a_source_in_edit_mode_bakes(env, solved, tmp_path):
    """The source in Edit Mode: the operator bakes in Object Mode and does not try to go back to
    Edit Mode on the source it hid (Blender refuses that: it raised after the bake)."""
    bpy, m, pc2 = env
    obj = _open(bpy, solved, tmp_path)
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)
    assert bpy.ops.object.mode_set(mode="EDIT") == {"FINISHED"} and obj.mode == "EDIT"
    assert bpy.ops.cwf.bake_pc2(levels=1, output_dir=str(tmp_path / "cache")) == {"FINISHED"}
    assert obj.mode == "OBJECT" and obj.hide_viewport and obj.cwf_bake.result is not None
    assert cache_of(tmp_path / "cache").is_file()


def test_the_memory_budget_refusal_of_a_bake_is_a_bake_error(factory_scene, registered_extension, monkeypatch, tmp_path):
    """The upsampler's ValueError (the solver's) reaches the user as a ``BakeError`` naming the object
    and the levels (it was a bare ValueError: a traceback on the command line); nothing is written."""
    from _bake_helpers import bake_modules, grid, plane_wave_segments
    from complex_wrinkle_fields.pipeline.errors import BakeError
    from complex_wrinkle_fields.solver import sysmem

    bpy, m = factory_scene, bake_modules()
    V, F = grid(12)
    obj = bpy.data.objects.new("Cloth", m.bake_writers.new_mesh("Cloth", V, F))
    bpy.context.scene.collection.objects.link(obj)
    segs = [m.timeline.Segment(a, b, m.timeline.guide_frames(z, om)) for a, b, z, om in plane_wave_segments(V, F, (1, 4))]
    monkeypatch.setattr(sysmem, "available_memory", lambda: 1024**3)
    with pytest.raises(BakeError, match=r"^Cannot bake 'Cloth' at 6 levels: .*memory budget of 0\.80 GB"):
        m.bake_scene.bake(obj, m.bake_scene.BakeRequest(levels=6, out=str(tmp_path)),
                          source=m.timeline.SolvedSource(V, F, segs))
    assert list(tmp_path.iterdir()) == [] and obj.cwf_bake.result is None


@pytest.mark.parametrize("mode", ["PC2", "SHAPE_KEYS"])
def test_the_baked_mesh_keeps_the_sources_uv_maps_and_material_slots(env, tmp_path, mode):
    """The result had no UV map (an image-textured material rendered wrong on it and in its USD) and
    every face on the first material.  Its UVs are the source's, interpolated like the surface: on
    this flat regular grid the subdivision is linear inside, so each fine corner's UV is the
    source's affine UV map at its vertex."""
    from _bake_helpers import grid_uvs

    bpy, m, _pc2 = env
    obj, src = _coarse(bpy, m, n=7)
    grid_uvs(obj.data, "Hand")
    grid_uvs(obj.data, "Second")
    obj.data.uv_layers.active_index = 0
    for name in ("Left", "Right"):
        obj.data.materials.append(bpy.data.materials.new(name))
    right = np.array([p.center.x > 0 for p in obj.data.polygons])
    obj.data.polygons.foreach_set("material_index", right.astype(np.int32))
    up = upsampler_class()(src.V, src.F, LEVELS)
    out = {"out": str(tmp_path / "cache")} if mode == "PC2" else {}
    res = m.bake_scene.bake(obj, m.bake_scene.BakeRequest(mode=mode, levels=LEVELS, **out), source=src, upsampler=up)
    me = res.object.data
    assert [u.name for u in me.uv_layers] == ["Hand", "Second"] and me.uv_layers.active.name == "Hand"
    uv = np.empty(len(me.loops) * 2)
    me.uv_layers["Hand"].data.foreach_get("uv", uv)
    vert = np.empty(len(me.loops), dtype=np.int64)
    me.loops.foreach_get("vertex_index", vert)
    co = np.empty(len(me.vertices) * 3)
    me.vertices.foreach_get("co", co)
    xy = co.reshape(-1, 3)[vert, :2]
    inside = (np.abs(xy) < 0.6).all(axis=1)  # away from the corners, which Loop's boundary rule moves
    assert inside.sum() > 100
    np.testing.assert_allclose(uv.reshape(-1, 2)[inside], 0.05 + 0.45 * (xy[inside] + 1.0), atol=1e-6)
    material = np.empty(len(me.polygons), dtype=np.int32)
    me.polygons.foreach_get("material_index", material)
    np.testing.assert_array_equal(material, np.repeat(right, 4**LEVELS))
    assert [s.material.name for s in res.object.material_slots] == ["Left", "Right"]
