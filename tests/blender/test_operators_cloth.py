"""``operators.cloth`` (``cwf.keyframes_from_cloth``): keyframes every few frames of the deformation,
then (headless: blocking) one solve; a failed solve is a warning and the keyframes stay; the report
names the frames; ``invoke`` takes the Generate panel's remembered settings."""

from __future__ import annotations

import types

import pytest
from workflow_helpers import squeezed_grid

SETTINGS = dict(use_simulation_range=False, frame_start=1, frame_end=9, every=4, rest="FRAME", rest_frame=1,
                wavelength=0.5, amplitude=0.05, compression_gain=4.0)


@pytest.fixture
def env(factory_scene, registered_extension):
    from complex_wrinkle_fields.cwf_addon import api, state

    return factory_scene, api, state, squeezed_grid(factory_scene, "Sheet")


def test_keyframes_then_one_solve(env, capfd):
    bpy, api, state, obj = env
    capfd.readouterr()
    assert bpy.ops.cwf.keyframes_from_cloth(guide_frames=4, **SETTINGS) == {"FINISHED"}
    out = capfd.readouterr().out
    assert "3 keyframes from the cloth at frames 1, 5, 9" in out and "; solved" in out
    assert "no compression on frame 1" in out  # the rest frame itself: a keyframe without wrinkles
    sol = state.read_solution(obj)
    assert sol is not None and sol.z.shape[:2] == (2, 4) and state.solution_is_current(obj)


def test_without_the_solve_and_with_a_failing_one(env, capfd, monkeypatch):
    bpy, api, state, obj = env
    assert bpy.ops.cwf.keyframes_from_cloth(solve=False, **SETTINGS) == {"FINISHED"}
    assert state.read_solution(obj) is None and len(obj.cwf.keyframes) == 3
    from complex_wrinkle_fields.pipeline.errors import SolveError

    def failing(*args, **kwargs):
        raise SolveError("the solver gave up")

    monkeypatch.setattr(api, "solve", failing)
    capfd.readouterr()
    assert bpy.ops.cwf.keyframes_from_cloth(replace=True, **SETTINGS) == {"FINISHED"}
    assert "the solve failed: the solver gave up" in capfd.readouterr().out
    assert len(obj.cwf.keyframes) == 3 and state.read_solution(obj) is None  # the keyframes stay


def test_a_mesh_that_is_never_compressed_is_refused(factory_scene, registered_extension):
    bpy = factory_scene
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=6, y_subdivisions=6)
    with pytest.raises(RuntimeError, match=r"'Grid' is not compressed on any of the frames 1..9 \(every 4\).*No wrinkles"):
        bpy.ops.cwf.keyframes_from_cloth(**SETTINGS)
    assert len(bpy.context.active_object.cwf.keyframes) == 0


def test_invoke_takes_the_panels_settings_unless_given(env):
    bpy, api, state, obj = env
    from complex_wrinkle_fields.operators import cloth

    g = bpy.context.scene.cwf_generate
    g.keyframe_every, g.compression_gain, g.wavelength = 3, 2.5, 0.75
    op = types.SimpleNamespace(REMEMBERED=cloth.REMEMBERED,
                               properties=types.SimpleNamespace(is_property_set=lambda name: name == "wavelength"),
                               wavelength=0.5, execute=lambda context: {"FINISHED"})
    assert cloth.CWF_OT_keyframes_from_cloth.invoke(op, bpy.context, None) == {"FINISHED"}
    assert (op.every, op.compression_gain, op.wavelength) == (3, 2.5, 0.5)
    rna = bpy.ops.cwf.keyframes_from_cloth.get_rna_type().properties
    for name, panel in cloth.REMEMBERED.items():
        assert name in rna and hasattr(g, panel), name
