"""``cwf_addon.modes``: a step runs in Object Mode (attribute writes in Edit Mode would be lost) and
the mode comes back after it, also when the step fails; after a bake the result is the one
selected, active object."""

from __future__ import annotations

import pytest


@pytest.fixture
def env(factory_scene, registered_extension):
    from complex_wrinkle_fields.cwf_addon import modes

    bpy = factory_scene
    bpy.ops.mesh.primitive_plane_add()
    return bpy, modes, bpy.context.active_object


def test_object_mode_inside_and_the_mode_back_after(env):
    bpy, modes, obj = env
    bpy.ops.object.mode_set(mode="EDIT")
    with modes.object_mode(obj):
        assert obj.mode == "OBJECT"
    assert obj.mode == "EDIT"
    with pytest.raises(ValueError, match="inside"):
        with modes.object_mode(obj):
            assert obj.mode == "OBJECT"
            raise ValueError("a refusal inside")
    assert obj.mode == "EDIT"
    bpy.ops.object.mode_set(mode="OBJECT")
    with modes.object_mode(obj):
        assert obj.mode == "OBJECT"
    assert obj.mode == "OBJECT"


def test_the_mode_is_not_forced_on_an_object_that_is_no_longer_active(env):
    """A step that made another object active (a bake's result) leaves that one in Object Mode."""
    bpy, modes, obj = env
    bpy.ops.object.mode_set(mode="EDIT")
    other = bpy.data.objects.new("Result", obj.data.copy())
    bpy.context.scene.collection.objects.link(other)
    with modes.object_mode(obj):
        bpy.context.view_layer.objects.active = other
    assert obj.mode == "OBJECT" and other.mode == "OBJECT"


def test_select_only_makes_one_object_selected_and_active(env):
    bpy, modes, obj = env
    bpy.ops.mesh.primitive_cube_add()
    cube = bpy.context.active_object
    obj.select_set(True)
    new = bpy.data.objects.new("Baked", obj.data.copy())
    bpy.context.scene.collection.objects.link(new)  # just linked: its base comes with the view layer update
    modes.select_only(bpy.context, new)
    assert bpy.context.view_layer.objects.active == new
    assert [o.name for o in bpy.context.selected_objects] == ["Baked"]
    lone = bpy.data.objects.new("Unlinked", None)  # not in the view layer: nothing changes
    modes.select_only(bpy.context, lone)
    assert bpy.context.view_layer.objects.active == new and not cube.select_get()
