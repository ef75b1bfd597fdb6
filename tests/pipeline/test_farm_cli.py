"""The chunk commands as a farm machine runs them (``pipeline/farm_cli.py`` through ``cwf_cli.py``,
plain Python, no .blend): every malformed job file, missing or damaged ``source.npz``/``payload.npz``
is one ``cwf: error:`` line naming the file and what is wrong, exit code 1, no traceback and no file
left; negative frame ranges parse; ``--verbose``/``--quiet``; SIGTERM is 143 with nothing written."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest
from _bake_helpers import bare_module, grid, plane_wave_segments

REPO = Path(__file__).resolve().parents[2]
CLI = REPO / "cwf_cli.py"


@pytest.fixture(scope="module")
def m():
    return types.SimpleNamespace(**{k: bare_module(f"pipeline.{k}") for k in ("bake_request", "chunks", "timeline")})


def _bake_job(m, folder: Path, first: int = 1, last: int = 6, n: int = 5, levels: int = 1):
    V, F = grid(n)
    segs = [m.timeline.Segment(a, b, m.timeline.guide_frames(z, om))
            for a, b, z, om in plane_wave_segments(V, F, (first, last))]
    req = m.bake_request.BakeRequest(levels=levels, frames=(first, last), out=str(folder))
    return m.chunks.prepare_bake(folder / "A.cwfbake", m.timeline.SolvedSource(V, F, segs), req,
                                 target=folder / "A.pc2", n_verts=m.chunks.fine_vertex_count(V, F, levels))


def _solve_job(m, folder: Path):
    from solver.design import plane_wave_keyframe
    from solver.mesh import TriMesh

    V, F = grid(5)
    keys = [plane_wave_keyframe(TriMesh(V, F), np.array([np.cos(a), np.sin(a), 0.0]), 0.5, 0.02) for a in (0.0, 0.5)]
    payload = {"task": np.array("interpolate"), "V": V, "F": F, "n_frames": np.array(5),
               "omega": np.stack([k.omega for k in keys]), "amp": np.stack([k.amp for k in keys]),
               "z": np.stack([k.z for k in keys]), "face_flag": np.zeros((1, len(F)), np.int8),
               "has_flag": np.zeros(1, bool)}
    return m.chunks.prepare_solve(folder / "A.cwfsolve", payload, {"object": "A"})


def _cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(CLI), *args], capture_output=True, text=True, timeout=timeout)


def _one_line(r: subprocess.CompletedProcess, message: str) -> None:
    err = r.stderr.strip().splitlines()
    assert r.returncode == 1 and len(err) == 1 and "Traceback" not in r.stderr, (r.returncode, r.stderr[-2000:])
    assert err[0].startswith("cwf: error: ") and message in err[0], err[0]


def _files(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def _edit_json(path: Path, edit) -> None:
    data = json.loads(path.read_text())
    path.write_text(json.dumps(edit(data)))


@pytest.mark.parametrize(("edit", "message"), [
    (lambda d: [d], "must hold a JSON object, got a JSON list"),
    (lambda d: {k: v for k, v in d.items() if k != "n_verts"}, "has no field 'n_verts': run the prepare command again"),
    (lambda d: {k: v for k, v in d.items() if k != "request"}, "job.json"),
    (lambda d: {**d, "n_verts": "many"}, "field 'n_verts' must be a whole number >= 1, got 'many'"),
    (lambda d: {**d, "request": {**d["request"], "levels": "two"}}, "Levels (levels) must be an integer in 0..6, got 'two'"),
    (lambda d: {**d, "request": [1, 2]}, "job.json"),
    (lambda d: "a string", "must hold a JSON object, got a JSON string"),
    (lambda d: {**d, "version": 1}, "is not of a CWF bake job of version 2 (kind 'bake', version 1)"),
])
def test_a_malformed_bake_job_file_is_one_line(m, tmp_path, edit, message):
    job = _bake_job(m, tmp_path)
    _edit_json(job.path / "job.json", edit)
    before = _files(tmp_path)
    r = _cli("bake-chunk", "--job", str(job.path), "--frames", "1-3")
    _one_line(r, message)
    assert str(job.path / "job.json") in r.stderr and _files(tmp_path) == before


def test_an_unreadable_job_file_is_one_line(m, tmp_path):
    job = _bake_job(m, tmp_path)
    (job.path / "job.json").write_text("{not json")
    _one_line(_cli("bake-chunk", "--job", str(job.path), "--frames", "1-3"), "cannot be read")


@pytest.mark.parametrize("damage", ["missing", "truncated", "no array"])
def test_a_missing_or_damaged_source_is_one_line(m, tmp_path, damage):
    job = _bake_job(m, tmp_path)
    src = job.path / "source.npz"
    if damage == "missing":
        src.unlink()
        message = f"cannot read {src}: No such file or directory"
    elif damage == "truncated":
        src.write_bytes(src.read_bytes()[:1000])
        message = "changed since the bake was prepared"
    else:
        with np.load(src) as d:
            arrays = {k: d[k] for k in d.files if k != "V"}
        np.savez(src, **arrays)
        _edit_json(job.path / "job.json", lambda d: {**d, "source_sha256": __import__("hashlib").sha256(
            src.read_bytes()).hexdigest()})
        message = "has no array 'V'"
    before = _files(tmp_path)
    _one_line(_cli("bake-chunk", "--job", str(job.path), "--frames", "1-3"), message)
    assert _files(tmp_path) == before


@pytest.mark.parametrize("damage", ["missing", "truncated", "no array"])
def test_a_missing_or_damaged_payload_is_one_line(m, tmp_path, damage):
    job = _solve_job(m, tmp_path)
    pay = job.path / "payload.npz"
    if damage == "missing":
        pay.unlink()
        message = f"cannot read {pay}"
    elif damage == "truncated":
        pay.write_bytes(pay.read_bytes()[:500])
        message = "changed since the solve was prepared"
    else:
        with np.load(pay) as d:
            arrays = {k: d[k] for k in d.files if k != "amp"}
        np.savez(pay, **arrays)
        _edit_json(job.path / "job.json", lambda d: {**d, "payload_sha256": __import__("hashlib").sha256(
            pay.read_bytes()).hexdigest()})
        message = "has no array 'amp'"
    before = _files(tmp_path)
    _one_line(_cli("solve-pair", "--job", str(job.path), "--pair", "1"), message)
    assert _files(tmp_path) == before


def test_negative_frame_ranges_parse_and_levels_print(m, tmp_path):
    job = _bake_job(m, tmp_path, first=-10, last=-1)
    quiet = _cli("bake-chunk", "--job", str(job.path), "--frames", "-10--6", "--quiet")
    assert quiet.returncode == 0 and quiet.stdout == "" and quiet.stderr == "", quiet.stderr[-2000:]
    loud = _cli("bake-chunk", "--job", str(job.path), "--frames=-5--1")
    assert loud.returncode == 0, loud.stderr[-2000:]
    assert loud.stdout.splitlines()[-1].startswith("cwf: baked frames -5--1 (") and loud.stderr == ""
    assert m.chunks.check_bake(m.chunks.BakeJob.open(job.path)) == ([], [])
    _one_line(_cli("bake-chunk", "--job", str(job.path), "--frames", "-20--15"),
              "frames -20--15 are not inside the prepared bake's frames -10--1")


def test_sigterm_during_a_chunk_is_143_and_writes_no_marker(m, tmp_path):
    job = _bake_job(m, tmp_path, last=80, n=12, levels=4)
    proc = subprocess.Popen([sys.executable, str(CLI), "bake-chunk", "--job", str(job.path), "--frames", "1-80"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for line in proc.stdout:
            if "frame 25/80" in line:
                break
        os.kill(proc.pid, signal.SIGTERM)
        rc = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = proc.stderr.read().strip()
    assert rc == 143 and err == ("cwf: error: the bake chunk was interrupted by SIGTERM: stopped its workers and removed "
                                 "its partial files"), (rc, err)
    assert not (job.path / "done").exists() or not list((job.path / "done").iterdir())

