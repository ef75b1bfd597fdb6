"""``solver.io``, the authors' example format: OBJ, omega/zvals/amp text files, data.json."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from _procedural import grid, plane_wave

from solver.editing import Region
from solver.io import (
    load_example,
    read_obj,
    read_omega,
    read_zvals,
    region_from_json,
    write_amp,
    write_obj,
    write_omega,
    write_zvals,
)


def test_read_obj_face_forms(tmp_path):
    p = tmp_path / "m.obj"
    p.write_text(
        "# comment\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nvt 0 0\nvn 0 0 1\n"
        "f 1/1/1 2/1/1 3/1/1\nf 2//1 4//1 3//1\n"
    )
    V, F = read_obj(p)
    assert V.shape == (4, 3) and F.tolist() == [[0, 1, 2], [1, 3, 2]]


def test_read_obj_negative_indices(tmp_path):
    p = tmp_path / "m.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\n")
    _, F = read_obj(p)
    assert F.tolist() == [[0, 1, 2]]


def test_read_obj_rejects_quads_and_bad_indices(tmp_path):
    p = tmp_path / "q.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n")
    with pytest.raises(ValueError, match=r"q.obj:5: face 0 has 4 vertices; only triangles"):
        read_obj(p)
    p.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 7\n")
    with pytest.raises(ValueError, match="face 0 indexes vertex 7 but there are 3 vertices"):
        read_obj(p)
    p.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nf 0 1 2\n")
    with pytest.raises(ValueError, match="index 0 or out of range"):
        read_obj(p)


def test_text_roundtrip_and_half_edge_omega(tmp_path):
    rng = np.random.default_rng(1)
    z = rng.normal(size=7) + 1j * rng.normal(size=7)
    w = rng.normal(size=11) * 5
    write_zvals(tmp_path / "z.txt", z)
    write_omega(tmp_path / "w.txt", w)
    assert np.array_equal(read_zvals(tmp_path / "z.txt", 7), z)  # 17 digits round-trip exactly
    assert np.array_equal(read_omega(tmp_path / "w.txt", 11), w)
    assert (tmp_path / "z.txt").read_text().splitlines()[0].count(" ") == 1
    np.savetxt(tmp_path / "h.txt", np.c_[w, -w + 0.5])
    assert np.allclose(read_omega(tmp_path / "h.txt"), (w - (-w + 0.5)) / 2)
    with pytest.raises(ValueError, match="11 omega values but the mesh has 12 edges"):
        read_omega(tmp_path / "w.txt", 12)
    (tmp_path / "n.txt").write_text("1\nnan\n")
    with pytest.raises(ValueError, match="NaN or infinite values .first on line 2"):
        read_omega(tmp_path / "n.txt")


def _write_example(folder, mesh, omega, z=None, amp=None, data=None):
    folder.mkdir()
    write_obj(folder / "mesh.obj", mesh.V, mesh.F)
    write_omega(folder / "omega.txt", omega)
    if z is not None:
        write_zvals(folder / "zvals.txt", z)
    if amp is not None:
        write_amp(folder / "amp.txt", amp)
    if data is not None:
        (folder / "data.json").write_text(json.dumps(data))


def test_load_example_local_and_global(tmp_path):
    m = grid(8)
    omega, z = plane_wave(m, [6.0, 0.0, 0.0], amp=0.02)
    data = {
        "num_frame": 11,
        "spatial_ratio": {"amp_ratio": 10.0, "knoppel_ratio": 20.0, "edge_ratio": 1.0},
        "upsampled_times": 3,
        "region_global_details": {"select_all": False, "omega_operation_motion": "Rotate", "omega_operation_value": 90.0},
        "region_local_details": [
            {"face_id": 5, "effective_radius": 2, "interface_dilation": 1, "omega_operation_motion": "Enlarge",
             "omega_opereation_value": 2.0, "amp_operation_value": 1.5, "amp_omega_coupling": True}
        ],
    }
    _write_example(tmp_path / "ex", m, omega, z=z, data=data)
    ex = load_example(tmp_path / "ex")
    assert ex.mesh.nV == m.nV and np.array_equal(ex.mesh.E, m.E)
    assert np.allclose(ex.key.amp, 0.02) and np.allclose(ex.key.z, z)
    s = ex.settings
    assert (s.num_frame, s.amp_ratio, s.knoppel_ratio, s.upsampled_times, s.wrinkle_amp_ratio) == (11, 10.0, 20.0, 3, 1.0)
    (r,) = ex.regions
    assert (r.face_id, r.radius, r.dilation, r.freq_scale, r.amp_scale, r.couple_amp_freq, r.select_all) == (
        5, 2, 1, 2.0, 1.5, True, False)
    data["region_global_details"]["select_all"] = True
    _write_example(tmp_path / "ex2", m, omega, z=z, data=data)
    (g,) = load_example(tmp_path / "ex2").regions
    assert g.select_all and g.rotate_deg == 90.0


def test_load_example_without_zvals_rounds_phase(tmp_path):
    m = grid(10)
    omega, z = plane_wave(m, [4.0, 3.0, 0.0])
    amp = np.full(m.nV, 0.05)
    _write_example(tmp_path / "ex", m, omega, amp=amp)
    ex = load_example(tmp_path / "ex")
    assert np.allclose(np.abs(ex.key.z), amp)
    # rounded phase of an exact plane wave is the plane wave up to a global phase
    ratio = ex.key.z / (amp * z / np.abs(z))
    assert np.abs(ratio / ratio[0] - 1).max() < 1e-8
    assert ex.settings.num_frame == 50 and ex.regions == []


def test_region_from_json_rejects_unknown_motion():
    with pytest.raises(ValueError, match="unknown omega_operation_motion 'Tilt'"):
        region_from_json({"face_id": 1, "omega_operation_motion": "Tilt"})
    with pytest.raises(ValueError, match="missing key 'face_id'"):
        region_from_json({"omega_operation_motion": "Rotate"})
    assert isinstance(region_from_json({"face_id": 3}), Region)


def test_load_shared_bunny(shared_dir):
    ex = load_example(shared_dir / "data" / "bunny_localRotation")
    assert (ex.mesh.nV, ex.mesh.nF, ex.mesh.nE) == (502, 1000, 1500)
    assert ex.settings.num_frame == 51 and ex.settings.amp_ratio == 1000 and ex.settings.knoppel_ratio == 1000
    (r,) = ex.regions
    assert (r.face_id, r.radius, r.dilation, r.rotate_deg) == (532, 7, 3, 90.0)
    assert np.allclose(ex.key.amp, 0.01, atol=1e-12)
    g = load_example(shared_dir / "data" / "torus_globalRotation")
    assert g.regions[0].select_all and g.mesh.nV == 400


# --- bench/solve.py on broken example folders: a one-line message and a non-zero exit -------------
def _example_folder(path, **data_overrides):
    """A tiny valid example in the authors' format (a 6 x 6 grid, a plane wave, a local rotation)."""
    m = grid(n=6, size=2.0)
    omega, z = plane_wave(m, np.array([3.0, 0.0, 0.0]))
    path.mkdir()
    write_obj(path / "mesh.obj", m.V, m.F)
    write_omega(path / "omega.txt", omega)
    write_zvals(path / "zvals.txt", z)
    write_amp(path / "amp.txt", np.abs(z))
    data = {
        "num_frame": 4,
        "region_global_details": {"select_all": False},
        "region_local_details": [
            {"face_id": 20, "effective_radius": 1, "interface_dilation": 1,
             "omega_operation_motion": "Rotate", "omega_opereation_value": 45.0}
        ],
    }
    data.update(data_overrides)
    (path / "data.json").write_text(json.dumps(data))
    return path


def _bench_solve(folder, capsys) -> tuple[int, str, str]:
    import sys

    sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[2] / "bench"))
    try:
        import solve as bench_solve
    finally:
        sys.path.pop(0)
    code = bench_solve.main([str(folder)])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_bench_solve_runs_a_valid_folder(tmp_path, capsys):
    code, out, err = _bench_solve(_example_folder(tmp_path / "ok"), capsys)
    assert code == 0 and err == ""
    line = json.loads(out)
    assert line["frames"] == 4 and np.isfinite(line["energy"])


def _lines(p):
    return p.read_text().splitlines()


BREAKAGES = {
    "nan_in_zvals": lambda d: (d / "zvals.txt").write_text("\n".join(["nan 0"] + _lines(d / "zvals.txt")[1:]) + "\n"),
    "quad_face": lambda d: (d / "mesh.obj").write_text((d / "mesh.obj").read_text() + "f 1 2 8 7\n"),
    "non_manifold_edge": lambda d: (d / "mesh.obj").write_text(
        (d / "mesh.obj").read_text() + "v 0.1 0.1 1\nf 1 2 37\n"
    ),
    "short_omega": lambda d: (d / "omega.txt").write_text("\n".join(_lines(d / "omega.txt")[:-3]) + "\n"),
    "bad_face_id": lambda d: (d / "data.json").write_text(
        (d / "data.json").read_text().replace('"face_id": 20', '"face_id": 9999')
    ),
    "missing_mesh": lambda d: (d / "mesh.obj").unlink(),
    "missing_omega": lambda d: (d / "omega.txt").unlink(),
    "bad_json": lambda d: (d / "data.json").write_text("{not json"),
}


#: what each message must say (the file or setting and the problem)
EXPECTED = {
    "nan_in_zvals": r"zvals.txt: z values has NaN or infinite values \(first on line 1\)",
    "quad_face": r"mesh.obj:\d+: face \d+ has 4 vertices; only triangles",
    "non_manifold_edge": "non-manifold or inconsistently oriented",
    "short_omega": "omega.txt: 82 omega values but the mesh has 85 edges",
    "bad_face_id": "face_id 9999 out of range",
    "missing_mesh": "mesh.obj",
    "missing_omega": "omega.txt not found",
    "bad_json": "data.json: invalid JSON",
}


@pytest.mark.parametrize("breakage", sorted(BREAKAGES))
def test_bench_solve_refuses_a_broken_folder_in_one_line(tmp_path, capsys, breakage):
    folder = _example_folder(tmp_path / breakage)
    BREAKAGES[breakage](folder)
    code, out, err = _bench_solve(folder, capsys)
    assert code != 0 and out == ""
    assert len(err.strip().splitlines()) == 1 and err.startswith(f"error: {folder}: ")
    assert "Traceback" not in err
    assert re.search(EXPECTED[breakage], err), err


def test_bench_solve_refuses_a_missing_folder(tmp_path, capsys):
    code, out, err = _bench_solve(tmp_path / "nowhere", capsys)
    assert code != 0 and "no such example folder" in err and len(err.strip().splitlines()) == 1
