"""Temporary files of dead processes (``pipeline/stale_files.py``, ``cache_files.remove_orphans``):
removed when their writer is gone, kept while it runs or when it ran on another host."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest
from _bake_helpers import bare_module


@pytest.fixture(scope="module")
def sf():
    return bare_module("pipeline.stale_files")


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


@pytest.mark.skipif(os.name != "posix", reason="pids are only checked on POSIX")
def test_only_the_files_of_gone_processes_of_this_host_are_removed(sf, tmp_path):
    target = tmp_path / "Ball-1a2b3c4d.pc2"
    dead, alive = _dead_pid(), os.getppid()
    mine = sf.temporary_path(target, ".tmp")
    files = {
        "dead": sf.temporary_path(target, ".tmp", dead),
        "alive": sf.temporary_path(target, ".tmp", alive),
        "mine": mine,
        "other host": tmp_path / f".{target.name}.otherhost-{dead}.tmp",
        "other cache, dead": sf.temporary_path(tmp_path / "Rock-00000000.pc2", ".tmp", dead),
        "not ours": tmp_path / f".notes.{sf.host()}-{dead}.txt",
    }
    for p in files.values():
        p.write_bytes(b"x")
    assert mine.name == f".{target.name}.{sf.host()}-{os.getpid()}.tmp"
    assert sf.remove_stale(target, ".tmp") == [files["dead"]]
    assert sf.remove_stale(target, ".tmp", (".pc2",)) == [files["other cache, dead"]]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(files[k].name for k in ("alive", "mine", "other host",
                                                                                          "not ours"))


@pytest.mark.skipif(os.name != "posix", reason="pids are only checked on POSIX")
def test_job_folders_of_gone_processes_are_removed(sf, monkeypatch, tmp_path):
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    dead = _dead_pid()
    old = tmp_path / f"cwf_job_{sf.host()}-{dead}_abc"
    (old / "sub").mkdir(parents=True)
    other = tmp_path / f"cwf_job_otherhost-{dead}_abc"
    other.mkdir()
    new = sf.temporary_folder("cwf_job_")
    assert os.path.basename(new).startswith(f"cwf_job_{sf.host()}-{os.getpid()}_")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([other.name, os.path.basename(new)])


def test_an_owner_record_without_its_cache_goes_once_nothing_bakes_it(tmp_path):
    cf = bare_module("pipeline.cache_files")
    owner = cf.Owner("0123456789abcdef", "Ball", "/shots/a.blend")
    lone, busy, kept = (tmp_path / f"{n}-{owner.key}.pc2" for n in ("Lone", "Busy", "Kept"))
    for cache in (lone, busy, kept):
        cf.write_owner(cache, owner)
    kept.write_bytes(b"cache")  # its cache is there
    bare_module("pipeline.stale_files").temporary_path(busy, ".tmp").write_bytes(b"x")  # being baked by this process
    assert cf.remove_orphans(tmp_path) == []  # too young: a bake records its owner just before its first frame
    old = time.time() - 2 * cf.ORPHAN_AGE
    for cache in (lone, busy, kept):
        os.utime(cf.owner_path(cache), (old, old))
    assert cf.remove_orphans(tmp_path) == [cf.owner_path(lone)]
    assert cf.read_owner(busy) == owner and cf.read_owner(kept) == owner
