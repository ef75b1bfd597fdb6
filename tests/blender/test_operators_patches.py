"""``operators.patches``: a patch from the selected faces or a vertex group (the active one when none
is named), and Remove Patch, each refusing with the reason (no faces selected, no vertex group, no
patch to remove)."""

from __future__ import annotations

import pytest
from workflow_helpers import faces_near, select_faces, working_sphere


@pytest.fixture
def obj(factory_scene, registered_extension):
    bpy = factory_scene
    obj = working_sphere(bpy)
    assert bpy.ops.cwf.generate(wavelength=0.5, amplitude=0.05, frame=1) == {"FINISHED"}
    return obj


def test_from_selected_faces(factory_scene, obj):
    bpy = factory_scene
    select_faces(obj, [])
    with pytest.raises(RuntimeError, match="No faces are selected"):
        bpy.ops.cwf.patch_from_selection()
    select_faces(obj, faces_near(obj, (1, 0, 0), 3))
    assert bpy.ops.cwf.patch_from_selection(rotate_deg=30, radius=1) == {"FINISHED"}
    p = obj.cwf.keyframes[0].patches[0]
    assert (p.source, p.rotate_deg, p.radius) == ("FACES", 30.0, 1)


def test_from_a_vertex_group_the_named_or_the_active_one(factory_scene, obj):
    bpy = factory_scene
    with pytest.raises(RuntimeError, match="The object has no vertex group: paint one in Weight Paint mode first"):
        bpy.ops.cwf.patch_from_vertex_group()
    obj.vertex_groups.new(name="A").add([0, 1, 2], 1.0, "REPLACE")
    obj.vertex_groups.new(name="B").add([20, 21, 22], 1.0, "REPLACE")
    obj.vertex_groups.active_index = 0
    assert bpy.ops.cwf.patch_from_vertex_group() == {"FINISHED"}  # the active group: A
    assert bpy.ops.cwf.patch_from_vertex_group(vertex_group="B", amp_scale=2.0) == {"FINISHED"}
    groups = [(p.source, p.vertex_group, p.amp_scale) for p in obj.cwf.keyframes[0].patches]
    assert groups == [("VERTEX_GROUP", "A", 1.0), ("VERTEX_GROUP", "B", 2.0)]
    with pytest.raises(RuntimeError, match="no vertex group 'Nope'"):
        bpy.ops.cwf.patch_from_vertex_group(vertex_group="Nope")


def test_remove_patch_needs_a_patch(factory_scene, obj):
    bpy = factory_scene
    with pytest.raises(RuntimeError, match="The active keyframe has no patches"):
        bpy.ops.cwf.patch_remove()
    select_faces(obj, faces_near(obj, (1, 0, 0), 3))
    assert bpy.ops.cwf.patch_from_selection() == {"FINISHED"}
    assert bpy.ops.cwf.patch_from_selection() == {"FINISHED"}
    obj.cwf.keyframes[0].active_patch = 0
    assert bpy.ops.cwf.patch_remove() == {"FINISHED"}
    assert len(obj.cwf.keyframes[0].patches) == 1
