"""cwf_addon.maps: the wrinkle maps of a solved object against its PC2 bake, in Blender's own frames.

Issue 20's accuracy checks on the demo's icosphere unwrapped with Smart UV Project (seams
included) and on a quad sheet with hand-made UVs: the height map sampled bilinearly at the fine
mesh's corner UVs reproduces the PC2 bake's displacement of the same frames and levels (2% of the
amplitude, RMS, at 2048 x 2048); the normal map, turned back to object space with Blender's own
tangent frames (``Mesh.calc_tangents``, read here independently of the module), the fine mesh's
normals (2 degrees, median, away from seams); a seam gets the same height from both sides (2%).
Then the Blender layer's refusals: no UV map, an unknown one, UVs outside 0..1, overlaps reported,
cancel and an unwritable folder leave the previous maps.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from _maps_helpers import (
    angles_deg,
    corner_frames_at_fine_corners,
    decode_normals,
    demo_ball,
    height_rms_in_amplitudes,
    quad_sheet,
    tangent_to_object,
)

LEVELS = 3


@pytest.fixture(scope="module")
def ball_blend(tmp_path_factory, extension):
    """The demo's ball, unwrapped and solved once, saved; each test opens a fresh copy."""
    import bpy
    from complex_wrinkle_fields.cwf_addon import api

    extension.register()
    try:
        bpy.ops.wm.read_factory_settings(use_empty=True)
        demo_ball(bpy, api)
        path = tmp_path_factory.mktemp("ball") / "ball.blend"
        bpy.ops.wm.save_as_mainfile(filepath=str(path))
    finally:
        extension.unregister()
    return path


@pytest.fixture
def ball(ball_blend, registered_extension, tmp_path):
    import bpy

    bpy.ops.wm.open_mainfile(filepath=str(ball_blend))
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "shot.blend"))  # '//' paths land in this test's folder
    return bpy.data.objects["Ball"]


def _blender_frames(bpy, me, uv_name):
    """Blender's own MikkTSpace frames per loop triangle corner (``calc_tangents``)."""
    me.calc_loop_triangles()
    loops = np.empty(len(me.loop_triangles) * 3, dtype=np.int64)
    me.loop_triangles.foreach_get("loops", loops)
    loops = loops.reshape(-1, 3)
    me.calc_tangents(uvmap=uv_name)
    nL = len(me.loops)
    T, S, N = np.empty(nL * 3), np.empty(nL), np.empty(nL * 3)
    me.loops.foreach_get("tangent", T)
    me.loops.foreach_get("bitangent_sign", S)
    me.corner_normals.foreach_get("vector", N)
    uv = np.empty(nL * 2)
    me.uv_layers[uv_name].data.foreach_get("uv", uv)
    me.free_tangents()
    return loops, T.reshape(-1, 3)[loops], S[loops], N.reshape(-1, 3)[loops], uv.reshape(-1, 2)[loops]


def _against_pc2(bpy, obj, tmp_path, frames, resolution=2048):
    """Bake maps and a PC2 of the same frames and levels; the three accuracy figures per frame."""
    from complex_wrinkle_fields.cwf_addon import api, bridge, maps
    from complex_wrinkle_fields.pipeline import pc2
    from complex_wrinkle_fields.pipeline.maps import MapSpec
    from complex_wrinkle_fields.pipeline.maps.raster import rasterise, sample_bilinear
    from complex_wrinkle_fields.pipeline.maps.uv import fine_corner_uvs
    from complex_wrinkle_fields.pipeline.maps.writers import read_exr, read_png
    from complex_wrinkle_fields.solver import Upsampler
    from complex_wrinkle_fields.solver.upsample import vertex_normals
    from scipy import ndimage

    me = obj.data
    uv_name = me.uv_layers.active.name
    snap = bridge.snapshot(obj)
    loops, T, S, N, base_uv = _blender_frames(bpy, me, uv_name)
    res = maps.bake_maps(obj, MapSpec(resolution=resolution), levels=LEVELS, frames=frames, out=str(tmp_path / "maps"))
    cache = api.bake(obj, mode="PC2", levels=LEVELS, frames=frames, out=str(tmp_path / "cache"))
    _hdr, P = pc2.read_pc2(bpy.path.abspath(cache.files[0]))
    up = Upsampler(snap.mesh.V, snap.mesh.F, LEVELS)
    X, n0 = up.positions, up.normals
    fuv = fine_corner_uvs(base_uv, LEVELS).reshape(-1, 2)
    vert = up.faces.ravel()
    inner = ndimage.distance_transform_edt(rasterise(fine_corner_uvs(base_uv, LEVELS), resolution).mask())
    px = np.clip((fuv * resolution).astype(int), 0, resolution - 1)
    away = inner[px[:, 1], px[:, 0]] > 3
    t, s, n = corner_frames_at_fine_corners(T, S, N, LEVELS)
    # the seam: fine vertices with more than one UV
    order = np.lexsort((fuv[:, 1], fuv[:, 0], vert))
    v_s, u_s = vert[order], fuv[order]
    two = (v_s[1:] == v_s[:-1]) & (np.abs(u_s[1:] - u_s[:-1]).max(axis=1) > 1e-5)
    out = []
    for k, f in enumerate(range(frames[0], frames[1] + 1)):
        d = np.einsum("nd,nd->n", P[k] - X, n0)  # what the PC2 adds along the normal
        amp = np.abs(d).max()
        H = read_exr(tmp_path / "maps" / f"{obj.name}_height.{f:04d}.exr")
        C = read_png(tmp_path / "maps" / f"{obj.name}_normal.{f:04d}.png")
        rms = height_rms_in_amplitudes(sample_bilinear(H, fuv), d[vert], amp)
        got = tangent_to_object(sample_bilinear(decode_normals(C, 8), fuv), t, s, n)
        nv = vertex_normals(P[k].astype(np.float64), up.faces)[vert]
        med = float(np.median(angles_deg(got[away], nv[away])))
        hs = sample_bilinear(H, u_s[1:][two]) - sample_bilinear(H, u_s[:-1][two])
        seam = float(np.sqrt(np.mean(hs**2)) / amp) if two.any() else 0.0
        out.append({"frame": f, "height_rms": rms, "normal_median_deg": med, "seam_rms": seam,
                    "seam_vertices": int(two.sum()), "away_share": float(away.mean()), "amplitude": float(amp)})
    return res, out


def test_ball_with_smart_uv_seams_matches_its_pc2_bake(ball, tmp_path):
    import bpy

    res, stats = _against_pc2(bpy, ball, tmp_path, (1, 9))
    print("ball (Smart UV Project), 2048, 3 levels:", json.dumps(stats[::8]))
    for st in stats[::4]:
        assert st["seam_vertices"] > 1000  # Smart UV Project cut the sphere into islands
        assert st["height_rms"] <= 0.02, st
        assert st["normal_median_deg"] <= 2.0, st
        assert st["seam_rms"] <= 0.02, st
    assert res.report["overlap_share"] == 0.0
    # the wrinkles move between frames
    from complex_wrinkle_fields.pipeline.maps.writers import read_exr

    h1, h9 = (read_exr(tmp_path / "maps" / f"Ball_height.000{f}.exr") for f in (1, 9))
    assert np.abs(h1 - h9).max() > 0.5 * stats[0]["amplitude"]


def test_quad_sheet_with_hand_made_uvs_matches_its_pc2_bake(registered_extension, factory_scene, tmp_path):
    import bpy
    from complex_wrinkle_fields.cwf_addon import api

    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "sheet.blend"))
    obj = quad_sheet(bpy)
    api.generate(obj, axis=(1, 0.4, 0), wavelength=0.3, amplitude=0.015, frame=1)
    api.edit(obj, frame=5, rotate_deg=60)
    api.solve(obj, guide_frames=5)
    _res, stats = _against_pc2(bpy, obj, tmp_path, (1, 5))
    print("quad sheet (hand-made UVs), 2048, 3 levels:", json.dumps(stats[::4]))
    for st in stats:
        assert st["height_rms"] <= 0.02, st
        assert st["normal_median_deg"] <= 2.0, st
        assert st["seam_vertices"] == 0


def test_uv_map_by_name_and_corner_uvs_follow_the_triangulation(registered_extension, factory_scene):
    import bpy
    from complex_wrinkle_fields.cwf_addon import bridge, maps
    from complex_wrinkle_fields.pipeline.errors import MeshError

    obj = quad_sheet(bpy, n=4)
    me = obj.data
    second = me.uv_layers.new(name="Second")
    assert maps.uv_map_name(me) == me.uv_layers.active.name
    assert maps.uv_map_name(me, "Second") == "Second"
    with pytest.raises(MeshError, match=r"has no UV map 'Nope' \(its UV maps: Hand, Second\)"):
        maps.uv_map_name(me, "Nope")
    snap = bridge.snapshot(obj)
    loops = maps.corner_loops(me, snap)
    vert = np.empty(len(me.loops), dtype=np.int64)
    me.loops.foreach_get("vertex_index", vert)
    np.testing.assert_array_equal(vert[loops], snap.mesh.F)  # each corner's loop is at its vertex
    uv = maps.corner_uvs(me, loops, "Hand")
    np.testing.assert_allclose(uv, 0.05 + 0.45 * (snap.mesh.V[snap.mesh.F][..., :2] + 1.0), atol=1e-6)
    me.uv_layers.remove(second)
    for layer in list(me.uv_layers):
        me.uv_layers.remove(layer)
    with pytest.raises(MeshError, match="has no UV map: unwrap it first"):
        maps.uv_map_name(me)


def test_frames_of_ngons_and_of_a_moved_copy(registered_extension, factory_scene):
    import bmesh
    import bpy
    from complex_wrinkle_fields.cwf_addon import bridge, maps

    me = bpy.data.meshes.new("Ngon")
    bm = bmesh.new()
    bmesh.ops.create_circle(bm, cap_ends=True, segments=8, radius=1.0)  # one octagon
    bm.to_mesh(me)
    bm.free()
    uv = me.uv_layers.new(name="UV")
    co = np.array([v.co[:] for v in me.vertices])
    vert = np.array([lp.vertex_index for lp in me.loops])
    uv.data.foreach_set("uv", (0.5 + 0.4 * co[vert, :2]).ravel())
    obj = bpy.data.objects.new("Ngon", me)
    bpy.context.scene.collection.objects.link(obj)
    snap = bridge.snapshot(obj)
    loops = maps.corner_loops(me, snap)
    fr = maps.corner_frames(me, loops, "UV")
    # a flat disc with u = x, v = y: T = +x, N = +z, sign +1 at every corner
    np.testing.assert_allclose(fr.tangent, np.broadcast_to([1.0, 0, 0], fr.tangent.shape), atol=1e-5)
    np.testing.assert_allclose(fr.normal, np.broadcast_to([0, 0, 1.0], fr.normal.shape), atol=1e-5)
    assert (fr.sign == 1).all() and len(me.polygons) == 1 and len(bpy.data.meshes) == 1  # no copy left
    rot = np.array([[0, -1.0, 0], [1.0, 0, 0], [0, 0, 1.0]])  # 90 degrees about z: +x -> +y
    fr2 = maps.corner_frames(me, loops, "UV", positions=co @ rot.T)
    np.testing.assert_allclose(fr2.tangent, np.broadcast_to([0, 1.0, 0], fr2.tangent.shape), atol=1e-5)
    np.testing.assert_allclose(np.array([v.co[:] for v in me.vertices]), co)  # the mesh itself is unchanged
    assert len(bpy.data.meshes) == 1


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())} if folder.exists() else {}


def test_refusals_leave_the_previous_maps(ball, tmp_path):
    import bpy
    from complex_wrinkle_fields.cwf_addon import maps
    from complex_wrinkle_fields.pipeline.errors import BakeCancelled, BakeError, MeshError, SettingError
    from complex_wrinkle_fields.pipeline.maps import MapSpec

    out = tmp_path / "maps"
    maps.bake_maps(ball, MapSpec(resolution=128), levels=1, frames=(1, 3), out=str(out))
    before = _files(out)
    assert sorted(before) == sorted([f"Ball_{m}.000{f}.{e}" for f in (1, 2, 3) for m, e in
                                     (("height", "exr"), ("normal", "png"))] + ["Ball_maps.json"])
    side = json.loads((out / "Ball_maps.json").read_text())
    assert side["source"] == "Ball" and len(side["solve_id"]) == 16 and side["uv_map"] == "UVMap"
    assert ball[maps.MAPS_KEY]["sidecar"] == "//maps/Ball_maps.json"
    with pytest.raises(MeshError, match=r"no UV map 'Unwrapped' \(its UV maps: UVMap\)"):
        maps.bake_maps(ball, MapSpec(resolution=128, uv_map="Unwrapped"), levels=1, out=str(out))
    with pytest.raises(SettingError, match="map_resolution"):
        maps.bake_maps(ball, MapSpec(resolution=50), levels=1, out=str(out))
    with pytest.raises(SettingError, match="levels"):
        maps.bake_maps(ball, MapSpec(resolution=128), levels=9, out=str(out))
    with pytest.raises(BakeCancelled):
        maps.bake_maps(ball, MapSpec(resolution=128), levels=1, frames=(1, 5), out=str(out),
                       cancel=lambda: len(list((out / ".Ball_maps.staging").glob("*"))) >= 2)
    (tmp_path / "file").write_text("x")
    with pytest.raises(BakeError, match="Cannot create the output folder"):
        maps.bake_maps(ball, MapSpec(resolution=128), levels=1, out=str(tmp_path / "file" / "maps"))
    # UVs outside 0..1: refused with the share
    uv = ball.data.uv_layers.active.data
    co = np.empty(len(uv) * 2)
    uv.foreach_get("uv", co)
    uv.foreach_set("uv", co + 0.5)
    with pytest.raises(MeshError, match=r"UVs outside 0\.\.1.*\d+\.\d% of its texels"):
        maps.bake_maps(ball, MapSpec(resolution=128), levels=1, out=str(out))
    assert _files(out) == before
    # overlapping islands: allowed and reported
    uv.foreach_set("uv", np.where(co > 0.5, co - 0.5, co) * 1.9)  # the four quadrants stacked
    res = maps.bake_maps(ball, MapSpec(resolution=128), levels=1, frames=(1, 2), out=str(out))
    assert res.report["overlap_share"] > 0.05
    assert json.loads((out / "Ball_maps.json").read_text())["overlap_share"] == res.report["overlap_share"]
    assert not (out / "Ball_height.0003.exr").exists()  # the new two-frame sequence replaced the old one
    bpy.ops.wm.save_mainfile()
