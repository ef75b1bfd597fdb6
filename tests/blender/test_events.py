"""``cwf_addon.events``: property callbacks reach the preview through events (no import cycle).

Bare: subscribe/emit/unsubscribe semantics.  Registered: changing an edit setting of the
keyframe while its Edit preview is shown re-shows the preview (the ``update=`` callback of
``properties``), and nothing listens once the add-on is unregistered."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

EVENTS = Path(__file__).resolve().parents[2] / "cwf_addon" / "events.py"


def _bare_events():
    spec = importlib.util.spec_from_file_location("cwf_events_bare", EVENTS)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_emit_reaches_each_listener_once_and_stops_after_unsubscribe():
    ev = _bare_events()
    got = []

    def fn(*args):
        got.append(args)

    ev.emit(ev.PREVIEW_SETTING_CHANGED, "nobody listens")  # no error
    ev.subscribe(ev.PREVIEW_SETTING_CHANGED, fn)
    ev.subscribe(ev.PREVIEW_SETTING_CHANGED, fn)  # once, however often subscribed
    ev.emit(ev.PREVIEW_SETTING_CHANGED, 1, 2)
    ev.emit(ev.PREVIEW_BUDGET_CHANGED, 3)  # another event
    assert got == [(1, 2)]
    ev.unsubscribe(ev.PREVIEW_SETTING_CHANGED, fn)
    ev.emit(ev.PREVIEW_SETTING_CHANGED, 4)
    assert got == [(1, 2)]


def _shown(obj) -> np.ndarray:
    me = obj.cwf.preview_object.data
    co = np.empty(3 * len(me.vertices), dtype=np.float32)
    me.vertices.foreach_get("co", co)
    return co


def test_an_edit_setting_change_re_shows_the_edit_preview(factory_scene, registered_extension):
    bpy = factory_scene
    from complex_wrinkle_fields.cwf_addon import events

    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=3)
    obj = bpy.context.active_object
    assert bpy.ops.cwf.generate(direction="AXIS", axis=(0, 0, 1), auto_size=True, frame=1) == {"FINISHED"}
    obj.cwf.preview_mode = "EDIT"  # show the edit being made
    assert bpy.ops.cwf.preview_update() == {"FINISHED"}
    before = _shown(obj)
    kf = obj.cwf.keyframes[obj.cwf.active_keyframe]
    kf.edit_rotate_deg = 90.0  # the property's update= callback emits; the preview listens
    after = _shown(obj)
    assert after.shape == before.shape and not np.array_equal(after, before)
    assert events._LISTENERS[events.PREVIEW_SETTING_CHANGED], "the registered preview listens"
