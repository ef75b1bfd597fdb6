"""cwf_addon.api: every workflow step on an object passed by name or reference (never the active
object), and every bad input refused with a CWFError subclass whose message names what is wrong,
leaving the scene unchanged.  (The same data as the operators, step by step, as MolecularNodes'
test_ops: ``test_operators_vs_api.py``.)"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from _bake_helpers import cache_of, listing
from workflow_helpers import assert_same, cwf_snapshot, faces_near, select_faces, working_sphere


@pytest.fixture
def env(factory_scene, registered_extension):
    from complex_wrinkle_fields.cwf_addon import api, state

    return factory_scene, api, state


def _two_spheres(bpy):
    """Two identical working copies; the first is active, the API works on the second.

    The second is a copy of the first's mesh: two runs of ``bmesh.ops.triangulate`` may order
    the same triangles differently (measured: 82 of 120 faces in another order between runs), and
    a solve on another face order differs in the last bits (the default path is deterministic
    for the same mesh: the same payload gave the same bits with 1 and 2 BLAS threads)."""
    b = working_sphere(bpy)
    a = bpy.data.objects.new("Sphere.op", b.data.copy())
    bpy.context.scene.collection.objects.link(a)
    for o in bpy.context.selected_objects:
        o.select_set(False)
    a.select_set(True)
    bpy.context.view_layer.objects.active = a
    assert bpy.context.active_object is a and a is not b
    assert [tuple(p.vertices) for p in a.data.polygons] == [tuple(p.vertices) for p in b.data.polygons]
    return a, b


def test_whole_workflow_through_the_api_leaves_the_active_object_alone(env, tmp_path):
    bpy, api, state = env
    active, obj = _two_spheres(bpy)
    before_active = cwf_snapshot(bpy, active.name)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "api.blend"))

    kf0 = api.generate(obj.name, wavelength=0.6, amplitude=0.05, axis=(0, 0, 1), frame=1)
    assert kf0.frame == 1 and len(obj.cwf.keyframes) == 1
    patch = api.add_patch(obj, faces=faces_near(obj, (1, 0, 0), 4), rotate_deg=90, radius=1, interface=2)
    assert patch.rotate_deg == 90 and patch.n_seed_faces == 4 and patch.source == "FACES"
    api.remove_patch(obj)
    assert len(kf0.patches) == 0
    api.add_patch(obj, faces=faces_near(obj, (1, 0, 0), 4), rotate_deg=90, radius=1, interface=2)
    kf1 = api.edit(obj, frame=9)
    assert kf1.frame == 9 and not kf1.is_global and kf1.source_uid == kf0.uid
    extra = api.add_keyframe(obj, 20)
    assert extra.frame == 20 and len(obj.cwf.keyframes) == 3
    api.remove_keyframe(obj)  # the active one: the copy just added
    assert [k.frame for k in obj.cwf.keyframes] == [1, 9]

    seen = []
    sol = api.solve(obj, guide_frames=5, progress=seen.append)
    assert sol.n_segments == 1 and sol.z.shape[1] == 5 and np.isfinite(sol.z).all()
    assert seen and all(0.0 <= p.fraction <= 1.0 for p in seen) and obj.cwf.solve_current

    res = api.bake(obj, mode="PC2", levels=1, out="//cache")
    cache = cache_of(tmp_path / "cache", obj.name)
    assert res.mode == "PC2" and res.n_frames == 9 and res.files == [f"//cache/{cache.name}"]
    res2 = api.bake(obj.name, mode="SHAPE_KEYS", levels=1, frames=(1, 4))
    assert res2.object.data.shape_keys is not None and len(res2.object.data.shape_keys.key_blocks) == 5
    removed = api.remove_bake(obj)
    assert obj.cwf_bake.result is None and removed == []  # the PC2 went with the shape-key re-bake
    assert not cache.exists() and listing(cache.parent) == []  # (kept for undo in the hidden store)

    assert_same(before_active, cwf_snapshot(bpy, active.name))
    assert bpy.context.active_object is active


def test_solve_cancel_keeps_the_previous_solve(env):
    bpy, api, state = env
    _, obj = _two_spheres(bpy)
    api.generate(obj, wavelength=0.6, amplitude=0.05, frame=1)
    api.edit(obj, frame=9, rotate_deg=45)
    api.solve(obj, guide_frames=5)
    before = cwf_snapshot(bpy, obj.name)
    from complex_wrinkle_fields.solver import SolveCancelled

    calls = []
    with pytest.raises(SolveCancelled):
        api.solve(obj, guide_frames=7, cancel=lambda: calls.append(1) or len(calls) > 2)
    assert_same(before, cwf_snapshot(bpy, obj.name))


# --- bad input: a CWFError subclass, a clear message, nothing changed --------------------------
def _solved(api, obj):
    api.generate(obj, wavelength=0.6, amplitude=0.05, frame=1)
    api.edit(obj, frame=9, rotate_deg=45)
    api.solve(obj, guide_frames=5)


BAD = [
    # (step, kwargs, error class name, message pattern)
    ("generate", {"wavelength": 0}, "SettingError", r"Wavelength \(wavelength\) must be a finite number > 0, got 0"),
    ("generate", {"wavelength": math.nan}, "SettingError", "wavelength.*got nan"),
    ("generate", {"amplitude": -1}, "SettingError", r"amplitude\) must be a finite number >= 0, got -1"),
    ("generate", {"direction": "DIAGONAL"}, "SettingError", "must be one of AXIS, VIEW, CURVATURE, PICKED"),
    ("generate", {"axis": (0, 0, 0)}, "SettingError", "finite non-zero 3-vector"),
    ("generate", {"frame": 1}, "KeyframeError", "already a keyframe at frame 1"),
    ("generate", {"frame": 2.5}, "SettingError", r"Frame \(frame\) must be an integer in -1048574\.\.1048574, got 2\.5"),
    ("generate", {"mask_group": "nope"}, "MeshError", "no vertex group 'nope'"),
    ("generate", {"wavelength": 1e-9}, "SettingError", r"Wavelength \(wavelength\) 1e-09 is [0-9.e-]+ edges of 'Sphere' "
     r"\(median edge 0.518\): even the finest bake \(6 levels, 64 fine edges per edge\) cannot show"),
    ("generate", {"wavelength": 1e9}, "SettingError", r"1e\+09 is longer than 'Sphere' is across \([0-9.]+; [0-9.e+]+ "
     r"edges\): it would make no wrinkles"),
    ("generate", {"amplitude": 1e39}, "SettingError", r"Generate on 'Sphere' \(amplitude 1e\+39\): the amplitude "
     r"reaches 1e\+39 .*more than keyframes hold \(32-bit floats"),
    ("generate", {"direction": "PICKED"}, "SelectionError", "select a few edges"),
    ("add_patch", {"faces": []}, "SelectionError", "No faces are selected"),
    ("add_patch", {"faces": np.ones(3, dtype=bool)}, "SelectionError", r"must be a \(\d+,\) bool mask"),
    ("add_patch", {"freq_scale": 0}, "SettingError", r"Frequency Scale \(freq_scale\) must be a finite number in 0.05..20, got 0"),
    ("add_patch", {"freq_scale": 100}, "SettingError", "freq_scale.*got 100"),
    ("add_patch", {"rotate_deg": 1e6}, "SettingError", r"rotate_deg\) must be a finite number in -360..360, got 1000000.0"),
    ("add_patch", {"amp_scale": -1}, "SettingError", "amp_scale.*got -1"),
    ("add_patch", {"radius": -1}, "SettingError", r"radius\) must be an integer in 0..64"),
    ("add_patch", {"faces": [0], "vertex_group": "g"}, "SelectionError", "not both"),
    ("add_patch", {"faces": [10**6]}, "SelectionError", "out of range"),
    ("add_patch", {"keyframe": 7}, "KeyframeError", "out of range"),
    ("remove_patch", {}, "SelectionError", "has no patches"),
    ("edit", {"frame": 1}, "KeyframeError", "already a keyframe at frame 1"),
    ("edit", {"rotate_deg": 1e6}, "SettingError", "global_rotate_deg.*got 1000000.0"),
    ("add_keyframe", {"frame": 1}, "KeyframeError", "already a keyframe at frame 1"),
    ("remove_keyframe", {"keyframe": 3}, "KeyframeError", "out of range"),
    ("solve", {}, "SolveError", "at least two keyframes"),
    ("solve_solved", {"guide_frames": -3}, "SettingError", r"Guide Frames \(guide_frames\) must be an integer in 3..400, got -3"),
    ("solve_solved", {"guide_frames": 2}, "SettingError", "guide_frames.*got 2"),
    ("bake", {}, "BakeError", "No solved frames"),
    ("bake_solved", {"levels": 7}, "SettingError", r"Levels \(levels\) must be an integer in 0..6, got 7"),
    ("bake_solved", {"scale": math.nan}, "SettingError", r"scale\) must be a finite number >= 0, got nan"),
    ("bake_solved", {"scale": math.inf}, "SettingError", "scale.*got inf"),
    ("bake_solved", {"workers": 0}, "SettingError", r"Workers \(workers\) must be an integer in 1..256, got 0"),
    ("bake_solved", {"mode": "ALEMBIC"}, "BakeError", "Unknown bake mode"),
    ("bake_solved", {"frames": (9, 1)}, "SettingError", "first <= last"),
    ("bake_solved", {"frames": (1.5, 9)}, "SettingError", r"each an integer .*got \(1.5, 9\)"),
    ("bake_solved", {"levels": 1.5}, "SettingError", r"Levels \(levels\) must be an integer in 0..6, got 1.5"),
    ("bake_solved", {"out": "//cache"}, "BakeError", "never been saved"),
    ("remove_bake", {}, "BakeError", "has no bake to remove"),
]


@pytest.mark.parametrize(("step", "kwargs", "error", "message"), BAD, ids=[f"{b[0]}-{'-'.join(b[1]) or 'none'}" for b in BAD])
def test_bad_input_is_refused_and_changes_nothing(env, step, kwargs, error, message):
    bpy, api, state = env
    from complex_wrinkle_fields.pipeline import errors

    _, obj = _two_spheres(bpy)
    if step.endswith("_solved"):
        _solved(api, obj)
        step = step.removesuffix("_solved")
    elif step not in ("generate", "solve", "bake", "remove_bake") or (step == "generate" and kwargs.get("frame") == 1):
        api.generate(obj, wavelength=0.6, amplitude=0.05, frame=1)
    obj.data.edges.foreach_set("select", np.zeros(len(obj.data.edges), dtype=bool))  # nothing picked
    before = cwf_snapshot(bpy, obj.name)
    with pytest.raises(getattr(errors, error), match=message) as info:
        getattr(api, step)(obj.name, **kwargs)
    assert isinstance(info.value, errors.CWFError)
    assert_same(before, cwf_snapshot(bpy, obj.name))


def test_object_argument_is_checked(env):
    bpy, api, state = env
    from complex_wrinkle_fields.pipeline.errors import CWFError, MeshError

    with pytest.raises(CWFError, match="No object named 'Nope'"):
        api.generate("Nope")
    cam = bpy.data.objects.new("Cam", bpy.data.cameras.new("Cam"))
    bpy.context.scene.collection.objects.link(cam)
    with pytest.raises(MeshError, match="'Cam' is a camera, not a mesh"):
        api.solve(cam)
    obj = working_sphere(bpy)
    bpy.ops.object.mode_set(mode="EDIT")
    with pytest.raises(CWFError, match="is in Edit Mode: switch it to Object Mode"):
        api.generate(obj)
    bpy.ops.object.mode_set(mode="OBJECT")


def test_solver_value_error_becomes_a_cwf_error_with_its_cause(env):
    bpy, api, state = env
    from complex_wrinkle_fields.pipeline.errors import SelectionError

    _, obj = _two_spheres(bpy)
    api.generate(obj, wavelength=0.6, amplitude=0.05, frame=1)
    vg = obj.vertex_groups.new(name="half")
    vg.add(list(range(len(obj.data.vertices) // 2)), 0.5, "REPLACE")
    api.add_patch(obj, vertex_group="half", rotate_deg=30)
    api.add_patch(obj, faces=np.arange(len(obj.data.polygons)) < 40, rotate_deg=10)  # overlaps the group
    before = cwf_snapshot(bpy, obj.name)
    from complex_wrinkle_fields.pipeline.errors import SettingError

    with pytest.raises((SettingError, SelectionError), match="overlap") as info:
        api.edit(obj, frame=9)
    assert isinstance(info.value.__cause__, ValueError)  # the solver's own message, chained
    assert_same(before, cwf_snapshot(bpy, obj.name))


def test_render_errors_are_render_errors(env, tmp_path):
    bpy, api, state = env
    from complex_wrinkle_fields.pipeline.errors import RenderError, SettingError

    with pytest.raises(RenderError, match="has no camera"):
        api.render([1], out=str(tmp_path))
    api.add_camera_and_light(working_sphere(bpy))
    with pytest.raises(RenderError, match="Unknown render engine 'POVRAY'"):
        api.render([1], out=str(tmp_path), engine="POVRAY")
    with pytest.raises(SettingError, match=r"Samples \(samples\) must be an integer >= 1, got 0"):
        api.render([1], out=str(tmp_path), samples=0)
    with pytest.raises(RenderError, match="never been saved"):
        api.render([1], out="//frames")
    files = api.render([1], out=str(tmp_path), engine="CYCLES", resolution=(8, 6), samples=1)
    assert [f.name for f in files] == ["frame_0001.png"]


def test_eevee_id_is_the_one_this_blender_lists(env):
    """EEVEE is BLENDER_EEVEE_NEXT in 4.2-4.5 (the only EEVEE id their engine enum lists, checked
    in bpy 4.2.0-4.5.17) and BLENDER_EEVEE in 5.0+: the id comes from the enum, not a version."""
    bpy, api, state = env
    scene = bpy.context.scene
    ident = api._engine_id("EEVEE")
    assert ident in bpy.types.RenderSettings.bl_rna.properties["engine"].enum_items.keys()
    before = scene.render.engine
    scene.render.engine = ident  # raises TypeError for an id this Blender does not know
    scene.render.engine = before
    assert api._engine_id("EEVEE", ["BLENDER_EEVEE_NEXT"]) == "BLENDER_EEVEE_NEXT"
    assert api._engine_id("EEVEE", ["BLENDER_EEVEE", "BLENDER_EEVEE_NEXT"]) == "BLENDER_EEVEE"
    assert api._engine_id("CYCLES", ["BLENDER_EEVEE_NEXT"]) == "CYCLES"


# --- mesh checks at generate -------------------------------------------------------------------
def _grid_object(bpy, name, V, F):
    me = bpy.data.meshes.new(name)
    me.from_pydata(V.tolist(), [], F.tolist())
    me.update()
    ob = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(ob)
    return ob


def test_generate_refuses_loose_vertices_and_near_degenerate_faces(env):
    bpy, api, state = env
    from _bake_helpers import grid
    from complex_wrinkle_fields.pipeline.errors import MeshError

    V, F = grid(8)
    loose = _grid_object(bpy, "Loose", np.vstack([V, [[5.0, 5.0, 0.0]]]), F)
    loose.data.name = "Grid.001"  # the message names the object the user picked, not its mesh data
    with pytest.raises(MeshError, match=r"^'Loose' has 1 loose vertices .*vertex 64.*Delete Loose"):
        api.generate(loose, frame=1)
    assert len(loose.cwf.keyframes) == 0 and not loose.data.attributes.get("cwf_k0_omega")
    # a sliver: move one vertex onto the opposite edge's line up to float32-like rounding
    V2 = V.copy()
    a, b, c = F[0]
    V2[c] = V2[a] + (V2[b] - V2[a]) * 0.5 + np.array([0.0, 0.0, 1e-9])
    sliver = _grid_object(bpy, "Sliver", V2, F)
    with pytest.raises(MeshError, match="near-degenerate faces .*smallest: face 0"):
        api.generate(sliver, frame=1)
    ok = _grid_object(bpy, "Fine", V, F)
    # (an axis along the flat grid: the default Z is across it everywhere and is refused)
    assert api.generate(ok, axis=(1.0, 0.0, 0.0), frame=1).frame == 1


# --- one source for every setting ---------------------------------------------------------------
def test_property_groups_and_operators_share_each_settings_default(env):
    bpy, api, state = env
    import types

    from complex_wrinkle_fields.cwf_addon import properties
    from complex_wrinkle_fields.pipeline.settings import SETTINGS

    def rna(name: str):  # the RNA type holding the properties: a group's, or an operator's
        if name.startswith("CWF_PG_"):
            return getattr(properties, name).bl_rna
        return getattr(bpy.ops.cwf, name.removeprefix("CWF_OT_")).get_rna_type()

    T = types.SimpleNamespace(**{n: rna(n) for n in (
        "CWF_PG_generate", "CWF_PG_patch", "CWF_PG_keyframe", "CWF_PG_object", "CWF_PG_bake", "CWF_OT_generate",
        "CWF_OT_patch_from_selection", "CWF_OT_patch_from_vertex_group", "CWF_OT_bake_pc2", "CWF_OT_bake_shape_keys",
        "CWF_OT_keyframes_from_cloth", "CWF_OT_bake_maps")})
    pairs = {
        "wavelength": [(T.CWF_PG_generate, "wavelength"), (T.CWF_OT_generate, "wavelength")],
        "amplitude": [(T.CWF_PG_generate, "amplitude"), (T.CWF_OT_generate, "amplitude")],
        "rotate_deg": [(T.CWF_PG_patch, "rotate_deg"), (T.CWF_OT_patch_from_selection, "rotate_deg"),
                       (T.CWF_OT_patch_from_vertex_group, "rotate_deg")],
        "freq_scale": [(T.CWF_PG_patch, "freq_scale"), (T.CWF_OT_patch_from_selection, "freq_scale"),
                       (T.CWF_PG_keyframe, "edit_freq_scale")],
        "amp_scale": [(T.CWF_PG_patch, "amp_scale"), (T.CWF_OT_patch_from_selection, "amp_scale")],
        "radius": [(T.CWF_PG_patch, "radius"), (T.CWF_OT_patch_from_selection, "radius")],
        "interface": [(T.CWF_PG_patch, "interface"), (T.CWF_OT_patch_from_vertex_group, "interface")],
        "global_rotate_deg": [(T.CWF_PG_keyframe, "edit_rotate_deg")],
        "guide_frames": [(T.CWF_PG_object, "frames_per_segment")],
        "levels": [(T.CWF_PG_bake, "levels"), (T.CWF_OT_bake_pc2, "levels"), (T.CWF_OT_bake_shape_keys, "levels")],
        "scale": [(T.CWF_PG_bake, "scale"), (T.CWF_OT_bake_pc2, "scale")],
        "allow_provisional": [(T.CWF_PG_bake, "allow_provisional"), (T.CWF_OT_bake_pc2, "allow_provisional"),
                              (T.CWF_OT_bake_shape_keys, "allow_provisional")],
        "compression_threshold": [(T.CWF_PG_generate, "compression_threshold"), (T.CWF_OT_generate, "compression_threshold"),
                                  (T.CWF_OT_keyframes_from_cloth, "compression_threshold")],
        "compression_gain": [(T.CWF_PG_generate, "compression_gain"), (T.CWF_OT_keyframes_from_cloth, "compression_gain")],
        "compression_smoothing": [(T.CWF_PG_generate, "compression_smoothing"),
                                  (T.CWF_OT_generate, "compression_smoothing")],
        "keyframe_every": [(T.CWF_PG_generate, "keyframe_every"), (T.CWF_OT_keyframes_from_cloth, "every")],
        "map_resolution": [(T.CWF_PG_bake, "map_resolution"), (T.CWF_OT_bake_maps, "map_resolution")],
        "map_margin": [(T.CWF_PG_bake, "map_margin"), (T.CWF_OT_bake_maps, "map_margin")],
        "use_maps": [(T.CWF_PG_bake, "use_maps"), (T.CWF_OT_bake_maps, "use_maps")],
    }
    for name, props in pairs.items():
        s = SETTINGS[name]
        assert s.check(s.default) == s.default, name  # every default lies in its domain
        for owner, attr in props:
            prop = owner.properties[attr]
            assert prop.default == pytest.approx(s.default), (name, owner.identifier, attr)
            assert prop.description == s.description and prop.name == s.label, (name, owner.identifier)
    # one tooltip per Generate direction
    items = lambda owner: [(i.identifier, i.description) for i in owner.properties["direction"].enum_items]  # noqa: E731
    assert items(T.CWF_PG_generate) == items(T.CWF_OT_generate)
    # the maps' enums: their items and defaults are the settings' (a set of maps, a bit depth as text)
    for name, attr, default in (("maps", "maps", {"height", "normal"}), ("normal_depth", "normal_depth", "8"),
                                ("normal_convention", "normal_convention", "OPENGL"), ("mode", "mode", "PC2")):
        s = SETTINGS[name]
        for owner in (T.CWF_PG_bake, T.CWF_OT_bake_maps) if name != "mode" else (T.CWF_PG_bake,):
            prop = owner.properties[attr]
            got = set(prop.default_flag) if prop.is_enum_flag else prop.default
            assert got == default and [i.identifier for i in prop.enum_items] == list(
                c[0] for c in s.choices), (name, owner.identifier)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda bpy: bpy.ops.cwf.generate(wavelength=0.0, frame=1), r"Wavelength \(wavelength\) must be .* > 0, got 0"),
        (lambda bpy: bpy.ops.cwf.generate(amplitude=-1.0, frame=1), r"amplitude\) must be .*>= 0, got -1"),
        (lambda bpy: bpy.ops.cwf.patch_from_selection(freq_scale=0.0), r"freq_scale\) must be .*0.05..20, got 0"),
        (lambda bpy: bpy.ops.cwf.patch_from_selection(freq_scale=100.0), r"freq_scale\).*got 100"),
        (lambda bpy: bpy.ops.cwf.patch_from_selection(rotate_deg=1e6), r"rotate_deg\).*got 1000000.0"),
        (lambda bpy: bpy.ops.cwf.solve(frames=-3), r"guide_frames\) must be an integer in 3..400, got -3"),
        (lambda bpy: bpy.ops.cwf.bake_pc2(levels=7, output_dir="/tmp"), r"Levels \(levels\) must be an integer in 0..6, got 7"),
        (lambda bpy: bpy.ops.cwf.bake_shape_keys(scale=math.nan), r"scale\) must be .*got nan"),
        (lambda bpy: bpy.ops.cwf.bake_maps(map_resolution=50, maps_dir="/tmp"),
         r"Resolution \(resolution\) must be an integer in 64..16384, got 50"),
        (lambda bpy: bpy.ops.cwf.bake_maps(map_margin=-2, maps_dir="/tmp"), r"Margin \(margin\) must be an integer >= 0, got -2"),
        (lambda bpy: bpy.ops.cwf.bake_maps(maps=set(), maps_dir="/tmp"),
         r"Maps \(maps\) must be one or more of height, normal, got \(\)"),
        (lambda bpy: bpy.ops.cwf.bake_maps(uv_map="Nope", maps_dir="/tmp"), r"has no UV map 'Nope' \(its UV maps: UVMap\)"),
    ],
)
def test_operators_refuse_out_of_domain_values_instead_of_clamping(env, tmp_path, call, message):
    bpy, api, state = env
    obj = working_sphere(bpy)
    obj.cwf_bake.output_dir = obj.cwf_bake.maps_dir = str(tmp_path)
    if "wavelength" not in message and "amplitude" not in message:
        _solved(api, obj)
        select_faces(obj, faces_near(obj, (1, 0, 0), 4))
    before = cwf_snapshot(bpy, obj.name)
    with pytest.raises(RuntimeError, match=message):
        call(bpy)
    assert_same(before, cwf_snapshot(bpy, obj.name))


# --- status flags the panels read ---------------------------------------------------------------
def test_status_flags_follow_the_steps(env):
    bpy, api, state = env
    _, obj = _two_spheres(bpy)
    assert not obj.cwf.topology_changed and not obj.cwf.solve_current
    _solved(api, obj)
    assert obj.cwf.solve_current
    obj.cwf.keyframes[1].frame = 12  # moved in the list: the solve is out of date
    assert not obj.cwf.solve_current
    obj.cwf.keyframes[1].frame = 9
    assert obj.cwf.solve_current
    api.add_keyframe(obj, 20)
    assert not obj.cwf.solve_current
    # a topology edit outside Edit Mode: the depsgraph handler notices it; a new quad mesh is fine
    # (CWF triangulates internally) and has nothing stale
    obj.data.vertices.add(1)
    obj.data.update()
    bpy.context.view_layer.update()
    assert obj.cwf.topology_changed
    bpy.ops.mesh.primitive_cube_add()
    cube = bpy.context.active_object
    bpy.context.view_layer.update()
    assert not cube.cwf.topology_changed and not cube.cwf.solve_current


def test_api_module_lists_what_it_offers(env):
    bpy, api, state = env
    for name in ("generate", "add_patch", "remove_patch", "edit", "add_keyframe", "remove_keyframe", "clear",
                 "solve", "bake", "remove_bake", "render", "keyframes_from_deformation"):
        assert name in api.__all__ and callable(getattr(api, name)), name
        assert getattr(api, name).__doc__, name
    assert json.dumps(sorted(api.__all__))


def test_patch_values_typed_in_the_panel_are_checked_at_the_edit(env):
    """The panel's fields have soft limits only: a stored value out of its domain is refused by the
    edit that would use it, naming the patch, the setting and the range."""
    bpy, api, state = env
    from complex_wrinkle_fields.pipeline.errors import SettingError

    _, obj = _two_spheres(bpy)
    api.generate(obj, wavelength=0.6, amplitude=0.05, frame=1)
    p = api.add_patch(obj, faces=faces_near(obj, (1, 0, 0), 4), rotate_deg=30)
    p.freq_scale = 100.0  # as typed into the panel
    before = cwf_snapshot(bpy, obj.name)
    with pytest.raises(SettingError, match=r"Patch 1 \('4 faces'\): Frequency Scale \(freq_scale\) .*got 100"):
        api.edit(obj, frame=9)
    assert_same(before, cwf_snapshot(bpy, obj.name))
    api.remove_patch(obj)
    obj.cwf.keyframes[obj.cwf.active_keyframe].edit_amp_scale = -2.0  # the edit belongs to its keyframe
    with pytest.raises(SettingError, match=r"Global edit of keyframe '.*': Amplitude Scale \(amp_scale\).*got -2"):
        api.edit(obj, frame=9)


# --- the shape that is shown is the shape that is baked (issue 25 item 4) ------------------------
def _plane(bpy, api, scale, n=11):
    """An XY grid object of 2 x 2 units, its scale set by a script just before the step."""
    from _bake_helpers import grid

    V, F = grid(n)
    ob = _grid_object(bpy, "Plane", V, F)
    ob.scale = scale
    return ob


def _world_wavelength_along(obj, key, axis) -> np.ndarray:
    """Per edge: the world wavelength the keyframe's phase increments give along world ``axis``
    (edges not across it left out)."""
    from complex_wrinkle_fields.cwf_addon import bridge

    snap = bridge.snapshot(obj)
    M = np.array(obj.matrix_world.to_3x3())
    e = (snap.mesh.V[snap.mesh.E[:, 1]] - snap.mesh.V[snap.mesh.E[:, 0]]) @ M.T  # world edge vectors
    along = e @ np.asarray(axis, dtype=np.float64)
    ok = np.abs(along) > 1e-6
    return 2 * np.pi * along[ok] / key.omega[ok]


@pytest.mark.parametrize(("scale", "axis"), [((2.0, 1.0, 3.0), (1, 0, 0)), ((2.0, 1.0, 3.0), (0, 1, 0)),
                                             ((0.5, 0.5, 0.5), (1, 0, 0))])
def test_a_scale_gives_the_asked_wavelength_and_height_along_the_asked_axis_in_world_units(env, scale, axis):
    """0.5 along world X on an object scaled (2, 1, 3) by a script just before: every edge's phase
    increment is the world plane wave's (the mean scale gave 0.9 or 0.3 before), and the height
    along the world normal is the amplitude (object amplitude / 3: the scale along the normal)."""
    bpy, api, state = env
    from complex_wrinkle_fields.cwf_addon import bridge

    obj = _plane(bpy, api, scale)  # set by the script, not evaluated yet
    api.generate(obj, axis=axis, wavelength=0.5, amplitude=0.02, frame=1)
    key = state.read_keyframe(obj, bridge.snapshot(obj), obj.cwf.keyframes[0].uid)
    np.testing.assert_allclose(_world_wavelength_along(obj, key, axis), 0.5, rtol=1e-4)
    np.testing.assert_allclose(key.amp, 0.02 / scale[2], rtol=1e-5)


def test_a_non_uniform_scale_is_refused_for_directions_found_in_the_mesh(env):
    bpy, api, state = env
    from complex_wrinkle_fields.pipeline.errors import SettingError

    obj = _plane(bpy, api, (2.0, 1.0, 1.0))
    with pytest.raises(SettingError, match=r"'Plane' has a non-uniform scale \(2, 1, 1\): a Curvature direction is found "
                                           r"in the mesh's own space.*Apply > Scale"):
        api.generate(obj, direction="CURVATURE", wavelength=0.5, frame=1)
    assert len(obj.cwf.keyframes) == 0


def test_a_linked_duplicate_is_refused_before_it_overwrites_the_others_wrinkles(env):
    """Alt+D: two objects on one mesh.  The keyframes' data and the solve live in the mesh under
    each object's own ids, so B's Generate overwrote A's keyframe (seen by an exploratory test):
    every writing step refuses an object whose mesh another object uses, and changes nothing."""
    bpy, api, state = env
    from complex_wrinkle_fields.pipeline.errors import MeshError

    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=2)
    a = bpy.context.active_object
    a.name = "A"
    api.generate(a, axis=(1, 0, 0), wavelength=0.4, amplitude=0.02, frame=1)
    b = a.copy()  # a linked duplicate: its own object (with A's keyframe list), A's mesh
    b.name = "B"
    bpy.context.collection.objects.link(b)
    attrs = sorted(at.name for at in a.data.attributes)
    for step in (lambda o: api.generate(o, axis=(0, 1, 0), wavelength=0.6, frame=5),
                 lambda o: api.edit(o, frame=20, rotate_deg=90), lambda o: api.add_keyframe(o, 30),
                 lambda o: api.solve(o, guide_frames=3), lambda o: api.remove_keyframe(o, 0)):
        for obj, other in ((b, "'A'"), (a, "'B'")):
            with pytest.raises(MeshError, match=rf"^'{obj.name}' shares its mesh '{a.data.name}' with {other} "
                                                r"\(a linked duplicate\).*Make Single User"):
                step(obj)
    assert sorted(at.name for at in a.data.attributes) == attrs and len(a.cwf.keyframes) == len(b.cwf.keyframes) == 1
    b.data = a.data.copy()  # Make Single User: both go on, each on its own mesh
    api.edit(b, frame=20, rotate_deg=90)
    api.edit(a, frame=20, freq_scale=1.5)
    assert len(a.cwf.keyframes) == len(b.cwf.keyframes) == 2


def test_a_frame_beyond_blenders_range_is_refused_before_anything_changes(env):
    """A frame of 2**31 raised Blender's own ValueError after the keyframe's data was written (a
    half-made keyframe on frame 1); 5,000,000 was accepted and refused only at the bake."""
    bpy, api, state = env
    from complex_wrinkle_fields.pipeline.errors import SettingError

    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=2)
    ball = bpy.context.active_object
    api.generate(ball, axis=(1, 0, 0), wavelength=0.4, amplitude=0.02, frame=1)
    attrs = sorted(a.name for a in ball.data.attributes)
    message = r"^Frame \(frame\) must be an integer in -1048574\.\.1048574, got "
    for step, got in ((lambda: api.edit(ball, frame=2**31, rotate_deg=30), "2147483648$"),
                      (lambda: api.edit(ball, frame=5_000_000, rotate_deg=30), "5000000$"),
                      (lambda: api.add_keyframe(ball, -2_000_000), "-2000000$"),
                      (lambda: api.generate(ball, axis=(0, 1, 0), wavelength=0.4, frame=10**7), "10000000$"),
                      (lambda: api.edit(ball, frame=2.5, rotate_deg=30), r"2\.5$")):
        with pytest.raises(SettingError, match=message + got):
            step()
    ball.cwf.edit_frame_offset = 1_100_000
    with pytest.raises(SettingError, match=message + r"1100001 \(the source keyframe's frame 1 \+ Frame Offset 1100000\)$"):
        api.edit(ball, rotate_deg=30)
    assert len(ball.cwf.keyframes) == 1 and sorted(a.name for a in ball.data.attributes) == attrs


def test_an_amplitude_of_zero_is_a_keyframe_without_wrinkles(env):
    """amplitude >= 0 and amp_scale 0..20 are the domains: 0 (wrinkles faded out) was refused with
    'cannot round a phase: the amplitude is zero everywhere'."""
    bpy, api, state = env
    from complex_wrinkle_fields.cwf_addon import bridge
    from complex_wrinkle_fields.pipeline.errors import SolveError

    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=2)
    ball = bpy.context.active_object
    api.generate(ball, axis=(1, 0, 0), wavelength=0.4, amplitude=0.02, frame=1)
    api.edit(ball, frame=9, amp_scale=0.0)  # a global fade-out
    api.solve(ball, guide_frames=3)
    sol = state.read_solution(ball)
    assert np.abs(sol.z[0][0]).max() > 0.01 and np.abs(sol.z[0][-1]).max() == 0.0
    api.clear(ball)
    api.generate(ball, axis=(1, 0, 0), wavelength=0.4, amplitude=0.0, frame=1)
    assert not state.read_keyframe(ball, bridge.snapshot(ball), ball.cwf.keyframes[0].uid).z.any()
    api.edit(ball, frame=9, amp_scale=2.0)
    with pytest.raises(SolveError, match="both keyframes have zero amplitude"):  # nothing to interpolate
        api.solve(ball, guide_frames=3)


def test_switches_take_a_bool_only(env):
    """'no' was read as on (a non-empty string is truthy): Size from Mesh replaced the typed wavelength."""
    bpy, api, state = env
    from complex_wrinkle_fields.pipeline.errors import SettingError

    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=2)
    ball = bpy.context.active_object
    with pytest.raises(SettingError, match=r"^Size from Mesh \(auto_size\) must be True or False, got 'no'$"):
        api.generate(ball, axis=(1, 0, 0), wavelength=0.4, auto_size="no", frame=1)
    assert len(ball.cwf.keyframes) == 0
    api.generate(ball, axis=(1, 0, 0), wavelength=0.4, auto_size=np.bool_(False), frame=1)
    with pytest.raises(SettingError, match=r"^Keep Amplitude x Frequency \(keep_amp_freq\) must be True or False, got 1$"):
        api.add_patch(ball, faces=[0, 1], keep_amp_freq=1)
    assert len(ball.cwf.keyframes[0].patches) == 0


def test_a_non_manifold_vertex_is_refused_at_generate(env):
    bpy, api, state = env
    from complex_wrinkle_fields.pipeline.errors import MeshError

    ang = np.linspace(0.0, np.pi / 2, 4)
    ring = np.stack([np.cos(ang), np.sin(ang), np.zeros(4)], 1)
    V = np.vstack([[0.0, 0.0, 0.0], ring, -ring])
    F = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 5, 6], [0, 6, 7], [0, 7, 8]])
    bowtie = _grid_object(bpy, "Bowtie", V, F)
    with pytest.raises(MeshError, match=r"'Bowtie' cannot be subdivided for the bake and the preview: .*non-manifold"):
        api.generate(bowtie, axis=(1, 0, 0), wavelength=0.5, frame=1)
    assert len(bowtie.cwf.keyframes) == 0 and not bowtie.data.attributes.get("cwf_k0_omega")


def test_an_edit_whose_amplitude_overflows_storage_is_refused_at_the_edit(env):
    bpy, api, state = env
    from complex_wrinkle_fields.pipeline.errors import SettingError

    _, obj = _two_spheres(bpy)
    api.generate(obj, wavelength=0.6, amplitude=1e38, frame=1)
    kf = obj.cwf.keyframes[0]
    before = cwf_snapshot(bpy, obj.name)
    with pytest.raises(SettingError, match=r"Edit of 'Wrinkles @1' on 'Sphere': the amplitude reaches .*32-bit floats"):
        api.edit(obj, frame=9, amp_scale=20)
    assert_same(before, cwf_snapshot(bpy, obj.name))
    assert kf.edit_amp_scale == 1.0  # the refused edit's setting is not left on the source keyframe


def test_render_refuses_non_integer_frames_and_sizes(env, tmp_path):
    bpy, api, state = env
    from complex_wrinkle_fields.pipeline.errors import SettingError

    cam = bpy.data.objects.new("Cam", bpy.data.cameras.new("Cam"))
    bpy.context.scene.collection.objects.link(cam)
    bpy.context.scene.camera = cam
    with pytest.raises(SettingError, match=r"Frame \(frame\) must be an integer .*got 1.5"):
        api.render([1, 1.5], out=str(tmp_path / "r"), engine="CYCLES")
    with pytest.raises(SettingError, match=r"Resolution \(resolution\) must be an integer in 4..65536, got 640.5"):
        api.render([1], out=str(tmp_path / "r"), engine="CYCLES", resolution=(640.5, 480))
    assert not (tmp_path / "r").exists()


def test_the_solve_estimate_reads_each_pairs_kind_and_the_pairs_at_once(env):
    """``api.solve_estimate``: a patch edit is a local pair, a global edit a global one, read from
    the keyframes without a solve; the estimate is ``pipeline.solve_cost``'s for them; fewer than
    two keyframes and bad settings are refused as ``solve`` refuses them."""
    bpy, api, state = env
    from complex_wrinkle_fields.pipeline import solve_cost

    obj = working_sphere(bpy)
    api.generate(obj, wavelength=0.6, amplitude=0.05, axis=(0, 0, 1), frame=1)
    with pytest.raises(api.SolveError, match="at least two keyframes"):
        api.solve_estimate(obj)
    api.add_patch(obj, faces=faces_near(obj, (1, 0, 0), 4), rotate_deg=90, radius=1, interface=2)
    api.edit(obj, frame=9)
    api.edit(obj, frame=17, rotate_deg=45)  # a global edit of the edited keyframe
    from complex_wrinkle_fields.cwf_addon import workflow

    assert workflow.local_pairs(obj) == [True, False]
    probe = solve_cost.probe_seconds()
    cost = api.solve_estimate(obj, guide_frames=7, workers=1)
    assert cost == solve_cost.estimate(len(obj.data.vertices), 7, [True, False], 1, probe=probe)
    both = api.solve_estimate(obj.name, guide_frames=7, workers=2)
    assert both.at_once == 2 and both.seconds < cost.seconds
    with pytest.raises(api.SettingError, match=r"Guide Frames \(guide_frames\)"):
        api.solve_estimate(obj, guide_frames=2)
    assert state.SOLVE_KEY not in obj.data  # it only reads
