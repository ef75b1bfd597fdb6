"""Undo after each operator restores the previous CWF state (checked on the data).

Headless, ``bpy.ops.ed.undo()`` needs an undo step pushed after the operator (the window's
operator handler does that for ``{'UNDO'}`` operators in the UI); we push it with
``bpy.ops.ed.undo_push``, then undo and compare every CWF attribute and property with the state
before the operator, then redo and compare with the state after it.
"""

from __future__ import annotations

import numpy as np
import pytest
from workflow_helpers import assert_same, cwf_snapshot, faces_near, select_faces


@pytest.fixture
def bpy_ext(factory_scene, registered_extension):
    return factory_scene, registered_extension


def _activate(bpy, name):
    obj = bpy.data.objects[name]
    bpy.context.view_layer.objects.active = obj
    return obj


def test_undo_each_operator(bpy_ext):
    bpy, ext = bpy_ext
    bpy.ops.mesh.primitive_uv_sphere_add(segments=12, ring_count=6)  # quads: triangulated inside CWF
    name = bpy.context.active_object.name
    bpy.ops.ed.undo_push(message="sphere")
    obj = _activate(bpy, name)
    vg = obj.vertex_groups.new(name="vg")
    vg.add(list(range(10)), 0.7, "REPLACE")
    bpy.ops.ed.undo_push(message="vg")

    def select_patch():
        select_faces(bpy.data.objects[name], faces_near(bpy.data.objects[name], (1, 0, 0), 3))

    steps = [
        ("generate", lambda: bpy.ops.cwf.generate(wavelength=0.6, amplitude=0.05, frame=1), None),
        ("patch_from_selection", lambda: bpy.ops.cwf.patch_from_selection(rotate_deg=90, interface=1), select_patch),
        ("patch_from_vertex_group", lambda: bpy.ops.cwf.patch_from_vertex_group(vertex_group="vg"), None),
        ("patch_remove", lambda: bpy.ops.cwf.patch_remove(), None),
        ("edit_keyframe", lambda: bpy.ops.cwf.edit_keyframe(frame=9), None),
        ("keyframe_add", lambda: bpy.ops.cwf.keyframe_add(frame=15), None),
        ("keyframe_remove", lambda: bpy.ops.cwf.keyframe_remove(), None),
        ("solve", lambda: bpy.ops.cwf.solve(frames=5), None),
        ("preview_update", lambda: bpy.ops.cwf.preview_update(), None),
        ("visualize", lambda: bpy.ops.cwf.visualize(kind="cwf_amplitude"), None),
        ("preview_remove", lambda: bpy.ops.cwf.preview_remove(), None),
        ("keyframe_jump", lambda: bpy.ops.cwf.keyframe_jump(), None),
        ("clear", lambda: bpy.ops.cwf.clear(), None),
    ]
    changed = []
    for label, run, prepare in steps:
        _activate(bpy, name)
        if prepare is not None:
            prepare()
            bpy.ops.ed.undo_push(message=f"prepare {label}")
        before = cwf_snapshot(bpy, name)
        frame_before = bpy.context.scene.frame_current
        assert run() == {"FINISHED"}, label
        bpy.ops.ed.undo_push(message=label)
        after = cwf_snapshot(bpy, name)
        frame_after = bpy.context.scene.frame_current
        try:
            assert_same(before, after)
            same = frame_before == frame_after
        except AssertionError:
            same = False
        if not same:
            changed.append(label)
        assert bpy.ops.ed.undo() == {"FINISHED"}, label
        assert_same(before, cwf_snapshot(bpy, name))
        assert bpy.context.scene.frame_current == frame_before, label
        assert bpy.ops.ed.redo() == {"FINISHED"}, label
        assert_same(after, cwf_snapshot(bpy, name))
    # every step really changed something (else its undo check proves nothing)
    assert changed == [s[0] for s in steps], set(s[0] for s in steps) - set(changed)
    obj = bpy.data.objects[name]
    assert len(obj.cwf.keyframes) == 0 and not any(a.name.startswith("cwf_") for a in obj.data.attributes)
    assert np.isfinite(len(obj.data.vertices))
