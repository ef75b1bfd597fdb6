"""Wrinkles on an animated cloth under headless bpy (issue 7), through the add-on's operators.

A triangulated plane twisted over time by a Simple Deform modifier with an animated angle: two
keyframes in the middle of the animation, solve on the evaluated shape, PC2 bake over the whole
animation; at every frame the wrinkle offset is normal to that frame's base surface.  A plane
moved rigidly over time by a Mesh Cache gives the static result moved rigidly.  Bad input
(changing topology, short cache, no animation) is refused with the scene unchanged.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from _bake_helpers import bake_modules
from _cloth_helpers import bake_simulation, falling_sheet

KEYS = (3, 11)  # keyframes inside the animation 1..15
ANIM = (1, 15)
LEVELS = 1


@pytest.fixture
def env(factory_scene, registered_extension):
    from complex_wrinkle_fields.cwf_addon import deform, state
    from complex_wrinkle_fields.pipeline import pc2

    return factory_scene, bake_modules(), deform, pc2, state


def _cloth(bpy, name: str = "Cloth"):
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=9, y_subdivisions=9, size=2.0)
    obj = bpy.context.active_object  # a quad grid: CWF triangulates it internally
    obj.name = name
    obj.cwf.frames_per_segment = KEYS[1] - KEYS[0] + 1  # guide frames on whole scene frames
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = ANIM
    return obj


def _keyframes(bpy, obj) -> None:
    assert bpy.ops.cwf.generate(direction="AXIS", axis=(1, 0, 0), wavelength=0.6, amplitude=0.03, frame=KEYS[0]) == {"FINISHED"}
    # 45 degrees: at 90 degrees this wave sits near a bifurcation of the non-convex solve (a 6e-8
    # perturbation of the positions, the float32 rounding of a cache, picks another minimum)
    obj.cwf.keyframes[0].edit_rotate_deg = 45.0
    assert bpy.ops.cwf.edit_keyframe(frame=KEYS[1]) == {"FINISHED"}
    assert [k.frame for k in obj.cwf.keyframes] == list(KEYS)


def _bend(obj) -> None:
    """Twist the plane about its x axis (a twisting ribbon), 0 -> 120 degrees over the animation."""
    mod = obj.modifiers.new("Bend", "SIMPLE_DEFORM")
    mod.deform_method = "TWIST"
    mod.deform_axis = "X"
    for f, a in ((ANIM[0], 0.0), (ANIM[1], math.radians(120.0))):
        mod.angle = a
        obj.keyframe_insert(f'modifiers["{mod.name}"].angle', frame=f)


def _rigid_motion(n: int) -> tuple[np.ndarray, np.ndarray]:
    ang = np.linspace(0.0, 1.2, n)
    ax = np.array([1.0, 2.0, 0.5]) / np.linalg.norm([1.0, 2.0, 0.5])
    K = np.array([[0, -ax[2], ax[1]], [ax[2], 0, -ax[0]], [-ax[1], ax[0], 0]])
    R = np.stack([np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K for a in ang])
    b = np.stack([np.array([0.3, -0.2, 0.4]) * s for s in np.linspace(0.0, 1.0, n)])
    return R, b


def _mesh_cache(obj, path, n_frames: int | None = None) -> None:
    mod = obj.modifiers.new("Motion", "MESH_CACHE")
    mod.cache_format = "PC2"
    mod.filepath = str(path)
    mod.time_mode = "FRAME"
    mod.play_mode = "SCENE"
    mod.frame_start = float(ANIM[0])
    mod.deform_mode = "OVERWRITE"
    mod.interpolation = "LINEAR"


def _played(bpy, m, obj, frames):
    out = []
    for f in frames:
        bpy.context.scene.frame_set(int(f))
        out.append(m.bake_writers.read_evaluated_positions(obj))
    return np.asarray(out, dtype=np.float64)


def _solve(bpy, obj) -> None:
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.cwf.solve() == {"FINISHED"}


def test_twisted_cloth_wrinkles_ride_on_the_moving_surface(env, tmp_path):
    bpy, m, deform, pc2, state = env
    from complex_wrinkle_fields.solver.upsample import Upsampler

    obj = _cloth(bpy)
    _keyframes(bpy, obj)
    _bend(obj)
    obj.cwf.deforming = True
    frame0 = bpy.context.scene.frame_current
    _solve(bpy, obj)
    assert bpy.context.scene.frame_current == frame0  # sampling restored the playhead
    assert obj.data[state.SOLVE_KEY]["deforming"] == 1
    frames = np.arange(ANIM[0], ANIM[1] + 1)
    base = deform.sample_positions(obj, frames.astype(float))
    assert np.ptp(base[:, :, 2]) > 0.3  # it really twists out of its plane
    res = m.bake_scene.bake(obj, m.bake_scene.BakeRequest(mode="PC2", levels=LEVELS, frames=ANIM, out=str(tmp_path / "cache")))
    assert res.info["deforming"] and res.n_frames == len(frames)
    played = _played(bpy, m, res.object, frames)
    # the same frames computed here: each output frame upsampled on its own base
    src = m.bake_scene.load_solved(obj)
    tl = m.timeline.Timeline(src.segments, *ANIM)
    up = Upsampler(src.V, src.F, LEVELS)
    worst_tan, worst_off, worst_play = 0.0, 0.0, 0.0
    for k, (om, z) in enumerate(tl):
        fr = up.frame(om, z, V=base[k])
        off = played[k] - fr.positions
        tan = off - np.sum(off * fr.normals, axis=1, keepdims=True) * fr.normals
        worst_tan = max(worst_tan, float(np.abs(tan).max()))
        worst_off = max(worst_off, float(np.abs(off).max()))
        worst_play = max(worst_play, float(np.abs(played[k] - fr.displaced(1.0)).max()))
    print(f"max |tangential offset| {worst_tan:.2e}, max |offset| {worst_off:.3g}, played vs computed {worst_play:.2e}")
    assert worst_off > 0.01  # wrinkles of amplitude 0.03 are there
    assert worst_tan < 2e-6  # float32 cache: the offset is along that frame's normals
    assert worst_play < 2e-6

    # offset only: rest + offset, Mesh Cache in INTEGRATE mode (exact without upstream motion)
    res2 = m.bake_scene.bake(obj, m.bake_scene.BakeRequest(mode="PC2", levels=LEVELS, frames=ANIM, out=str(tmp_path / "cache2"), offset_only=True))
    assert res2.object.modifiers["CWF Cache"].deform_mode == "INTEGRATE"
    rest = np.asarray(up.positions)
    got = np.array(pc2.read_pc2(res2.files[0], mmap=False)[1])
    played2 = _played(bpy, m, res2.object, frames)
    for k, (om, z) in enumerate(tl):
        fr = up.frame(om, z, V=base[k])
        expect = rest + (fr.displaced(1.0) - fr.positions)
        assert np.abs(played2[k] - expect).max() < 2e-6
        assert np.abs(got[k] - expect).max() < 2e-6
    # stacked on the moving fine base (a Mesh Cache above it playing the upsampled base frames):
    # Blender's INTEGRATE adds the upstream change from the rest through the cache's triangles,
    # so the stack approximates the full result (measured, printed)
    fine_base = np.stack([up.frame(om, z, V=base[k]).positions for k, (om, z) in enumerate(tl)])
    with pc2.PC2Writer(tmp_path / "fine_base.pc2", fine_base.shape[1], start=float(ANIM[0]), expected_frames=len(frames)) as w:
        for P in fine_base:
            w.write_frame(P.astype(np.float32))
    _mesh_cache(res2.object, tmp_path / "fine_base.pc2")
    mods = res2.object.modifiers
    mods.move(mods.find("Motion"), 0)
    stacked = _played(bpy, m, res2.object, frames)
    err = max(float(np.abs(stacked[k] - played[k]).max()) for k in range(len(frames)))
    print(f"offset-only stacked in INTEGRATE on the moving fine base vs full bake: max {err:.3g} (offset max {worst_off:.3g})")


def test_rigid_motion_of_the_cloth_gives_the_static_result_moved_rigidly(env, tmp_path):
    bpy, m, deform, pc2, state = env
    from complex_wrinkle_fields.solver.upsample import Upsampler

    static = _cloth(bpy, "Static")
    _keyframes(bpy, static)
    _solve(bpy, static)
    moving = _cloth(bpy, "Moving")
    _keyframes(bpy, moving)
    n = ANIM[1] - ANIM[0] + 1
    R, b = _rigid_motion(n)
    V0 = np.array([v.co for v in moving.data.vertices], dtype=np.float64)
    with pc2.PC2Writer(tmp_path / "rigid.pc2", len(V0), start=float(ANIM[0]), expected_frames=n) as w:
        for k in range(n):
            w.write_frame((V0 @ R[k].T + b[k]).astype(np.float32))
    _mesh_cache(moving, tmp_path / "rigid.pc2")
    moving.cwf.deforming = True
    _solve(bpy, moving)
    s_sol, m_sol = state.read_solution(static), state.read_solution(moving)
    dz = np.abs(m_sol.z - s_sol.z).max()
    print(f"rigid vs static: max |z| difference {dz:.2e}")
    assert dz < 1e-6
    # the baked surface is the static one moved rigidly, frame by frame (float64 upsampling of the
    # stored solves on the sampled bases, and the float32 caches the bakes wrote)
    frames = np.arange(ANIM[0], ANIM[1] + 1)
    base = deform.sample_positions(moving, frames.astype(float))
    src_s, src_m = m.bake_scene.load_solved(static), m.bake_scene.load_solved(moving)
    tl_s, tl_m = m.timeline.Timeline(src_s.segments, *ANIM), m.timeline.Timeline(src_m.segments, *ANIM)
    up = Upsampler(src_s.V, src_s.F, LEVELS)
    worst = 0.0
    for k, ((om_s, z_s), (om_m, z_m)) in enumerate(zip(tl_s, tl_m, strict=True)):
        fs = up.frame(om_s, z_s)
        fm = up.frame(om_m, z_m, V=base[k])
        # the base itself is the float32 cache: move the static surface by the sampled base's motion
        Rk, bk = R[k], base[k].mean(0) - (V0 @ R[k].T).mean(0)
        worst = max(worst, float(np.abs(fm.displaced(1.0) - (fs.displaced(1.0) @ Rk.T + bk)).max()))
    print(f"rigid vs static moved rigidly: max position difference {worst:.2e}")
    assert worst < 1e-6
    rs = m.bake_scene.bake(static, m.bake_scene.BakeRequest(mode="PC2", levels=LEVELS, frames=ANIM, out=str(tmp_path / "s"), hide_source=False))
    rm = m.bake_scene.bake(moving, m.bake_scene.BakeRequest(mode="PC2", levels=LEVELS, frames=ANIM, out=str(tmp_path / "m"), hide_source=False))
    ps, pm = _played(bpy, m, rs.object, frames), _played(bpy, m, rm.object, frames)
    diff = max(float(np.abs(pm[k] - (ps[k] @ R[k].T + b[k])).max()) for k in range(n))
    print(f"baked caches: rigid vs static moved rigidly {diff:.2e}")
    assert diff < 1e-6  # float32 caches


# --------------------------------------------------------------------------- bad input
def _scene_state(bpy, obj, state):
    return (
        bpy.context.scene.frame_current,
        state.SOLVE_KEY in obj.data,
        [(m.name, m.show_viewport) for m in obj.modifiers],
        obj.hide_viewport,
        sorted(o.name for o in bpy.data.objects),
    )


def _refused(bpy, obj, state, match: str) -> None:
    before = _scene_state(bpy, obj, state)
    bpy.context.view_layer.objects.active = obj
    with pytest.raises(RuntimeError, match=match):
        bpy.ops.cwf.solve()
    assert _scene_state(bpy, obj, state) == before


def test_no_animation_is_refused(env):
    bpy, m, deform, pc2, state = env
    obj = _cloth(bpy)
    _keyframes(bpy, obj)
    obj.cwf.deforming = True
    _refused(bpy, obj, state, "does not change over frames 3..11")


def _vanishing_nodes(bpy, obj, after: float):
    """A Geometry Nodes modifier deleting the whole mesh after scene frame ``after``: it keeps the
    topology at the frames before (so CWF samples it) and changes it later."""
    ng = bpy.data.node_groups.new("Vanish", "GeometryNodeTree")
    ng.interface.new_socket(name="Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    ng.interface.new_socket(name="Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    n_in, n_out = ng.nodes.new("NodeGroupInput"), ng.nodes.new("NodeGroupOutput")
    delete, clock = ng.nodes.new("GeometryNodeDeleteGeometry"), ng.nodes.new("GeometryNodeInputSceneTime")
    late = ng.nodes.new("FunctionNodeCompare")
    late.data_type, late.operation = "FLOAT", "GREATER_THAN"
    late.inputs[1].default_value = after
    ng.links.new(clock.outputs["Frame"], late.inputs[0])
    ng.links.new(late.outputs[0], delete.inputs["Selection"])
    ng.links.new(n_in.outputs[0], delete.inputs["Geometry"])
    ng.links.new(delete.outputs["Geometry"], n_out.inputs[0])
    mod = obj.modifiers.new("Vanish", "NODES")
    mod.node_group = ng
    return mod


def test_topology_change_is_refused_naming_the_frame(env):
    bpy, m, deform, pc2, state = env
    obj = _cloth(bpy)
    _keyframes(bpy, obj)
    bpy.context.scene.frame_set(KEYS[0])  # the edit operator's Jump to Frame took the playhead to the last key
    _vanishing_nodes(bpy, obj, after=6.5)
    _bend(obj)  # after the nodes: CWF samples them (they keep the topology at the current frame)
    assert deform.stack_split(obj).sampled == ("Vanish", "Bend")
    obj.cwf.deforming = True
    _refused(bpy, obj, state, r"at frame 7 has 0 vertices .* topology must stay fixed .*'Vanish'")


def test_short_cache_is_refused(env, tmp_path):
    bpy, m, deform, pc2, state = env
    obj = _cloth(bpy)
    _keyframes(bpy, obj)
    V0 = np.array([v.co for v in obj.data.vertices], dtype=np.float32)
    with pc2.PC2Writer(tmp_path / "short.pc2", len(V0), start=1.0, expected_frames=5) as w:
        for k in range(5):
            w.write_frame(V0 * (1.0 + 0.05 * k))
    _mesh_cache(obj, tmp_path / "short.pc2")
    obj.cwf.deforming = True
    _refused(bpy, obj, state, r"covers scene frames 1\.\.5, shorter than the frame range 3\.\.11")


def test_bake_refuses_a_toggled_deforming_setting(env, tmp_path):
    bpy, m, deform, pc2, state = env
    obj = _cloth(bpy)
    _keyframes(bpy, obj)
    _solve(bpy, obj)
    obj.cwf.deforming = True
    n_obj = len(bpy.data.objects)
    with pytest.raises(m.bake_scene.BakeError, match="solved without a deforming base"):
        m.bake_scene.bake(obj, m.bake_scene.BakeRequest(mode="PC2", levels=LEVELS, out=str(tmp_path / "c")))
    assert len(bpy.data.objects) == n_obj and not (tmp_path / "c").exists()


def test_preview_rides_on_the_moving_surface(env):
    """Scrubbing the timeline shows each frame's wrinkles on that frame's evaluated base."""
    bpy, m, deform, pc2, state = env
    obj = _cloth(bpy)
    _keyframes(bpy, obj)
    _bend(obj)
    obj.cwf.deforming = True
    _solve(bpy, obj)
    bpy.context.view_layer.objects.active = obj
    extents = {}
    for f in ANIM:
        bpy.context.scene.frame_set(f)
        assert bpy.ops.cwf.preview_update() == {"FINISHED"}
        prev = obj.cwf.preview_object
        co = np.empty(3 * len(prev.data.vertices), dtype=np.float32)
        prev.data.vertices.foreach_get("co", co)
        extents[f] = float(np.ptp(co.reshape(-1, 3)[:, 2]))
    # flat plane with 0.03 wrinkles at the start, twisted by 120 degrees at the end
    assert extents[ANIM[0]] < 0.1 and extents[ANIM[1]] > 0.3, extents


# --------------------------------------------------------------------------- keyframes from the cloth (issue 21)
def _falling_sheet(bpy, n: int = 24, frames: int = 40, *, bake: bool = True, name: str = "Sheet"):
    return falling_sheet(bpy, n, frames, bake=bake, name=name)


def _sleeve(bpy, frames: int = 30, *, name: str = "Sleeve"):
    """A tube of quads skinned to a two-bone armature whose elbow bends 100 degrees, with a Cloth
    on top held to the skinned shape (pin weight 1 at the ends, 0.3 between; no gravity)."""
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, frames
    nu, nv = 24, 33
    th = 2 * np.pi * np.arange(nu) / nu
    xs = np.linspace(-1.0, 1.0, nv)
    V = np.stack([np.repeat(xs, nu), np.tile(0.25 * np.cos(th), nv), np.tile(0.25 * np.sin(th), nv)], axis=1)
    i, j = np.meshgrid(np.arange(nu), np.arange(nv - 1))
    a, b = (j * nu + i).ravel(), (j * nu + (i + 1) % nu).ravel()
    me = bpy.data.meshes.new(name)
    me.from_pydata(V.tolist(), [], np.stack([a, b, b + nu, a + nu], axis=1).tolist())
    obj = bpy.data.objects.new(name, me)
    scene.collection.objects.link(obj)
    arm = bpy.data.armatures.new("Arm")
    rig = bpy.data.objects.new("Arm", arm)
    scene.collection.objects.link(rig)
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="EDIT")
    upper, fore = arm.edit_bones.new("upper"), arm.edit_bones.new("fore")
    upper.head, upper.tail, fore.head, fore.tail = (-1.2, 0, 0), (0, 0, 0), (0, 0, 0), (1.2, 0, 0)
    fore.parent, fore.use_connect = upper, True
    bpy.ops.object.mode_set(mode="OBJECT")
    t = np.clip((V[:, 0] + 0.15) / 0.3, 0.0, 1.0)
    w = t * t * (3 - 2 * t)  # a smooth blend over the elbow
    pin = np.maximum(np.clip((np.abs(V[:, 0]) - 0.5) / 0.3, 0.0, 1.0), 0.3)
    groups = {g: obj.vertex_groups.new(name=g) for g in ("upper", "fore", "pin")}
    for k in range(len(V)):  # a test fixture's few hundred vertices (vertex groups have no bulk setter)
        groups["upper"].add([k], float(1 - w[k]), "REPLACE")
        groups["fore"].add([k], float(w[k]), "REPLACE")
        groups["pin"].add([k], float(pin[k]), "REPLACE")
    obj.modifiers.new("Armature", "ARMATURE").object = rig
    cloth = obj.modifiers.new("Cloth", "CLOTH")
    cloth.settings.vertex_group_mass = "pin"
    cloth.settings.effector_weights.gravity = 0.0
    cloth.point_cache.frame_start, cloth.point_cache.frame_end = 1, frames
    bone = rig.pose.bones["fore"]
    bone.rotation_mode = "XYZ"
    for f, ang in ((1, 0.0), (frames, math.radians(100.0))):
        bone.rotation_euler = (0.0, 0.0, ang)
        bone.keyframe_insert("rotation_euler", frame=f)
    bake_simulation(bpy, obj, cloth)
    bpy.context.view_layer.objects.active = obj
    return obj


def _crests_across_compression(obj, frames, omegas, *, limit: float = 20.0, least: float = 0.05) -> dict:
    """Per scene frame: ``(share, n)`` of the ``n`` faces compressed by more than ``least`` whose
    wave vector (from the 1-form ``omegas[f]``) is within ``limit`` degrees of that frame's
    direction of compression, i.e. whose crests run within ``limit`` of perpendicular to it.
    Compression per mesh face (a quad's triangles together), as the generator measures it."""
    from complex_wrinkle_fields.cwf_addon import bridge, deform
    from complex_wrinkle_fields.solver.compression import compression_field, face_wave_vectors
    from complex_wrinkle_fields.solver.mesh import TriMesh

    snap = bridge.snapshot(obj)
    P = deform.sample_positions(obj, [float(f) for f in frames], require_motion=False)
    out = {}
    for f, V in zip(frames, P, strict=True):
        comp = compression_field(snap.mesh.V, V, snap.mesh.F, snap.tri_poly)
        sel = comp.compression > least
        k = face_wave_vectors(TriMesh(V, snap.mesh.F), omegas[f])[sel]
        cos = np.abs(np.sum(k * comp.direction[sel], axis=1)) / np.maximum(np.linalg.norm(k, axis=1), 1e-300)
        ok = np.degrees(np.arccos(np.clip(cos, 0.0, 1.0))) <= limit
        out[f] = (float(ok.mean()) if sel.any() else float("nan"), int(sel.sum()))
    return out


def _solved_omegas(m, obj, first: int, last: int) -> dict:
    src = m.bake_scene.load_solved(obj)
    return {first + i: om for i, (om, _) in enumerate(m.timeline.Timeline(src.segments, first, last))}


def _check_follows_the_compression(m, state, obj, kfs: list, first: int, last: int, what: str) -> None:
    from complex_wrinkle_fields.cwf_addon import bridge

    snap = bridge.snapshot(obj)
    keys = {k.frame: state.read_keyframe(obj, snap, k.uid).omega for k in kfs}
    at_keys = _crests_across_compression(obj, sorted(keys), keys)
    frames = list(range(first, last + 1))
    between = _crests_across_compression(obj, frames, _solved_omegas(m, obj, first, last))
    print(f"{what}: keyframes {at_keys}")
    print(f"{what}: solved frames " + " ".join(f"{f}:{s:.2f}/{n}" for f, (s, n) in between.items() if n))
    for f, (share, n) in at_keys.items():  # a keyframe without compression has no face to measure
        assert n == 0 or share >= 0.8, (what, "keyframe", f, share, n)
    for f, (share, n) in between.items():
        # frames with fewer than 10 compressed faces: a share of a handful says little; they count
        # in the share over all frames
        assert n < 10 or share >= 0.8, (what, "frame", f, share, n)
    pooled = sum(s * n for s, n in between.values() if n) / max(sum(n for _, n in between.values()), 1)
    print(f"{what}: over all frames {pooled:.3f} of {sum(n for _, n in between.values())} compressed faces")
    assert pooled >= 0.8
    # the measure can fail: the same keyframes' waves turned 90 degrees about the normal miss
    turned = {f: _turned(obj, f, om) for f, om in keys.items()}
    miss = _crests_across_compression(obj, sorted(turned), turned)
    print(f"{what}: keyframes turned 90 degrees {miss}")
    assert all(n == 0 or share < 0.2 for share, n in miss.values())


def _turned(obj, frame: int, omega: np.ndarray) -> np.ndarray:
    """``omega``'s waves turned 90 degrees about the normals of ``obj``'s surface at ``frame``."""
    from complex_wrinkle_fields.cwf_addon import bridge, deform
    from complex_wrinkle_fields.solver.compression import vertex_wave_vectors
    from complex_wrinkle_fields.solver.design import edge_omega_from_line_field
    from complex_wrinkle_fields.solver.mesh import TriMesh

    mesh = TriMesh(deform.sample_positions(obj, [float(frame)], require_motion=False)[0], bridge.snapshot(obj).mesh.F)
    k = vertex_wave_vectors(mesh, omega)
    return edge_omega_from_line_field(mesh, np.cross(mesh.vertex_normals, k), 1.0)


@pytest.fixture
def cloth_env(factory_scene, registered_extension):
    from complex_wrinkle_fields.cwf_addon import api, state

    return factory_scene, bake_modules(), api, state


def test_keyframes_from_a_falling_sheet_follow_its_compression(cloth_env):
    bpy, m, api, state = cloth_env
    obj = _falling_sheet(bpy)
    info: dict = {}
    kfs = api.keyframes_from_deformation(obj, every=10, auto_size=True, guide_frames=11, info=info)
    assert [k.frame for k in kfs] == [1, 11, 21, 31, 40] == info["frames"]
    assert info["empty"] == [1]  # the rest frame: no compression, a keyframe without wrinkles
    assert obj.cwf.deforming and state.read_solution(obj).z.shape[:2] == (4, 11)
    assert kfs[0].generated.empty and kfs[0].generated.direction_frame == 11
    assert max(info["max_compression"]) > 0.1
    _check_follows_the_compression(m, state, obj, kfs, 1, 40, "falling sheet")


def test_keyframes_from_a_sleeve_on_a_bending_armature_follow_its_compression(cloth_env):
    bpy, m, api, state = cloth_env
    obj = _sleeve(bpy)
    kfs = api.keyframes_from_deformation(obj, every=10, auto_size=True, guide_frames=11)
    assert [k.frame for k in kfs] == [1, 11, 21, 30]
    _check_follows_the_compression(m, state, obj, kfs, 1, 30, "sleeve")


def _cwf_state(bpy, obj) -> tuple:
    """What a refused step must leave as it was: the CWF data, the settings, frame and modifiers."""
    from workflow_helpers import cwf_snapshot

    snap = cwf_snapshot(bpy, obj.name)
    gen = [(k.generated.direction, k.generated.frame, k.generated.rest) for k in obj.cwf.keyframes]
    return (repr(snap["keyframes"]), sorted(snap["attrs"]), obj.cwf.deforming, gen, bpy.context.scene.frame_current,
            [(md.name, md.show_viewport) for md in obj.modifiers])


def test_bad_input_is_refused_naming_the_problem_and_changes_nothing(cloth_env):
    bpy, m, api, state = cloth_env
    sheet = _falling_sheet(bpy, n=8, frames=20)
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=8, y_subdivisions=8, size=2.0)
    still = bpy.context.active_object
    still.name = "Still"
    cases = [
        # a mesh that does not deform: no compression anywhere
        (still, lambda: api.generate(still, direction="COMPRESSION", frame=1), api.DeformError,
         r"'Still' is not compressed at frame 1: no face is compressed by more than the threshold 2% \(the most "
         r"compressed face: 0.0%\)"),
        (still, lambda: api.keyframes_from_deformation(still, frames=(1, 20), every=5), api.DeformError,
         r"'Still' is not compressed on any of the frames 1\.\.20"),
        # a frame outside the cached simulation
        (sheet, lambda: api.keyframes_from_deformation(sheet, frames=(1, 30), every=10), api.DeformError,
         r"cloth cache of 'Cloth' on 'Sheet' covers scene frames 1\.\.20, shorter than the frame range 1\.\.30"),
        (sheet, lambda: api.generate(sheet, direction="COMPRESSION", frame=25), api.DeformError, r"covers scene frames 1\.\.20"),
        # settings outside their domain
        (sheet, lambda: api.generate(sheet, direction="COMPRESSION", frame=10, threshold=1.5), api.SettingError,
         r"Compression Threshold \(compression_threshold\) must be a finite number in 0\.\.0\.95, got 1\.5"),
        (sheet, lambda: api.keyframes_from_deformation(sheet, every=0), api.SettingError,
         r"Every \(keyframe_every\) must be an integer >= 1, got 0"),
        (sheet, lambda: api.keyframes_from_deformation(sheet, smoothing=0.0), api.SettingError, r"compression_smoothing"),
        (sheet, lambda: api.generate(sheet, direction="COMPRESSION", frame=10, rest="Nothing"), api.SettingError,
         r"Rest \(rest\) must be 'MESH', a scene frame or a mesh object: there is no object named 'Nothing'"),
        (sheet, lambda: api.keyframes_from_deformation(sheet, frames=(5, 5)), api.SettingError, r"frames 5\.\.5 give one keyframe"),
    ]
    for obj, call, error, message in cases:
        before = _cwf_state(bpy, obj)
        with pytest.raises(error, match=message):
            call()
        assert _cwf_state(bpy, obj) == before, message


def test_rest_shapes_with_other_vertices_or_degenerate_faces_are_refused(cloth_env):
    bpy, m, api, state = cloth_env
    sheet = _falling_sheet(bpy, n=8, frames=20)
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=7, y_subdivisions=8, size=2.0)
    fewer = bpy.context.active_object
    fewer.name = "Fewer"
    other = sheet.copy()
    other.data = sheet.data.copy()
    other.modifiers.clear()
    other.name = "Reordered"
    bpy.context.scene.collection.objects.link(other)
    flat = sheet.copy()
    flat.data = sheet.data.copy()
    flat.modifiers.clear()
    flat.name = "Collapsed"
    bpy.context.scene.collection.objects.link(flat)
    p = flat.data.polygons[5]
    v = [flat.data.vertices[i] for i in p.vertices]
    for x in v[1:]:  # face 5 collapsed onto its first corner... and its edges with it
        x.co = v[0].co + (x.co - v[0].co) * 1e-5
    # the same vertices, another order: two vertices' indices swapped in every face using them
    me = other.data
    cv = np.empty(len(me.loops), dtype=np.int64)
    me.loops.foreach_get("vertex_index", cv)
    swap = {10: 11, 11: 10}
    me2 = bpy.data.meshes.new("Reordered")
    co = np.array([vv.co[:] for vv in me.vertices])
    co[[10, 11]] = co[[11, 10]]
    faces = [[swap.get(i, i) for i in pp.vertices] for pp in me.polygons]
    me2.from_pydata(co.tolist(), [], faces)
    other.data = me2
    cases = [
        ("Fewer", r"The mesh of 'Fewer' cannot be the rest shape of 'Sheet': it has 72 vertices, 'Sheet' has 81"),
        ("Reordered", r"The mesh of 'Reordered' cannot be the rest shape of 'Sheet': its faces use the vertices in "
                      r"another order \(first difference: face \d+\)"),
        ("Collapsed", r"Face 5 of 'Sheet' is degenerate in the rest shape \(the mesh of 'Collapsed'\): area .*Mesh > "
                      r"Clean Up > Degenerate Dissolve"),
    ]
    for rest, message in cases:
        before = _cwf_state(bpy, sheet)
        with pytest.raises(api.MeshError, match=message):
            api.generate(sheet, direction="COMPRESSION", frame=15, rest=rest)
        with pytest.raises(api.MeshError, match=message):
            api.keyframes_from_deformation(sheet, rest=bpy.data.objects[rest], solve=False)
        assert _cwf_state(bpy, sheet) == before, rest
    # a rest frame works (here the first, the cloth's own rest), and another mesh with the same
    # vertices too (the sheet's own mesh, copied)
    flat.data = sheet.data.copy()
    a = api.generate(sheet, direction="COMPRESSION", frame=15, rest=1, info=(info := {}))
    assert a.generated.rest == "FRAME" and a.generated.rest_frame == 1 and info["deforming_set"]
    from complex_wrinkle_fields.cwf_addon import bridge

    key_frame = state.read_keyframe(sheet, bridge.snapshot(sheet), a.uid)
    b = api.generate(sheet, direction="COMPRESSION", frame=15, rest=flat, replace=True)
    assert b.generated.rest == "OBJECT" and b.generated.rest_object == "Collapsed"
    key_obj = state.read_keyframe(sheet, bridge.snapshot(sheet), b.uid)
    assert np.allclose(key_frame.amp, key_obj.amp, atol=1e-6)  # frame 1 of a cloth is its rest mesh


def test_an_unbaked_cloth_is_refused_with_how_to_bake_it(cloth_env):
    bpy, m, api, state = cloth_env
    sheet = _falling_sheet(bpy, n=8, frames=20, bake=False)
    before = _cwf_state(bpy, sheet)
    how = (r"The cloth simulation 'Cloth' of 'Sheet' is not baked: reading frame 1\.\.20 would need a re-simulation "
           r"from frame 1 .*Physics Properties > Cloth > Cache > Bake .*bpy\.ops\.ptcache\.bake\(bake=True\)")
    with pytest.raises(api.DeformError, match=how):
        api.keyframes_from_deformation(sheet, every=10)
    with pytest.raises(api.DeformError, match=r"not baked: reading frame 12 would need a re-simulation"):
        api.generate(sheet, direction="COMPRESSION", frame=12)
    assert _cwf_state(bpy, sheet) == before
    bake_simulation(bpy, sheet, sheet.modifiers["Cloth"])
    assert api.generate(sheet, direction="COMPRESSION", frame=12).frame == 12


def _keyframe_data(state, obj) -> dict:
    from complex_wrinkle_fields.cwf_addon import bridge

    snap = bridge.snapshot(obj)
    return {k.frame: state.read_keyframe(obj, snap, k.uid) for k in obj.cwf.keyframes}


def _record(kf) -> tuple:
    g = kf.generated
    return (g.direction, g.frame, g.rest, g.rest_frame, g.rest_object, round(g.wavelength, 6), round(g.amplitude, 6),
            g.auto_size, round(g.threshold, 6), round(g.gain, 6), round(g.smoothing, 6), g.empty, g.direction_frame)


def test_cloth_keyframes_are_ordinary_keyframes_and_keep_their_source(cloth_env, tmp_path):
    bpy, m, api, state = cloth_env
    obj = _falling_sheet(bpy, n=12, frames=30)
    kfs = api.keyframes_from_deformation(obj, every=10, wavelength=0.4, amplitude=0.02, threshold=0.01, gain=5.0,
                                         smoothing=0.1, solve=False)
    assert [k.name for k in kfs] == ["Cloth @1", "Cloth @11", "Cloth @21", "Cloth @30"]
    assert _record(kfs[1]) == ("COMPRESSION", 11, "MESH", 0, "", 0.4, 0.02, False, 0.01, 5.0, 0.1, False, 0)
    assert kfs[0].generated.empty and kfs[0].generated.direction_frame == 11
    data = _keyframe_data(state, obj)
    assert (data[1].amp == 0).all() and np.array_equal(data[1].omega, data[11].omega.astype(np.float32))
    # refused on frames that have keyframes, unless replace (generated keyframes only)
    with pytest.raises(api.KeyframeError, match=r"already has keyframes at frames 1, 11, 21, 30"):
        api.keyframes_from_deformation(obj, every=10, solve=False)
    # regenerate one from its record: the same data, to the float32 of the record's settings and
    # of the stored neighbour it agrees in sign with (the run used its float64 1-form)
    i21 = next(i for i, k in enumerate(obj.cwf.keyframes) if k.frame == 21)
    g = obj.cwf.keyframes[i21].generated
    api.generate(obj, direction="COMPRESSION", frame=21, replace=True, wavelength=g.wavelength, amplitude=g.amplitude,
                 threshold=g.threshold, gain=g.gain, smoothing=g.smoothing)
    again = _keyframe_data(state, obj)
    for f in data:
        assert np.allclose(again[f].omega, data[f].omega, rtol=1e-5, atol=1e-6), f
        assert np.allclose(again[f].z, data[f].z, rtol=1e-4, atol=1e-7), f
    # a patch and an edit on it, like any keyframe
    api.add_patch(obj, faces=np.arange(10), rotate_deg=45.0, keyframe=i21)
    edited = api.edit(obj, frame=25, keyframe=i21)
    assert edited.source_uid == obj.cwf.keyframes[i21].uid and edited.generated.direction == ""
    with pytest.raises(api.KeyframeError, match=r"^'[^']+': the keyframe at frame 25 is edited \(Create Edited Keyframe\): remove it first"):
        api.keyframes_from_deformation(obj, frames=(5, 25), every=10, replace=True, solve=False)
    api.remove_keyframe(obj, next(i for i, k in enumerate(obj.cwf.keyframes) if k.frame == 25))
    # replaced: the generated ones on those frames keep their patches
    api.keyframes_from_deformation(obj, every=10, threshold=0.02, replace=True, solve=False)
    kf21 = next(k for k in obj.cwf.keyframes if k.frame == 21)
    assert len(kf21.patches) == 1 and kf21.generated.threshold == pytest.approx(0.02)
    # saved and reloaded: keyframes, data and records
    records = {k.frame: _record(k) for k in obj.cwf.keyframes}
    data = _keyframe_data(state, obj)
    path = tmp_path / "cloth.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.open_mainfile(filepath=str(path))
    obj = bpy.data.objects["Sheet"]
    assert {k.frame: _record(k) for k in obj.cwf.keyframes} == records and obj.cwf.deforming
    back = _keyframe_data(state, obj)
    for f in data:
        assert np.array_equal(back[f].omega, data[f].omega) and np.array_equal(back[f].amp, data[f].amp), f
    assert obj.modifiers["Cloth"].point_cache.is_baked  # the baked simulation is saved with it
    api.remove_keyframe(obj, 0)
    assert [k.frame for k in obj.cwf.keyframes] == [11, 21, 30]
    # of a run of frames without compression one keeps a keyframe: at the start the last, else the first
    e = [True, True, False, True, True, False, True]
    assert api._lone_empties([1, 6, 11, 16, 21, 26, 31], e, {}) == {1, 21}
    assert api._lone_empties([1, 6, 11, 16, 21, 26, 31], e, {1: 0}) == {21}  # a keyframe to replace stays


def test_undo_after_each_cloth_step(cloth_env):
    bpy, m, api, state = cloth_env
    from workflow_helpers import assert_same, cwf_snapshot

    obj = _falling_sheet(bpy, n=10, frames=20)
    name = obj.name
    bpy.ops.ed.undo_push(message="baked sheet")

    def records():
        return [_record(k) for k in bpy.data.objects[name].cwf.keyframes]

    steps = [
        ("keyframes_from_cloth", lambda: bpy.ops.cwf.keyframes_from_cloth(every=10, solve=False, auto_size=True)),
        ("regenerate", lambda: bpy.ops.cwf.generate(direction="COMPRESSION", frame=11, replace=True, auto_size=True,
                                                    compression_gain=4.0)),
        ("solve", lambda: bpy.ops.cwf.solve(frames=5)),
        ("keyframe_remove", lambda: bpy.ops.cwf.keyframe_remove()),
    ]
    for label, run in steps:
        bpy.context.view_layer.objects.active = bpy.data.objects[name]
        before, rec_before = cwf_snapshot(bpy, name), records()
        assert run() == {"FINISHED"}, label
        bpy.ops.ed.undo_push(message=label)
        after, rec_after = cwf_snapshot(bpy, name), records()
        changed = rec_after != rec_before
        try:
            assert_same(before, after)
        except AssertionError:
            changed = True
        assert changed, label  # the step changed something (else its undo check proves nothing)
        assert bpy.ops.ed.undo() == {"FINISHED"}, label
        assert_same(before, cwf_snapshot(bpy, name))
        assert records() == rec_before, label
        assert bpy.ops.ed.redo() == {"FINISHED"}, label
        assert_same(after, cwf_snapshot(bpy, name))
        assert records() == rec_after, label
    assert records()[0][0] == "COMPRESSION"


class _Layout:
    """Records what a panel draws: property names and operator ids."""

    def __init__(self, root=None) -> None:
        self.root = root or self
        if root is None:
            self.props, self.ops, self.calls = [], [], []

    def __getattr__(self, name: str):
        if name in ("row", "column", "box", "split"):
            return lambda *a, **k: _Layout(self.root)
        return lambda *a, **k: None

    def __setattr__(self, name: str, value) -> None:
        object.__setattr__(self, name, value)

    def prop(self, data, name: str, **_) -> None:
        self.root.props.append(name)

    def prop_search(self, data, name: str, *a, **_) -> None:
        self.root.props.append(name)

    def operator(self, idname: str, **kw):
        self.root.ops.append(idname)
        import types

        props = types.SimpleNamespace()
        self.root.calls.append((idname, kw, props))
        return props


def test_the_panel_regenerates_from_the_cloth_over_generated_keyframes(cloth_env):
    """Generate tried on a frame of the shot, then Keyframes from Cloth: the button reads
    Regenerate from Cloth and replaces that keyframe (a plain click was refused, with a message
    about ``replace=True`` the panel did not offer: found in the real-UI cloth session); an edited
    keyframe on one of its frames is not replaced and the click is refused, naming it."""
    bpy, m, api, state = cloth_env
    import types

    from complex_wrinkle_fields.ui import panels

    obj = _falling_sheet(bpy, n=10, frames=20)
    g = bpy.context.scene.cwf_generate
    g.direction, g.keyframe_every = "COMPRESSION", 10  # frames 1, 11, 20
    ctx = types.SimpleNamespace(active_object=obj, scene=bpy.context.scene, window_manager=bpy.context.window_manager)

    def button():
        layout = _Layout()
        panels.CWF_PT_generate.draw(types.SimpleNamespace(layout=layout), ctx)
        (call,) = [c for c in layout.calls if c[0] == "cwf.keyframes_from_cloth"]
        return call[1]["text"], getattr(call[2], "replace", None)

    assert button() == ("Keyframes from Cloth", False)
    bpy.context.view_layer.objects.active = obj
    bpy.context.scene.frame_set(11)
    assert bpy.ops.cwf.generate(direction="COMPRESSION") == {"FINISHED"}
    uid = obj.cwf.keyframes[0].uid
    assert button() == ("Regenerate from Cloth", True)
    g.keyframe_every = 4  # frames 1, 5, 9, 13, 17, 20: the keyframe at 11 is not on them
    assert button() == ("Keyframes from Cloth", False)
    g.keyframe_every = 10
    with pytest.raises(RuntimeError, match="already has a keyframe at frame 11: remove it, replace it"):
        bpy.ops.cwf.keyframes_from_cloth(solve=False)  # what the old button did
    assert bpy.ops.cwf.keyframes_from_cloth(solve=False, replace=True) == {"FINISHED"}  # the new one
    assert sorted((k.frame, k.uid == uid) for k in obj.cwf.keyframes) == [(1, False), (11, True), (20, False)]
    assert all(k.generated.direction == "COMPRESSION" for k in obj.cwf.keyframes)
    assert button() == ("Regenerate from Cloth", True)
    # an edited keyframe on a frame of the run: not listed, and the click is refused, naming it
    obj.cwf.active_keyframe = next(i for i, k in enumerate(obj.cwf.keyframes) if k.frame == 20)
    assert bpy.ops.cwf.keyframe_remove() == {"FINISHED"}
    src = next(i for i, k in enumerate(obj.cwf.keyframes) if k.frame == 11)  # (the one at 1 has no wrinkles)
    obj.cwf.active_keyframe = src
    obj.cwf.keyframes[src].edit_freq_scale = 1.5
    assert bpy.ops.cwf.edit_keyframe(frame=20) == {"FINISHED"}
    from complex_wrinkle_fields.cwf_addon import hints

    assert [k.frame for k in obj.cwf.keyframes if k.source_uid >= 0] == [20]
    assert hints.cloth_frames_taken(obj, 10) == [1, 11]
    before = sorted((k.frame, k.uid) for k in obj.cwf.keyframes)
    with pytest.raises(RuntimeError, match="the keyframe at frame 20 is edited .*: remove it first"):
        bpy.ops.cwf.keyframes_from_cloth(solve=False, replace=True)
    assert sorted((k.frame, k.uid) for k in obj.cwf.keyframes) == before


def test_operators_and_the_generate_panel(cloth_env):
    bpy, m, api, state = cloth_env
    import types

    from complex_wrinkle_fields.ui import panels

    obj = _falling_sheet(bpy, n=10, frames=20)
    g = bpy.context.scene.cwf_generate
    ctx = types.SimpleNamespace(active_object=obj, scene=bpy.context.scene, window_manager=bpy.context.window_manager)
    layout = _Layout()
    panels.CWF_PT_generate.draw(types.SimpleNamespace(layout=layout), ctx)
    assert "rest" not in layout.props and "cwf.keyframes_from_cloth" not in layout.ops
    g.direction, g.rest = "COMPRESSION", "FRAME"
    layout = _Layout()
    panels.CWF_PT_generate.draw(types.SimpleNamespace(layout=layout), ctx)
    for p in ("rest", "rest_frame", "compression_threshold", "compression_gain", "compression_smoothing", "keyframe_every"):
        assert p in layout.props, p
    assert layout.ops == ["cwf.generate", "cwf.keyframes_from_cloth"]
    g.rest = "OBJECT"
    layout = _Layout()
    panels.CWF_PT_generate.draw(types.SimpleNamespace(layout=layout), ctx)
    assert "rest_object" in layout.props
    # the operators' invoke (a window's click; headless Blender calls execute) copies the panel's
    # settings: each remembered name is a setting of both
    from complex_wrinkle_fields.operators import cloth, generate

    ops = {"generate": bpy.ops.cwf.generate.get_rna_type(), "cloth": bpy.ops.cwf.keyframes_from_cloth.get_rna_type()}
    for name in generate.REMEMBERED:
        assert name in ops["generate"].properties and hasattr(g, name), name
    for name, panel in cloth.REMEMBERED.items():
        assert name in ops["cloth"].properties and hasattr(g, panel), name
    # Generate: a Compression keyframe from frame 1's shape
    bpy.context.view_layer.objects.active = obj
    bpy.context.scene.frame_set(15)
    assert bpy.ops.cwf.generate(direction="COMPRESSION", rest="FRAME", rest_frame=1, compression_gain=4.0) == {"FINISHED"}
    kf = obj.cwf.keyframes[0]
    assert (kf.frame, kf.generated.direction, kf.generated.rest, kf.generated.gain) == (15, "COMPRESSION", "FRAME", 4.0)
    # Keyframes from Cloth every 5 frames; headless, the solve blocks
    assert bpy.ops.cwf.keyframes_from_cloth(every=5, compression_gain=4.0, replace=True, guide_frames=6) == {"FINISHED"}
    # frames 1 and 6 have no compression: a keyframe without wrinkles on 6 only (they fade in from there)
    assert sorted(k.frame for k in obj.cwf.keyframes) == [6, 11, 15, 16, 20]  # 15 was there already
    assert [k.generated.empty for k in sorted(obj.cwf.keyframes, key=lambda k: k.frame)] == [True] + [False] * 4
    assert all(k.generated.gain == pytest.approx(4.0) for k in obj.cwf.keyframes)
    sol = state.read_solution(obj)
    assert sol is not None and sol.z.shape[:2] == (4, 6) and obj.cwf.solve_current
    # an error is reported, nothing changes
    before = _cwf_state(bpy, obj)
    with pytest.raises(RuntimeError, match=r"Rest: Object needs a Rest Object"):
        bpy.ops.cwf.keyframes_from_cloth(rest="OBJECT", replace=True)
    with pytest.raises(RuntimeError, match=r"covers scene frames 1\.\.20, shorter than the frame range 1\.\.25"):
        bpy.ops.cwf.keyframes_from_cloth(use_simulation_range=False, frame_start=1, frame_end=25, replace=True)
    assert _cwf_state(bpy, obj) == before


def test_command_line_makes_keyframes_from_the_cloth(cloth_env, tmp_path):
    bpy, m, api, state = cloth_env
    import subprocess
    import sys

    cli = Path(__file__).resolve().parents[2] / "cwf_cli.py"
    _falling_sheet(bpy, n=8, frames=20)
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=6, y_subdivisions=6, size=2.0)
    bpy.context.active_object.name = "Still"
    blend, out = tmp_path / "sheet.blend", tmp_path / "keys.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))

    def run(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, str(cli), "--blend", str(blend), *args], capture_output=True, text=True,
                              timeout=300)

    r = run("--object", "Sheet", "--keyframes-every", "10", "--frames", "1-20", "--auto-size", "--guide-frames", "5",
            "--compression-gain", "5", "--mode", "none", "--save", str(out))
    assert r.returncode == 0, r.stderr[-2000:]
    assert "cwf: 3 compression keyframes at frames 1, 11, 20; frame 1 without compression (no wrinkles there)\n" in r.stdout
    assert "cwf: solved in" in r.stdout
    bpy.ops.wm.open_mainfile(filepath=str(out))
    obj = bpy.data.objects["Sheet"]
    assert [(k.frame, k.generated.direction, k.generated.gain) for k in obj.cwf.keyframes] == [
        (1, "COMPRESSION", 5.0), (11, "COMPRESSION", 5.0), (20, "COMPRESSION", 5.0)]
    assert state.read_solution(obj).z.shape[:2] == (2, 5)
    for args, message in [
        (("--object", "Still", "--generate", "--direction", "compression", "--key-frame", "3", "--mode", "none"),
         "cwf: error: 'Still' is not compressed at frame 3"),
        (("--object", "Sheet", "--keyframes-every", "10", "--compression-threshold", "2", "--mode", "none"),
         r"cwf: error: Compression Threshold (compression_threshold) must be a finite number in 0..0.95, got 2.0"),
        (("--object", "Sheet", "--keyframes-every", "10", "--generate", "--mode", "none"),
         "cwf: error: --keyframes-every makes all the keyframes: give it or --generate, not both"),
        (("--object", "Sheet", "--keyframes-every", "10", "--rest", "Still", "--mode", "none"),
         "cwf: error: The mesh of 'Still' cannot be the rest shape of 'Sheet': it has 49 vertices, 'Sheet' has 81"),
    ]:
        r = run(*args)
        assert r.returncode == 1 and message in r.stderr, (args, r.stderr[-1500:])


def _pinned_cloth(bpy, n: int = 14):
    """A quad sheet (its own UVs) hanging from two pinned corners under a live Cloth modifier."""
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=n, y_subdivisions=n, size=2.0, rotation=(math.pi / 2, 0, 0))
    obj = bpy.context.active_object
    obj.name = "Sheet"
    obj.data.shade_smooth()  # cloth is shaded smooth (flat faces: apply the maps with displacement="BUMP")
    co = np.array([v.co[:] for v in obj.data.vertices])
    top = co[:, 1] > 0.99  # object space: the grid's +y edge, up after the rotation
    pins = np.flatnonzero(top & (np.abs(co[:, 0]) > 0.99))
    group = obj.vertex_groups.new(name="Pin")
    group.add(pins.tolist(), 1.0, "REPLACE")
    mod = obj.modifiers.new("Cloth", "CLOTH")
    mod.settings.vertex_group_mass = "Pin"
    mod.settings.quality = 4
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = ANIM
    mod.point_cache.frame_start, mod.point_cache.frame_end = ANIM
    obj.cwf.frames_per_segment = KEYS[1] - KEYS[0] + 1
    return obj


def test_maps_ride_on_the_live_cloth_modifier(env, tmp_path):
    """The maps baked on a deforming base, in its tangent frames of every frame: turned back with
    the frames of the *live* Cloth modifier's mesh, the normal map gives the wrinkled normals of the
    PC2 bake of the same frames; and a Cycles render with the maps on the live cloth looks like the
    PC2 bake's render (the image differences printed)."""
    bpy, m, deform, pc2, state = env
    from _maps_helpers import angles_deg, corner_frames_at_fine_corners, decode_normals, tangent_to_object
    from complex_wrinkle_fields.cwf_addon import api
    from complex_wrinkle_fields.pipeline.maps.raster import sample_bilinear
    from complex_wrinkle_fields.pipeline.maps.uv import fine_corner_uvs
    from complex_wrinkle_fields.pipeline.maps.writers import read_png
    from complex_wrinkle_fields.solver.upsample import Upsampler, vertex_normals

    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "cloth.blend"))
    obj = _pinned_cloth(bpy)
    _keyframes(bpy, obj)
    obj.cwf.deforming = True
    _solve(bpy, obj)
    cache = api.bake(obj, mode="PC2", levels=LEVELS, frames=ANIM, out="//cache")
    _h, P = pc2.read_pc2(bpy.path.abspath(cache.files[0]))
    # the PC2 bake's renders first: the map bake replaces it (one bake per object)
    cam = api.add_camera_and_light(cache.object)
    assert cam is not None
    kw = {"engine": "CYCLES", "resolution": (200, 150), "samples": 8}
    a = api.render([8, ANIM[1]], out=str(tmp_path / "pc2"), **kw)
    res = api.bake(obj, mode="MAPS", resolution=512, levels=LEVELS, frames=ANIM, out="//maps")
    assert (res.object, res.frame_start, res.frame_end) == (obj, ANIM[0], ANIM[1])
    assert m.bake_scene.find_result(obj) is None and not obj.hide_render  # the maps are on the live cloth
    src = m.bake_scene.load_solved(obj)
    up = Upsampler(src.V, src.F, LEVELS)
    me = obj.data
    me.calc_loop_triangles()
    loops = np.array([lt.loops[:] for lt in me.loop_triangles])
    uv = np.array([d.uv[:] for d in me.uv_layers.active.data])[loops]
    fuv = fine_corner_uvs(uv, LEVELS).reshape(-1, 2)
    vert = up.faces.ravel()
    inside = np.all((fuv > 0.02) & (fuv < 0.98), axis=1)
    obj.hide_viewport = False
    worst = []
    for f in (ANIM[0], 8, ANIM[1]):
        bpy.context.scene.frame_set(f)
        ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        live = ev.to_mesh()  # the live Cloth modifier's mesh of this frame
        try:
            live.calc_tangents(uvmap=live.uv_layers.active.name)
            T = np.array([lp.tangent[:] for lp in live.loops])[loops]
            S = np.array([lp.bitangent_sign for lp in live.loops])[loops]
            N = np.array([c.vector[:] for c in live.corner_normals])[loops]
        finally:
            ev.to_mesh_clear()
        t, s, n = corner_frames_at_fine_corners(T, S, N, LEVELS)
        C = read_png(tmp_path / "maps" / f"Sheet_normal.{f:04d}.png")
        got = tangent_to_object(sample_bilinear(decode_normals(C, 8), fuv), t, s, n)
        want = vertex_normals(np.asarray(P[f - ANIM[0]], dtype=np.float64), up.faces)[vert]
        worst.append(float(np.median(angles_deg(got[inside], want[inside]))))
    print("cloth: median angle between the maps on the live cloth and the PC2 normals (deg):", worst)
    assert max(worst) < 2.0
    # renders: the maps on the live cloth against the PC2 bake's
    api.apply_maps(obj)
    b = api.render([8, ANIM[1]], out=str(tmp_path / "maps_r"), **kw)
    img = [[read_png(p)[..., :3].astype(float) / 255 for p in ps] for ps in (a, b)]
    diff = [float(np.abs(x - y).mean()) for x, y in zip(img[0], img[1], strict=True)]
    moved = float(np.abs(img[1][0] - img[1][1]).mean())
    print(f"cloth renders: mean |maps - pc2| {diff}, maps frame 8 vs {ANIM[1]}: {moved:.4f}")
    assert max(diff) < 0.5 * moved
