"""``cwf_addon.bake_files``: where a bake's files go ('//' beside the .blend, stored relative), whose
they are (the object's cache id; a duplicate gets its own), which file a bake may write over, and
which recorded files Remove Bake deletes (headless bpy; the bakes themselves are in
``tests/pipeline/test_cache_files.py``)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest


@pytest.fixture
def env(factory_scene, registered_extension, tmp_path):
    from complex_wrinkle_fields.cwf_addon import bake_files
    from complex_wrinkle_fields.pipeline import cache_files
    from complex_wrinkle_fields.pipeline.errors import BakeError

    bpy = factory_scene
    return bpy, bake_files, cache_files, BakeError


def _obj(bpy, name):
    ob = bpy.data.objects.new(name, bpy.data.meshes.new(name))
    bpy.context.scene.collection.objects.link(ob)
    return ob


def test_output_folders_relative_to_the_blend(env, tmp_path):
    bpy, bf, _, BakeError = env
    with pytest.raises(BakeError, match="No output folder given"):
        bf.resolve_output_dir("")
    with pytest.raises(BakeError, match="relative to the .blend, but this .blend has never been saved"):
        bf.resolve_output_dir("//cache")
    folder, stored = bf.resolve_output_dir(str(tmp_path / "abs"))
    assert folder == (tmp_path / "abs").resolve() and stored == str(folder)  # unsaved: absolute
    (tmp_path / "shot").mkdir()
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "shot" / "a.blend"))
    folder, stored = bf.resolve_output_dir("//cwf_cache")
    assert folder == (tmp_path / "shot" / "cwf_cache").resolve() and stored == "//cwf_cache"
    assert bf.stored_path(tmp_path / "abs" / "x.pc2") == "//../abs/x.pc2"  # a moved project keeps working
    assert bf.absolute_path("//../abs/x.pc2") == (tmp_path / "abs" / "x.pc2").resolve()
    assert bf.absolute_path(str(tmp_path / "y.pc2")) == (tmp_path / "y.pc2").resolve()


def test_folders_that_cannot_be_made_or_written(env, tmp_path):
    bpy, bf, _, BakeError = env
    (tmp_path / "file").write_text("x")
    with pytest.raises(BakeError, match="Cannot create the output folder .*file/sub"):
        bf.ensure_folder(tmp_path / "file" / "sub")
    bf.ensure_folder(tmp_path / "new" / "deep")
    assert (tmp_path / "new" / "deep").is_dir()
    if os.geteuid() != 0:  # root writes anywhere
        ro = tmp_path / "ro"
        ro.mkdir(mode=0o500)
        try:
            with pytest.raises(BakeError, match="is not writable"):
                bf.ensure_folder(ro)
        finally:
            ro.chmod(0o700)


def test_the_cache_owner_is_the_objects_id_and_a_duplicate_gets_its_own(env, tmp_path):
    bpy, bf, cf, _ = env
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "a.blend"))
    a = _obj(bpy, "Cloth")
    fresh = bf.cache_owner(a)
    assert len(fresh.cache_id) == 16 and fresh.object == "Cloth" and fresh.blend == str((tmp_path / "a.blend").resolve())
    assert bf.cache_owner(a).cache_id != fresh.cache_id  # none recorded yet: a new one each time
    a.cwf_bake.cache_id = "0123456789abcdef"
    assert bf.cache_owner(a).cache_id == "0123456789abcdef"
    own = bf.cache_owner(a)
    path, stored = bf.pc2_target(a, "//c", own)
    assert path.parent == (tmp_path / "c").resolve() and path.parent.is_dir()
    assert path.name == cf.cache_name("Cloth", own, ".pc2") and stored == f"//c/{path.name}"
    b = _obj(bpy, "Cloth.001")
    b.cwf_bake.cache_id = a.cwf_bake.cache_id  # a duplicate copies the record (neither holds a bake yet)
    assert bf.cache_owner(b).cache_id != a.cwf_bake.cache_id
    assert bf.cache_owner(b, "fedcba9876543210").cache_id == "fedcba9876543210"  # given: used as it is


def test_a_bake_writes_only_over_its_own_files(env, tmp_path):
    bpy, bf, cf, BakeError = env
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "a.blend"))
    ob = _obj(bpy, "Cloth")
    ob.cwf_bake.cache_id = "0123456789abcdef"
    me = bf.cache_owner(ob)
    target = tmp_path / "Cloth-x.pc2"
    bf.check_target(ob, target, me)  # free
    target.write_bytes(b"x")
    with pytest.raises(BakeError, match=r"that file was not written by a bake of this object; move it away"):
        bf.check_target(ob, target, me)
    cf.write_owner(target, me)
    bf.check_target(ob, target, me)  # its own: a re-bake
    other = cf.Owner("ffffffffffffffff", "Shirt", str(tmp_path / "b.blend"))
    (tmp_path / "b.blend").write_bytes(b"x")  # the other .blend exists: its record counts
    cf.write_owner(target, other)
    with pytest.raises(BakeError, match=r"that file belongs to 'Shirt' of .*b\.blend"):
        bf.check_target(ob, target, me)
    orphan = tmp_path / "Cloth-y.pc2"
    orphan.write_bytes(b"x")  # recorded by this object's bake before its owner record (interrupted)
    ob.cwf_bake.baked_files = json.dumps([bf.stored_path(orphan)])
    bf.check_target(ob, orphan, me)


def test_remove_bake_deletes_only_what_the_object_owns(env, tmp_path):
    bpy, bf, cf, _ = env
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "a.blend"))
    src, other = _obj(bpy, "Cloth"), _obj(bpy, "Shirt")
    src.cwf_bake.cache_id = "0123456789abcdef"
    me = bf.cache_owner(src)
    mine, theirs, old, shared, kept = (tmp_path / f"{n}.pc2" for n in ("mine", "theirs", "old", "shared", "kept"))
    for p in (mine, theirs, old, shared, kept):
        p.write_bytes(b"x")
    cf.write_owner(mine, me)
    cf.write_owner(kept, me)
    cf.write_owner(theirs, cf.Owner("ffffffffffffffff", "Shirt", bpy.data.filepath))
    other.cwf_bake.baked_files = json.dumps([str(shared)])  # no owner record, and the other object records it
    files = [str(p) for p in (mine, theirs, old, shared, kept)]
    owned = bf.owned_files(src, [other], files, keep=[kept])
    assert owned == [mine.resolve(), old.resolve()]  # old: no record (version 0.1), nobody else records it
    assert bf.delete(owned + [tmp_path / "gone.pc2"]) == [str(mine.resolve()), str(old.resolve())]
    assert sorted(p.name for p in tmp_path.iterdir()) == [".kept.pc2.owner", ".theirs.pc2.owner", "a.blend", "kept.pc2",
                                                          "shared.pc2", "theirs.pc2"]
    dup = _obj(bpy, "Cloth.001")  # a copy of the record whose bake another object holds
    dup.cwf_bake.cache_id = src.cwf_bake.cache_id
    res = _obj(bpy, "Cloth_CWF")
    src.cwf_bake.result = res
    res.cwf_bake.source = src
    assert bf.holds_record(src) and not bf.holds_record(dup)
    assert bf.owned_files(dup, [], [str(kept)]) == []


def test_a_file_that_cannot_be_deleted_is_a_bake_error(env, tmp_path, monkeypatch):
    bpy, bf, cf, BakeError = env
    p = tmp_path / "x.pc2"
    p.write_bytes(b"x")

    def busy(path):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(cf, "remove", busy)
    with pytest.raises(BakeError, match=r"Cannot delete baked file .*x\.pc2: Permission denied"):
        bf.delete([p])
    assert Path(p).exists()
