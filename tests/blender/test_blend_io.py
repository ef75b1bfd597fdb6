"""``cwf_addon.blend_io``: a .blend is saved through a checked copy renamed over the target, so a
failed or truncated write leaves the previous file; the checks of a target and of a written file."""

from __future__ import annotations

import os

import pytest


@pytest.fixture
def blend_io(factory_scene, registered_extension):
    from complex_wrinkle_fields.cwf_addon import blend_io

    _add(factory_scene, "Empty")
    return blend_io


def _add(bpy, name: str) -> None:
    """An empty linked to the scene (an unlinked object is not saved)."""
    bpy.context.scene.collection.objects.link(bpy.data.objects.new(name, None))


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


def test_save_writes_a_copy_that_opens_and_leaves_no_temporary_file(blend_io, factory_scene, tmp_path):
    bpy = factory_scene
    target = tmp_path / "shot.blend"
    assert blend_io.save_blend(target) == target.resolve()
    assert bpy.data.filepath == ""  # saved as a copy: the open file keeps its (lack of a) path
    assert sorted(p.name for p in tmp_path.iterdir()) == ["shot.blend"]
    blend_io.check_blend_file(target)
    _add(bpy, "Second")
    blend_io.save_blend(target)  # over an existing file
    with bpy.data.libraries.load(str(target)) as (data_from, _):
        assert sorted(data_from.objects) == ["Empty", "Second"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["shot.blend"]


def test_a_copy_that_fails_its_check_keeps_the_previous_file(blend_io, factory_scene, tmp_path, monkeypatch):
    target = tmp_path / "shot.blend"
    blend_io.save_blend(target)
    old = target.read_bytes()
    _add(factory_scene, "Second")

    def damaged(path):
        raise blend_io.SaveError(f"the written copy {os.path.basename(path)} is truncated")

    monkeypatch.setattr(blend_io, "check_blend_file", damaged)
    with pytest.raises(blend_io.SaveError, match=r"cannot save .*shot\.blend: .*truncated.*the previous file is unchanged"):
        blend_io.save_blend(target)
    assert target.read_bytes() == old
    assert sorted(p.name for p in tmp_path.iterdir()) == ["shot.blend"]  # the copy is gone too


def test_save_targets_are_checked_before_any_work(blend_io, tmp_path):
    with pytest.raises(blend_io.SaveError, match="never saved: give a path"):
        blend_io.check_save_target()  # the factory scene has no path
    with pytest.raises(blend_io.SaveError, match="it is a folder"):
        blend_io.check_save_target(tmp_path)
    with pytest.raises(blend_io.SaveError, match="the folder .*missing.* does not exist"):
        blend_io.check_save_target(tmp_path / "missing" / "x.blend")
    with pytest.raises(blend_io.SaveError, match=r"copy\.txt: give the path of a \.blend file \(ending in \.blend\)"):
        blend_io.check_save_target(tmp_path / "copy.txt")  # Blender would write a .blend named copy.txt
    assert blend_io.check_save_target(tmp_path / "X.BLEND").name == "X.BLEND"
    assert blend_io.check_save_target(tmp_path / "x.blend") == (tmp_path / "x.blend").resolve()
    if os.geteuid() != 0:  # root may write into any folder
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        try:
            with pytest.raises(blend_io.SaveError, match="not writable"):
                blend_io.check_save_target(ro / "x.blend")
        finally:
            ro.chmod(0o700)


def test_files_that_are_not_blend_files_are_refused_and_a_compressed_one_passes(blend_io, factory_scene, tmp_path):
    other = tmp_path / "image.blend"
    other.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 200)
    with pytest.raises(blend_io.SaveError, match="is not a .blend file"):
        blend_io.check_blend_file(other)
    with pytest.raises(blend_io.SaveError, match="cannot read back"):
        blend_io.check_blend_file(tmp_path / "missing.blend")
    packed = tmp_path / "packed.blend"
    factory_scene.ops.wm.save_as_mainfile(filepath=str(packed), copy=True, compress=True)
    assert packed.read_bytes()[:4] == b"\x28\xb5\x2f\xfd"  # zstd: no ENDB to look for, read back instead
    blend_io.check_blend_file(packed)
    packed.write_bytes(packed.read_bytes()[: packed.stat().st_size // 2])
    with pytest.raises(blend_io.SaveError, match="cannot be read back"):
        blend_io.check_blend_file(packed)
