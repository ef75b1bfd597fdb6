"""``solver.sysmem``: the memory a process can have now, from ``/proc/meminfo``, a cgroup limit or
the platform's call, and the upsampling budget that follows it (no bpy)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from solver import sysmem


def test_memory_budget_follows_the_memory_available(monkeypatch, tmp_path):
    from solver import upsample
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


def _redirect(monkeypatch, tmp_path: Path, files: dict[str, str]) -> None:
    """``sysmem`` reads the files ``files`` (absolute path -> text) from ``tmp_path`` instead."""
    for path, text in files.items():
        p = tmp_path / path.lstrip("/")
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    monkeypatch.setattr(sysmem, "Path", lambda p: tmp_path / str(p).lstrip("/"))


V2, V1 = "/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"


@pytest.mark.parametrize(("files", "room"), [
    ({}, None),  # no cgroup files: no limit
    ({V2: "max\n", "/sys/fs/cgroup/memory.current": "100\n"}, None),  # v2 without a limit
    ({V2: "1000\n", "/sys/fs/cgroup/memory.current": "300\n"}, 700),  # v2: the room left under it
    ({V2: "1000\n", "/sys/fs/cgroup/memory.current": "1300\n"}, 0),  # over the limit: no room, not negative
    ({V2: "garbage\n", V1: "5000\n", "/sys/fs/cgroup/memory/memory.usage_in_bytes": "1000\n"}, 4000),  # v1 next
    ({V1: str(1 << 62), "/sys/fs/cgroup/memory/memory.usage_in_bytes": "10"}, None),  # v1's "unlimited"
    ({V2: "1000\n"}, None),  # a limit without its usage file is no answer
])
def test_cgroup_room_under_the_limit(monkeypatch, tmp_path, files, room):
    _redirect(monkeypatch, tmp_path, files)
    assert sysmem._cgroup_limit() == room


@pytest.mark.parametrize(("text", "want"), [
    ("MemTotal: 10 kB\nMemAvailable:  7 kB\n", 7 * 1024),
    ("MemTotal: 10 kB\nMemFree: 3 kB\n", None),  # an old kernel without MemAvailable
    ("MemAvailable: lots\n", None),
])
def test_meminfo_lines(tmp_path, text, want):
    info = tmp_path / "meminfo"
    info.write_text(text)
    assert sysmem._meminfo_available(str(info)) == want
    assert sysmem._meminfo_available(str(tmp_path / "missing")) is None


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the Linux sources")
@pytest.mark.parametrize(("avail", "room", "want"), [(1000, 400, 400), (1000, None, 1000), (None, 400, 400), (None, None, "sysconf")])
def test_linux_takes_the_smaller_of_meminfo_and_the_cgroup_room(monkeypatch, avail, room, want):
    monkeypatch.setattr(sysmem, "_meminfo_available", lambda path="/proc/meminfo": avail)
    monkeypatch.setattr(sysmem, "_cgroup_limit", lambda: room)
    monkeypatch.setattr(sysmem, "_sysconf_available", lambda: 12345)
    assert sysmem.available_memory() == (12345 if want == "sysconf" else want)


def test_the_budget_is_its_share_of_the_available_memory(monkeypatch):
    monkeypatch.setattr(sysmem, "available_memory", lambda: 10 * 1024**3)
    assert sysmem.upsample_budget() == int(sysmem.BUDGET_FRACTION * 10 * 1024**3)
