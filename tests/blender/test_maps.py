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
from _bake_helpers import UNDO_STORE, listing
from _maps_helpers import (
    angles_deg,
    bending_sheet,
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
    from complex_wrinkle_fields.cwf_addon import api, bridge
    from complex_wrinkle_fields.pipeline import pc2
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
    cache = api.bake(obj, mode="PC2", levels=LEVELS, frames=frames, out=str(tmp_path / "cache"))
    _hdr, P = pc2.read_pc2(bpy.path.abspath(cache.files[0]))  # read before the maps bake replaces it
    res = api.bake(obj, mode="MAPS", resolution=resolution, levels=LEVELS, frames=frames, out=str(tmp_path / "maps"))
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
    assert res.info["maps"]["overlap_share"] == 0.0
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


def test_a_subdivided_cylinders_own_uvs_bake(registered_extension, factory_scene, tmp_path):
    """A cylinder with a Subdivision applied has its UV seam at U = 1 + 1.2e-7 (float32 rounding):
    on the square's edge, not outside it (it was refused as "UVs outside 0..1 ... 0.0% of its
    texels")."""
    import bpy
    from complex_wrinkle_fields.cwf_addon import api

    bpy.ops.mesh.primitive_cylinder_add(vertices=16, depth=2, end_fill_type="NOTHING")
    tube = bpy.context.active_object
    tube.modifiers.new("Subdivision", "SUBSURF").levels = 1
    bpy.ops.object.modifier_apply(modifier="Subdivision")
    uv = np.empty(len(tube.data.loops) * 2)
    tube.data.uv_layers.active.data.foreach_get("uv", uv)
    assert uv.max() > 1.0  # what this test is about
    api.generate(tube, axis=(0, 0, 1), wavelength=0.5, amplitude=0.02, frame=1)
    api.edit(tube, frame=3, rotate_deg=45)
    api.solve(tube, guide_frames=3)
    res = api.bake(tube, mode="MAPS", levels=1, resolution=128, frames=(1, 3), out=str(tmp_path / "maps"))
    assert res.n_frames == 3 and (tmp_path / "maps" / "Cylinder_height.0003.exr").is_file()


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
    """The files in ``folder`` but the undo store (``_bake_helpers.UNDO_STORE``), by name."""
    if not folder.exists():
        return {}
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.name != UNDO_STORE}


def test_refusals_leave_the_previous_maps(ball, tmp_path):
    """Issue 20 item 7 through ``api.bake(mode="MAPS")``: each bad input a clear error naming it,
    and nothing written (the previous maps, the record and the scene as they were)."""
    import bpy
    from complex_wrinkle_fields.cwf_addon import api, maps
    from complex_wrinkle_fields.pipeline.errors import BakeCancelled, BakeError, MeshError, SettingError

    out = tmp_path / "maps"
    kw = dict(mode="MAPS", resolution=128, levels=1, out=str(out))
    api.bake(ball, frames=(1, 3), **kw)
    before = _files(out)
    assert sorted(before) == sorted([f"Ball_{m}.000{f}.{e}" for f in (1, 2, 3) for m, e in
                                     (("height", "exr"), ("normal", "png"))] + ["Ball_maps.json", ".Ball_maps.json.owner"])
    side = json.loads((out / "Ball_maps.json").read_text())
    assert side["source"] == "Ball" and len(side["solve_id"]) == 16 and side["uv_map"] == "UVMap"
    assert maps.maps_record(ball) == {"sidecar": "//maps/Ball_maps.json"}
    record = {k: getattr(ball.cwf_bake, k) for k in ("baked_mode", "baked_files", "baked_frame_end", "baked_resolution")}
    assert record["baked_mode"] == "MAPS" and record["baked_resolution"] == 128
    bad = [
        (MeshError, r"^Mesh 'Ball.*' has no UV map 'Unwrapped' \(its UV maps: UVMap\)$", dict(uv_map="Unwrapped")),
        (SettingError, r"^Resolution \(resolution\) must be an integer in 64..16384, got 50$", dict(resolution=50)),
        (SettingError, r"^Resolution \(resolution\) must be an integer in 64..16384, got 100.5$", dict(resolution=100.5)),
        (SettingError, r"^Resolution \(resolution\) must be an integer in 64..16384, got 20000$", dict(resolution=20000)),
        (SettingError, r"^Margin \(margin\) must be an integer >= 0, got -1$", dict(margin=-1)),
        (SettingError, r"^Maps \(maps\) must be one or more of height, normal, got 'albedo'$", dict(maps=("height", "albedo"))),
        (SettingError, r"^Levels \(levels\) must be an integer in 0..6, got 9$", dict(levels=9)),
        (SettingError, r"Normal Convention \(normal_convention\) must be one of OPENGL, DIRECTX, got 'Y-'",
         dict(normal_convention="Y-")),
    ]
    for error, message, change in bad:
        with pytest.raises(error, match=message):
            api.bake(ball, **{**kw, **change})
    with pytest.raises(BakeCancelled):
        api.bake(ball, frames=(1, 5), **kw, cancel=lambda: len(list((out / ".Ball_maps.staging").glob("*"))) >= 2)
    (tmp_path / "file").write_text("x")
    with pytest.raises(BakeError, match="Cannot create the output folder"):
        api.bake(ball, **{**kw, "out": str(tmp_path / "file" / "maps")})
    # UVs outside 0..1: refused with the share
    uv = ball.data.uv_layers.active.data
    co = np.empty(len(uv) * 2)
    uv.foreach_get("uv", co)
    uv.foreach_set("uv", co + 0.5)
    with pytest.raises(MeshError, match=r"UVs outside 0\.\.1.*\d+\.\d% of its texels"):
        api.bake(ball, **kw)
    # no UV map at all
    name = ball.data.uv_layers.active.name
    ball.data.uv_layers.remove(ball.data.uv_layers[name])
    with pytest.raises(MeshError, match=r"^Mesh 'Ball.*' has no UV map: unwrap it first"):
        api.bake(ball, **kw)
    assert _files(out) == before and not (out / ".Ball_maps.staging").exists()
    assert {k: getattr(ball.cwf_bake, k) for k in record} == record
    ball.data.uv_layers.new(name=name).data.foreach_set("uv", co)
    # overlapping islands: allowed and reported
    uv = ball.data.uv_layers[name].data
    uv.foreach_set("uv", np.where(co > 0.5, co - 0.5, co) * 1.9)  # the four quadrants stacked
    res = api.bake(ball, frames=(1, 2), **kw)
    assert res.info["maps"]["overlap_share"] > 0.05
    assert json.loads((out / "Ball_maps.json").read_text())["overlap_share"] == res.info["maps"]["overlap_share"]
    assert not (out / "Ball_height.0003.exr").exists()  # the new two-frame sequence replaced the old one
    bpy.ops.wm.save_mainfile()


def test_a_maps_bake_is_recorded_on_the_object_and_replaces_or_is_replaced(ball, tmp_path):
    """No ``_CWF`` object: the maps play on the object itself, which holds the record (panel,
    Remove Bake, export), stays visible, and replaces its point-cache bake (or is replaced by one);
    Use Wrinkle Maps follows a re-bake; a duplicate's copied record deletes nothing."""
    import bpy
    from complex_wrinkle_fields.cwf_addon import api, bake_files, bake_scene, material_maps
    from complex_wrinkle_fields.ui import bake_panel
    from workflow_helpers import draw_panel

    pc2 = api.bake(ball, mode="PC2", levels=1, frames=(1, 3), out="//cache")
    cache = Path(bpy.path.abspath(pc2.files[0]))
    assert ball.hide_viewport and cache.is_file()
    res = api.bake(ball, mode="MAPS", levels=1, frames=(1, 3), resolution=128, out="//maps", use_maps=True)
    assert res.object == ball and res.mode == "MAPS" and res.files[-1] == "//maps/Ball_maps.json"
    assert "Ball_CWF" not in bpy.data.objects and bake_scene.find_result(ball) is None
    assert not cache.exists() and not ball.hide_viewport and not ball.hide_render  # the point cache is gone
    rec = ball.cwf_bake
    assert (rec.baked_mode, rec.baked_resolution, rec.baked_maps, rec.baked_uv_map) == ("MAPS", 128, "height,normal", "UVMap")
    assert (rec.baked_frame_start, rec.baked_frame_end, rec.baked_levels, rec.baked_object) == (1, 3, 1, "Ball")
    assert len(json.loads(rec.baked_files)) == 7 and material_maps.applied_displacement(ball) == "BOTH"
    # the Bake panel of the object shows the maps and their buttons
    bpy.context.view_layer.objects.active = ball
    drawn = draw_panel(bake_panel.CWF_PT_bake, bpy, ball)
    assert {"cwf.apply_maps", "cwf.remove_maps", "cwf.remove_bake"} <= set(drawn.ops)
    assert "Wrinkle maps 128 x 128" in drawn.labels and "Ball_maps.json" in drawn.labels
    rec.mode = "MAPS"
    drawn = draw_panel(bake_panel.CWF_PT_bake, bpy, ball)
    assert "cwf.bake_maps" in drawn.ops and "hide_source" not in drawn.props
    assert {"maps_dir", "map_resolution", "maps", "uv_map", "map_margin", "normal_convention", "normal_depth",
            "height_precision", "use_maps"} <= set(drawn.props)
    # a re-bake into another folder: the old sequence goes, the material follows the new files
    api.apply_maps(ball, displacement="BUMP")
    api.bake(ball, mode="MAPS", levels=1, frames=(1, 2), resolution=128, out="//maps2")
    assert not (tmp_path / "maps").exists() or not listing(tmp_path / "maps")
    assert material_maps.applied_displacement(ball) == "BUMP"
    assert bpy.data.images["Ball_height"].filepath.startswith("//maps2/")
    # a duplicate (Shift+D copies the record): its Remove Bake deletes nothing of the original's
    dup = ball.copy()
    bpy.context.scene.collection.objects.link(dup)
    assert not bake_files.holds_record(dup) and bake_files.holds_record(ball)
    files = listing(tmp_path / "maps2")
    assert api.remove_bake(dup) == [] and dup.cwf_bake.baked_files == ""
    assert listing(tmp_path / "maps2") == files and material_maps.has_maps(ball)
    # save and reload: the record stays; Remove Bake deletes exactly its files and unwires the material
    bpy.ops.wm.save_mainfile()
    bpy.ops.wm.open_mainfile(filepath=bpy.data.filepath)
    ball = bpy.data.objects["Ball"]
    assert ball.cwf_bake.baked_mode == "MAPS"
    (tmp_path / "maps2" / "notes.txt").write_text("mine")
    removed = api.remove_bake(ball)
    assert len(removed) == 5 and listing(tmp_path / "maps2") == ["notes.txt"]
    assert not material_maps.has_maps(ball) and ball.cwf_bake.baked_mode == ""
    # a PC2 bake replaces a maps bake too
    api.bake(ball, mode="MAPS", levels=1, frames=(1, 2), resolution=128, out="//maps")
    api.bake(ball, mode="PC2", levels=1, frames=(1, 2), out="//cache")
    assert ball.cwf_bake.baked_mode == "PC2" and not listing(tmp_path / "maps")


def test_a_maps_bake_never_writes_over_another_objects_maps(ball, tmp_path):
    """The sequence's owner record (its sidecar's): maps of another .blend's object of the same name,
    or files named like its maps that no bake wrote, are refused, not replaced."""
    from complex_wrinkle_fields.cwf_addon import api
    from complex_wrinkle_fields.pipeline import cache_files
    from complex_wrinkle_fields.pipeline.errors import BakeError

    out = tmp_path / "shared"
    out.mkdir()
    (out / "Ball_normal.0001.png").write_bytes(b"someone's")
    with pytest.raises(BakeError, match=r"1 files there are named like its maps \(first: Ball_normal.0001.png\) but no "
                                        r"bake of this object wrote them"):
        api.bake(ball, mode="MAPS", levels=1, frames=(1, 2), resolution=128, out=str(out))
    (out / "Ball_normal.0001.png").unlink()
    other = cache_files.Owner("0123456789abcdef", "Ball", str(tmp_path / "other.blend"))
    (tmp_path / "other.blend").write_bytes(b"")
    (out / "Ball_maps.json").write_text("{}")
    cache_files.write_owner(out / "Ball_maps.json", other)
    with pytest.raises(BakeError, match=r"to .*Ball_maps.json: that file belongs to 'Ball' of .*other.blend"):
        api.bake(ball, mode="MAPS", levels=1, frames=(1, 2), resolution=128, out=str(out))
    assert listing(out) == [".Ball_maps.json.owner", "Ball_maps.json"]


def _drive(task, cancel_after_frames: int | None = None) -> tuple[str, list[float]]:
    """Step a ``BakeTask`` as the modal runner does; cancel once its worker has done
    ``cancel_after_frames`` frames."""
    import time

    fractions = []
    while (st := task.step()) == "running":
        fractions.append(task.fraction)
        proc = task._proc
        if cancel_after_frames is not None and proc is not None and proc.done >= cancel_after_frames:
            task.cancel()
            return "cancelled", fractions
        time.sleep(0.01)
    return st, fractions


def test_the_operator_and_the_background_bake_write_what_the_blocking_bake_writes(ball, tmp_path):
    """``cwf.bake_maps`` (blocking under -b) and the UI's ``BakeTask`` (a worker process stages the
    maps, its bar steady): the same files, byte for byte; a cancelled task leaves the previous maps
    and no staged frame."""
    import bpy
    from complex_wrinkle_fields.cwf_addon import api
    from complex_wrinkle_fields.cwf_addon.bake_session import BakeTask, bake_report

    vl = bpy.context.view_layer
    vl.objects.active = ball
    ball.select_set(True)
    assert bpy.ops.cwf.bake_maps.poll()
    assert bpy.ops.cwf.bake_maps(levels=1, map_resolution=128, maps_dir="//op", use_keyframe_range=False,
                                 frame_start=1, frame_end=4, normal_convention="DIRECTX", normal_depth="16") == {"FINISHED"}
    rec = ball.cwf_bake
    assert rec.mode == "MAPS" and rec.map_resolution == 128 and rec.normal_depth == "16"  # remembered on the panel
    assert json.loads((tmp_path / "op" / "Ball_maps.json").read_text())["normal"]["convention"] == "DIRECTX"
    before = _files(tmp_path / "op")
    request = api.bake_request(ball, mode="MAPS", levels=1, resolution=128, frames=(1, 4), out="//op",
                               normal_convention="DIRECTX", normal_depth=16)
    task = BakeTask(ball, request)
    st, _ = _drive(task, cancel_after_frames=1)
    assert st == "cancelled"
    assert _files(tmp_path / "op") == before and not (tmp_path / "op" / ".Ball_maps.staging").exists()
    task = BakeTask(ball, request.with_frames(1, 4))
    st, fractions = _drive(task)
    assert st == "done", task.error
    assert fractions == sorted(fractions) and all(f < 1.0 for f in fractions)
    report = task.finish()
    assert report.startswith("Baked 4 frames of 128 x 128 wrinkle maps (height, normal) of 'Ball' to //op/Ball_maps.json")
    after = _files(tmp_path / "op")  # the worker's maps are the blocking bake's bytes; the owner
    assert after.keys() == before.keys()  # record says which bake wrote them (a new bake id)
    assert all(after[k] == before[k] for k in after if not k.endswith(".owner"))
    res = api.bake(ball, request)
    assert bake_report(res, 1.0).endswith("in 1.0 s")


def test_a_deforming_base_bakes_its_maps_in_each_frames_tangent_frames(registered_extension, factory_scene, tmp_path):
    """A moving base (shape keys): the UI's task reads the tangent frames of every frame on the main
    thread, a few a tick, and its worker writes what the blocking bake writes."""
    import bpy
    from complex_wrinkle_fields.cwf_addon import api
    from complex_wrinkle_fields.cwf_addon.bake_session import BakeTask

    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "sheet.blend"))
    obj = bending_sheet(bpy, api)
    request = api.bake_request(obj, mode="MAPS", levels=1, resolution=128, out="//a")
    task = BakeTask(obj, request)
    assert task.plan.needs_positions and task.plan.needs_map_frames
    messages = []
    while (st := task.step()) == "running":
        messages.append(task.message)
    assert st == "done", task.error
    assert any(m.startswith("Tangent frames of the moving base") for m in messages)
    task.finish()
    a = _files(tmp_path / "a")
    api.bake(obj, mode="MAPS", levels=1, resolution=128, out="//b")  # the blocking bake, elsewhere
    b = _files(tmp_path / "b")
    assert len(a) == 12 and sorted(a) == sorted(b)  # 5 frames x 2 maps, the sidecar, its owner record
    assert all(a[k] == b[k] for k in a if not k.endswith(".owner"))  # (the record says where it was written)
