"""Character stacks on a deforming base (issue 24, item 2), headless bpy: ``cwf_addon.deform``.

CWF samples the modifier stack up to the first modifier that changes the topology and replaces
the rest (it subdivides by itself): Armature + Subdivision (a sleeve on a two-bone rig) and
Cloth + Subdivision (its cache baked in the test) solve, bake and play; the sampled positions are
the stack without the Subdivision; the modifiers' switches, the cloth cache and the undo history
are left as they were; a topology change before the deformation and an unbaked cloth cache under
a Subdivision are refused with the fix.
"""

from __future__ import annotations

import numpy as np
import pytest
from _bake_helpers import bake_modules
from _rigs import cloth, sleeve

LEVELS = 1


@pytest.fixture
def env(factory_scene, registered_extension):
    from complex_wrinkle_fields.cwf_addon import deform, state

    return factory_scene, bake_modules(), deform, state


def _evaluated(bpy, obj) -> np.ndarray:
    dg = bpy.context.evaluated_depsgraph_get()
    ev = obj.evaluated_get(dg)
    me = ev.to_mesh()
    try:
        co = np.empty(3 * len(me.vertices), dtype=np.float64)
        me.vertices.foreach_get("co", co)
    finally:
        ev.to_mesh_clear()
    return co.reshape(-1, 3)


def _switches(obj) -> list[tuple[str, bool]]:
    return [(m.name, m.show_viewport) for m in obj.modifiers]


def _author(bpy, obj, frames: tuple[int, int]) -> None:
    bpy.context.view_layer.objects.active = obj
    obj.cwf.frames_per_segment = 5
    assert bpy.ops.cwf.generate(direction="AXIS", axis=(1, 0, 0), auto_size=True, frame=frames[0]) == {"FINISHED"}
    obj.cwf.keyframes[0].edit_rotate_deg = 45.0
    assert bpy.ops.cwf.edit_keyframe(frame=frames[1]) == {"FINISHED"}
    obj.cwf.deforming = True


def _bake_plays(bpy, m, deform, obj, frames, tmp_path) -> None:
    """Bake PC2 over ``frames``, play it: each frame is the upsampling of the sampled stack's
    positions at that frame, displaced; the result shows in place of the source."""
    from complex_wrinkle_fields.solver.upsample import Upsampler

    req = m.bake_scene.bake_request(obj, mode="PC2", levels=LEVELS, frames=frames, out=str(tmp_path / "cache"))
    res = m.bake_scene.bake(obj, req)
    scene_frames = np.arange(frames[0], frames[1] + 1)
    base = deform.sample_positions(obj, scene_frames.astype(float))
    src = m.bake_scene.load_solved(obj)
    tl = m.timeline.Timeline(src.segments, *frames)
    up = Upsampler(src.V, src.F, LEVELS)
    worst = 0.0
    for k, (om, z) in enumerate(tl):
        bpy.context.scene.frame_set(int(scene_frames[k]))
        played = _evaluated(bpy, res.object)
        worst = max(worst, float(np.abs(played - up.frame(om, z, V=base[k]).displaced(1.0)).max()))
    size = float(np.ptp(base[0], axis=0).max())
    print(f"played vs computed: max {worst:.2e} (size {size:.3g})")
    assert worst < 2e-6 * max(size, 1.0)  # float32 cache
    assert obj.hide_viewport and not res.object.hide_viewport  # the bake plays in place of the whole stack
    assert len(res.object.data.vertices) == up.n_vertices


def test_stack_split_says_what_is_sampled_and_replaced(env):
    bpy, m, deform, state = env
    obj, rig = sleeve(bpy)
    split = deform.stack_split(obj)
    assert (split.sampled, split.replaced, split.cut, split.problem) == (("Armature",), ("Subdivision",), "Subdivision", "")
    assert split.describe() == ("CWF samples Armature; Subdivision (from 'Subdivision' on) is replaced by the CWF "
                                "subdivision and the bake")
    # weights edited before the armature keep the topology: sampled; a switched-off modifier: neither
    vw = obj.modifiers.new("Weights", "VERTEX_WEIGHT_EDIT")
    obj.modifiers.move(obj.modifiers.find("Weights"), 0)
    smooth = obj.modifiers.new("Smooth", "SMOOTH")
    smooth.show_viewport = False
    obj.modifiers.new("Tri", "TRIANGULATE")
    split = deform.stack_split(obj)
    assert split.sampled == ("Weights", "Armature") and split.replaced == ("Subdivision", "Tri")
    assert vw.show_viewport and not smooth.show_viewport
    # nothing to replace: the whole stack
    for name in ("Subdivision", "Tri"):
        obj.modifiers.remove(obj.modifiers[name])
    assert deform.stack_split(obj).describe() == "CWF samples the whole stack: Weights, Armature"


def test_armature_then_subdivision_solves_bakes_and_plays(env, tmp_path):
    bpy, m, deform, state = env
    obj, rig = sleeve(bpy)
    plain, _rig2 = sleeve(bpy, name="Plain", subdivision=False)  # the same rig and motion, no Subdivision
    frames = (1, 25)
    _author(bpy, obj, (5, 21))
    full_before = _evaluated(bpy, obj).shape
    switches = _switches(obj)
    frame = bpy.context.scene.frame_current  # the last edited keyframe's (Jump to Frame)
    bpy.ops.ed.undo_push(message="authored")
    assert bpy.ops.cwf.solve() == {"FINISHED"}
    bpy.ops.ed.undo_push(message="solved")
    assert _switches(obj) == switches and bpy.context.scene.frame_current == frame
    assert _evaluated(bpy, obj).shape == full_before  # the artist still sees the subdivided sleeve
    assert obj.data[state.SOLVE_KEY]["deforming"] == 1
    # what CWF sampled is the stack without the Subdivision: the plain sleeve's evaluated mesh
    times = np.array([1.0, 7.5, 13.0, 25.0])
    got = deform.sample_positions(obj, times)
    want = []
    for t in times:
        bpy.context.scene.frame_set(int(t), subframe=float(t - int(t)))
        want.append(_evaluated(bpy, plain))
    bpy.context.scene.frame_set(frames[0])
    assert np.abs(got - np.asarray(want)).max() < 1e-6
    assert np.ptp(got[-1][:, 1]) > np.ptp(got[0][:, 1]) + 0.3  # it bends
    # undo of the solve: the solve is gone and nothing else changed (switches, what is shown)
    assert bpy.ops.ed.undo() == {"FINISHED"}
    obj = bpy.data.objects["Sleeve"]
    assert state.SOLVE_KEY not in obj.data and _switches(obj) == switches
    assert _evaluated(bpy, obj).shape == full_before
    assert bpy.ops.ed.redo() == {"FINISHED"}
    obj = bpy.data.objects["Sleeve"]
    assert state.SOLVE_KEY in obj.data
    _bake_plays(bpy, m, deform, obj, frames, tmp_path)
    assert _switches(obj) == switches


def test_subdivision_before_the_armature_is_refused_with_the_fix(env):
    bpy, m, deform, state = env
    obj, rig = sleeve(bpy, subdivision_first=True)
    _author(bpy, obj, (5, 21))
    switches = _switches(obj)
    with pytest.raises(RuntimeError, match=r"'Armature' \(Armature\) deforms the mesh after 'Subdivision' "
                       r"\(Subdivision Surface\) changed its topology.*move 'Subdivision' below 'Armature'"):
        bpy.ops.cwf.solve()
    assert _switches(obj) == switches and state.SOLVE_KEY not in obj.data
    assert deform.stack_split(obj).sampled == () and deform.stack_split(obj).problem


def test_cloth_then_subdivision_solves_bakes_and_plays(env, tmp_path):
    bpy, m, deform, state = env
    frames = (1, 20)
    obj = cloth(bpy, frames=frames)
    pc = obj.modifiers["Cloth"].point_cache
    info = pc.info
    assert deform.stack_split(obj).replaced == ("Subdivision",)
    _author(bpy, obj, (4, 16))
    switches = _switches(obj)
    assert bpy.ops.cwf.solve() == {"FINISHED"}
    assert _switches(obj) == switches and pc.is_baked and pc.info == info
    P = deform.sample_positions(obj, [1.0, 20.0])
    assert len(P[0]) == len(obj.data.vertices) and P[1][:, 2].min() < P[0][:, 2].min() - 0.1  # it falls
    _bake_plays(bpy, m, deform, obj, frames, tmp_path)
    assert pc.is_baked and pc.info == info


def test_blender_drops_an_unbaked_cloth_cache_when_a_modifier_switches(env):
    """Why an unbaked cache under a replaced modifier is refused: Blender outdates it (keeping the
    frames up to the current one) when any modifier of the object changes; a baked one stays."""
    bpy, m, deform, state = env
    frames = (1, 12)
    obj = cloth(bpy, frames=frames, bake=False)
    for f in range(frames[0], frames[1] + 1):
        bpy.context.scene.frame_set(f)
    bpy.context.scene.frame_set(6)
    pc = obj.modifiers["Cloth"].point_cache
    assert pc.info.startswith("12 frames in memory") and not pc.is_outdated
    sub = obj.modifiers["Subdivision"]
    sub.show_viewport = False
    bpy.context.scene.frame_set(6)
    sub.show_viewport = True
    assert pc.is_outdated and pc.info.startswith("6 frames in memory")
    with bpy.context.temp_override(point_cache=pc, scene=bpy.context.scene, active_object=obj, object=obj):
        assert bpy.ops.ptcache.bake(bake=True) == {"FINISHED"}
    info = pc.info
    with deform.sampled_stack(obj):
        bpy.context.scene.frame_set(9)
    assert pc.is_baked and pc.info == info and sub.show_viewport


def test_unbaked_cloth_under_a_subdivision_is_refused_and_keeps_its_cache(env):
    bpy, m, deform, state = env
    frames = (1, 12)
    obj = cloth(bpy, frames=frames, bake=False)
    _author(bpy, obj, (3, 9))  # (writing keyframes into the mesh makes Blender drop an unbaked cache)
    for f in range(frames[0], frames[1] + 1):  # play it through: a full cache in memory, not baked
        bpy.context.scene.frame_set(f)
    bpy.context.scene.frame_set(frames[0])
    pc = obj.modifiers["Cloth"].point_cache
    info = pc.info
    assert not pc.is_baked and info.startswith(f"{frames[1]} frames in memory")
    with pytest.raises(RuntimeError, match=r"cloth cache of 'Cloth' on 'Cloth' is not baked.*Bake the cache first"):
        bpy.ops.cwf.solve()
    assert pc.info == info and state.SOLVE_KEY not in obj.data
    # without the Subdivision nothing is switched: the memory cache is sampled as it is
    obj.modifiers["Subdivision"].show_viewport = False  # (the artist's switch drops the cache: play it again)
    for f in range(frames[0], frames[1] + 1):
        bpy.context.scene.frame_set(f)
    bpy.context.scene.frame_set(frames[0])
    info = pc.info
    assert info.startswith(f"{frames[1]} frames in memory")
    assert bpy.ops.cwf.solve() == {"FINISHED"}
    assert pc.info == info


def test_preview_rides_on_the_sampled_stack(env):
    """The preview of an Armature + Subdivision sleeve follows the armature (the sampled stack),
    as the bake does, not the rest mesh."""
    bpy, m, deform, state = env
    from complex_wrinkle_fields.cwf_addon import bridge, preview
    from complex_wrinkle_fields.solver.upsample import Upsampler

    obj, rig = sleeve(bpy)
    _author(bpy, obj, (5, 21))
    assert bpy.ops.cwf.solve() == {"FINISHED"}
    bpy.context.scene.frame_set(21)
    info = preview.update_preview(obj, bpy.context.scene)
    co = np.empty(3 * info["n_vertices"], dtype=np.float32)
    obj.cwf.preview_object.data.vertices.foreach_get("co", co)
    snap = bridge.snapshot(obj)
    om, z, _label = preview.state_at_frame(obj, snap, 21)
    V = deform.sample_positions(obj, [21.0], require_motion=False)[0]
    want = Upsampler(snap.mesh.V, snap.mesh.F, info["levels"]).frame(om, z, V=V).displaced(obj.cwf.preview_scale)
    size = float(np.ptp(want, axis=0).max())
    assert np.abs(co.reshape(-1, 3) - want).max() < 1e-6 * size
    assert [mod.show_viewport for mod in obj.modifiers] == [True, True]
