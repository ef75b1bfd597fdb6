"""The sidebar panels (``ui/panels.py``) and the operator behaviour they show (issue 24 item 5):
no typed Wavelength/Amplitude under a ticked Size from Mesh (Edit Mode), Generate greyed with a
reason on an edited keyframe's frame (its refusal no longer points to a Regenerate button that is
not there), the playhead following a new keyframe with Jump to Frame, the stack split under
Deforming Base, the preview's level and vertex count.  Panels are drawn into a recording layout
(the headless bpy module has no window to draw into)."""

from __future__ import annotations

import types

import pytest
from workflow_helpers import working_sphere


class Recorder:
    """A ``UILayout`` stand-in recording labels, operators (with whether their row is enabled),
    properties and progress bars."""

    def __init__(self, root: Recorder | None = None, enabled: bool = True) -> None:
        object.__setattr__(self, "root", root or self)
        object.__setattr__(self, "_enabled", enabled)
        if root is None:
            self.labels: list[str] = []
            self.ops: list[tuple[str, str, bool]] = []  # (idname, text, enabled)
            self.props: list[str] = []

    def __setattr__(self, name: str, value) -> None:
        if name == "enabled":
            object.__setattr__(self, "_enabled", self._enabled and bool(value))
        else:
            object.__setattr__(self, name, value)

    def __getattr__(self, name: str):
        if name in ("row", "column", "box", "split"):
            return lambda *a, **k: Recorder(self.root, self._enabled)
        return lambda *a, **k: types.SimpleNamespace()

    def label(self, text: str = "", **_) -> None:
        self.root.labels.append(text)

    def operator(self, idname: str, text: str = "", **_) -> types.SimpleNamespace:
        self.root.ops.append((idname, text, self._enabled))
        return types.SimpleNamespace()

    def prop(self, data, name: str, **_) -> None:
        self.root.props.append(name)


def draw(panel, bpy, obj) -> Recorder:
    layout = Recorder()
    ctx = types.SimpleNamespace(active_object=obj, window_manager=bpy.context.window_manager, scene=bpy.context.scene,
                                region=None, preferences=bpy.context.preferences)
    panel.draw(types.SimpleNamespace(layout=layout), ctx)
    return layout


@pytest.fixture
def env(factory_scene, registered_extension):
    from complex_wrinkle_fields.ui import panels

    return factory_scene, panels


def test_size_from_mesh_never_shows_the_typed_values(env):
    """In Edit Mode the hints cannot be measured (the mesh data is not written): the panel says
    when they will be, instead of showing the typed Wavelength/Amplitude it will not use."""
    bpy, panels = env
    obj = working_sphere(bpy)
    bpy.context.view_layer.update()  # the depsgraph handler measures the hints
    g = bpy.context.scene.cwf_generate
    assert g.auto_size
    shown = draw(panels.CWF_PT_generate, bpy, obj)
    assert any(t.startswith("Wavelength ") for t in shown.labels) and "wavelength" not in shown.props
    bpy.ops.object.mode_set(mode="EDIT")
    shown = draw(panels.CWF_PT_generate, bpy, obj)
    assert "wavelength" not in shown.props and "amplitude" not in shown.props
    assert "Size: measured from the mesh" in shown.labels and "when you leave Edit Mode" in shown.labels
    g.auto_size = False  # typed: the fields, in either mode
    assert {"wavelength", "amplitude"} <= set(draw(panels.CWF_PT_generate, bpy, obj).props)
    bpy.ops.object.mode_set(mode="OBJECT")


def test_generate_on_an_edited_keyframes_frame_is_greyed_and_its_refusal_says_why(env):
    bpy, panels = env
    obj = working_sphere(bpy)
    assert bpy.ops.cwf.generate(wavelength=0.6, amplitude=0.05, frame=1) == {"FINISHED"}
    assert bpy.ops.cwf.edit_keyframe(frame=9) == {"FINISHED"}
    sc = bpy.context.scene
    sc.frame_set(9)
    shown = draw(panels.CWF_PT_generate, bpy, obj)
    assert shown.ops[0] == ("cwf.generate", "Generate Wrinkles", False)  # greyed
    assert "Frame 9 holds the edited keyframe 'Edit @9': generate on another frame" in " ".join(shown.labels)
    for replace in (False, True):  # a script (or F3) calling it anyway: the reason, no Regenerate button named
        with pytest.raises(RuntimeError, match=r"Frame 9 of '.*' holds the edited keyframe 'Edit @9', which Generate "
                                               r"cannot replace: generate on another frame") as exc:
            bpy.ops.cwf.generate(wavelength=0.3, amplitude=0.05, frame=9, replace=replace)
        assert "Regenerate" not in str(exc.value)
    sc.frame_set(1)
    assert draw(panels.CWF_PT_generate, bpy, obj).ops[0] == ("cwf.generate", "Regenerate Wrinkles", True)
    sc.frame_set(5)
    assert draw(panels.CWF_PT_generate, bpy, obj).ops[0] == ("cwf.generate", "Generate Wrinkles", True)


@pytest.mark.parametrize("jump", [True, False])
def test_the_playhead_follows_a_new_keyframe_with_jump_to_frame(env, jump):
    bpy, _ = env
    obj = working_sphere(bpy)
    sc = bpy.context.scene
    sc.frame_set(1)
    assert bpy.ops.cwf.generate(wavelength=0.6, amplitude=0.05, frame=1) == {"FINISHED"}
    obj.cwf.jump_on_select = jump
    assert bpy.ops.cwf.edit_keyframe(frame=12) == {"FINISHED"}
    assert sc.frame_current == (12 if jump else 1)
    assert bpy.ops.cwf.keyframe_add(frame=20) == {"FINISHED"}
    assert sc.frame_current == (20 if jump else 1)
    assert bpy.ops.cwf.generate(wavelength=0.6, amplitude=0.05, frame=30) == {"FINISHED"}
    assert sc.frame_current == (30 if jump else 1)
    assert obj.cwf.keyframes[obj.cwf.active_keyframe].frame == 30


def test_the_solve_panel_shows_what_deforming_base_samples(env):
    bpy, panels = env
    import _rigs

    obj, _ = _rigs.sleeve(bpy)  # Armature then Subdivision
    obj.cwf.deforming = False
    assert not any("CWF samples" in t for t in draw(panels.CWF_PT_solve, bpy, obj).labels)
    obj.cwf.deforming = True
    text = " ".join(draw(panels.CWF_PT_solve, bpy, obj).labels)
    assert "CWF samples Armature; Subdivision (from 'Subdivision' on) is replaced by the CWF subdivision" in text
    # a Subdivision above the Armature: the refusal, with what to do, in the panel
    other, _ = _rigs.sleeve(bpy, name="Wrong", subdivision_first=True)
    other.cwf.deforming = True
    text = " ".join(draw(panels.CWF_PT_solve, bpy, other).labels)
    assert "move 'Subdivision' below 'Armature' in the modifier stack" in text, text
    # a Mirror on top is kept on the baked object: said with Deforming Base and without
    obj.modifiers.new("Mirror", "MIRROR")
    text = " ".join(draw(panels.CWF_PT_solve, bpy, obj).labels)
    assert ("CWF samples Armature; from 'Subdivision' on, Subdivision is replaced by the CWF subdivision and Mirror "
            "is kept on the baked object") in text, text
    obj.cwf.deforming = False
    text = " ".join(draw(panels.CWF_PT_solve, bpy, obj).labels)
    assert "Mirror is kept on the baked object (copied above the bake)" in text and "CWF samples" not in text, text


def test_the_preview_panel_shows_its_level_and_vertices(env):
    bpy, panels = env
    obj = working_sphere(bpy)
    assert bpy.ops.cwf.generate(wavelength=0.6, amplitude=0.05, frame=1) == {"FINISHED"}
    assert not any("vertices" in t for t in draw(panels.CWF_PT_preview, bpy, obj).labels)
    assert bpy.ops.cwf.preview_update() == {"FINISHED"}
    from complex_wrinkle_fields.cwf_addon import preview

    info = preview.preview_info(obj)
    shown = draw(panels.CWF_PT_preview, bpy, obj).labels
    lv = "level" if info["levels"] == 1 else "levels"
    assert f"{info['levels']} {lv}, {info['vertices']:,} vertices" in shown and f"(budget {info['budget']:,})" in shown
    assert len(obj.cwf.preview_object.data.vertices) == info["vertices"]


def test_the_solve_panel_says_what_the_solve_will_cost_once_the_probe_ran(env):
    """The Solve panel's estimate (``pipeline.solve_cost``): none while the machine probe runs in
    the background (the draw never waits on it), then "Estimate: about ..." for the keyframes'
    pairs, one process per core as the background solve uses them; none with one keyframe."""
    bpy, panels = env
    from complex_wrinkle_fields.cwf_addon import api
    from complex_wrinkle_fields.pipeline import pair_pool, solve_cost

    obj = working_sphere(bpy)
    api.generate(obj, wavelength=0.6, amplitude=0.05, axis=(0, 0, 1), frame=1)
    saved = list(solve_cost._PROBE)
    solve_cost._PROBE.clear()
    try:
        solve_cost._PROBING.clear()
        assert not any(t.startswith("Estimate") for t in draw(panels.CWF_PT_solve, bpy, obj).labels)
        assert solve_cost._PROBING and solve_cost._PROBING[0].daemon  # started, not waited for
        solve_cost._PROBING[0].join(60)
        probe = solve_cost.measured_probe()
        assert probe is not None and probe > 0
        assert not any(t.startswith("Estimate") for t in draw(panels.CWF_PT_solve, bpy, obj).labels)  # one keyframe
        api.edit(obj, frame=9, rotate_deg=30)
        api.edit(obj, frame=17, rotate_deg=30)
        shown = [t for t in draw(panels.CWF_PT_solve, bpy, obj).labels if t.startswith("Estimate")]
        expect = solve_cost.estimate(len(obj.data.vertices), obj.cwf.frames_per_segment, [False, False],
                                     pair_pool.worker_count(0, 2), probe=probe)
        assert shown == [f"Estimate: {expect.describe()}"]
    finally:
        solve_cost._PROBE[:] = saved or solve_cost._PROBE
