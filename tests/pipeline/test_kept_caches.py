"""``pipeline/kept_caches.py`` without bpy: generations of a cache kept aside for undo (hard links,
no copies), put back, put away, limited to the undo steps, deleted when the session ends or its
process is gone, and moved where hard links fail."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from _bake_helpers import bare_module


@pytest.fixture
def m():
    return bare_module("pipeline.kept_caches"), bare_module("pipeline.cache_files")


def _write(cf, path, data: bytes, bake_id: str):
    path.write_bytes(data)
    cf.write_owner(path, cf.Owner("00112233aabbccdd", "Ball", "", bake_id))


def test_generations_are_kept_by_bake_id_and_put_back(m, tmp_path):
    kc, cf = m
    k = kc.KeptCaches("1-test")
    cache = tmp_path / "Ball-12345678.pc2"
    assert k.keep(cache) is None  # nothing there
    _write(cf, cache, b"first", "a" * 16)
    assert k.keep(cache) == "a" * 16 and k.keep(cache) == "a" * 16  # once
    kept = k.kept(cache, "a" * 16)
    assert kept.read_bytes() == b"first" and os.path.samefile(kept, cache)  # a hard link: no copy
    assert cf.read_owner(kept).bake_id == "a" * 16
    # a re-bake replaces the file by a rename (as every bake writes it): the kept link keeps the old bytes
    new = tmp_path / "new"
    new.write_bytes(b"second")
    os.replace(new, cache)
    cf.write_owner(cache, cf.Owner("00112233aabbccdd", "Ball", "", "b" * 16))
    assert kept.read_bytes() == b"first"
    assert k.restore(cache, "a" * 16)  # undo: the first is back, the second kept on the way
    assert cache.read_bytes() == b"first" and cf.read_owner(cache).bake_id == "a" * 16
    assert k.bake_ids(cache) == ["a" * 16, "b" * 16]
    assert k.restore(cache, "b" * 16) and cache.read_bytes() == b"second"  # redo
    assert not k.restore(cache, "c" * 16)  # never kept
    assert k.put_away(cache) and not cache.exists() and not cf.owner_path(cache).exists()
    assert k.kept(cache, "b" * 16).read_bytes() == b"second"
    assert k.caches() == [cache]
    assert k.forget(cache) == 2 and k.bake_ids(cache) == []
    assert not k.put_away(cache)


def test_a_file_without_a_bake_id_is_never_kept_or_put_away(m, tmp_path):
    kc, cf = m
    k = kc.KeptCaches("1-test")
    cache = tmp_path / "Old.pc2"
    cache.write_bytes(b"0.1")
    cf.write_owner(cache, cf.Owner("00112233aabbccdd", "Old", ""))  # a cache of an older version
    assert k.keep(cache) is None and not k.put_away(cache) and cache.read_bytes() == b"0.1"
    assert not (tmp_path / kc.STORE).exists()


def test_at_most_limit_generations_and_none_without_undo(m, tmp_path):
    kc, cf = m
    k = kc.KeptCaches("1-test")
    cache = tmp_path / "Ball-12345678.pc2"
    for i in range(5):
        _write(cf, cache, f"gen {i}".encode(), f"{i:016x}")
        k.keep(cache, limit=3)
    assert k.bake_ids(cache) == [f"{i:016x}" for i in (2, 3, 4)]  # the oldest went
    _write(cf, cache, b"gen 5", "5" * 16)
    assert k.keep(cache, limit=0) is None  # undo off (no undo steps): nothing kept


def test_clear_deletes_the_sessions_store_and_a_dead_sessions_store_goes_too(m, tmp_path):
    kc, cf = m
    cache = tmp_path / "Ball-12345678.pc2"
    _write(cf, cache, b"x", "a" * 16)
    # a session of a process that is gone (a crash): its folder goes when another keeps there
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    gone = kc.KeptCaches(f"{int(dead.stdout)}-dead")
    gone.keep(cache)
    alive = kc.KeptCaches(f"{os.getpid()}-other")  # a session still running: its folder stays
    alive.keep(cache)
    k = kc.KeptCaches()
    _write(cf, cache, b"y", "b" * 16)
    k.keep(cache)
    names = sorted(p.name for p in (tmp_path / kc.STORE).iterdir())
    assert names == sorted([alive.session, k.session])
    k.clear()
    assert sorted(p.name for p in (tmp_path / kc.STORE).iterdir()) == [alive.session]
    alive.clear()
    assert not (tmp_path / kc.STORE).exists()  # the last one out removes the store folder
    assert cache.read_bytes() == b"y"  # the cache itself is never touched


def test_without_hard_links_a_deleted_cache_is_moved_and_a_replaced_one_not_kept(m, tmp_path, monkeypatch):
    kc, cf = m

    def no_links(*_a, **_k):
        raise OSError(1, "Operation not permitted")

    monkeypatch.setattr(kc.os, "link", no_links)
    k = kc.KeptCaches("1-test")
    cache = tmp_path / "Ball-12345678.pc2"
    _write(cf, cache, b"x", "a" * 16)
    assert k.keep(cache) is None and cache.is_file()  # no link: not kept (a re-bake is flagged instead)
    assert k.keep(cache, move=True) == "a" * 16 and not cache.exists()  # Remove Bake: moved aside
    assert k.restore(cache, "a" * 16) and cache.read_bytes() == b"x"  # copied back
