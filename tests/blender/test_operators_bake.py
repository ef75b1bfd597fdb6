"""``operators.bake``: the bake buttons' polls (solved, not a bake result, a saved .blend for '//'),
``invoke`` taking the Bake panel's settings for the ones not given and remembering what it baked with
(not Allow Provisional: a decision for one bake), Remove Bake leading back to the source, Select
Source showing it."""

from __future__ import annotations

import types

import pytest
from workflow_helpers import author, quad_sphere


@pytest.fixture
def env(factory_scene, registered_extension):
    bpy = factory_scene
    obj = quad_sphere(bpy)
    return bpy, obj


def test_polls_say_why_not(env, tmp_path):
    bpy, obj = env
    author(bpy, obj, solve=False)
    for op in (bpy.ops.cwf.bake_shape_keys, bpy.ops.cwf.bake_pc2):
        with pytest.raises(RuntimeError, match="No solved frames: run Solve first"):
            op()
    assert bpy.ops.cwf.solve(frames=4) == {"FINISHED"}
    with pytest.raises(RuntimeError, match="Save the .blend first: the cache folder is relative to it"):
        bpy.ops.cwf.bake_pc2()
    obj.cwf_bake.output_dir = str(tmp_path / "abs")  # the panel's folder (the poll's): absolute, fine unsaved
    assert bpy.ops.cwf.bake_pc2(output_dir=str(tmp_path / "abs")) == {"FINISHED"}
    res = bpy.context.active_object
    assert res.cwf_bake.is_result and res != obj
    with pytest.raises(RuntimeError, match="This is a baked object: select its source to bake again"):
        bpy.ops.cwf.bake_shape_keys()
    with pytest.raises(RuntimeError, match="no bake"):
        bpy.context.view_layer.objects.active = quad_sphere(bpy)
        bpy.ops.cwf.remove_bake()


class _Invoked:
    """Builds a stand-in of a bake operator for ``invoke`` (the bpy module's ``INVOKE_DEFAULT`` runs
    ``execute``): the properties ``given`` are set by the caller, ``execute`` records its values."""

    @staticmethod
    def make(bake, given: dict):
        class Op(bake._BakeOp):
            MODE = "SHAPE_KEYS"

            def __init__(self) -> None:
                self.properties = types.SimpleNamespace(is_property_set=lambda name: name in given)
                self.__dict__.update(given)
                self.ran = []

            def execute(self, context):
                self.ran.append({n: getattr(self, n) for n in (*self.SETTINGS, *self.ONCE)})
                return {"FINISHED"}

        return Op()


def test_invoke_takes_the_panels_settings_unless_given_and_execute_remembers_them(env):
    bpy, obj = env
    from complex_wrinkle_fields.operators import bake

    author(bpy, obj)
    s = obj.cwf_bake
    s.levels, s.use_keyframe_range, s.frame_start, s.frame_end, s.allow_provisional = 1, False, 2, 4, True
    op = _Invoked.make(bake, {"levels": 0})
    assert bake._BakeOp.invoke(op, bpy.context, None) == {"FINISHED"}  # no window: executes
    (ran,) = op.ran
    assert ran["levels"] == 0 and (ran["use_keyframe_range"], ran["frame_start"], ran["frame_end"]) == (False, 2, 4)
    assert ran["allow_provisional"] is True and ran["scale"] == s.scale
    # execute remembers what it baked with for the next click, but not Allow Provisional
    s.allow_provisional = False
    assert bpy.ops.cwf.bake_shape_keys(levels=0, use_keyframe_range=False, frame_start=3, frame_end=5,
                                       allow_provisional=True) == {"FINISHED"}
    assert (s.levels, s.use_keyframe_range, s.frame_start, s.frame_end) == (0, False, 3, 5)
    assert (s.baked_levels, s.baked_frame_start, s.baked_frame_end) == (0, 3, 5)
    assert s.allow_provisional is False
    assert bpy.ops.cwf.remove_bake() == {"FINISHED"}  # from the result: back to the source
    assert bpy.context.active_object == obj and s.result is None


def test_select_source_shows_and_selects_it(env, tmp_path):
    bpy, obj = env
    author(bpy, obj)
    with pytest.raises(RuntimeError, match="The active object is not a wrinkle bake"):
        bpy.ops.cwf.select_source()
    obj.cwf_bake.output_dir = str(tmp_path)
    assert bpy.ops.cwf.bake_pc2(levels=0, output_dir=str(tmp_path)) == {"FINISHED"}
    res = bpy.context.active_object
    assert obj.hide_viewport and res.select_get()
    assert bpy.ops.cwf.select_source() == {"FINISHED"}
    assert bpy.context.active_object == obj and not obj.hide_viewport and obj.visible_get()
    assert [o.name for o in bpy.context.selected_objects] == [obj.name]
