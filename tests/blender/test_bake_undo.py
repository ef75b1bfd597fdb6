"""Undo and redo of a bake and of Remove Bake leave a working scene (issue 24 item 3).

``cwf_addon/bake_undo.py`` keeps every cache a step deletes or replaces (a hard link beside it,
``pipeline/kept_caches.py``) and puts the files in line with the scene after each undo and redo;
what cannot come back (Remove Bake's Delete Files) is flagged ("Cache file missing: re-bake") and
Re-bake bakes it again.  Headless, ``bpy.ops.ed.undo()`` needs the undo steps pushed (the UI pushes
one after each operator), as in ``tests/test_undo.py``.  Each check reads the files and what the
baked object plays (its evaluated positions against the cache's frame).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest


@pytest.fixture
def env(factory_scene, registered_extension, tmp_path):
    bpy = factory_scene
    from complex_wrinkle_fields.cwf_addon import api, bake_undo
    from complex_wrinkle_fields.pipeline import cache_files, kept_caches, pc2

    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=2)
    obj = bpy.context.active_object
    obj.name = "Ball"
    api.generate(obj, wavelength=0.5, amplitude=0.05, frame=1)
    api.edit(obj, frame=6, rotate_deg=60)
    api.solve(obj, guide_frames=5)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "shot.blend"))
    bpy.ops.ed.undo_push(message="solved")
    ns = type("Env", (), {})()
    ns.bpy, ns.api, ns.undo, ns.cf, ns.kept, ns.pc2, ns.folder = bpy, api, bake_undo, cache_files, kept_caches, pc2, tmp_path / "c"
    return ns


def _source(bpy):
    obj = bpy.data.objects["Ball"]
    bpy.context.view_layer.objects.active = obj
    return obj


def _bake(e, levels: int = 1) -> Path:
    bpy = e.bpy
    obj = _source(bpy)
    assert bpy.ops.cwf.bake_pc2(levels=levels, output_dir=str(e.folder)) == {"FINISHED"}
    bpy.ops.ed.undo_push(message="bake")
    (f,) = json.loads(obj.cwf_bake.baked_files)
    return Path(bpy.path.abspath(f))


def _plays(e, cache: Path, frame: int = 3) -> None:
    """The baked object is there, whole, and plays ``cache``'s frame ``frame``."""
    bpy = e.bpy
    src = bpy.data.objects["Ball"]
    res = src.cwf_bake.result
    assert res is not None and res.cwf_bake.source == src
    assert e.undo.cache_problem(src) == "" and e.undo.cache_problem(res) == "" and e.api.missing_cache_files(src) == []
    bpy.context.scene.frame_set(frame)
    me = res.evaluated_get(bpy.context.evaluated_depsgraph_get()).data
    co = np.empty(len(me.vertices) * 3, dtype=np.float32)
    me.vertices.foreach_get("co", co)
    hdr, frames = e.pc2.read_pc2(cache, mmap=False)
    k = frame - src.cwf_bake.baked_frame_start
    np.testing.assert_allclose(co.reshape(-1, 3), frames[k], atol=1e-6)


def _store(e, cache: Path) -> list[str]:
    return e.undo.KEPT.bake_ids(cache)


def test_undo_and_redo_of_remove_bake(env):
    e, bpy = env, env.bpy
    cache = _bake(e)
    data, bake_id = cache.read_bytes(), bpy.data.objects["Ball"].cwf_bake.bake_id
    assert e.cf.read_owner(cache).bake_id == bake_id != ""
    _plays(e, cache)
    _source(bpy)
    assert bpy.ops.cwf.remove_bake() == {"FINISHED"}
    bpy.ops.ed.undo_push(message="remove bake")
    assert not cache.exists() and not e.cf.owner_path(cache).exists()  # gone from where it was
    assert _store(e, cache) == [bake_id]  # kept aside, under its bake id
    for _ in range(2):
        assert bpy.ops.ed.undo() == {"FINISHED"}  # the bake is back, its cache with it
        assert cache.read_bytes() == data and e.cf.read_owner(cache).bake_id == bake_id
        _plays(e, cache)
        assert bpy.ops.ed.redo() == {"FINISHED"}  # removed again: the file goes again (still kept)
        src = bpy.data.objects["Ball"]
        assert src.cwf_bake.result is None and bpy.data.objects.get("Ball_CWF") is None
        assert not cache.exists() and _store(e, cache) == [bake_id]
        assert e.undo.cache_problem(src) == ""


def test_remove_bake_with_delete_files_then_undo_flags_the_missing_cache_and_rebake_mends_it(env):
    e, bpy = env, env.bpy
    cache = _bake(e)
    _source(bpy)
    assert bpy.ops.cwf.remove_bake(delete_files=True) == {"FINISHED"}
    bpy.ops.ed.undo_push(message="remove bake")
    assert not cache.exists() and _store(e, cache) == []  # deleted for good
    assert bpy.ops.ed.undo() == {"FINISHED"}
    src = bpy.data.objects["Ball"]
    res = src.cwf_bake.result
    assert res is not None and not cache.exists()
    # the record does not say all is well: the panel shows this and a Re-bake button
    assert e.undo.cache_problem(res) == e.undo.cache_problem(src) == "Cache file missing: re-bake"
    assert e.api.missing_cache_files(src) == [str(cache)]
    bpy.context.view_layer.objects.active = res  # the baked object is what the sidebar shows
    assert bpy.ops.cwf.rebake() == {"FINISHED"}
    _plays(e, cache)
    assert bpy.context.active_object == src.cwf_bake.result


def test_undo_and_redo_of_a_bake(env):
    e, bpy = env, env.bpy
    cache = _bake(e)
    data = cache.read_bytes()
    assert bpy.ops.ed.undo() == {"FINISHED"}  # no bake: its file goes with it (kept)
    src = bpy.data.objects["Ball"]
    assert src.cwf_bake.result is None and not src.cwf_bake.baked_files and not cache.exists()
    assert bpy.ops.ed.redo() == {"FINISHED"}
    assert cache.read_bytes() == data
    _plays(e, cache)


def test_undo_and_redo_of_a_rebake_put_back_each_bakes_cache(env):
    """A re-bake writes the same path (same object, same .blend): the undo brings back the first
    bake's cache, with its own vertex count, and the redo the second's."""
    e, bpy = env, env.bpy
    cache = _bake(e, levels=1)
    first, n1 = cache.read_bytes(), bpy.data.objects["Ball"].cwf_bake.baked_vertices
    assert _bake(e, levels=2) == cache
    second, n2 = cache.read_bytes(), bpy.data.objects["Ball"].cwf_bake.baked_vertices
    assert n2 > n1 and first != second
    for _ in range(2):
        assert bpy.ops.ed.undo() == {"FINISHED"}
        assert cache.read_bytes() == first and bpy.data.objects["Ball_CWF"].cwf_bake.baked_vertices == n1
        _plays(e, cache)
        assert bpy.ops.ed.redo() == {"FINISHED"}
        assert cache.read_bytes() == second
        _plays(e, cache)


def test_a_cancelled_rebake_leaves_the_record_and_the_cache_agreeing(env):
    e, bpy = env, env.bpy
    cache = _bake(e)
    data = cache.read_bytes()
    src = _source(bpy)
    req = e.api.bake_request(src, mode="PC2", levels=2, out=str(e.folder))
    with pytest.raises(e.api.BakeCancelled):
        e.api.bake(src, req, cancel=lambda: True)
    assert cache.read_bytes() == data and e.cf.read_owner(cache).bake_id == src.cwf_bake.bake_id
    _plays(e, cache)


def test_opening_another_file_deletes_what_was_kept(env, tmp_path):
    e, bpy = env, env.bpy
    cache = _bake(e)
    _source(bpy)
    assert bpy.ops.cwf.remove_bake() == {"FINISHED"}
    store = cache.parent / e.kept.STORE
    assert any(store.rglob(cache.name))
    bpy.ops.wm.read_factory_settings(use_empty=True)  # no undo step can come back now
    assert not store.exists() and not cache.exists()
