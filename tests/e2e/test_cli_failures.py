"""Issue 12's reliability cases with real processes: a killed bake worker, SIGTERM/SIGINT of a bake,
saves on a full disk, non-finite shape keys, and the memory budget that follows the machine."""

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
    """The parent notices, stops the other workers, removes its temporary file and exits 1."""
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
    assert rc == 1, err[-2000:]
    want = "a bake worker process died" if how.startswith("kill") else f"interrupted by {how}"
    assert want in err and "Traceback" not in err, err[-2000:]
    assert err.strip().startswith("cwf: error:") and len(err.strip().splitlines()) == 1, err
    assert sorted(p.name for p in out.iterdir()) == []  # neither the cache nor its hidden temporary file
    time.sleep(0.2)
    assert not any(_alive(w) for w in workers), "a worker outlived the bake"


@pytest.mark.parametrize("mode", ["PC2", "SHAPE_KEYS"])
@pytest.mark.parametrize("scale", [float("nan"), float("inf")])
def test_non_finite_scale_writes_nothing_in_either_mode(factory_scene, registered_extension, tmp_path, mode, scale):
    from _bake_helpers import bake_modules, grid, plane_wave_segments, upsampler_class

    bpy, m = factory_scene, bake_modules()
    V, F = grid(6)
    obj = bpy.data.objects.new("Cloth", m.bake_writers.new_mesh("Cloth", V, F))
    bpy.context.scene.collection.objects.link(obj)
    segs = [m.timeline.Segment(a, b, m.timeline.guide_frames(z, om)) for a, b, z, om in plane_wave_segments(V, F, (1, 4))]
    src = m.timeline.SolvedSource(V, F, segs)
    before = {c: sorted(x.name for x in getattr(bpy.data, c)) for c in ("objects", "meshes", "actions", "shape_keys")}
    from complex_wrinkle_fields.pipeline.errors import SettingError

    # refused by the bake step's one check of its settings, before any upsampling or writing
    folder = {"out": str(tmp_path)} if mode == "PC2" else {}  # a shape-key bake has no folder
    with pytest.raises(SettingError, match=r"Wrinkle Scale \(scale\) must be a finite number"):
        m.bake_scene.bake(obj, m.bake_scene.BakeRequest(mode=mode, levels=1, scale=scale, **folder), source=src,
                          upsampler=upsampler_class()(V, F, 1))
    after = {c: sorted(x.name for x in getattr(bpy.data, c)) for c in ("objects", "meshes", "actions", "shape_keys")}
    assert after == before and list(tmp_path.iterdir()) == []


def test_memory_budget_follows_the_memory_available(monkeypatch, tmp_path):
    from solver import sysmem, upsample
    from solver.mesh import TriMesh  # noqa: F401 (the solver imports)

    info = tmp_path / "meminfo"
    info.write_text("MemTotal:       16000000 kB\nMemFree:  100 kB\nMemAvailable:    2000000 kB\n")
    assert sysmem._meminfo_available(str(info)) == 2000000 * 1024
    if sys.platform.startswith("linux"):
        real = int(Path("/proc/meminfo").read_text().split("MemAvailable:")[1].split()[0]) * 1024
        got = sysmem.available_memory()
        room = sysmem._cgroup_limit()
        assert got is not None and abs(got - min(real, room if room is not None else real)) < 0.2 * real
    # a machine with 1 GB available refuses what fits 8 GB, naming the budget's source
    monkeypatch.setattr(sysmem, "available_memory", lambda: 1024**3)
    from _bake_helpers import grid

    V, F = grid(12)  # 144 vertices: level 5 estimates 0.4 GB, level 6 1.3 GB
    assert upsample.estimate_memory(len(V), 6) < 8 * 1024**3
    with pytest.raises(ValueError, match=r"memory budget of 0\.80 GB \(80% of the memory available now\)"):
        upsample.Upsampler(V, F, 6)
    monkeypatch.setattr(sysmem, "available_memory", lambda: None)  # unknown platform: the old 8 GB
    assert sysmem.upsample_budget() == sysmem.FALLBACK_BYTES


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


def test_truncated_blend_is_refused(factory_scene, registered_extension, tmp_path):
    from complex_wrinkle_fields.cwf_addon import blend_io

    bpy = factory_scene
    bpy.data.objects.new("Empty", None)
    good = tmp_path / "good.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(good), copy=True, compress=False)
    blend_io.check_blend_file(good)
    data = good.read_bytes()
    for n, why in ((0, "is empty"), (len(data) // 2, "truncated"), (len(data) - 8, "truncated")):
        bad = tmp_path / f"bad{n}.blend"
        bad.write_bytes(data[:n])
        with pytest.raises(blend_io.SaveError, match=why):
            blend_io.check_blend_file(bad)
    with pytest.raises(blend_io.SaveError, match="does not exist"):
        blend_io.save_blend(tmp_path / "nope" / "x.blend")
