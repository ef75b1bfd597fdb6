"""Caches cannot collide (issue 25 item 1): a cache belongs to one object of one .blend by its name
and its owner record (``pipeline/cache_files.py``); a bake never writes over another's cache and
Remove Bake only deletes what its object owns.  Two shots baked into one folder, one after the
other and at once (real processes), each play their own wrinkles."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from _bake_helpers import (
    bake_modules,
    bare_module,
    cache_files_of,
    cache_of,
    coarse_object,
    solved_grid_blend,
)

REPO = Path(__file__).resolve().parents[2]
CLI = [sys.executable, str(REPO / "cwf_cli.py")]


# --- the naming and owner records, without bpy ----------------------------------------------------
def test_names_and_owner_records(tmp_path):
    cf = bare_module("pipeline.cache_files")
    blend = tmp_path / "shot.blend"
    blend.write_bytes(b"x")
    a = cf.Owner("0123456789abcdef", "Ball.L", str(blend))
    names = {cf.cache_name("Ball_L", o, ".pc2") for o in (
        a, cf.Owner("fedcba9876543210", "Ball_L", str(blend)),  # another object, the same cleaned name
        cf.Owner(a.cache_id, "Ball.L", str(tmp_path / "copy.blend")),  # the same object in a copy of the .blend
    )}
    assert len(names) == 3 and all(n.startswith("Ball_L-") and len(n) == len("Ball_L-12345678.pc2") for n in names)
    cache = tmp_path / cf.cache_name("Ball_L", a, ".pc2")
    assert cf.read_owner(cache) is None and not cf.owned_by(cache, a)
    assert cf.write_owner(cache, a) is True and cf.write_owner(cache, a) is False  # created, then rewritten
    assert cf.owner_path(cache).name == f".{cache.name}.owner" and cf.read_owner(cache) == a
    assert cf.owned_by(cache, a)
    assert not cf.owned_by(cache, cf.Owner("fedcba9876543210", "Ball.L", str(blend)))  # another object
    copy = tmp_path / "copy.blend"
    copy.write_bytes(b"x")
    assert not cf.owned_by(cache, cf.Owner(a.cache_id, "Ball.L", str(copy)))  # a copy: the original still exists
    blend.unlink()  # the project moved: the cache is the object's own wherever its .blend is now
    assert cf.owned_by(cache, cf.Owner(a.cache_id, "Ball.L", str(copy)))
    cf.write_owner(cache, cf.Owner(a.cache_id, "Ball.L", ""))  # baked before the .blend was first saved
    assert cf.owned_by(cache, cf.Owner(a.cache_id, "Ball.L", str(copy)))
    # a copy of the project folder (the .blend and its caches) to start a new version: the copied
    # record describes the original's file, so the copy belongs to the copied object
    blend.write_bytes(b"x")
    cf.write_owner(cache, a)
    (tmp_path / "v02").mkdir()
    moved = tmp_path / "v02" / cache.name
    moved.write_bytes(b"pc2")
    cf.owner_path(moved).write_bytes(cf.owner_path(cache).read_bytes())
    v02 = cf.Owner(a.cache_id, "Ball.L", str(tmp_path / "v02" / "shot.blend"))
    assert cf.owned_by(moved, v02) and not cf.owned_by(cache, v02)  # the original's stays the original's
    assert not cf.owned_by(moved, cf.Owner("fedcba9876543210", "Ball.L", v02.blend))  # another object's: never
    # a map sequence's frames are owned by the record of its sidecar
    side = tmp_path / "Ball_maps.json"
    assert cf.record_holder(tmp_path / "Ball_normal.0012.png") == side == cf.record_holder(side)
    assert cf.owner_path(tmp_path / "Ball_height.-003.exr") == tmp_path / ".Ball_maps.json.owner"
    cf.write_owner(side, a)
    frame = tmp_path / "Ball_height.0001.exr"
    frame.write_bytes(b"exr")
    assert cf.owned_by(frame, a) and cf.remove(frame) and cf.owner_path(side).exists()  # the record stays
    cf.owner_path(cache).write_text("{not json")
    assert cf.read_owner(cache) is None and not cf.owned_by(cache, a)
    cache.write_bytes(b"pc2")
    assert cf.remove(cache) and not cache.exists() and not cf.owner_path(cache).exists()
    assert not cf.remove(cache)


# --- in one .blend ----------------------------------------------------------------------------------
@pytest.fixture
def env(factory_scene, registered_extension):
    return factory_scene, bake_modules()


def _bake(m, obj, src, out, **settings):
    from _bake_helpers import upsampler_class

    request = m.bake_scene.BakeRequest(levels=1, out=str(out), **settings)
    return m.bake_scene.bake(obj, request, source=src, upsampler=upsampler_class()(src.V, src.F, 1))


def test_names_that_clean_alike_get_their_own_caches_and_removals(env, tmp_path):
    bpy, m = env
    (a, sa), (b, sb) = coarse_object(bpy, m, "Ball.L", (1, 5)), coarse_object(bpy, m, "Ball_L", (1, 9))
    ra, rb = _bake(m, a, sa, tmp_path), _bake(m, b, sb, tmp_path)
    fa, fb = Path(ra.files[0]), Path(rb.files[0])
    assert fa != fb and fa.name.startswith("Ball_L-") and fb.name.startswith("Ball_L-")
    assert a.cwf_bake.cache_id and a.cwf_bake.cache_id != b.cwf_bake.cache_id
    kept = fb.read_bytes()
    assert m.bake_scene.remove_bake(a) == [str(fa)]
    assert fb.read_bytes() == kept and b.cwf_bake.result == rb.object  # the other's bake is untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == cache_files_of(fb)
    # a re-bake writes over its own cache, in place
    again = _bake(m, b, sb, tmp_path, scale=0.5)
    assert again.files == rb.files and Path(again.files[0]).read_bytes() != kept
    assert sorted(p.name for p in tmp_path.iterdir()) == cache_files_of(fb)


def test_a_duplicated_baked_object_does_not_own_the_originals_bake(env, tmp_path):
    bpy, m = env
    obj, src = coarse_object(bpy, m, "Ball", (1, 5))
    res = _bake(m, obj, src, tmp_path)
    cache = Path(res.files[0])
    dup = obj.copy()  # Shift+D: the bake record and the cache id are copied with the object
    dup.data = obj.data.copy()
    bpy.context.scene.collection.objects.link(dup)
    assert dup.cwf_bake.cache_id == obj.cwf_bake.cache_id and dup.cwf_bake.baked_files == obj.cwf_bake.baked_files
    assert m.bake_scene.find_result(dup) is None  # the result names its own source
    assert m.bake_scene.remove_bake(dup) == [] and cache.is_file() and obj.cwf_bake.result == res.object
    assert dup.cwf_bake.baked_files == ""  # the copied record is cleared, nothing else
    rd = _bake(m, dup, src, tmp_path)
    assert dup.cwf_bake.cache_id != obj.cwf_bake.cache_id and Path(rd.files[0]) != cache and cache.is_file()


def test_a_file_of_another_owner_in_the_way_is_never_written_over(env, tmp_path):
    bpy, m = env
    cf = m.bake_scene.cache_files
    obj, src = coarse_object(bpy, m, "Ball", (1, 5))
    obj.cwf_bake.cache_id = "00112233aabbccdd"
    me = cf.Owner("00112233aabbccdd", "Ball", "")
    target = tmp_path / cf.cache_name("Ball", me, ".pc2")
    for owner in (None, cf.Owner("99999999aaaaaaaa", "Rock", "/elsewhere/other.blend")):
        target.write_bytes(b"somebody else's")
        if owner is not None:
            cf.write_owner(target, owner)
        whose = "belongs to 'Rock' of /elsewhere/other.blend" if owner else "was not written by a bake of this object"
        with pytest.raises(m.bake_scene.BakeError, match=rf"Cannot bake 'Ball' of a .blend that was never saved to "
                                                           rf"{target}: that file {whose}; move it away"):
            _bake(m, obj, src, tmp_path)
        assert target.read_bytes() == b"somebody else's" and obj.cwf_bake.result is None


def test_a_copy_of_the_blend_bakes_its_own_cache_and_leaves_the_originals(env, tmp_path):
    bpy, m = env
    shared = tmp_path / "shared_cache"
    obj, src = coarse_object(bpy, m, "Ball", (1, 5))
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "v01.blend"))
    first = Path(bpy.path.abspath(_bake(m, bpy.data.objects["Ball"], src, shared).files[0]))
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "v01.blend"))
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "v02.blend"))  # the next version starts as a copy
    original = first.read_bytes()
    obj = bpy.data.objects["Ball"]
    second = Path(bpy.path.abspath(_bake(m, obj, src, shared, scale=0.5).files[0]))
    assert second != first and first.read_bytes() == original  # v01 still plays its own
    assert json.loads(cf_read(first))["blend"] == str(tmp_path / "v01.blend")
    m.bake_scene.remove_bake(obj)
    assert first.read_bytes() == original and not second.exists()


def cf_read(cache: Path) -> str:
    return cache.with_name(f".{cache.name}.owner").read_text()


# --- two shots, real processes ---------------------------------------------------------------------
PLAYED = """
import json, sys
import numpy as np
import bpy
bpy.ops.wm.open_mainfile(filepath=sys.argv[1])
ob = bpy.data.objects["Cloth_CWF"]
path = bpy.path.abspath(ob.modifiers["CWF Cache"].filepath)
out = []
for f in range(1, 13):
    bpy.context.scene.frame_set(f)
    m = ob.evaluated_get(bpy.context.evaluated_depsgraph_get()).to_mesh()
    a = np.empty(len(m.vertices) * 3, np.float32)
    m.vertices.foreach_get("co", a)
    out.append(a)
np.save(sys.argv[2], np.stack(out))
print("CACHE", path)
"""


def _played(blend: Path, out: Path) -> tuple[np.ndarray, Path]:
    """Every frame the saved ``blend`` plays (a fresh process) and the cache it plays."""
    r = subprocess.run([sys.executable, "-c", PLAYED, str(blend), str(out)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    return np.load(out), Path(next(ln for ln in r.stdout.splitlines() if ln.startswith("CACHE"))[6:])


def _bake_cmd(blend: Path) -> list[str]:
    return [*CLI, "--blend", str(blend), "--object", "Cloth", "--levels", "1", "--quiet", "--save"]


def test_two_shots_baked_into_one_folder_each_play_their_own_wrinkles(tmp_path_factory, tmp_path):
    """The default ``//cwf_cache`` beside two shots whose objects are both named Cloth: baked one after
    the other, then both again at once, each .blend plays what it baked alone in a folder of its own."""
    sources = {"A": solved_grid_blend(tmp_path_factory.mktemp("shot_a"), n=8, last=12),
               "B": solved_grid_blend(tmp_path_factory.mktemp("shot_b"), n=8, last=12, keys=(6,))}
    want = {}
    for name, src in sources.items():  # each shot alone
        alone = tmp_path / f"alone_{name}"
        alone.mkdir()
        shutil.copy(src, alone / "shot.blend")
        r = subprocess.run(_bake_cmd(alone / "shot.blend"), capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
        want[name] = np.fromfile(cache_of(alone / "cwf_cache"), dtype="<f4", offset=32).reshape(12, -1)
    assert not np.allclose(want["A"], want["B"], atol=1e-4)  # two different animations
    shots = tmp_path / "shots"
    shots.mkdir()
    blends = {name: shots / f"shot{name}.blend" for name in sources}
    for name, src in sources.items():
        shutil.copy(src, blends[name])

    def check(when: str) -> None:
        caches = {}
        for name, blend in blends.items():
            played, caches[name] = _played(blend, tmp_path / f"played_{name}.npy")
            worst = float(np.abs(played.reshape(12, -1) - want[name]).max())
            assert worst < 1e-6, f"{when}: shot {name} plays other wrinkles (max difference {worst})"
        assert caches["A"] != caches["B"] and caches["A"].parent == caches["B"].parent == shots / "cwf_cache"
        assert sorted(p.name for p in (shots / "cwf_cache").iterdir()) == sorted(
            cache_files_of(caches["A"]) + cache_files_of(caches["B"]))  # nothing else: no temporary file

    for blend in blends.values():  # one after the other
        r = subprocess.run(_bake_cmd(blend), capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
    check("one after the other")
    procs = [subprocess.Popen(_bake_cmd(b), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for b in blends.values()]  # both re-baked at once
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    check("at once")
