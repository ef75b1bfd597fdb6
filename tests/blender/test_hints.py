"""The Generate panel's hints are computed by the status handler, never in draw()."""

from __future__ import annotations

import numpy as np
from workflow_helpers import working_sphere


def test_hints_follow_the_mesh_and_the_axis_outside_draw(factory_scene, registered_extension):
    bpy = factory_scene
    from complex_wrinkle_fields.cwf_addon import bridge, hints, workflow

    obj = working_sphere(bpy)
    g = bpy.context.scene.cwf_generate
    g.direction, g.axis = "AXIS", (0.0, 0.0, 1.0)
    bpy.context.view_layer.update()  # a depsgraph update: the handler computes the hints
    got = hints.generate_hints(obj, g)
    assert got is not None
    wl, amp = workflow.auto_size(bridge.snapshot(obj).mesh, 1.0)
    np.testing.assert_allclose(got[:2], (wl, amp), rtol=1e-6)  # FloatProperty: float32
    assert 0.0 <= got[2] < 1.0
    obj.cwf.hint_key = "stale"  # a read never computes: no hint until a handler or callback runs
    assert hints.generate_hints(obj, g) is None

    g.axis = (1.0, 0.0, 0.0)  # the setting's update callback recomputes them at once
    assert hints.generate_hints(obj, g) is not None

    obj.scale = (2.0, 2.0, 2.0)
    bpy.context.view_layer.update()  # the new transform: the depsgraph handler recomputes them
    got2 = hints.generate_hints(obj, g)
    assert got2 is not None and obj.cwf.hint_key == hints.hint_key(obj, g)
    np.testing.assert_allclose(got2[0], 2 * got[0], rtol=1e-5)
