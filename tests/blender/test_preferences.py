"""``cwf_addon.preferences``: the add-on preferences, their declared defaults when the package is not an
installed add-on (read-only), the real ones when it is, and the preview budget's update event."""

from __future__ import annotations

import importlib

import pytest


def test_preferences_fall_back_to_declared_defaults(factory_scene, extension):
    bpy = factory_scene
    prefs_mod = importlib.import_module(f"{extension.__name__}.cwf_addon.preferences")
    assert prefs_mod.ADDON_ID == extension.__name__
    assert bpy.context.preferences.addons.get(prefs_mod.ADDON_ID) is None  # plain package, not an add-on

    import inspect

    declared = inspect.get_annotations(prefs_mod.CWF_AddonPreferences, eval_str=True)
    assert declared, "no preferences declared"
    for ctx in (None, bpy.context):
        prefs = prefs_mod.get_preferences(ctx)
        assert not isinstance(prefs, bpy.types.AddonPreferences)
        for name, prop in declared.items():
            want = prop.keywords.get("default")
            if want is not None:
                assert getattr(prefs, name) == want, name
            else:
                assert hasattr(prefs, name), name
    with pytest.raises(AttributeError):
        prefs.preview_vertices = 3
    # Registered but still not an enabled add-on: still the defaults, no crash.
    extension.register()
    try:
        assert not isinstance(prefs_mod.get_preferences(), bpy.types.AddonPreferences)
    finally:
        extension.unregister()


def test_an_enabled_add_on_has_its_own_preferences_and_a_budget_change_is_an_event(factory_scene, registered_extension):
    from complex_wrinkle_fields.cwf_addon import events, preferences

    bpy = factory_scene
    addon = bpy.context.preferences.addons.new()
    addon.module = preferences.ADDON_ID
    seen = []

    def listener(scene):
        seen.append(scene)

    events.subscribe(events.PREVIEW_BUDGET_CHANGED, listener)
    try:
        prefs = preferences.get_preferences()
        assert isinstance(prefs, preferences.CWF_AddonPreferences)
        assert (prefs.worker_mode, prefs.preview_vertices) == ("PROCESS", preferences._DefaultPreferences().preview_vertices)
        prefs.worker_mode = "THREAD"
        assert preferences.get_preferences(bpy.context).worker_mode == "THREAD"
        assert seen == []
        prefs.preview_vertices = prefs.preview_vertices * 2
        assert seen == [bpy.context.scene]
    finally:
        events.unsubscribe(events.PREVIEW_BUDGET_CHANGED, listener)
        bpy.context.preferences.addons.remove(addon)
    assert not isinstance(preferences.get_preferences(), preferences.CWF_AddonPreferences)


def test_declared_defaults_of_each_kind(extension):
    prefs_mod = importlib.import_module(f"{extension.__name__}.cwf_addon.preferences")
    d = prefs_mod._declared_default
    assert d("IntProperty", {"default": 7}) == 7
    assert d("EnumProperty", {"items": [("A", "a", ""), ("B", "b", "")]}) == "A"  # Blender's: the first item
    assert d("EnumProperty", {"items": lambda self, ctx: []}) is None  # dynamic items: no default to read
    assert (d("BoolProperty", {}), d("IntProperty", {}), d("FloatProperty", {}), d("StringProperty", {})) == (False, 0, 0.0, "")
