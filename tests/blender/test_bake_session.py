"""``cwf_addon.bake_session.BakeTask``, the UI's background bake, headless: a cancelled task leaves
the scene and the files as they were; a finished one gives the blocking bake's cache byte for byte
(static and deforming base) and its shape keys."""

from __future__ import annotations

import numpy as np
import pytest
from _bake_helpers import cache_of
from workflow_helpers import assert_same, author, cwf_snapshot, drive, quad_sphere


@pytest.fixture
def bpy_ext(factory_scene, registered_extension):
    return factory_scene, registered_extension


@pytest.mark.parametrize("deforming", [False, True])
def test_background_bake_task_matches_blocking_bake(bpy_ext, tmp_path, deforming):
    bpy, ext = bpy_ext
    from complex_wrinkle_fields.cwf_addon.bake_session import BakeTask
    from complex_wrinkle_fields.pipeline import pc2

    obj = quad_sphere(bpy)
    name = obj.name
    if deforming:  # a shape-key animation: the base breathes
        obj.shape_key_add(name="Basis")
        kb = obj.shape_key_add(name="Grow")
        co = np.empty(len(obj.data.vertices) * 3)
        obj.data.vertices.foreach_get("co", co)
        kb.points.foreach_set("co", co * 1.2)
        kb.value = 0.0
        kb.keyframe_insert("value", frame=1)
        kb.value = 1.0
        kb.keyframe_insert("value", frame=9)
        obj.cwf.deforming = True
    author(bpy, obj)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "shot.blend"))
    obj = bpy.data.objects[name]
    bpy.context.view_layer.objects.active = obj
    settings = dict(mode="PC2", levels=1, frames=None, out="//a", scale=1.0, hide_source=True)
    # a cancelled task leaves the scene and the files as they were
    before = cwf_snapshot(bpy, name)
    objects = sorted(o.name for o in bpy.data.objects)
    task = BakeTask(obj, **settings)
    st, _ = drive(task, cancel_after=1)
    assert st == "cancelled"
    assert sorted(o.name for o in bpy.data.objects) == objects
    assert_same(before, cwf_snapshot(bpy, name))
    assert not list((tmp_path / "a").glob("*")) if (tmp_path / "a").exists() else True
    # the task to its end gives the blocking bake's file, byte for byte
    task = BakeTask(obj, **settings)
    st, fractions = drive(task)
    assert st == "done", task.error
    assert fractions == sorted(fractions) and all(f < 1.0 for f in fractions)
    if deforming:
        assert any("Sampling" in m for m in [task.message]) or task.share > 0
    task.finish()
    res = bpy.data.objects[f"{name}_CWF"]
    assert bpy.context.active_object == res
    a = cache_of(tmp_path / "a", name).read_bytes()
    assert not list((tmp_path / "a").glob("*.new"))
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.cwf.bake_pc2(levels=1, output_dir="//b") == {"FINISHED"}
    b = cache_of(tmp_path / "b", name).read_bytes()
    assert a == b
    assert pc2.read_pc2_header(cache_of(tmp_path / "b", name)).n_frames == 9


def test_background_bake_task_shape_keys(bpy_ext):
    bpy, ext = bpy_ext
    from complex_wrinkle_fields.cwf_addon.bake_session import BakeTask

    obj = quad_sphere(bpy)
    name = obj.name
    author(bpy, obj)
    task = BakeTask(obj, mode="SHAPE_KEYS", levels=1, frames=(1, 5), out="", scale=1.0, hide_source=True)
    st, _ = drive(task)
    assert st == "done", task.error
    task.finish()
    res = bpy.data.objects[f"{name}_CWF"]
    keys = res.data.shape_keys.key_blocks
    assert len(keys) == 1 + 5
    got = np.empty(len(res.data.vertices) * 3, dtype=np.float32)
    keys[3].points.foreach_get("co", got)
    bpy.context.view_layer.objects.active = bpy.data.objects[name]
    assert bpy.ops.cwf.bake_shape_keys(levels=1, use_keyframe_range=False, frame_start=1, frame_end=5) == {"FINISHED"}
    res = bpy.data.objects[f"{name}_CWF"]
    want = np.empty_like(got)
    res.data.shape_keys.key_blocks[3].points.foreach_get("co", want)
    np.testing.assert_array_equal(got, want)
