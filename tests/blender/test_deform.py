"""Character stacks on a deforming base (issue 24, item 2), headless bpy: ``cwf_addon.deform``.

CWF samples the modifier stack up to the first modifier that changes the topology; of the rest it
replaces Subdivision and Multires (it subdivides by itself) and keeps every other one (Mirror,
Array, Solidify, ...) as a copy on the baked object: Armature + Subdivision (a sleeve on a two-bone rig) and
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
    # the CWF subdivision replaces the Subdivision, not the Triangulate; the switched-off Smooth after
    # it is copied too (switched off, as on the source)
    assert split.kept == ("Smooth", "Tri")
    assert split.describe() == ("CWF samples Weights, Armature; from 'Subdivision' on, Subdivision is replaced by the "
                                "CWF subdivision and Smooth, Tri are kept on the baked object")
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
    bpy.context.scene.frame_set(frames[0])  # Jump to Frame took the playhead to the edited keyframe
    full_before = _evaluated(bpy, obj).shape
    switches = _switches(obj)
    bpy.ops.ed.undo_push(message="authored")
    assert bpy.ops.cwf.solve() == {"FINISHED"}
    bpy.ops.ed.undo_push(message="solved")
    assert _switches(obj) == switches and bpy.context.scene.frame_current == frames[0]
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


# --- the shape shown is the shape baked (issue 25 item 4) ---------------------------------------
def _bumped_grid(bpy, how: str):
    """A flat 10 x 10 grid whose shown shape is another: a static shape key lifting its middle, or
    a Cast modifier turning it towards a sphere."""
    from _bake_helpers import grid

    V, F = grid(10)
    me = bpy.data.meshes.new("Bumped")
    me.from_pydata(V.tolist(), [], F.tolist())
    me.update()
    obj = bpy.data.objects.new("Bumped", me)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    if how == "shape key":
        obj.shape_key_add(name="Basis")
        key = obj.shape_key_add(name="Bump")
        lifted = V.copy()
        lifted[:, 2] = 0.3 * np.exp(-3 * (V[:, 0] ** 2 + V[:, 1] ** 2))
        key.data.foreach_set("co", lifted.ravel())
        key.value = 1.0
    else:
        cast = obj.modifiers.new("Cast", "CAST")
        cast.factor = 0.5
    return obj


@pytest.mark.parametrize("how", ["shape key", "Cast"])
def test_without_deforming_base_another_shown_shape_is_refused_and_with_it_is_baked(env, tmp_path, how):
    """Without Deforming Base the solve and the bake would use the flat mesh data while the object
    shows the bump: both refuse, saying to turn on Deforming Base.  With it, the static shape is
    sampled (it is not refused as 'does not change') and the bake rides on the shown shape."""
    bpy, m, deform, state = env
    from complex_wrinkle_fields.cwf_addon import api
    from complex_wrinkle_fields.pipeline.errors import DeformError

    obj = _bumped_grid(bpy, how)
    api.generate(obj, axis=(1, 0, 0), wavelength=0.6, amplitude=0.02, frame=1)
    api.edit(obj, frame=9, rotate_deg=45)
    cause = "shape keys \\('Basis' and 1 more\\)" if how == "shape key" else "'Cast' \\(Cast\\)"
    with pytest.raises(DeformError, match=rf"'Bumped' is shown at frame 1 with another shape than its mesh data \(up to "
                                          rf"[0-9.e-]+ apart: {cause}\), and without Deforming Base the solve uses the "
                                          r"mesh data.*Turn on Deforming Base"):
        api.solve(obj, guide_frames=5)
    assert state.read_solution(obj) is None
    obj.cwf.deforming = True
    api.solve(obj, guide_frames=5)
    shown = _evaluated(bpy, obj)  # (the bake hides the source: read it before)
    res = api.bake(obj, levels=LEVELS, frames=(1, 9), out=str(tmp_path / "cache"))
    from complex_wrinkle_fields.pipeline import pc2

    _, frames = pc2.read_pc2(bpy.path.abspath(res.files[0]), mmap=False)
    for f in (0, 8):  # the baked surface spans the shown shape (the bump's height, the Cast's pull), wrinkles aside
        np.testing.assert_allclose(frames[f].min(axis=0), shown.min(axis=0), atol=0.05)
        np.testing.assert_allclose(frames[f].max(axis=0), shown.max(axis=0), atol=0.05)


def test_a_bake_of_a_solve_made_before_a_shape_key_was_added_is_refused(env, tmp_path):
    bpy, m, deform, state = env
    from complex_wrinkle_fields.cwf_addon import api
    from complex_wrinkle_fields.pipeline.errors import DeformError

    obj = _bumped_grid(bpy, "none")
    obj.modifiers.remove(obj.modifiers["Cast"])
    api.generate(obj, axis=(1, 0, 0), wavelength=0.6, amplitude=0.02, frame=1)
    api.edit(obj, frame=9, rotate_deg=45)
    api.solve(obj, guide_frames=5)
    obj.modifiers.new("Cast", "CAST").factor = 0.5  # after the solve: the solve is still current
    assert state.solution_is_current(obj)
    with pytest.raises(DeformError, match=r"without Deforming Base the bake uses the mesh data"):
        api.bake(obj, levels=LEVELS, frames=(1, 9), out=str(tmp_path / "cache"))
    assert obj.cwf_bake.result is None and not (tmp_path / "cache").exists()


# --- the topology modifiers CWF does not replace stay on the baked object ----------------------
def _settings(mod) -> dict:
    """Every writable RNA setting of ``mod`` (ID pointers by name), to compare a copy and a source."""
    out = {}
    for prop in mod.bl_rna.properties:
        if prop.identifier in ("rna_type", "is_active", "persistent_uid") or prop.type == "COLLECTION":
            continue
        if prop.is_readonly and prop.type != "POINTER":
            continue
        value = getattr(mod, prop.identifier)
        if prop.type == "POINTER":
            if prop.is_readonly:
                continue
            value = None if value is None else value.name
        elif hasattr(value, "__len__") and not isinstance(value, str):
            value = tuple(value)
        out[prop.identifier] = value
    return out


def _stack_state(obj) -> list[tuple[str, str, dict]]:
    return [(m.name, m.type, _settings(m)) for m in obj.modifiers]


def _sheet(bpy, name: str, deforming: bool):
    """A flat 9 x 9 grid over x 0.5..2.5 (off the Mirror plane) and, when ``deforming``, a shape
    key lifting it along x animated 0 -> 1 over frames 1..9 (the deformation below the stack)."""
    from _bake_helpers import grid

    V, F = grid(9)
    V[:, 0] += 1.5
    me = bpy.data.meshes.new(name)
    me.from_pydata(V.tolist(), [], F.tolist())
    me.update()
    obj = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    if deforming:
        obj.shape_key_add(name="Basis")
        key = obj.shape_key_add(name="Lift")
        lifted = V.copy()
        lifted[:, 2] = 0.3 * (V[:, 0] - 0.5)
        key.data.foreach_set("co", lifted.ravel())
        for f, v in ((1, 0.0), (9, 1.0)):
            key.value = v
            key.keyframe_insert("value", frame=f)
    bpy.context.scene.frame_set(1)
    return obj


def _box(bpy, obj) -> tuple[int, np.ndarray, np.ndarray]:
    """(evaluated vertex count, world min, world max) at the current frame."""
    co = _evaluated(bpy, obj) @ np.asarray(obj.matrix_world)[:3, :3].T + np.asarray(obj.matrix_world)[:3, 3]
    return len(co), co.min(axis=0), co.max(axis=0)


def _mirror(m):
    return None  # X axis about the object's origin


def _array3(m):
    m.count = 3


def _solidify(m):
    m.thickness = 0.3


def _subsurf(m):
    m.levels = 1


STACKS = {  # name: ([(type, setup)], copies of the fine mesh the kept modifiers make)
    "mirror": ([("MIRROR", _mirror)], 2),
    "array": ([("ARRAY", _array3)], 3),
    "solidify": ([("SOLIDIFY", _solidify)], 2),
    "mirror-subdivision": ([("MIRROR", _mirror), ("SUBSURF", _subsurf)], 2),
    "subdivision-mirror": ([("SUBSURF", _subsurf), ("MIRROR", _mirror)], 2),
}


@pytest.mark.parametrize(("stack", "deforming", "mode"), [
    ("mirror", False, "PC2"), ("mirror", True, "SHAPE_KEYS"), ("array", False, "SHAPE_KEYS"), ("array", True, "PC2"),
    ("solidify", False, "PC2"), ("solidify", True, "SHAPE_KEYS"), ("mirror-subdivision", True, "PC2"),
    ("subdivision-mirror", False, "PC2"), ("subdivision-mirror", True, "SHAPE_KEYS"),
])
def test_topology_modifiers_cwf_does_not_replace_stay_on_the_baked_object(env, tmp_path, stack, deforming, mode):
    """Mirror, Array, Solidify on top of the stack (with a Subdivision under or over them): the
    baked object carries copies of them above its cache, with all their settings, so it is
    mirrored, arrayed or thickened as the source is; the Subdivision is replaced by CWF's own.
    The source's stack is unchanged by the bake and by Remove Bake, which leaves nothing behind."""
    bpy, m, deform, state = env
    from complex_wrinkle_fields.cwf_addon import api

    mods, copies = STACKS[stack]
    obj = _sheet(bpy, f"Sheet-{stack}", deforming)
    for typ, setup in mods:
        setup(obj.modifiers.new(typ.title(), typ))
    obj.cwf.deforming = deforming
    split = deform.stack_split(obj)
    kept = tuple(n for n in split.replaced if obj.modifiers[n].type != "SUBSURF")
    assert split.kept == kept and split.cut == obj.modifiers[0].name and not split.problem
    if len(mods) == 1:
        assert split.describe().endswith(f"{kept[0]} is kept on the baked object (from '{kept[0]}' on), above the bake")
    else:
        assert split.describe().endswith(f"from '{split.cut}' on, Subsurf is replaced by the CWF subdivision and "
                                         f"Mirror is kept on the baked object")
    api.generate(obj, axis=(0, 1, 0), wavelength=0.4, amplitude=0.02, frame=1)
    api.edit(obj, frame=9, rotate_deg=30)
    api.solve(obj, guide_frames=3)
    bpy.context.scene.frame_set(1)
    n_src, lo_src, hi_src = _box(bpy, obj)
    before = _stack_state(obj)
    out = dict(out=str(tmp_path / "cache")) if mode == "PC2" else {}
    res = api.bake(obj, mode=mode, levels=LEVELS, frames=(1, 9), **out)
    result = res.object
    assert _stack_state(obj) == before and obj.hide_viewport
    merging = [n for n in kept if obj.modifiers[n].type == "MIRROR" and obj.modifiers[n].use_mirror_merge]
    assert res.info["kept_modifiers"] == list(kept) and len(res.info["warnings"]) == len(merging)
    for name, warning in zip(merging, res.info["warnings"], strict=True):  # the seam may open: said, not hidden
        assert f"modifier '{name}'" in warning and "merges the seam" in warning and "apply the Mirror" in warning
    from complex_wrinkle_fields.cwf_addon.bake_session import bake_report

    assert f"with {', '.join(kept)} kept on it" in bake_report(res, 1.0)
    own = ["CWF Cache"] if mode == "PC2" else []
    assert [x.name for x in result.modifiers] == own + list(kept)  # the copies above the cache, in order
    for name in kept:
        assert _settings(result.modifiers[name]) == _settings(obj.modifiers[name])
    bpy.context.scene.frame_set(1)
    n_fine = len(result.data.vertices)
    n, lo, hi = _box(bpy, result)
    assert n == copies * n_fine  # without the copies: n_fine (the single un-mirrored sheet)
    np.testing.assert_allclose(lo, lo_src, atol=0.08)  # what the source showed, wrinkles aside
    np.testing.assert_allclose(hi, hi_src, atol=0.08)
    if "mirror" in stack:
        assert abs(lo[0] + hi[0]) < 1e-4 and hi[0] > 2.4  # symmetric: the mirrored half is there
    elif stack == "array":
        assert lo[0] < 0.55 and hi[0] > 6.45
    else:
        assert hi[2] - lo[2] > 0.3
    # Remove Bake: the result and its copies go, the source's stack is as it was
    result_name, mesh_name = result.name, result.data.name
    api.remove_bake(obj)
    assert result_name not in bpy.data.objects and mesh_name not in bpy.data.meshes
    assert _stack_state(obj) == before and not obj.hide_viewport
    assert not [o.name for o in bpy.data.objects if o.name.endswith("_CWF")]


def test_kept_modifiers_keep_their_objects_and_switches_and_say_what_they_miss(env, tmp_path):
    """An Armature-deformed sleeve with a Mirror about an Empty and a Solidify reading a vertex
    group on top: the copies reference the same Empty, carry the switches as they are (a Solidify
    shown only in renders), and the bake warns that the baked mesh has no such vertex group."""
    bpy, m, deform, state = env
    from complex_wrinkle_fields.cwf_addon import api

    obj, rig = sleeve(bpy, subdivision=False)
    empty = bpy.data.objects.new("MirrorAbout", None)
    bpy.context.scene.collection.objects.link(empty)
    empty.location = (2.0, 0.0, 0.0)
    mirror = obj.modifiers.new("Mirror", "MIRROR")
    mirror.mirror_object = empty
    solid = obj.modifiers.new("Thick", "SOLIDIFY")
    solid.vertex_group = "Lower"
    solid.show_viewport = False
    sub = obj.modifiers.new("Subdivision", "SUBSURF")
    split = deform.stack_split(obj)
    assert split.sampled == ("Armature",) and split.replaced == ("Mirror", "Subdivision")
    assert split.kept == ("Mirror", "Thick")  # switched off in the viewport, but still rendered
    assert sub.show_viewport
    _author(bpy, obj, (5, 21))
    bpy.context.scene.frame_set(1)
    api.solve(obj, guide_frames=3)
    before = _stack_state(obj)
    res = api.bake(obj, mode="PC2", levels=LEVELS, frames=(1, 25), out=str(tmp_path / "cache"))
    result = res.object
    assert _stack_state(obj) == before
    assert [x.name for x in result.modifiers] == ["CWF Cache", "Mirror", "Thick"]
    assert result.modifiers["Mirror"].mirror_object == empty
    thick = result.modifiers["Thick"]
    assert not thick.show_viewport and thick.show_render
    assert thick.vertex_group == ""  # Blender keeps only the name of a group the object has
    seam, warning = res.info["warnings"]
    assert "'Mirror'" in seam and "merges the seam" in seam
    assert "'Thick'" in warning and "vertex group 'Lower'" in warning and "does not have" in warning
    for f in (1, 25):  # the mirror image about the Empty rides on the bent sleeve
        bpy.context.scene.frame_set(f)
        n, lo, hi = _box(bpy, result)
        assert n == 2 * len(result.data.vertices) and abs(lo[0] + hi[0] - 4.0) < 1e-4
    # the Bake operator (its report a warning now): the re-bake replaces the result, copies again
    bpy.context.view_layer.objects.active = obj
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "sleeve.blend"))
    obj = bpy.data.objects["Sleeve"]
    assert bpy.ops.cwf.bake_pc2(output_dir=str(tmp_path / "again"), levels=LEVELS) == {"FINISHED"}
    assert [x.name for x in obj.cwf_bake.result.modifiers] == ["CWF Cache", "Mirror", "Thick"]
    assert _stack_state(obj) == before and len([o for o in bpy.data.objects if o.name.startswith("Sleeve_CWF")]) == 1


def test_a_maps_bake_of_a_mirrored_object_makes_no_object_and_keeps_its_stack(env, tmp_path):
    bpy, m, deform, state = env
    from _bake_helpers import grid_uvs
    from complex_wrinkle_fields.cwf_addon import api
    from mathutils import Matrix

    obj = _sheet(bpy, "Mapped", False)
    obj.data.transform(Matrix.Translation((-1.5, 0.0, 0.0)))  # grid_uvs maps x -1..1 into the unit square
    grid_uvs(obj.data)
    obj.data.transform(Matrix.Translation((1.5, 0.0, 0.0)))
    obj.modifiers.new("Mirror", "MIRROR")
    api.generate(obj, axis=(0, 1, 0), wavelength=0.4, amplitude=0.02, frame=1)
    api.edit(obj, frame=9, rotate_deg=30)
    api.solve(obj, guide_frames=3)
    before = _stack_state(obj)
    n_objects = len(bpy.data.objects)
    res = api.bake(obj, mode="MAPS", resolution=64, levels=LEVELS, frames=(1, 9), out=str(tmp_path / "maps"))
    assert res.object == obj and len(bpy.data.objects) == n_objects and _stack_state(obj) == before
    assert _box(bpy, obj)[0] == 2 * len(obj.data.vertices)  # the maps play on the mirrored object itself
