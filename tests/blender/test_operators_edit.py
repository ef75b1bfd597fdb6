"""``operators.edit`` (``cwf.edit_keyframe``): the edited keyframe at its frame (the source's plus the
object's offset by default), its report (global, or the patch's faces), and the preview switched from
the edit to the timeline."""

from __future__ import annotations

import pytest
from workflow_helpers import faces_near, select_faces, working_sphere


@pytest.fixture
def obj(factory_scene, registered_extension):
    bpy = factory_scene
    obj = working_sphere(bpy)
    assert bpy.ops.cwf.generate(wavelength=0.5, amplitude=0.05, frame=1) == {"FINISHED"}
    return obj


def test_a_global_edit_at_the_offset_frame(factory_scene, obj, capfd):
    bpy = factory_scene
    obj.cwf.edit_frame_offset = 12
    obj.cwf.keyframes[0].edit_rotate_deg = 40.0
    capfd.readouterr()
    assert bpy.ops.cwf.edit_keyframe() == {"FINISHED"}
    assert "Edited keyframe at frame 13 (global)" in capfd.readouterr().out
    assert [k.frame for k in obj.cwf.keyframes] == [1, 13] and obj.cwf.keyframes[1].is_global


def test_a_local_edit_reports_its_faces_and_the_preview_leaves_the_edit(factory_scene, obj, capfd):
    bpy = factory_scene
    select_faces(obj, faces_near(obj, (1, 0, 0), 4))
    assert bpy.ops.cwf.patch_from_selection(radius=0, interface=1) == {"FINISHED"}
    obj.cwf.preview_mode = "EDIT"
    capfd.readouterr()
    assert bpy.ops.cwf.edit_keyframe(frame=9) == {"FINISHED"}
    out = capfd.readouterr().out
    from complex_wrinkle_fields.cwf_addon import state

    flag = state.read_face_flag(obj, obj.cwf.keyframes[1].uid)
    assert f"Edited keyframe at frame 9 ({int((flag == 1).sum())} patch faces)" in out and (flag == 1).sum() >= 4
    assert obj.cwf.preview_mode == "TIMELINE"
    with pytest.raises(RuntimeError, match="already a keyframe at frame 9"):
        obj.cwf.active_keyframe = 0
        bpy.ops.cwf.edit_keyframe(frame=9)
