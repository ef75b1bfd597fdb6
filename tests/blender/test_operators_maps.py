"""``operators.maps``: Use Wrinkle Maps and Remove Wrinkle Maps are offered only with something to do
(baked maps; maps in the materials), saying why not.  (Wiring itself: ``test_material_maps.py``; the
button against the API: ``test_operators_vs_api.py``.)"""

from __future__ import annotations

import pytest
from workflow_helpers import author, quad_sphere


def test_polls_without_maps(factory_scene, registered_extension):
    bpy = factory_scene
    with pytest.raises(RuntimeError, match="Select a mesh object first"):
        bpy.ops.cwf.apply_maps()
    obj = quad_sphere(bpy)
    author(bpy, obj)
    with pytest.raises(RuntimeError, match="The active object has no baked wrinkle maps: bake them first"):
        bpy.ops.cwf.apply_maps()
    with pytest.raises(RuntimeError, match="The active object's materials have no wrinkle maps"):
        bpy.ops.cwf.remove_maps()
