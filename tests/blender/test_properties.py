"""``cwf_addon.properties``, headless: every ``update=`` callback runs and refreshes what it shows,
the degree proxies, and the edit settings that belong to each keyframe."""

from __future__ import annotations

import math

import numpy as np
import pytest
from workflow_helpers import author, quad_sphere


@pytest.fixture
def bpy_ext(factory_scene, registered_extension):
    return factory_scene, registered_extension


def _preview_co(obj) -> np.ndarray:
    me = obj.cwf.preview_object.data
    co = np.empty(len(me.vertices) * 3, dtype=np.float32)
    me.vertices.foreach_get("co", co)
    return co


# ------------------------------------------------------------------------------ update callbacks
def _update_props(ext) -> dict[str, list[str]]:
    """Every property with an ``update=`` callback, per property group (from the class annotations)."""
    from complex_wrinkle_fields.cwf_addon import properties

    out = {}
    scope = vars(properties)
    for cls in properties.CLASSES:
        # the module uses ``from __future__ import annotations``: the annotations are source strings
        # the settings mixins' annotations count too (Blender registers them as the class's own)
        ann = {n: d for base in reversed(cls.__mro__) for n, d in vars(base).get("__annotations__", {}).items()}
        defs = {n: eval(d, scope) if isinstance(d, str) else d for n, d in ann.items()}  # noqa: S307
        names = [n for n, d in defs.items() if "update" in getattr(d, "keywords", {})]
        if names:
            out[cls.__name__] = sorted(names)
    return out


def test_every_update_callback_runs_and_refreshes(bpy_ext, capsys, caplog):
    bpy, ext = bpy_ext
    obj = quad_sphere(bpy)
    author(bpy, obj)
    assert bpy.ops.cwf.preview_update() == {"FINISHED"}
    found = _update_props(ext)
    kf_src = obj.cwf.keyframes[0]
    # (owner, property, new value, preview mode the change shows in)
    cases = {
        ("CWF_PG_patch", "radius"): (kf_src.patches[0], 1, "EDIT"),
        ("CWF_PG_patch", "interface"): (kf_src.patches[0], 3, "EDIT"),
        ("CWF_PG_patch", "rotate_deg"): (kf_src.patches[0], 45.0, "EDIT"),
        ("CWF_PG_patch", "freq_scale"): (kf_src.patches[0], 1.5, "EDIT"),
        ("CWF_PG_patch", "amp_scale"): (kf_src.patches[0], 2.0, "EDIT"),
        ("CWF_PG_patch", "keep_amp_freq"): (kf_src.patches[0], True, "EDIT"),
        ("CWF_PG_keyframe", "edit_rotate_deg"): (obj.cwf.keyframes[1], 30.0, "EDIT"),
        ("CWF_PG_keyframe", "edit_freq_scale"): (obj.cwf.keyframes[1], 1.5, "EDIT"),
        ("CWF_PG_keyframe", "edit_amp_scale"): (obj.cwf.keyframes[1], 2.0, "EDIT"),
        ("CWF_PG_keyframe", "edit_keep_amp_freq"): (obj.cwf.keyframes[1], True, "EDIT"),
        ("CWF_PG_object", "preview_scale"): (obj.cwf, 2.0, "TIMELINE"),
        ("CWF_PG_object", "preview_mode"): (obj.cwf, "EDIT", "TIMELINE"),
        ("CWF_PG_object", "active_keyframe"): (obj.cwf, 1, None),
        ("CWF_PG_keyframe", "frame"): (obj.cwf.keyframes[1], 12, None),
        ("CWF_PG_generate", "direction"): (bpy.context.scene.cwf_generate, "CURVATURE", None),
        ("CWF_PG_generate", "axis"): (bpy.context.scene.cwf_generate, (1.0, 0.0, 0.0), None),
    }
    assert {(c, n) for c, names in found.items() for n in names} == set(cases), "a callback without a test case"
    for (cls, name), (owner, value, mode) in cases.items():
        if cls == "CWF_PG_keyframe":
            obj.cwf.jump_on_select = False
            obj.cwf.active_keyframe = 1  # a keyframe without patches: its global edit shows
            obj.cwf.jump_on_select = True
        elif cls == "CWF_PG_patch":
            obj.cwf.jump_on_select = False
            obj.cwf.active_keyframe = 0
            obj.cwf.jump_on_select = True
        if name == "keep_amp_freq" or name == "edit_keep_amp_freq":
            setattr(owner, "freq_scale" if cls == "CWF_PG_patch" else "edit_freq_scale", 2.0)
        if mode is not None and obj.cwf.preview_mode != mode:
            obj.cwf.preview_mode = mode
        capsys.readouterr()
        if name == "active_keyframe":
            bpy.context.scene.frame_set(3)
            obj.cwf.active_keyframe = 0
            obj.cwf.active_keyframe = value
            assert bpy.context.scene.frame_current == obj.cwf.keyframes[value].frame, name
            continue
        if cls == "CWF_PG_generate":  # the Generate panel's hints follow, computed here (not in draw)
            from complex_wrinkle_fields.cwf_addon import hints

            bpy.context.view_layer.objects.active = obj
            setattr(owner, name, value)
            assert obj.cwf.hint_key == hints.hint_key(obj, owner), name
            continue
        if name == "frame":  # a keyframe moved in the list: the panel's solve flag follows
            assert obj.cwf.solve_current
            setattr(owner, name, value)
            assert not obj.cwf.solve_current, name
            continue
        before = _preview_co(obj)
        caplog.clear()
        setattr(owner, name, value)
        assert not [r for r in caplog.records if "CWF preview" in r.getMessage()], name  # refresh_safely logs failures
        assert not np.array_equal(before, _preview_co(obj)), f"{cls}.{name} did not refresh the preview"
    # the degree proxies write the stored degrees (and so run their callbacks)
    p = kf_src.patches[0]
    p.rotate = math.radians(60.0)
    assert p.rotate_deg == pytest.approx(60.0)
    obj.cwf.keyframes[1].edit_rotate = math.radians(-20.0)
    assert obj.cwf.keyframes[1].edit_rotate_deg == pytest.approx(-20.0)


# ------------------------------------------------------------------------------ settings per keyframe
def test_global_edit_settings_belong_to_the_keyframe(bpy_ext):
    bpy, ext = bpy_ext
    obj = quad_sphere(bpy)
    assert bpy.ops.cwf.generate(wavelength=0.6, amplitude=0.05, frame=1) == {"FINISHED"}
    k0 = obj.cwf.keyframes[0]
    assert not k0.has_pending_edit()
    k0.edit_rotate_deg = 45.0
    assert k0.has_pending_edit()
    assert bpy.ops.cwf.edit_keyframe(frame=11) == {"FINISHED"}
    k0, k1 = obj.cwf.keyframes[0], obj.cwf.keyframes[1]
    assert obj.cwf.active_keyframe == 1 and k1.name == "Edit @11"
    assert (k1.edit_rotate_deg, k1.edit_freq_scale, k1.edit_amp_scale) == (0.0, 1.0, 1.0)
    assert not k1.has_pending_edit()  # the new keyframe shows no edit waiting
    assert k0.edit_rotate_deg == 45.0  # the edit stays with the keyframe it was made from
    # names do not pile up: an edit of an edit is named by its frame only
    k1.edit_rotate_deg = 10.0
    assert bpy.ops.cwf.edit_keyframe(frame=21) == {"FINISHED"}
    assert [k.name for k in obj.cwf.keyframes] == ["Wrinkles @1", "Edit @11", "Edit @21"]
