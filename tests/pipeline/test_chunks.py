"""Farm job inputs without bpy (``pipeline/chunks.py``, issue 25 item 2): every input file of a chunk
or a pair is checked against the hashes and domains recorded at prepare, and a malformed job file,
a missing, truncated or incomplete ``source.npz``/``payload.npz`` or a marker without its hashes
is refused naming what is wrong (never a traceback, never a wrong result); a finish that keeps its
job can be undone."""

from __future__ import annotations

import io
import json
import types
from pathlib import Path

import numpy as np
import pytest
from _bake_helpers import bare_module, grid, plane_wave_segments


@pytest.fixture(scope="module")
def m():
    return types.SimpleNamespace(**{k: bare_module(f"pipeline.{k}") for k in ("bake_request", "chunks", "errors",
                                                                              "timeline", "pc2")})


def _bake_job(m, folder: Path):
    V, F = grid(5)
    segs = [m.timeline.Segment(a, b, m.timeline.guide_frames(z, om)) for a, b, z, om in plane_wave_segments(V, F, (1, 6))]
    req = m.bake_request.BakeRequest(levels=1, frames=(1, 6), out=str(folder))
    return m.chunks.prepare_bake(folder / "A.cwfbake", m.timeline.SolvedSource(V, F, segs), req, target=folder / "A.pc2",
                                 n_verts=m.chunks.fine_vertex_count(V, F, 1))


def _rewrite(path: Path, **changes) -> None:
    data = json.loads(path.read_text())
    for k, v in changes.items():
        if v is ...:
            del data[k]
        else:
            data[k] = v
    path.write_text(json.dumps(data))


def _npz_without(path: Path, key: str, **replace) -> str:
    """Rewrite the .npz at ``path`` without array ``key`` (and with ``replace``d arrays); its new SHA-256."""
    with np.load(path, allow_pickle=False) as d:
        arrays = {k: d[k] for k in d.files if k != key}
    arrays.update(replace)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    path.write_bytes(buf.getvalue())
    return m_sha256(path)


def m_sha256(path: Path) -> str:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.parametrize(("field", "value", "message"), [
    ("n_verts", "many", r"field 'n_verts' must be a whole number >= 1, got 'many'"),
    ("n_verts", True, r"field 'n_verts' must be a whole number >= 1, got True"),
    ("target", "../elsewhere.pc2", r"field 'target' must be the file name of a .pc2 cache or of a maps sidecar, got '../elsewhere.pc2'"),
    ("staging", ["x"], r"field 'staging' must be a file name, got \['x'\]"),
    ("source_sha256", "abc", r"field 'source_sha256' must be a SHA-256 hex digest, got 'abc'"),
    ("deforming", "no", r"field 'deforming' must be true or false, got 'no'"),
    ("source_sha256", ..., r"has no field 'source_sha256': run the prepare command again"),
])
def test_a_malformed_bake_job_file_is_refused_naming_the_field(m, tmp_path, field, value, message):
    job = _bake_job(m, tmp_path)
    _rewrite(job.path / "job.json", **{field: value})
    with pytest.raises(m.errors.BakeError, match=rf"^bake job file {job.path / 'job.json'}:? .*{message}"):
        m.chunks.bake_chunk(job.path, 1, 3)
    assert not (job.path / "done").exists()


def test_a_missing_changed_or_incomplete_source_is_refused(m, tmp_path):
    job = _bake_job(m, tmp_path)
    src = job.path / "source.npz"
    good = src.read_bytes()
    src.unlink()
    with pytest.raises(m.errors.BakeError, match=rf"cannot read {src}: No such file or directory: prepare the bake"):
        m.chunks.bake_chunk(job.path, 1, 3)
    src.write_bytes(good[: len(good) // 2])  # truncated
    with pytest.raises(m.errors.BakeError, match=rf"{src} changed since the bake was prepared \(its hash differs"):
        m.chunks.bake_chunk(job.path, 1, 3)
    src.write_bytes(good)
    _rewrite(job.path / "job.json", source_sha256=_npz_without(src, "z_0"))  # consistent hash, an array gone
    with pytest.raises(m.errors.BakeError, match=rf"{src} has no array 'z_0': prepare the bake again"):
        m.chunks.bake_chunk(job.path, 1, 3)
    positions = np.zeros((6, 25, 3))
    _rewrite(job.path / "job.json", source_sha256=_npz_without(src, "none", positions=positions,
                                                              z_0=np.load(io.BytesIO(good))["z_0"]))
    with pytest.raises(m.errors.BakeError, match=r"has the moving base's positions, but job.json says deforming=False"):
        m.chunks.bake_chunk(job.path, 1, 3)
    assert not (job.path / "done").exists()


def test_a_marker_without_its_hashes_counts_as_missing(m, tmp_path):
    job = _bake_job(m, tmp_path)
    marker = m.chunks.bake_chunk(job.path, 1, 6)
    done = sorted((job.path / "done").iterdir())
    assert len(done) == 1 and m.chunks.check_bake(m.chunks.BakeJob.open(job.path)) == ([], [])
    for broken in ({k: v for k, v in marker.items() if k != "hashes"}, {**marker, "hashes": marker["hashes"][:3]},
                   {**marker, "frames": "1-6"}, [marker]):
        done[0].write_text(json.dumps(broken))
        assert m.chunks.check_bake(m.chunks.BakeJob.open(job.path)) == ([1, 2, 3, 4, 5, 6], [])
        with pytest.raises(m.errors.BakeError, match=r"frames 1-6 are missing"):
            m.chunks.finish_bake(m.chunks.BakeJob.open(job.path))


def test_a_finish_that_keeps_its_job_can_be_undone(m, tmp_path):
    job = _bake_job(m, tmp_path)
    m.chunks.bake_chunk(job.path, 1, 6)
    job = m.chunks.BakeJob.open(job.path)
    job.target.write_bytes(b"the cache the .blend on disk plays")
    staged = job.staging.read_bytes()
    m.chunks.finish_bake(job, keep=True)
    assert job.target.read_bytes() == staged and job.previous.read_bytes() == b"the cache the .blend on disk plays"
    m.chunks.unfinish_bake(job)
    assert job.staging.read_bytes() == staged and job.target.read_bytes() == b"the cache the .blend on disk plays"
    assert not job.previous.exists() and m.chunks.check_bake(job) == ([], [])
    m.chunks.finish_bake(job, keep=True)  # and again: then discarded with the job
    m.chunks.discard_bake(job)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["A.pc2"] and (tmp_path / "A.pc2").read_bytes() == staged


# --- solve jobs ----------------------------------------------------------------------------------
def _solve_job(m, folder: Path, n_frames: int = 5):
    from solver.design import plane_wave_keyframe
    from solver.mesh import TriMesh

    V, F = grid(5)
    mesh = TriMesh(V, F)
    keys = [plane_wave_keyframe(mesh, np.array([np.cos(a), np.sin(a), 0.0]), 0.5, 0.02) for a in (0.0, 0.3, 0.6)]
    payload = {"task": np.array("interpolate"), "V": V, "F": F, "n_frames": np.array(n_frames),
               "omega": np.stack([k.omega for k in keys]), "amp": np.stack([k.amp for k in keys]),
               "z": np.stack([k.z for k in keys]), "face_flag": np.zeros((2, len(F)), np.int8),
               "has_flag": np.zeros(2, bool)}
    return m.chunks.prepare_solve(folder / "A.cwfsolve", payload, {"object": "A"})


def test_a_pair_is_solved_only_from_the_prepared_payload(m, tmp_path):
    job = _solve_job(m, tmp_path)
    where = job.path / "payload.npz"
    good = where.read_bytes()
    where.write_bytes(good[:-10] + b"0123456789")  # changed after the prepare
    with pytest.raises(m.errors.SolveError, match=rf"{where} changed since the solve was prepared"):
        m.chunks.solve_pair(job.path, 1)
    where.write_bytes(good)
    _rewrite(job.path / "job.json", payload_sha256=_npz_without(where, "amp"))
    with pytest.raises(m.errors.SolveError, match=r"payload.npz has no array 'amp': prepare the solve again"):
        m.chunks.solve_pair(job.path, 1)
    for n, shown in ((2, "2"), (-5, "-5")):  # guide frames outside the setting's domain, hash consistent
        where.write_bytes(good)
        _rewrite(job.path / "job.json", payload_sha256=_npz_without(where, "none", n_frames=np.array(n)))
        with pytest.raises(m.errors.SolveError,
                           match=rf"Guide Frames \(guide_frames\) must be an integer in 3..400, got {shown}"):
            m.chunks.solve_pair(job.path, 1)
    where.write_bytes(good)
    _rewrite(job.path / "job.json", payload_sha256=m_sha256(where), n_pairs="2")
    with pytest.raises(m.errors.SolveError, match=r"field 'n_pairs' must be a whole number >= 1, got '2'"):
        m.chunks.solve_pair(job.path, 1)
    _rewrite(job.path / "job.json", n_pairs=3)
    with pytest.raises(m.errors.SolveError, match=r"holds 3 keyframes, but job.json says 3 pairs"):
        m.chunks.solve_pair(job.path, 1)
    _rewrite(job.path / "job.json", n_pairs=2)
    assert not list(job.path.glob("pair_*"))  # nothing solved from a refused input
    assert m.chunks.solve_pair(job.path, 2)["pair"] == 2


def test_a_damaged_pair_result_counts_as_missing(m, tmp_path):
    job = _solve_job(m, tmp_path)
    for k in (1, 2):
        m.chunks.solve_pair(job.path, k)
    job = m.chunks.SolveJob.open(job.path)
    assert m.chunks.gather_solve(job)["z"].shape[:2] == (2, 5)  # 2 pairs x 5 guide frames
    raw = job.pair_path(1).read_bytes()
    job.pair_path(1).write_bytes(raw[: len(raw) // 3])
    with pytest.raises(m.errors.SolveError, match=r"keyframe pair\(s\) 1 of 2 have no result: run solve-pair"):
        m.chunks.gather_solve(job)
    m.chunks.discard_solve(job)
    assert list(tmp_path.iterdir()) == []


def test_frames_and_pairs_that_are_not_whole_numbers_are_refused_not_truncated(m, tmp_path):
    job = _bake_job(m, tmp_path / "b")
    with pytest.raises(m.errors.SettingError, match=r"Frame \(frame\) must be an integer .*got 1.5"):
        m.chunks.bake_chunk(job.path, 1.5, 3)
    assert not (job.path / "done").exists()
    sjob = _solve_job(m, tmp_path / "s")
    with pytest.raises(m.errors.SolveError, match=r"pair 1.5 is not in 1..2"):
        m.chunks.solve_pair(sjob.path, 1.5)
    assert not list(sjob.path.glob("pair_*.npz"))
