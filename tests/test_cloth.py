"""Wrinkles on an animated cloth under headless bpy (issue 7), through the add-on's operators.

A triangulated plane twisted over time by a Simple Deform modifier with an animated angle: two
keyframes in the middle of the animation, solve on the evaluated shape, PC2 bake over the whole
animation; at every frame the wrinkle offset is normal to that frame's base surface.  A plane
moved rigidly over time by a Mesh Cache gives the static result moved rigidly.  Bad input
(changing topology, short cache, no animation) is refused with the scene unchanged.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from _bake_helpers import bake_modules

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
    res = m.bake_scene.bake(obj, mode="PC2", levels=LEVELS, frames=ANIM, out=str(tmp_path / "cache"))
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
    res2 = m.bake_scene.bake(obj, mode="PC2", levels=LEVELS, frames=ANIM, out=str(tmp_path / "cache2"), offset_only=True)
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
    rs = m.bake_scene.bake(static, mode="PC2", levels=LEVELS, frames=ANIM, out=str(tmp_path / "s"), hide_source=False)
    rm = m.bake_scene.bake(moving, mode="PC2", levels=LEVELS, frames=ANIM, out=str(tmp_path / "m"), hide_source=False)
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


def test_topology_change_is_refused_naming_the_frame(env):
    bpy, m, deform, pc2, state = env
    obj = _cloth(bpy)
    _keyframes(bpy, obj)
    _bend(obj)
    mod = obj.modifiers.new("Sub", "SUBSURF")
    mod.levels = 0
    obj.keyframe_insert('modifiers["Sub"].levels', frame=1)
    mod.levels = 1
    obj.keyframe_insert('modifiers["Sub"].levels', frame=7)
    mod.levels = 0
    obj.cwf.deforming = True
    _refused(bpy, obj, state, r"at frame 4 has 361 vertices .* topology must stay fixed .*'Sub'")  # levels rounds to 1 at 4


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
        m.bake_scene.bake(obj, mode="PC2", levels=LEVELS, out=str(tmp_path / "c"))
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
    from complex_wrinkle_fields.cwf_addon import api, maps
    from complex_wrinkle_fields.pipeline.maps import MapSpec
    from complex_wrinkle_fields.pipeline.maps.raster import sample_bilinear
    from complex_wrinkle_fields.pipeline.maps.uv import fine_corner_uvs
    from complex_wrinkle_fields.pipeline.maps.writers import read_png
    from complex_wrinkle_fields.solver.upsample import Upsampler, vertex_normals

    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "cloth.blend"))
    obj = _pinned_cloth(bpy)
    _keyframes(bpy, obj)
    obj.cwf.deforming = True
    _solve(bpy, obj)
    res = maps.bake_maps(obj, MapSpec(resolution=512), levels=LEVELS, frames=ANIM, out="//maps")
    assert res.frame_start == ANIM[0] and res.frame_end == ANIM[1]
    cache = api.bake(obj, mode="PC2", levels=LEVELS, frames=ANIM, out="//cache")
    _h, P = pc2.read_pc2(bpy.path.abspath(cache.files[0]))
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
    # renders: the PC2 bake, then the maps on the live cloth (source shown, bake hidden)
    cam = api.add_camera_and_light(cache.object)
    assert cam is not None
    kw = {"engine": "CYCLES", "resolution": (200, 150), "samples": 8}
    a = api.render([8, ANIM[1]], out=str(tmp_path / "pc2"), **kw)
    cache.object.hide_render = True
    obj.hide_render = False
    api.apply_maps(obj)
    b = api.render([8, ANIM[1]], out=str(tmp_path / "maps_r"), **kw)
    img = [[read_png(p)[..., :3].astype(float) / 255 for p in ps] for ps in (a, b)]
    diff = [float(np.abs(x - y).mean()) for x, y in zip(img[0], img[1], strict=True)]
    moved = float(np.abs(img[1][0] - img[1][1]).mean())
    print(f"cloth renders: mean |maps - pc2| {diff}, maps frame 8 vs {ANIM[1]}: {moved:.4f}")
    assert max(diff) < 0.5 * moved
