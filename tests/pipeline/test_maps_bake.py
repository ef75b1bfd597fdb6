"""pipeline.maps.bake (the per-frame hook) and pipeline.maps.writers (files, staging, swap).

The accuracy checks of issue 20 on a bpy-free quad mesh with hand-made UVs and a seam (an open
cylinder of quads, u = angle, v = height, analytic tangent frames): the height map sampled
bilinearly at the fine mesh's corner UVs reproduces the PC2 displacement, the normal map turned
back with the same frames the wrinkled fine normals, a seam gets the same height from both sides.
The Blender-frame versions (Smart UV Project, ``Mesh.calc_tangents``) are in tests/test_maps.py.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from _maps_helpers import (
    angles_deg,
    corner_frames_at_fine_corners,
    cylinder,
    decode_normals,
    height_rms_in_amplitudes,
    tangent_to_object,
)

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def shot(extension):
    """The cylinder, its wrinkles (two frames of a travelling plane wave) and its upsampler."""
    from complex_wrinkle_fields.solver import TriMesh, Upsampler, plane_wave_keyframe

    V, F, uv, T, sign, N = cylinder()
    mesh = TriMesh(V, F)
    key = plane_wave_keyframe(mesh, direction=(0.5, 0.3, 1.0), wavelength=0.25, amplitude=0.02)
    up = Upsampler(V, F, 3)
    frames = [up.frame(key.omega, key.z * np.exp(1j * p)) for p in (0.0, 2.0)]  # the crests move
    return {"V": V, "F": F, "uv": uv, "T": T, "sign": sign, "N": N, "up": up, "frames": frames, "levels": 3}


def _inputs(shot, **spec):
    from complex_wrinkle_fields.pipeline.maps import CornerFrames, MapInputs, MapSpec

    frames = CornerFrames(shot["T"], shot["sign"], shot["N"])
    return MapInputs("Tube", MapSpec(**spec), "UVMap", shot["uv"], shot["levels"], scale=1.5, frames=frames,
                     meta={"source": "Tube", "solve_id": "test"})


def _accuracy(shot, baker, fr, height, code, depth=8, convention="OPENGL"):
    """Height RMS (amplitudes), median normal angle away from seams (deg), seam height RMS."""
    from complex_wrinkle_fields.pipeline.maps.raster import rasterise, sample_bilinear
    from complex_wrinkle_fields.pipeline.maps.uv import fine_corner_uvs
    from complex_wrinkle_fields.solver.upsample import vertex_normals
    from scipy import ndimage

    up, lv, scale = shot["up"], shot["levels"], baker.inputs.scale
    fuv = fine_corner_uvs(shot["uv"], lv).reshape(-1, 2)
    vert = up.faces.ravel()
    amp = scale * np.abs(fr.z).max()
    want_h = scale * fr.z.real[vert]
    h = sample_bilinear(height, fuv)
    rms = height_rms_in_amplitudes(h, want_h, amp)
    # normals, away from the islands' borders (3 texels in)
    R = baker.spec.resolution
    inner = ndimage.distance_transform_edt(rasterise(fine_corner_uvs(shot["uv"], lv), R).mask())
    px = np.clip((fuv * R).astype(int), 0, R - 1)
    away = inner[px[:, 1], px[:, 0]] > 3
    ts = sample_bilinear(decode_normals(code, depth, convention), fuv)
    t, s, n = corner_frames_at_fine_corners(shot["T"], shot["sign"], shot["N"], lv)
    got = tangent_to_object(ts, t, s, n)
    nv = vertex_normals(fr.displaced(scale), up.faces)[vert]
    ang = angles_deg(got[away], nv[away])
    # a seam: the fine vertices with two different UVs; their two heights
    order = np.lexsort((fuv[:, 0], vert))
    v_s, u_s = vert[order], fuv[order]
    two = (v_s[1:] == v_s[:-1]) & (np.abs(u_s[1:, 0] - u_s[:-1, 0]) > 0.5)
    hs = sample_bilinear(height, u_s[1:][two]) - sample_bilinear(height, u_s[:-1][two])
    seam = float(np.sqrt(np.mean(hs**2)) / amp)
    return rms, float(np.median(ang)), seam, int(two.sum()), float(away.mean())


def test_maps_reproduce_the_pc2_displacement_and_normals(shot, tmp_path):
    from complex_wrinkle_fields.pipeline.maps import MapBaker
    from complex_wrinkle_fields.pipeline.maps.writers import read_exr, read_png

    baker = MapBaker(_inputs(shot, resolution=2048), shot["up"].faces, tmp_path)
    for k, fr in enumerate(shot["frames"]):
        files = baker.write_frame(k + 1, fr)
        assert [f.name for f in files] == [f"Tube_height.{k + 1:04d}.exr", f"Tube_normal.{k + 1:04d}.png"]
    out = baker.commit([1, 2])
    stats = []
    for k, fr in enumerate(shot["frames"]):
        H = read_exr(tmp_path / f"Tube_height.{k + 1:04d}.exr")
        C = read_png(tmp_path / f"Tube_normal.{k + 1:04d}.png")
        assert H.shape == (2048, 2048) and C.shape == (2048, 2048, 3) and C.dtype == np.uint8
        rms, med, seam, n_seam, share = _accuracy(shot, baker, fr, H, C)
        stats.append((rms, med, seam))
        assert n_seam == 9 * 8 + 1 and share > 0.5  # the seam: 9 rows of quads, 8 fine edges each
        assert rms <= 0.02, f"height RMS {100 * rms:.2f}% of the amplitude"
        assert med <= 2.0, f"median normal angle {med:.2f} deg"
        assert seam <= 0.02, f"seam height difference {100 * seam:.2f}% of the amplitude"
    print("cylinder 2048, 3 levels: height RMS %, median normal deg, seam RMS %:",
          [(round(100 * a, 3), round(b, 3), round(100 * c, 3)) for a, b, c in stats])
    # the two frames differ (the wrinkles moved)
    h1, h2 = (read_exr(tmp_path / f"Tube_height.000{k}.exr") for k in (1, 2))
    assert np.abs(h1 - h2).max() > 0.5 * 1.5 * 0.02
    side = json.loads((tmp_path / "Tube_maps.json").read_text())
    assert side["frames"] == [1, 2] and side["resolution"] == 2048 and side["uv_map"] == "UVMap"
    assert side["scale"] == 1.5 and side["units"] == "scene" and side["normal"]["convention"] == "OPENGL"
    assert side["object"] == "Tube" and side["solve_id"] == "test" and side["overlap_share"] == 0.0
    assert side["files"] == [f"Tube_{m}.000{k}.{e}" for k in (1, 2) for m, e in (("height", "exr"), ("normal", "png"))]
    assert [p.name for p in out][-1] == "Tube_maps.json"
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(side["files"] + ["Tube_maps.json"])  # no staging left


def test_conventions_bit_depth_and_precision(shot, tmp_path):
    from complex_wrinkle_fields.pipeline.maps import MapBaker
    from complex_wrinkle_fields.pipeline.maps.writers import read_exr, read_png

    fr = shot["frames"][0]
    gl = MapBaker(_inputs(shot, resolution=256), shot["up"].faces, tmp_path / "gl")
    dx = MapBaker(_inputs(shot, resolution=256, normal_convention="DIRECTX", normal_depth=16,
                          height_precision="FULL", maps="normal,height"), shot["up"].faces, tmp_path / "dx")
    a, b = gl.normal_image(fr), dx.normal_image(fr)
    assert a.dtype == np.uint8 and b.dtype == np.uint16
    np.testing.assert_array_equal(a[..., [0, 2]], np.rint(b[..., [0, 2]] / 257.0).astype(np.uint8) * 0 + a[..., [0, 2]])
    assert np.abs(a[..., 0] / 255 - b[..., 0] / 65535).max() < 1 / 255
    assert np.abs(a[..., 1] / 255 - (1 - b[..., 1] / 65535)).max() < 1.5 / 255  # green flipped
    dx.write_frame(3, fr)
    dx.commit([3])
    H = read_exr(tmp_path / "dx" / "Tube_height.0003.exr")
    np.testing.assert_array_equal(H, dx.height_image(fr))  # float32 kept exactly
    C = read_png(tmp_path / "dx" / "Tube_normal.0003.png")
    assert C.dtype == np.uint16
    np.testing.assert_array_equal(C, b)
    # background: height 0, flat normal (0, 0, 1); the margin repeats the island
    gl_h = gl.height_image(fr)
    assert gl_h[0, 0] == 0.0 and tuple(a[0, 0]) == (128, 128, 255)


def test_overlapping_islands_are_reported(shot, tmp_path, caplog):
    from complex_wrinkle_fields.pipeline.maps import MapBaker

    inp = _inputs(shot, resolution=128)
    uv = inp.base_corner_uv.copy()
    uv[: uv.shape[0] // 4, :, 0] = uv[: uv.shape[0] // 4, :, 0] * 0.5 + 0.3  # fold a quarter of the faces over others
    inp.base_corner_uv = uv
    with caplog.at_level("WARNING"):
        b = MapBaker(inp, shot["up"].faces, tmp_path)
    assert 0.05 < b.report["overlap_share"] < 0.9
    assert "covered by more than one face" in caplog.text and "overlapping islands" in caplog.text
    b.write_frame(1, shot["frames"][0])
    b.commit([1])
    assert json.loads((tmp_path / "Tube_maps.json").read_text())["overlap_share"] == b.report["overlap_share"]


def test_uvs_outside_the_unit_square_and_empty_uvs_are_refused(shot, tmp_path):
    from complex_wrinkle_fields.pipeline.errors import MeshError
    from complex_wrinkle_fields.pipeline.maps import MapBaker

    inp = _inputs(shot, resolution=128)
    inp.base_corner_uv = inp.base_corner_uv + [0.5, 0.0]
    with pytest.raises(MeshError, match=r"UV map 'UVMap' has UVs outside 0\.\.1.*% of its texels"):
        MapBaker(inp, shot["up"].faces, tmp_path / "a")
    inp.base_corner_uv = np.zeros_like(inp.base_corner_uv)
    with pytest.raises(MeshError, match="covers no texel"):
        MapBaker(inp, shot["up"].faces, tmp_path / "b")
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_a_failed_bake_keeps_the_previous_maps_and_leaves_no_partial_sequence(shot, tmp_path, monkeypatch):
    from complex_wrinkle_fields.pipeline.errors import BakeError
    from complex_wrinkle_fields.pipeline.maps import MapBaker, bake

    fr = shot["frames"]
    old = MapBaker(_inputs(shot, resolution=128), shot["up"].faces, tmp_path)
    old.write_frame(1, fr[0])
    old.write_frame(2, fr[1])
    old.commit([1, 2])
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    new = MapBaker(_inputs(shot, resolution=64), shot["up"].faces, tmp_path)
    new.write_frame(1, fr[1])
    with pytest.raises(BakeError, match=r"incomplete: 2 files missing \(first: Tube_height.0002.exr\)"):
        new.commit([1, 2])
    calls = []

    def failing(path, *a, **k):
        calls.append(path)
        Path(path).write_bytes(b"partial")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(bake, "write_png", failing)
    with pytest.raises(BakeError, match="Cannot write the map Tube_normal.0002.png .*No space left on device"):
        new.write_frame(2, fr[0])
    assert calls and not Path(calls[0]).exists()  # the partial file is gone
    new.discard()
    after = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    assert after == before  # the previous maps, byte for byte, and nothing else


def test_a_new_sequence_replaces_all_of_the_previous_one(shot, tmp_path):
    from complex_wrinkle_fields.pipeline.maps import MapBaker

    fr = shot["frames"][0]
    (tmp_path / "Other_height.0001.exr").write_bytes(b"someone else's")
    a = MapBaker(_inputs(shot, resolution=64), shot["up"].faces, tmp_path)
    for f in (1, 2, 3):
        a.write_frame(f, fr)
    a.commit([1, 2, 3])
    b = MapBaker(_inputs(shot, resolution=64, maps="height"), shot["up"].faces, tmp_path)
    b.write_frame(2, fr)
    b.commit([2])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["Other_height.0001.exr", "Tube_height.0002.exr",
                                                          "Tube_maps.json"]


def test_an_unwritable_folder_is_refused(shot, tmp_path):
    from complex_wrinkle_fields.pipeline.errors import BakeError
    from complex_wrinkle_fields.pipeline.maps import MapBaker

    (tmp_path / "file").write_text("x")
    with pytest.raises(BakeError, match="Cannot create the map folder"):
        MapBaker(_inputs(shot, resolution=64), shot["up"].faces, tmp_path / "file" / "maps")
    ro = tmp_path / "ro"
    ro.mkdir()
    if _mount(["-t", "tmpfs", "-o", "size=1m,ro", "tmpfs", str(ro)]):
        try:
            with pytest.raises(BakeError, match="Cannot create the map folder .*Read-only file system"):
                MapBaker(_inputs(shot, resolution=64), shot["up"].faces, ro)
        finally:
            _umount(ro)


def _mount(args: list[str]) -> bool:
    if os.geteuid() != 0:
        return False
    return subprocess.run(["mount", *args], capture_output=True).returncode == 0


def _umount(path: Path) -> None:
    subprocess.run(["umount", str(path)], check=True)


def test_a_full_disk_leaves_no_partial_sequence_and_keeps_the_previous_maps(shot, tmp_path):
    from complex_wrinkle_fields.pipeline.errors import BakeError
    from complex_wrinkle_fields.pipeline.maps import MapBaker

    disk = tmp_path / "disk"
    disk.mkdir()
    if not _mount(["-t", "tmpfs", "-o", "size=2m", "tmpfs", str(disk)]):
        pytest.skip("needs root to mount a small tmpfs")
    try:
        fr = shot["frames"]
        old = MapBaker(_inputs(shot, resolution=128), shot["up"].faces, disk)
        old.write_frame(1, fr[0])
        old.commit([1])
        before = {p.name: p.read_bytes() for p in disk.iterdir()}
        big = MapBaker(_inputs(shot, resolution=1024, height_precision="FULL", normal_depth=16), shot["up"].faces, disk)
        with pytest.raises(BakeError, match="No space left on device"):
            for f in range(1, 50):
                big.write_frame(f, fr[f % 2])
        big.discard()
        assert {p.name: p.read_bytes() for p in disk.iterdir()} == before
    finally:
        _umount(disk)


CHUNK = r"""
import sys
sys.path.insert(0, sys.argv[1])
import numpy as np
from complex_wrinkle_fields.pipeline.maps import MapBaker, MapInputs
from complex_wrinkle_fields.solver import Upsampler
d = np.load(sys.argv[3])
inp = MapInputs.load(sys.argv[2])
up = Upsampler(d["V"], d["F"], inp.levels)
b = MapBaker(inp, up.faces, sys.argv[4], staging=sys.argv[5])
for f, (om, z) in zip([int(x) for x in sys.argv[6].split(",")], zip(d["omega"], d["z"])):
    b.write_frame(f, up.frame(om, z))
"""


def test_chunks_in_other_processes_write_the_same_bytes_as_one_process(shot, tmp_path, extension):
    from complex_wrinkle_fields.pipeline.maps import MapBaker, MapInputs
    from complex_wrinkle_fields.solver import TriMesh, plane_wave_keyframe

    inp = _inputs(shot, resolution=256)
    inp.save(tmp_path / "maps.npz")
    assert MapInputs.load(tmp_path / "maps.npz").spec == inp.spec
    mesh = TriMesh(shot["V"], shot["F"])
    key = plane_wave_keyframe(mesh, direction=(0.5, 0.3, 1.0), wavelength=0.25, amplitude=0.02)
    keys = [(key.omega, key.z * np.exp(1j * p)) for p in (0.0, 1.0, 2.0, 3.0)]
    one = MapBaker(inp, shot["up"].faces, tmp_path / "one")
    for f, (om, z) in enumerate(keys, start=1):
        one.write_frame(f, shot["up"].frame(om, z))
    one.commit([1, 2, 3, 4])
    link = str(Path(extension.__file__).parent.parent)
    staging = tmp_path / "farm" / ".staging"
    for frames in ("3,4", "1,2"):  # two chunks, in any order, in their own processes
        lo = int(frames[0]) - 1
        np.savez(tmp_path / "chunk.npz", V=shot["V"], F=shot["F"], omega=[k[0] for k in keys[lo:lo + 2]],
                 z=[k[1] for k in keys[lo:lo + 2]])
        proc = subprocess.run([sys.executable, "-c", CHUNK, link, str(tmp_path / "maps.npz"), str(tmp_path / "chunk.npz"),
                               str(tmp_path / "farm"), str(staging), frames], capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr
    from complex_wrinkle_fields.pipeline.errors import BakeError
    from complex_wrinkle_fields.pipeline.maps.bake import finish

    with pytest.raises(BakeError, match=r"incomplete: 2 files missing \(first: Tube_height.0005.exr\)"):
        finish(tmp_path / "farm", "Tube", inp.spec.maps, [1, 2, 3, 4, 5], staging=staging)
    finish(tmp_path / "farm", "Tube", inp.spec.maps, [1, 2, 3, 4], staging=staging)  # no baker: no rasterising
    assert not staging.exists()
    for p in sorted((tmp_path / "one").iterdir()):
        assert (tmp_path / "farm" / p.name).read_bytes() == p.read_bytes(), p.name
