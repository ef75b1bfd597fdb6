"""``cwf_addon.status``: the handlers that keep the panels' flags current without ``draw()`` reading
mesh data: a topology change seen after a depsgraph update, the flags recomputed on file load, objects
in Edit Mode and bake results left alone, the handlers installed once and removed."""

from __future__ import annotations

import pytest
from workflow_helpers import author, quad_sphere


@pytest.fixture
def env(factory_scene, registered_extension):
    from complex_wrinkle_fields.cwf_addon import status

    bpy = factory_scene
    obj = quad_sphere(bpy)
    author(bpy, obj)  # generated, edited and solved: the solve is current
    assert obj.cwf.solve_current and not obj.cwf.topology_changed
    return bpy, status, obj


def _drop_a_vertex(obj) -> None:
    import bmesh

    bm = bmesh.new()
    bm.from_mesh(obj.data)
    bm.verts.ensure_lookup_table()
    bmesh.ops.delete(bm, geom=[bm.verts[0]], context="VERTS")
    bm.to_mesh(obj.data)
    bm.free()
    obj.data.update()


def test_a_topology_change_is_flagged_after_the_depsgraph_update(env):
    bpy, status, obj = env
    _drop_a_vertex(obj)
    assert not obj.cwf.topology_changed  # nothing computed yet: draw() only reads the flag
    bpy.context.view_layer.update()  # the depsgraph handler runs
    assert obj.cwf.topology_changed and not obj.cwf.solve_current


def test_the_flags_are_recomputed_on_load(env, tmp_path):
    bpy, status, obj = env
    name = obj.name
    obj.cwf.solve_current = False  # a stale flag saved with the file
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "a.blend"))
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "a.blend"))
    obj = bpy.data.objects[name]
    assert obj.cwf.solve_current and not obj.cwf.topology_changed


def test_edit_mode_and_bake_results_are_not_tracked(env):
    bpy, status, obj = env
    assert status._tracked(obj)
    bpy.ops.object.mode_set(mode="EDIT")
    assert not status._tracked(obj)  # its mesh data is not written yet
    bpy.ops.object.mode_set(mode="OBJECT")
    obj.cwf_bake.is_result = True
    assert not status._tracked(obj)
    obj.cwf_bake.is_result = False
    empty = bpy.data.objects.new("Empty", None)
    assert not status._tracked(empty)


def test_handlers_are_installed_once_and_removed(env):
    bpy, status, obj = env
    handlers = bpy.app.handlers
    assert handlers.depsgraph_update_post.count(status._on_depsgraph_update) == 1
    assert handlers.load_post.count(status._on_load) == 1
    status.register()  # again: still once
    assert handlers.depsgraph_update_post.count(status._on_depsgraph_update) == 1
    status.unregister()
    try:
        assert status._on_depsgraph_update not in handlers.depsgraph_update_post and status._on_load not in handlers.load_post
        _drop_a_vertex(obj)
        bpy.context.view_layer.update()
        assert not obj.cwf.topology_changed  # no handler, no flag
    finally:
        status.register()
