"""``operators._common``: the polls that explain themselves (the message is the disabled button's
tooltip and the error of a refused call), and ``run_on_active``: the API step on the active object in
Object Mode, a user error reported and cancelled, a bug left with its traceback."""

from __future__ import annotations

import types

import pytest
from workflow_helpers import working_sphere


@pytest.fixture
def env(factory_scene, registered_extension):
    from complex_wrinkle_fields.operators import _common

    return factory_scene, _common


def test_polls_say_why(env):
    bpy, common = env
    with pytest.raises(RuntimeError, match="Select a mesh object first"):
        bpy.ops.cwf.generate()  # nothing active
    empty = bpy.data.objects.new("Empty", None)
    bpy.context.scene.collection.objects.link(empty)
    bpy.context.view_layer.objects.active = empty
    with pytest.raises(RuntimeError, match="Select a mesh object first"):
        bpy.ops.cwf.generate()
    working_sphere(bpy)
    with pytest.raises(RuntimeError, match="No active keyframe: generate wrinkles first"):
        bpy.ops.cwf.keyframe_add()
    from complex_wrinkle_fields.cwf_addon import jobs

    job = jobs.start(jobs.JobKind.BAKE, "Sphere", task=None)
    try:
        with pytest.raises(RuntimeError, match=jobs.POLL_MESSAGE.split(":")[0]):
            bpy.ops.cwf.generate()
    finally:
        jobs.end(job)
    assert bpy.ops.cwf.generate.poll()


def test_active_keyframe_is_refused_without_one(env):
    bpy, common = env
    obj = working_sphere(bpy)
    from complex_wrinkle_fields.pipeline.errors import KeyframeError

    with pytest.raises(KeyframeError, match="No active keyframe"):
        common.active_keyframe(obj)
    assert bpy.ops.cwf.generate(frame=1) == {"FINISHED"}
    assert common.active_keyframe(obj) == obj.cwf.keyframes[0]


class _Op:
    def __init__(self) -> None:
        self.reports: list[tuple[set, str]] = []

    def report(self, kind, message) -> None:
        self.reports.append((kind, message))


def test_run_on_active_in_object_mode_reports_user_errors_and_keeps_bugs(env):
    bpy, common = env
    from complex_wrinkle_fields.pipeline.errors import SettingError

    obj = working_sphere(bpy)
    bpy.ops.object.mode_set(mode="EDIT")
    seen = []

    def step(o, value, *, key):
        seen.append((o, o.mode, value, key))

    op = _Op()
    assert common.run_on_active(op, bpy.context, step, 3, key="k") == {"FINISHED"}
    assert seen == [(obj, "OBJECT", 3, "k")] and obj.mode == "EDIT" and op.reports == []

    def refused(o):
        raise SettingError("Wavelength (wavelength) must be a finite number > 0, got 0")

    assert common.run_on_active(op, bpy.context, refused) == {"CANCELLED"}
    assert op.reports == [({"ERROR"}, "Wavelength (wavelength) must be a finite number > 0, got 0")]
    assert obj.mode == "EDIT"

    def bug(o):
        raise KeyError("a bug")

    with pytest.raises(KeyError):
        common.run_on_active(op, types.SimpleNamespace(active_object=obj), bug)
    assert len(op.reports) == 1 and obj.mode == "EDIT"
