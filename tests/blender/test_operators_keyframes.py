"""``operators.keyframes``: Add (at the current frame by default), Remove, Jump (the playhead to the
active keyframe) and Clear, and their polls."""

from __future__ import annotations

import pytest
from workflow_helpers import working_sphere


@pytest.fixture
def obj(factory_scene, registered_extension):
    bpy = factory_scene
    obj = working_sphere(bpy)
    assert bpy.ops.cwf.generate(wavelength=0.5, amplitude=0.05, frame=1) == {"FINISHED"}
    return obj


def test_add_at_the_current_frame_or_the_given_one(factory_scene, obj):
    bpy = factory_scene
    bpy.context.scene.frame_set(7)
    assert bpy.ops.cwf.keyframe_add() == {"FINISHED"}  # -1: the current frame
    assert bpy.ops.cwf.keyframe_add(frame=12) == {"FINISHED"}
    assert [(k.frame, k.name) for k in obj.cwf.keyframes] == [(1, "Wrinkles @1"), (7, "Copy @7"), (12, "Copy @12")]
    assert obj.cwf.active_keyframe == 2
    with pytest.raises(RuntimeError, match="already a keyframe at frame 12"):
        bpy.ops.cwf.keyframe_add(frame=12)


def test_jump_moves_the_playhead_to_the_active_keyframe(factory_scene, obj):
    bpy = factory_scene
    assert bpy.ops.cwf.keyframe_add(frame=20) == {"FINISHED"}
    obj.cwf.jump_on_select = False
    obj.cwf.active_keyframe = 1
    bpy.context.scene.frame_set(3)
    assert bpy.ops.cwf.keyframe_jump() == {"FINISHED"}
    assert bpy.context.scene.frame_current == 20


def test_remove_and_clear(factory_scene, obj):
    bpy = factory_scene
    assert bpy.ops.cwf.keyframe_add(frame=5) == {"FINISHED"}
    assert bpy.ops.cwf.keyframe_remove() == {"FINISHED"}  # the active one: the copy
    assert [k.frame for k in obj.cwf.keyframes] == [1]
    assert bpy.ops.cwf.clear() == {"FINISHED"}
    assert len(obj.cwf.keyframes) == 0
    for op in (bpy.ops.cwf.keyframe_remove, bpy.ops.cwf.keyframe_jump, bpy.ops.cwf.keyframe_add):
        with pytest.raises(RuntimeError, match="No active keyframe: generate wrinkles first"):
            op()
    assert bpy.ops.cwf.clear.poll()  # an object without wrinkles can be cleared (nothing to do)
