"""``ui.bake_panel`` and the authoring panels on a baked object, headless: after a bake only the bake's
record is offered, Select Source and Remove Bake lead back to the source."""

from __future__ import annotations

import pytest
from workflow_helpers import author, quad_sphere


@pytest.fixture
def bpy_ext(factory_scene, registered_extension):
    return factory_scene, registered_extension


# ------------------------------------------------------------------------------ after a bake
def test_scene_after_bake_and_panels(bpy_ext, tmp_path):
    bpy, ext = bpy_ext
    from complex_wrinkle_fields.ui import bake_panel, panels

    obj = quad_sphere(bpy)
    name = obj.name
    author(bpy, obj)
    assert bpy.ops.cwf.preview_update() == {"FINISHED"}
    prev_name = obj.cwf.preview_object.name
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "shot.blend"))
    obj = bpy.data.objects[name]
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.cwf.bake_pc2(levels=1) == {"FINISHED"}  # headless (no window): blocks
    res = bpy.data.objects[f"{name}_CWF"]
    assert prev_name not in bpy.data.objects and obj.cwf.preview_object is None  # the preview is gone
    ctx = bpy.context
    assert ctx.active_object == res and res.select_get() and not obj.select_get()
    assert obj.hide_viewport and obj.hide_render
    # a baked object offers no authoring panels, only its record
    for p in (panels.CWF_PT_generate, panels.CWF_PT_keyframes, panels.CWF_PT_solve):
        assert not p.poll(ctx), p.__name__
    assert bake_panel.CWF_PT_bake.poll(ctx)
    assert res.cwf_bake.source == obj and res.cwf_bake.baked_levels == 1
    assert bpy.ops.cwf.select_source() == {"FINISHED"}
    assert ctx.active_object == obj and obj.select_get() and not obj.hide_viewport
    assert panels.CWF_PT_generate.poll(ctx)
    bpy.context.view_layer.objects.active = res
    assert bpy.ops.cwf.remove_bake() == {"FINISHED"}
    assert f"{name}_CWF" not in bpy.data.objects and bpy.context.active_object == obj
