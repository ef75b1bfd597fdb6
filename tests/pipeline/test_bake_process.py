"""The UI bake's child process (``pipeline/bake_process.py``) without bpy: a bug in the child reaches
the parent with its traceback (logged at ERROR), a refusal as its one line; the child ends with its
parent, however the parent dies, and removes its temporary cache on the way out."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from _bake_helpers import bare_module, grid, plane_wave_segments


@pytest.fixture(scope="module")
def bp():
    return bare_module("pipeline.bake_process")


def _inputs(tmp_path: Path, levels: int = 1, frames: int = 6, **drop):
    """A bake child's input file (``write_request``) for a small grid; ``drop``: arrays to leave out."""
    br, tl = bare_module("pipeline.bake_request"), bare_module("pipeline.timeline")
    V, F = grid(6)
    segs = [tl.Segment(a, b, tl.guide_frames(z, om)) for a, b, z, om in plane_wave_segments(V, F, (1, frames))]
    timeline = tl.Timeline(segs, 1, frames)
    path = tmp_path / "in.npz"
    request = br.BakeRequest(levels=levels, frames=(1, frames), out=str(tmp_path))
    bare_module("pipeline.bake_process").write_request(path, request, timeline, V, F, None, tmp_path / "A.pc2")
    if drop:
        with np.load(path) as d:
            arrays = {k: d[k] for k in d.files if k not in drop}
        np.savez(path, **arrays)
    return path


def _wait(proc, timeout: float = 120) -> str:
    t = time.monotonic()
    while proc.poll() == "running":
        if time.monotonic() - t > timeout:
            pytest.fail("the bake child did not end")
        time.sleep(0.05)
    return proc.poll()


def test_a_bug_in_the_child_arrives_with_its_traceback(bp, tmp_path, caplog):
    out = tmp_path / "work"
    out.mkdir()
    proc = bp.BakeProcess(_inputs(tmp_path, V=True), str(out), tmp_path / "A.pc2")
    with caplog.at_level("ERROR", logger=bp.__name__):
        assert _wait(proc) == "error"
        time.sleep(0.2)  # the reader thread logs after it set the state
    assert proc.error.startswith("KeyError: ") and "\n" not in proc.error  # the UI's one line
    logged = [r.getMessage() for r in caplog.records if r.levelname == "ERROR"]
    assert len(logged) == 1 and "Traceback (most recent call last)" in logged[0] and "in _bake" in logged[0], logged
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.npz", "work"]  # no cache, no temporary file


def test_a_refusal_in_the_child_is_one_line_and_logs_nothing(bp, tmp_path, caplog):
    out = tmp_path / "work"
    out.mkdir()
    path = _inputs(tmp_path)
    with np.load(path) as d:
        arrays = {k: d[k] for k in d.files}
    req = json.loads(str(arrays["request"]))
    req["levels"] = 9
    arrays["request"] = np.array(json.dumps(req))
    np.savez(path, **arrays)
    proc = bp.BakeProcess(path, str(out), tmp_path / "A.pc2")
    with caplog.at_level("ERROR", logger=bp.__name__):
        assert _wait(proc) == "error"
        time.sleep(0.2)
    assert "Levels (levels) must be an integer in 0..6, got 9" in proc.error and not proc.error.startswith("BakeSettingError")
    assert not [r for r in caplog.records if r.levelname == "ERROR"]


class _ClosedPipe:
    """The stdout of a child whose parent died: the first line goes, the next breaks the pipe."""

    def __init__(self) -> None:
        self.lines = 0

    def write(self, text: str) -> int:
        self.lines += 1
        if self.lines > 1:
            raise BrokenPipeError(32, "Broken pipe")
        return len(text)

    def flush(self) -> None:
        pass


def test_a_sigterm_inside_the_writers_clean_up_still_leaves_no_temporary_file(bp, tmp_path, monkeypatch):
    """A killed parent closes the child's stdout, then the kernel sends SIGTERM: the SystemExit can
    land inside ``PC2Writer.abort`` (unwinding the progress line's BrokenPipeError) before its
    unlink.  The child's own last clean-up removes the file (seen once in CI as a stray .tmp)."""
    out = tmp_path / "work"
    out.mkdir()
    path = _inputs(tmp_path, levels=1, frames=6)

    def cut_short(self):  # the signal's SystemExit between closing and unlinking
        self._closed = True
        self._fh.close()
        raise SystemExit(1)

    monkeypatch.delenv("CWF_PARENT_PID", raising=False)
    monkeypatch.setattr(bp.pc2.PC2Writer, "abort", cut_short)
    monkeypatch.setattr(sys, "stdout", _ClosedPipe())
    previous = signal.getsignal(signal.SIGTERM)
    try:
        with pytest.raises(SystemExit):
            bp.main([str(path), str(out)])
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert sys.stdout.lines >= 2  # the pipe did break mid-bake
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.npz", "work"]


def test_a_late_sigterm_does_not_cut_the_last_clean_up_short(bp):
    bp._ending = True
    try:
        bp._stop(signal.SIGTERM, None)  # returns: no SystemExit in the middle of the clean-up
    finally:
        bp._ending = False
    with pytest.raises(SystemExit):
        bp._stop(signal.SIGTERM, None)


PARENT = """
import sys, time, types
sys.path[:0] = [sys.argv[1]]
from _bake_helpers import bare_module
bp = bare_module("pipeline.bake_process")
proc = bp.BakeProcess(sys.argv[2], sys.argv[3], sys.argv[4])
print(proc.proc.pid, flush=True)
while proc.poll() == "running" and proc.done < 1:
    time.sleep(0.01)
print("baking", flush=True)
time.sleep(600)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's (a watchdog elsewhere)")
def test_the_child_ends_with_a_killed_parent_and_removes_its_temporary_cache(tmp_path):
    """kill -9 of the process that started the bake (Blender): the child gets SIGTERM from the
    kernel (``solver.lifeline``), its PC2 writer removes its hidden temporary file, nothing stays."""
    out = tmp_path / "work"
    out.mkdir()
    inputs = _inputs(tmp_path, levels=5, frames=200)
    parent = subprocess.Popen([sys.executable, "-c", PARENT, str(Path(__file__).resolve().parents[1]), str(inputs), str(out),
                               str(tmp_path / "A.pc2")], stdout=subprocess.PIPE, text=True)
    try:
        child = int(parent.stdout.readline())
        assert parent.stdout.readline().strip() == "baking"
        assert any(p.name.endswith(".tmp") for p in tmp_path.iterdir())  # the child is writing its cache
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(timeout=10)
        t = time.monotonic()
        while _alive(child) and time.monotonic() - t < 20:
            time.sleep(0.05)
        assert not _alive(child), "the bake child outlived its killed parent"
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.npz", "work"]


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"
