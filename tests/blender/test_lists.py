"""``ui.lists``: the keyframe list is shown in timeline order (whatever order the keyframes were
made in) and draws each keyframe's name and frame; the patch list its name, source and rotation."""

from __future__ import annotations

import types

import pytest
from workflow_helpers import faces_near, select_faces, working_sphere


class _Layout:
    """Records what a list item draws."""

    def __init__(self, out=None) -> None:
        self.out = [] if out is None else out
        self.alignment = ""

    def split(self, **kw):
        return _Layout(self.out)

    def row(self, **kw):
        return _Layout(self.out)

    def prop(self, data, name, **kw):
        self.out.append(("prop", name, kw.get("icon")))

    def label(self, text="", **kw):
        self.out.append(("label", text))


@pytest.fixture
def obj(factory_scene, registered_extension):
    bpy = factory_scene
    obj = working_sphere(bpy)
    assert bpy.ops.cwf.generate(wavelength=0.5, amplitude=0.05, frame=10) == {"FINISHED"}
    for f in (30, 2, 20):
        assert bpy.ops.cwf.keyframe_add(frame=f) == {"FINISHED"}
    return obj


def test_keyframes_are_listed_in_timeline_order(factory_scene, obj):
    from complex_wrinkle_fields.ui import lists

    ul = types.SimpleNamespace(bitflag_filter_item=1 << 30)  # UIList's "shown" flag (an RNA value of the instance)
    flags, order = lists.CWF_UL_keyframes.filter_items(ul, factory_scene.context, obj.cwf, "keyframes")
    frames = [k.frame for k in obj.cwf.keyframes]
    assert frames == [10, 30, 2, 20]  # as made
    assert order == [1, 3, 0, 2]  # each item's place: 2, 10, 20, 30
    assert [f for _, f in sorted(zip(order, frames, strict=True))] == sorted(frames)
    assert flags == [1 << 30] * 4  # none hidden


def test_items_draw_their_name_and_what_they_are(factory_scene, obj):
    from complex_wrinkle_fields.ui import lists

    layout = _Layout()
    lists.CWF_UL_keyframes.draw_item(None, factory_scene.context, layout, obj.cwf, obj.cwf.keyframes[0], 0, None, "")
    assert layout.out == [("prop", "name", "KEYFRAME_HLT"), ("prop", "frame", None)]  # generated: its own icon
    layout = _Layout()
    lists.CWF_UL_keyframes.draw_item(None, factory_scene.context, layout, obj.cwf, obj.cwf.keyframes[1], 0, None, "")
    assert layout.out[0] == ("prop", "name", "KEYFRAME")  # a copy
    obj.cwf.active_keyframe = 0
    select_faces(obj, faces_near(obj, (1, 0, 0), 3))
    assert factory_scene.ops.cwf.patch_from_selection(rotate_deg=45) == {"FINISHED"}
    kf = obj.cwf.keyframes[0]
    layout = _Layout()
    lists.CWF_UL_patches.draw_item(None, factory_scene.context, layout, kf, kf.patches[0], 0, None, "")
    assert layout.out == [("prop", "name", "FACESEL"), ("label", "45\u00b0")]
