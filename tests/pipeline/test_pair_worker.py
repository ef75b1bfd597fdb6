"""``pipeline.pair_worker``, the child side of the pair pool: one JSON line per event, a task's
result or its error (the worker goes on), provisional results replaced atomically, and the process
ends when its stdin closes (no bpy; the pool itself is in ``test_pair_pool.py``)."""

from __future__ import annotations

import importlib.util
import io
import json
import subprocess
import time
import types
from pathlib import Path

import numpy as np
import pytest
from _bake_helpers import bare_module

PAIR_WORKER = Path(__file__).resolve().parents[2] / "pipeline" / "pair_worker.py"


@pytest.fixture(scope="module")
def pw():
    """The worker module as the pool's child loads it: by its path, alone (numpy and the stdlib)."""
    spec = importlib.util.spec_from_file_location("cwf_pair_worker_under_test", PAIR_WORKER)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


class _Worker:
    """A stand-in for ``solver.worker``: two progress reports, one provisional result, a result."""

    def __init__(self, fail: Exception | None = None) -> None:
        self.fail = fail

    def solve_segments(self, payload, progress, provisional=None):
        progress(0, 1, 1, 10.0, 1.0)
        progress(0, 1, 2, 5.0, 0.1)
        if provisional is not None:
            frames = types.SimpleNamespace(z=payload["z"], omega=payload["omega"], times=np.linspace(0, 1, 2))
            provisional(0, 1, frames, {"stage": "level", "index": 3})
        if self.fail is not None:
            raise self.fail
        return {"z": payload["z"] * 2, "omega": payload["omega"]}


def _task(tmp_path: Path, provisional: bool = False) -> dict:
    inp = tmp_path / "in.npz"
    np.savez(inp, z=np.ones((2, 3), complex), omega=np.zeros((2, 4)))
    return {"pair": 4, "in": str(inp), "out": str(tmp_path / "out.npz"), "provisional": provisional}


def _lines(capsys) -> list[dict]:
    return [json.loads(line) for line in capsys.readouterr().out.splitlines()]


def test_a_task_reports_progress_then_its_result_file(pw, tmp_path, capsys):
    task = _task(tmp_path)
    pw._solve(_Worker(), task)
    msgs = _lines(capsys)
    assert msgs == [
        {"type": "progress", "pair": 4, "it": 1, "energy": 10.0, "gnorm": 1.0},
        {"type": "progress", "pair": 4, "it": 2, "energy": 5.0, "gnorm": 0.1},
        {"type": "done", "pair": 4, "path": task["out"]},
    ]
    with np.load(task["out"]) as d:
        np.testing.assert_array_equal(d["z"], 2 * np.ones((2, 3)))
    assert not Path(task["out"] + ".provisional.npz").exists()  # not asked for


def test_provisional_results_are_written_only_when_asked_and_replaced_whole(pw, tmp_path, capsys):
    task = _task(tmp_path, provisional=True)
    pw._solve(_Worker(), task)
    msgs = _lines(capsys)
    prov = [m for m in msgs if m["type"] == "provisional"]
    path = task["out"] + ".provisional.npz"
    assert prov == [{"type": "provisional", "pair": 4, "path": path, "stage": "level", "index": 3}]
    with np.load(path) as d:
        assert sorted(d.files) == ["omega", "times", "z"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.npz", "out.npz", "out.npz.provisional.npz"]  # no .tmp


def test_a_failing_task_is_one_error_line_naming_the_exception(pw, tmp_path, capsys):
    task = _task(tmp_path)
    pw._solve(_Worker(fail=ValueError("1 faces repeat a vertex")), task)
    assert _lines(capsys)[-1] == {"type": "error", "pair": 4, "message": "ValueError: 1 faces repeat a vertex"}
    assert not Path(task["out"]).exists()
    pw._solve(_Worker(), dict(task, **{"in": str(tmp_path / "missing.npz")}))
    (msg,) = _lines(capsys)
    assert msg["type"] == "error" and msg["message"].startswith("FileNotFoundError")


def test_the_process_serves_tasks_until_its_stdin_closes(tmp_path):
    """The real child (the pool's boot code, ``solver.worker``): ready, a bad task's error, a real
    pair's result, and the end of the process when its stdin closes."""
    pool = bare_module("pipeline.pair_pool")
    wp = bare_module("pipeline.worker_process")
    from _procedural import grid

    from solver.design import plane_wave_keyframe

    mesh = grid(n=6, size=2.0)
    keys = [plane_wave_keyframe(mesh, (np.cos(a), np.sin(a), 0.0), 0.5, 0.03) for a in (0.0, 0.6)]
    payload = {"task": np.array("interpolate"), "V": mesh.V, "F": mesh.F, "omega": np.stack([k.omega for k in keys]),
               "amp": np.stack([k.amp for k in keys]), "z": np.stack([k.z for k in keys]),
               "face_flag": np.zeros((1, mesh.nF), dtype=np.int8), "has_flag": np.zeros(1, dtype=bool),
               "n_frames": np.array(4)}
    np.savez(tmp_path / "pair.npz", **pool.pair_payload(payload, 0))
    proc = subprocess.Popen([wp.python_executable(), "-c", pool._BOOT, str(wp.SOLVER_DIR), str(PAIR_WORKER)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=wp.child_env())
    try:
        lines = wp.json_lines(proc.stdout)
        assert next(lines) == {"type": "ready"}
        proc.stdin.write(json.dumps({"pair": 0, "in": str(tmp_path / "nope.npz"), "out": str(tmp_path / "x.npz")}) + "\n")
        proc.stdin.write(json.dumps({"pair": 0, "in": str(tmp_path / "pair.npz"), "out": str(tmp_path / "r.npz")}) + "\n")
        proc.stdin.flush()
        first = next(lines)
        assert first["type"] == "error" and "FileNotFoundError" in first["message"]
        rest = []
        while not rest or rest[-1]["type"] not in ("done", "error"):
            rest.append(next(lines))
        assert rest[-1] == {"type": "done", "pair": 0, "path": str(tmp_path / "r.npz")}, rest[-1]
        assert any(m["type"] == "progress" for m in rest)
        with np.load(tmp_path / "r.npz") as d:
            assert d["z"].shape[-1] == mesh.nV
        proc.stdin.close()
        t = time.monotonic()
        assert proc.wait(timeout=30) == 0 and time.monotonic() - t < 30
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()


def test_lines_are_flushed_one_object_each(pw, monkeypatch):
    out = io.StringIO()
    monkeypatch.setattr(pw.sys, "stdout", out)
    pw._emit({"type": "ready"})
    pw._emit({"a": [1, 2]})
    assert out.getvalue() == '{"type": "ready"}\n{"a": [1, 2]}\n'
