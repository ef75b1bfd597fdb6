"""The command line's bake under failures, with real processes (issue 12): a killed bake worker,
SIGTERM/SIGINT of a bake, a save on a full disk.

(The non-finite scale refusal is in ``tests/blender/test_bake_scene.py``, the memory budget in
``tests/solver/test_sysmem.py``, the truncated .blend in ``tests/blender/test_blend_io.py``.)"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from _bake_helpers import solved_grid_blend

REPO = Path(__file__).resolve().parents[2]
CLI = REPO / "cwf_cli.py"


@pytest.fixture(scope="module")
def solved(tmp_path_factory) -> Path:
    return solved_grid_blend(tmp_path_factory.mktemp("rel"), n=20, last=40, guide=5)


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d.name))
    return out


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _start_bake(solved: Path, out: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, str(CLI), "--blend", str(solved), "--object", "Cloth", "--levels", "4", "--frames", "1-40",
         "--workers", "2", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )


def _wait_for_progress(proc: subprocess.Popen) -> None:
    assert proc.stdout is not None
    for line in proc.stdout:
        if "baked frame 25/40" in line:
            return
    pytest.fail(f"the bake ended before frame 25: {proc.wait()} {proc.stderr.read()[-2000:]}")


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="finds the worker processes through /proc (Linux)")
@pytest.mark.parametrize("how", ["kill -9 worker", "SIGTERM", "SIGINT"])
def test_dead_worker_or_signal_stops_the_bake_cleanly(solved, tmp_path, how):
    """The parent notices, stops the other workers, removes its temporary file and exits 1 (a dead
    worker) or 128 + the signal (143 for SIGTERM, 130 for SIGINT), with one line and no traceback."""
    out = tmp_path / "cache"
    proc = _start_bake(solved, out)
    try:
        _wait_for_progress(proc)
        workers = _children(proc.pid)
        assert len(workers) == 2, workers
        if how == "kill -9 worker":
            os.kill(workers[0], signal.SIGKILL)
        else:
            os.kill(proc.pid, getattr(signal, how))
        rc = proc.wait(timeout=60)  # a hang fails here
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = proc.stderr.read()
    assert rc == (1 if how.startswith("kill") else 128 + getattr(signal, how)), err[-2000:]
    want = "a bake worker process died" if how.startswith("kill") else f"interrupted by {how}"
    assert want in err and "Traceback" not in err, err[-2000:]
    assert err.strip().startswith("cwf: error:") and len(err.strip().splitlines()) == 1, err
    assert sorted(p.name for p in out.iterdir()) == []  # neither the cache nor its hidden temporary file
    time.sleep(0.2)
    assert not any(_alive(w) for w in workers), "a worker outlived the bake"


def test_workers_die_with_a_killed_parent_and_the_next_bake_removes_its_file(solved, tmp_path):
    """kill -9 of the command line during a ``--workers 2`` bake: both workers end within seconds
    (``solver.lifeline``: they were seen alive for minutes, blocked in a send), and the hidden
    temporary cache the parent could not remove is removed by the next bake of the same cache."""
    out = tmp_path / "cache"
    proc = _start_bake(solved, out)
    try:
        _wait_for_progress(proc)
        workers = _children(proc.pid)
        assert len(workers) == 2, workers
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        t = time.monotonic()
        while any(_alive(w) for w in workers) and time.monotonic() - t < 20:
            time.sleep(0.1)
        assert not any(_alive(w) for w in workers), "a worker outlived its killed parent"
        left = sorted(p.name for p in out.iterdir())
        tmp = [n for n in left if n.endswith(f"-{proc.pid}.tmp")]
        assert len(tmp) == 1 and tmp[0].startswith(".Cloth-"), left  # the parent's partial cache, hidden
        owners = [out / n for n in left if n.endswith(".owner")]
        assert len(owners) == 1  # the record of a cache that never reached its place
        old = time.time() - 120  # older than cache_files.ORPHAN_AGE: no bake of it can be under way
        os.utime(owners[0], (old, old))
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    again = _start_bake(solved, out)
    _, err = again.communicate(timeout=300)
    assert again.returncode == 0, err[-2000:]
    cache = next(p for p in out.iterdir() if p.suffix == ".pc2")
    assert sorted(p.name for p in out.iterdir()) == sorted([cache.name, f".{cache.name}.owner"])


def _mount_tmpfs(where: Path, size: str) -> bool:
    where.mkdir()
    if not sys.platform.startswith("linux") or os.geteuid() != 0:
        return False
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)], capture_output=True)
    return r.returncode == 0


def test_save_on_a_full_disk_fails_and_keeps_the_previous_file(solved, tmp_path):
    """Issue 12's reproduction on a real 3 MB tmpfs: exit 1, the old .blend intact, no stray file."""
    mnt = tmp_path / "small"
    if not _mount_tmpfs(mnt, "3M"):
        pytest.skip("needs root on Linux to mount a small tmpfs (a real full disk)")
    try:
        blend = mnt / "s.blend"
        blend.write_bytes(solved.read_bytes())
        old = blend.read_bytes()
        free = os.statvfs(mnt).f_bavail * os.statvfs(mnt).f_frsize
        (mnt / "fill").write_bytes(b"\0" * (free - 600 * 1024))  # room for the old file, not the new
        r = subprocess.run([sys.executable, str(CLI), "--blend", str(blend), "--object", "Cloth", "--mode", "shape_keys",
                            "--levels", "2", "--frames", "1-20", "--save"], capture_output=True, text=True, timeout=300)
        assert r.returncode == 1, r.stdout[-1000:] + r.stderr[-2000:]
        assert f"cwf: error: cannot save {blend}" in r.stderr and "the previous file is unchanged" in r.stderr, r.stderr
        assert "cwf: saved" not in r.stdout
        assert blend.read_bytes() == old
        assert sorted(p.name for p in mnt.iterdir()) == ["fill", "s.blend"]
        # with room again the same command saves, and the file opens with the bake in it
        (mnt / "fill").unlink()
        r = subprocess.run([sys.executable, str(CLI), "--blend", str(blend), "--object", "Cloth", "--mode", "shape_keys",
                            "--levels", "2", "--frames", "1-20", "--save"], capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr[-2000:]
        check = ("import bpy, sys; bpy.ops.wm.open_mainfile(filepath=sys.argv[1]); "
                 "print(len(bpy.data.objects['Cloth_CWF'].data.shape_keys.key_blocks))")
        out = subprocess.run([sys.executable, "-c", check, str(blend)], capture_output=True, text=True, timeout=120)
        assert out.stdout.strip().splitlines()[-1] == "21", out.stderr[-2000:]
        assert sorted(p.name for p in mnt.iterdir()) == ["s.blend"]
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)
