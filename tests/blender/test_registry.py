"""``cwf_addon.registry``: classes registered in order (a property group before the group that points
to it) and unregistered in reverse, tolerating classes already gone."""

import pytest  # no ``from __future__ import annotations``: Blender reads these classes' annotations as objects


def test_order_in_and_reverse_out(factory_scene, extension):
    import bpy
    from complex_wrinkle_fields.cwf_addon import registry

    class CWF_PG_test_inner(bpy.types.PropertyGroup):
        value: bpy.props.IntProperty(default=3)  # type: ignore[valid-type]

    class CWF_PG_test_outer(bpy.types.PropertyGroup):
        inner: bpy.props.PointerProperty(type=CWF_PG_test_inner)  # type: ignore[valid-type]

    classes = (CWF_PG_test_inner, CWF_PG_test_outer)
    with pytest.raises((ValueError, RuntimeError)):  # the user before the group it points to: Blender refuses
        registry.register_classes(classes[::-1])
    registry.unregister_classes(classes)  # what got in goes out; the rest is skipped
    assert not any(getattr(c, "is_registered", False) for c in classes)
    registry.register_classes(classes)
    try:
        assert all(c.is_registered for c in classes)
        bpy.types.Scene.cwf_test_outer = bpy.props.PointerProperty(type=CWF_PG_test_outer)
        assert factory_scene.context.scene.cwf_test_outer.inner.value == 3
        del bpy.types.Scene.cwf_test_outer
    finally:
        registry.unregister_classes(classes)
    assert not any(c.is_registered for c in classes)
    registry.unregister_classes(classes)  # again: nothing left to do, no error
