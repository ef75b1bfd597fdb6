"""``operators.generate`` (``cwf.generate``): what it reports (the size in edges, Regenerate, the
share without wrinkles), the VIEW direction's 3D view, and ``invoke`` taking the panel's remembered
settings for the ones the caller did not set."""

from __future__ import annotations

import pytest
from workflow_helpers import working_sphere


@pytest.fixture
def bpy_ext(factory_scene, registered_extension):
    return factory_scene, registered_extension


def test_reports_say_what_was_made(bpy_ext, capfd):
    bpy, _ = bpy_ext
    obj = working_sphere(bpy)
    capfd.readouterr()
    assert bpy.ops.cwf.generate(direction="AXIS", axis=(1, 0, 0), wavelength=0.5, amplitude=0.05, frame=1) == {"FINISHED"}
    out = capfd.readouterr().out
    assert "Keyframe at frame 1: wavelength 0.5 (about " in out and " edges)" in out
    assert bpy.ops.cwf.generate(wavelength=0.25, amplitude=0.05, frame=1, replace=True) == {"FINISHED"}
    assert "Regenerated at frame 1: wavelength 0.25" in capfd.readouterr().out
    assert len(obj.cwf.keyframes) == 1


def test_the_view_direction_is_the_3d_views_horizontal(bpy_ext):
    bpy, _ = bpy_ext
    import types

    from complex_wrinkle_fields.operators import generate
    from complex_wrinkle_fields.pipeline.errors import SettingError
    from mathutils import Quaternion

    obj = working_sphere(bpy)
    area = next(a for a in bpy.context.screen.areas if a.type == "VIEW_3D")  # the bpy module has a window
    area.spaces.active.region_3d.view_rotation = Quaternion((0.0, 0.0, 1.0), 1.5707963267948966)  # turned 90 about z
    assert bpy.ops.cwf.generate(direction="VIEW", frame=1) == {"FINISHED"}
    assert obj.cwf.keyframes[0].generated.axis[:] == pytest.approx((0.0, 1.0, 0.0), abs=1e-6)
    with pytest.raises(SettingError, match="'View' direction needs a 3D viewport; use a world axis instead"):
        generate._view_horizontal(types.SimpleNamespace(region_data=None, screen=None))


def test_invoke_takes_the_panels_settings_unless_given(bpy_ext):
    """``invoke`` (a click in a window; the bpy module's ``INVOKE_DEFAULT`` runs ``execute``) copies the
    panel's remembered settings for the properties the caller did not set, then executes."""
    bpy, _ = bpy_ext
    import types

    from complex_wrinkle_fields.operators import generate

    g = bpy.context.scene.cwf_generate
    g.direction, g.axis, g.wavelength, g.amplitude = "AXIS", (0.0, 1.0, 0.0), 0.75, 0.03125
    ran = []
    op = types.SimpleNamespace(REMEMBERED=generate.REMEMBERED, properties=types.SimpleNamespace(is_property_set=lambda name: name == "wavelength"),
                               wavelength=0.5, execute=lambda context: ran.append(context) or {"FINISHED"})
    assert generate.CWF_OT_generate.invoke(op, bpy.context, None) == {"FINISHED"} and ran == [bpy.context]
    assert op.wavelength == 0.5  # given: kept
    assert (op.direction, tuple(op.axis), op.amplitude) == ("AXIS", (0.0, 1.0, 0.0), 0.03125)
    assert set(generate.REMEMBERED) <= set(vars(op)) - {"properties", "execute"}
    for name in generate.REMEMBERED:
        assert hasattr(g, name) and name in bpy.ops.cwf.generate.get_rna_type().properties, name


def test_a_negative_frame_is_a_frame_and_minus_one_the_current_one(bpy_ext):
    """-5 went to the current frame without a word (every negative value meant "current")."""
    bpy, _ = bpy_ext
    obj = working_sphere(bpy)
    bpy.context.scene.frame_set(3)
    assert bpy.ops.cwf.generate(direction="AXIS", axis=(1, 0, 0), wavelength=0.5, amplitude=0.05, frame=-5) == {"FINISHED"}
    bpy.context.scene.frame_set(3)  # (the playhead followed the new keyframe)
    assert bpy.ops.cwf.keyframe_add(frame=-1) == {"FINISHED"}
    assert bpy.ops.cwf.keyframe_add(frame=-9) == {"FINISHED"}
    assert sorted(k.frame for k in obj.cwf.keyframes) == [-9, -5, 3]
