"""Farm chunk commands as separate processes: any order, in parallel, re-run, same bytes as one
process; a missing chunk or pair makes finish/apply fail naming it (issue 15)."""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from _bake_helpers import cache_files_of, cache_of, listing, read_state, solved_grid_blend

REPO = Path(__file__).resolve().parents[2]
CLI = [sys.executable, str(REPO / "cwf_cli.py")]
LEVELS = "3"


def _run(*args, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *map(str, args)], capture_output=True, text=True, timeout=300, **kw)


# ``python cwf_cli.py ...`` in a Python where ``import bpy`` fails, as on a farm machine without Blender
NO_BPY = """
import importlib.abc, runpy, sys
class NoBpy(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == "bpy" or name.startswith("bpy."):
            raise ImportError("no bpy on this machine")
sys.meta_path.insert(0, NoBpy())
sys.argv = sys.argv[1:]
runpy.run_path(sys.argv[0], run_name="__main__")
"""


def _start(*args) -> subprocess.Popen:
    return subprocess.Popen([*CLI, *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.fixture(scope="module")
def solved(tmp_path_factory) -> Path:
    """Two keyframe pairs (1-20, 20-40) on a 12 x 12 grid, solved in one process."""
    return solved_grid_blend(tmp_path_factory.mktemp("farm"), n=12, last=40, keys=(20,), guide=5, uv=True)


@pytest.fixture(scope="module")
def reference(solved) -> Path:
    """The one-process bake of frames 1-40 at 3 levels."""
    out = solved.parent / "reference"
    r = _run("--blend", solved, "--object", "Cloth", "--levels", LEVELS, "--frames", "1-40", "--out", out, "--quiet")
    assert r.returncode == 0, r.stderr
    return cache_of(out)


def _shot(solved: Path, tmp_path: Path) -> Path:
    blend = tmp_path / "shot.blend"
    shutil.copy(solved, blend)
    return blend


def _prepare(blend: Path) -> Path:
    r = _run("bake-prepare", "--blend", blend, "--object", "Cloth", "--levels", LEVELS, "--frames", "1-40", "--out", "//cache")
    assert r.returncode == 0, r.stderr
    job = Path(re.search(r"prepared (\S+\.cwfbake) ", r.stdout)[1])  # <cache folder>/<name>-<owner key>.cwfbake
    assert job.parent == blend.parent / "cache" and job.name.startswith("Cloth-") and (job / "job.json").is_file()
    return job


def test_chunks_in_parallel_out_of_order_and_rerun_equal_one_process(solved, reference, tmp_path):
    blend = _shot(solved, tmp_path)
    job = _prepare(blend)
    procs = [_start("bake-chunk", "--job", job, "--frames", fr) for fr in ("31-40", "11-20", "1-10", "21-30")]
    for p in procs:
        out, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    # a re-run after a (pretend) failure, on a machine without Blender
    r = subprocess.run([sys.executable, "-c", NO_BPY, str(REPO / "cwf_cli.py"), "bake-chunk", "--job", str(job),
                        "--frames", "11-20"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and "baked frames 11-20" in r.stdout, r.stderr
    r = _run("bake-finish", "--blend", blend, "--job", job)
    assert r.returncode == 0, r.stderr
    assert "finished 40 frames" in r.stdout and f"saved {blend}" in r.stdout
    cache = job.with_suffix(".pc2")
    assert cache.read_bytes() == reference.read_bytes()
    assert listing(cache.parent) == cache_files_of(cache)  # job and staging file gone
    st = read_state(blend, tmp_path / "state.npz")
    assert st["mods"] == [["MESH_CACHE", f"//cache/{cache.name}", 1.0]]


def test_missing_or_damaged_frames_fail_finish_naming_them(solved, reference, tmp_path):
    blend = _shot(solved, tmp_path)
    before = blend.read_bytes()
    job = _prepare(blend)
    for fr in ("1-10", "31-40"):
        assert _run("bake-chunk", "--job", job, "--frames", fr).returncode == 0
    r = _run("bake-finish", "--blend", blend, "--job", job)
    assert r.returncode == 1
    assert "frames 11-30 are missing" in r.stderr and r.stderr.startswith("cwf: error:"), r.stderr
    cache = job.with_suffix(".pc2")
    assert not cache.exists() and blend.read_bytes() == before  # nothing attached, nothing saved
    for fr in ("11-20", "21-30"):
        assert _run("bake-chunk", "--job", job, "--frames", fr).returncode == 0
    staging = cache.with_name(f".{cache.name}.farm")
    n_verts = int(np.frombuffer(staging.read_bytes()[16:20], "<i4")[0])
    with open(staging, "r+b") as fh:  # a chunk machine wrote frame 5 wrongly (or a disk flipped a bit)
        fh.seek(32 + 4 * n_verts * 12 + 100)
        fh.write(b"\x7f")
    r = _run("bake-finish", "--blend", blend, "--job", job)
    assert r.returncode == 1 and "frames 5 do not match what their chunk wrote" in r.stderr, r.stderr
    assert _run("bake-chunk", "--job", job, "--frames", "1-10").returncode == 0
    r = _run("bake-finish", "--blend", blend, "--job", job)
    assert r.returncode == 0, r.stderr
    assert cache.read_bytes() == reference.read_bytes()


def test_bad_chunk_requests_are_refused(solved, tmp_path):
    blend = _shot(solved, tmp_path)
    job = _prepare(blend)
    r = _run("bake-chunk", "--job", job, "--frames", "35-45")
    assert r.returncode == 1 and "frames 35-45 are not inside the prepared bake's frames 1-40" in r.stderr
    r = _run("bake-chunk", "--job", tmp_path / "nope.cwfbake", "--frames", "1-2")
    assert r.returncode == 1 and "does not exist: run the prepare command first" in r.stderr
    r = _run("bake-chunk", "--job", job, "--frames", "5-1")
    assert r.returncode == 2 and "first <= last" in r.stderr
    assert not list((job / "done").glob("*"))  # no marker for a refused chunk


def test_solve_pairs_as_processes_equal_the_one_process_solve(solved, tmp_path):
    blend = _shot(solved, tmp_path)
    ref = read_state(solved, tmp_path / "ref.npz")
    job = tmp_path / "Cloth.cwfsolve"
    r = _run("solve-prepare", "--blend", blend, "--object", "Cloth", "--guide-frames", "5", "--job", job)
    assert r.returncode == 0 and "2 keyframe pairs" in r.stdout, r.stderr
    r = _run("solve-pair", "--job", job, "--pair", "2")
    assert r.returncode == 0, r.stderr
    r = _run("solve-apply", "--blend", blend, "--job", job)
    assert r.returncode == 1 and "keyframe pair(s) 1 of 2 have no result" in r.stderr, r.stderr
    procs = [_start("solve-pair", "--job", job, "--pair", k) for k in ("1", "2")]  # pair 2 again, at the same time
    for p in procs:
        assert p.wait(timeout=300) == 0, p.stderr.read()
    r = _run("solve-apply", "--blend", blend, "--job", job, "--save", tmp_path / "applied.blend")
    assert r.returncode == 0, r.stderr
    got = read_state(tmp_path / "applied.blend", tmp_path / "got.npz")
    for key in ("z", "omega", "times"):
        np.testing.assert_array_equal(got[key], ref[key])
    assert bool(got["current"]) and got["z"].shape[0] == 2


def test_discarding_a_bake_moves_its_folder_out_of_a_late_chunks_way(solved, tmp_path, extension, monkeypatch):
    """A chunk still running when its bake is discarded (a cancelled Dask task runs to its end)
    cannot write its marker into the folder being removed: the folder is renamed first."""
    from complex_wrinkle_fields.pipeline import chunks

    blend = _shot(solved, tmp_path)
    job_dir = _prepare(blend)
    removed = []
    real = shutil.rmtree

    def rmtree(path, ignore_errors=False):
        # the late chunk, as bake_chunk writes its marker, while the folder is removed
        with pytest.raises(FileNotFoundError):
            (job_dir / "done").mkdir(exist_ok=True)
        removed.append(Path(path))
        real(path, ignore_errors=ignore_errors)

    monkeypatch.setattr(chunks.shutil, "rmtree", rmtree)
    chunks.discard_bake(chunks.BakeJob.open(job_dir))
    assert len(removed) == 1 and removed[0] != job_dir and removed[0].parent == job_dir.parent
    assert list(job_dir.parent.iterdir()) == []  # neither the job, its renamed folder, nor the staging cache


def test_a_farm_finish_installs_what_a_one_process_bake_installs(solved, tmp_path, registered_extension):
    """One install path (``bake_scene.install_bake``): the same object, record, Mesh Cache and cache
    bytes from a one-process bake and from prepare + chunks + finish, the preview removed by both;
    the source's Mirror is kept on the result by both (a copy above the cache)."""
    import bpy
    from _bake_helpers import installed_bake, open_with_preview
    from complex_wrinkle_fields.cwf_addon import api, farm
    from complex_wrinkle_fields.pipeline import chunks

    settings = dict(levels=1, frames=(3, 37), out="//cache", scale=0.8)
    obj = open_with_preview(bpy, solved, tmp_path / "local")
    obj.modifiers.new("Mirror", "MIRROR").show_render = False
    api.bake(obj, **settings)
    local = installed_bake(bpy, "Cloth")
    assert local["preview"] is None and local["preview_objects"] == [] and local["source_hidden"] == (True, True)
    assert local["modifiers"][0][:4] == ("CWF Cache", "MESH_CACHE", "PC2", "//cache/Cloth-<key>.pc2")
    assert local["modifiers"][1:] == [("Mirror", "MIRROR", True, False)]
    assert local["owned"] == [True] and local["cache_id"] == (True, True)

    obj = open_with_preview(bpy, solved, tmp_path / "farm")
    obj.modifiers.new("Mirror", "MIRROR").show_render = False
    job = farm.prepare_bake(obj, api.bake_request(obj, **settings))
    for a, b in reversed(chunks.split_frames(3, 37, 10)):
        chunks.bake_chunk(job.path, a, b)
    res = farm.finish_bake(job.path)
    assert installed_bake(bpy, "Cloth") == local
    cache = cache_of(tmp_path / "farm" / "cache")
    assert res.info["chunked"] and (res.n_frames, res.files) == (35, [f"//cache/{cache.name}"])
    assert listing(cache.parent) == cache_files_of(cache)  # job and staging gone


# --- farm steps are transactions (issue 25 item 2) ---------------------------------------------------
@contextlib.contextmanager
def _tmpfs(where: Path, size: str = "16m"):
    """A tmpfs mounted at ``where`` (root only: skipped otherwise), unmounted at the end."""
    where.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (needs root): {r.stderr.strip()}")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], capture_output=True)


def _remount(where: Path, mode: str) -> None:
    subprocess.run(["mount", "-o", f"remount,{mode}", str(where)], check=True, capture_output=True)


def _fill(where: Path) -> Path:
    """Fill the filesystem of ``where`` to the last byte; returns the filler file."""
    filler = where / "filler"
    fd = os.open(filler, os.O_WRONLY | os.O_CREAT)
    try:
        for block in (65536, 1):
            try:
                while os.write(fd, b"\0" * block):
                    pass
            except OSError:  # no space left
                pass
    finally:
        os.close(fd)
    return filler


def _snapshot(*folders: Path) -> dict[str, bytes]:
    """Every file under ``folders`` (hidden ones too) and its bytes."""
    return {str(p): p.read_bytes() for f in folders for p in sorted(f.rglob("*")) if p.is_file() and p.name != "filler"}


def _finish_fails(args: list, snap: dict, folders: tuple[Path, ...], message: str) -> None:
    r = _run(*args)
    assert r.returncode == 1 and r.stderr.startswith("cwf: error:") and message in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
    assert _snapshot(*folders) == snap  # the job, the caches and the .blend exactly as they were


def test_bake_finish_keeps_its_job_until_the_blend_is_saved(solved, reference, tmp_path):
    cache_dir = tmp_path / "cache"
    with _tmpfs(tmp_path / "mnt") as mnt:
        blend = mnt / "shot.blend"
        shutil.copy(solved, blend)
        r = _run("bake-prepare", "--blend", blend, "--object", "Cloth", "--levels", LEVELS, "--frames", "1-40",
                 "--out", cache_dir)
        assert r.returncode == 0, r.stderr
        job = Path(re.search(r"prepared (\S+\.cwfbake) ", r.stdout)[1])
        assert _run("bake-chunk", "--job", job, "--frames", "1-40").returncode == 0
        folders = (cache_dir, mnt)
        snap = _snapshot(*folders)
        finish = ["bake-finish", "--blend", blend, "--job", job]
        (tmp_path / "a_folder").mkdir()
        _finish_fails([*finish, "--save", tmp_path / "a_folder"], snap, folders, "it is a folder")
        _finish_fails([*finish, "--save", tmp_path / "nowhere" / "x.blend"], snap, folders, "does not exist")
        _remount(mnt, "ro")
        _finish_fails(finish, snap, folders, f"the folder {mnt} is not writable")
        _remount(mnt, "rw")
        filler = _fill(mnt)
        _finish_fails(finish, snap, folders, f"cannot save {blend}")  # the disk fills while the .blend is written
        filler.unlink()
        r = _run(*finish)  # the same command again, with room
        assert r.returncode == 0, r.stderr
        cache = job.with_suffix(".pc2")
        assert cache.read_bytes() == reference.read_bytes() and not job.exists()
        assert listing(cache_dir) == cache_files_of(cache)
        assert read_state(blend, tmp_path / "s.npz")["mods"] == [["MESH_CACHE", f"//../cache/{cache.name}", 1.0]]

        # a re-bake over that cache: a failed save puts the old cache back under the saved .blend
        r = _run("bake-prepare", "--blend", blend, "--object", "Cloth", "--levels", LEVELS, "--frames", "1-40",
                 "--out", cache_dir, "--scale", "0.5")
        assert r.returncode == 0 and f"prepared {job} " in r.stdout, r.stderr  # the object's own cache again
        assert _run("bake-chunk", "--job", job, "--frames", "1-40").returncode == 0
        snap = _snapshot(*folders)
        filler = _fill(mnt)
        _finish_fails(finish, snap, folders, f"cannot save {blend}")
        assert cache.read_bytes() == reference.read_bytes()
        filler.unlink()
        assert _run(*finish).returncode == 0
        assert cache.read_bytes() != reference.read_bytes() and not job.exists()
        assert listing(cache_dir) == cache_files_of(cache)


def test_solve_apply_keeps_its_job_until_the_blend_is_saved(solved, tmp_path):
    ref = read_state(solved, tmp_path / "ref.npz")
    job = tmp_path / "Cloth.cwfsolve"
    with _tmpfs(tmp_path / "mnt") as mnt:
        blend = mnt / "shot.blend"
        shutil.copy(solved, blend)
        r = _run("solve-prepare", "--blend", blend, "--object", "Cloth", "--guide-frames", "5", "--job", job)
        assert r.returncode == 0, r.stderr
        for k in ("1", "2"):
            assert _run("solve-pair", "--job", job, "--pair", k).returncode == 0
        folders = (job, mnt)
        snap = _snapshot(*folders)
        apply = ["solve-apply", "--blend", blend, "--job", job]
        (tmp_path / "a_folder").mkdir()
        _finish_fails([*apply, "--save", tmp_path / "a_folder"], snap, folders, "it is a folder")
        _remount(mnt, "ro")
        _finish_fails(apply, snap, folders, f"the folder {mnt} is not writable")
        _remount(mnt, "rw")
        filler = _fill(mnt)
        _finish_fails(apply, snap, folders, f"cannot save {blend}")
        filler.unlink()
        r = _run(*apply)
        assert r.returncode == 0, r.stderr
        assert not job.exists()  # applied and saved: the job is done
        got = read_state(blend, tmp_path / "got.npz")
        for key in ("z", "omega", "times"):
            np.testing.assert_array_equal(got[key], ref[key])


@pytest.mark.parametrize(("frames", "message"), [
    ("2", "Guide Frames (guide_frames) must be an integer in 3..400, got 2"),
    ("-5", "Guide Frames (guide_frames) must be an integer in 3..400, got -5"),
])
def test_solve_prepare_checks_its_settings(solved, tmp_path, frames, message):
    blend = _shot(solved, tmp_path)
    r = _run("solve-prepare", "--blend", blend, "--object", "Cloth", "--guide-frames", frames, "--job", tmp_path / "j")
    assert r.returncode == 1 and message in r.stderr and not (tmp_path / "j").exists(), r.stderr


def test_bake_prepare_checks_its_settings(solved, tmp_path):
    blend = _shot(solved, tmp_path)
    for args, message in ((["--levels", "9"], "Levels (levels) must be an integer in 0..6, got 9"),
                          (["--scale", "nan"], "Wrinkle Scale (scale) must be a finite number >= 0, got nan")):
        r = _run("bake-prepare", "--blend", blend, "--object", "Cloth", "--out", tmp_path / "c", *args)
        assert r.returncode == 1 and message in r.stderr and not (tmp_path / "c").exists(), r.stderr


# --- wrinkle maps as farm chunks (issue 20) -----------------------------------------------------------
MAP_ARGS = ("--mode", "maps", "--resolution", "256", "--levels", LEVELS, "--frames", "1-40")

READ_RECORD = """
import json, sys, bpy
bpy.ops.wm.open_mainfile(filepath=sys.argv[1])
sys.path.insert(0, sys.argv[2])
import cwf_cli
cwf_cli.load_extension()
r = bpy.data.objects["Cloth"].cwf_bake
print("RESULT", json.dumps([r.baked_mode, json.loads(r.baked_files or "[]"), "Cloth_CWF" in bpy.data.objects]))
"""


def _record(blend: Path) -> list:
    c = subprocess.run([sys.executable, "-c", READ_RECORD, str(blend), str(REPO)], capture_output=True, text=True,
                       timeout=120)
    line = next((ln for ln in c.stdout.splitlines() if ln.startswith("RESULT")), None)
    assert line is not None, c.stderr[-2000:]
    return json.loads(line[len("RESULT"):])


def _maps_of(folder: Path) -> dict[str, bytes]:
    """The maps and the sidecar in ``folder`` (not the hidden owner record: its .blend differs)."""
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file() and not p.name.startswith(".")}


@pytest.fixture(scope="module")
def maps_reference(solved) -> dict[str, bytes]:
    """The one-process map bake of frames 1-40 at 3 levels, 256 x 256."""
    out = solved.parent / "maps_reference"
    r = _run("--blend", solved, "--object", "Cloth", *MAP_ARGS, "--out", out, "--quiet")
    assert r.returncode == 0, r.stderr
    files = _maps_of(out)
    assert len(files) == 81  # 40 frames x 2 maps and the sidecar
    return files


def test_map_chunks_in_parallel_out_of_order_and_rerun_equal_one_process(solved, maps_reference, tmp_path):
    blend = _shot(solved, tmp_path)
    r = _run("bake-prepare", "--blend", blend, "--object", "Cloth", *MAP_ARGS, "--out", "//maps")
    assert r.returncode == 0 and "staged maps" in r.stdout, r.stderr
    job = Path(re.search(r"prepared (\S+\.cwfbake) ", r.stdout)[1])
    maps = blend.parent / "maps"
    assert job.parent == maps and job.name.startswith("Cloth-") and (job / "maps.npz").is_file()
    for fr in ("1-10", "31-40"):
        assert _run("bake-chunk", "--job", job, "--frames", fr).returncode == 0
    r = _run("bake-finish", "--blend", blend, "--job", job)
    assert r.returncode == 1 and "frames 11-30 are missing" in r.stderr and r.stderr.startswith("cwf: error:"), r.stderr
    assert _maps_of(maps) == {}  # nothing in place yet
    procs = [_start("bake-chunk", "--job", job, "--frames", fr) for fr in ("21-30", "11-20")]
    for p in procs:
        _out, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    # a chunk machine wrote frame 5 wrongly: named, then re-run on a machine without Blender
    with open(job / "maps.staging" / "Cloth_height.0005.exr", "r+b") as fh:
        fh.seek(200)
        fh.write(b"\x7f")
    r = _run("bake-finish", "--blend", blend, "--job", job)
    assert r.returncode == 1 and "frames 5 do not match what their chunk wrote" in r.stderr, r.stderr
    r = subprocess.run([sys.executable, "-c", NO_BPY, str(REPO / "cwf_cli.py"), "bake-chunk", "--job", str(job),
                        "--frames", "1-10"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and "baked frames 1-10" in r.stdout, r.stderr
    r = _run("bake-finish", "--blend", blend, "--job", job)
    assert r.returncode == 0, r.stderr
    assert "finished 40 frames" in r.stdout and "80 maps and //maps/Cloth_maps.json" in r.stdout, r.stdout
    assert _maps_of(maps) == maps_reference  # every image and the sidecar: the one-process bytes
    assert not job.exists() and sorted(p.name for p in maps.iterdir() if p.name.startswith(".")) == [
        ".Cloth_maps.json.owner"]
    mode, files, has_object = _record(blend)
    assert (mode, len(files), files[-1], has_object) == ("MAPS", 81, "//maps/Cloth_maps.json", False)


def test_map_bake_finish_keeps_its_job_until_the_blend_is_saved(solved, maps_reference, tmp_path):
    maps = tmp_path / "maps"
    with _tmpfs(tmp_path / "mnt") as mnt:
        blend = mnt / "shot.blend"
        shutil.copy(solved, blend)

        def prepare_and_chunk(*extra) -> tuple[Path, list]:
            r = _run("bake-prepare", "--blend", blend, "--object", "Cloth", *MAP_ARGS, "--out", maps, *extra)
            assert r.returncode == 0, r.stderr
            job = Path(re.search(r"prepared (\S+\.cwfbake) ", r.stdout)[1])
            assert _run("bake-chunk", "--job", job, "--frames", "1-40").returncode == 0
            return job, ["bake-finish", "--blend", blend, "--job", job]

        job, finish = prepare_and_chunk()
        folders = (maps, mnt)
        snap = _snapshot(*folders)
        _remount(mnt, "ro")
        _finish_fails(finish, snap, folders, f"the folder {mnt} is not writable")
        _remount(mnt, "rw")
        filler = _fill(mnt)
        _finish_fails(finish, snap, folders, f"cannot save {blend}")  # the maps go back into the job's staging
        filler.unlink()
        assert _run(*finish).returncode == 0
        assert _maps_of(maps) == maps_reference and not job.exists()
        # a re-bake over those maps: a failed save puts the old maps back under the saved .blend
        job, finish = prepare_and_chunk("--scale", "0.5")
        snap = _snapshot(*folders)
        filler = _fill(mnt)
        _finish_fails(finish, snap, folders, f"cannot save {blend}")
        assert _maps_of(maps) == maps_reference
        filler.unlink()
        assert _run(*finish).returncode == 0
        new = _maps_of(maps)
        assert sorted(new) == sorted(maps_reference) and new != maps_reference and not job.exists()
        assert _record(blend)[0] == "MAPS"


@pytest.mark.parametrize(("args", "message"), [
    (["--resolution", "50"], "Resolution (resolution) must be an integer in 64..16384, got 50"),
    (["--margin", "-1"], "Margin (margin) must be an integer >= 0, got -1"),
    (["--maps", "height,albedo"], "Maps (maps) must be one or more of height, normal, got 'albedo'"),
    (["--uv-map", "Nope"], "Mesh 'Cloth' has no UV map 'Nope' (its UV maps: UVMap)"),
    (["--normal-depth", "12"], "Normal Bit Depth (normal_depth) must be one of 8, 16, got 12"),
])
def test_map_bake_prepare_checks_its_settings(solved, tmp_path, args, message):
    blend = _shot(solved, tmp_path)
    r = _run("bake-prepare", "--blend", blend, "--object", "Cloth", "--mode", "maps", "--out", tmp_path / "m", *args)
    assert r.returncode == 1 and r.stderr.strip().splitlines()[-1] == f"cwf: error: {message}", r.stderr
    assert not (tmp_path / "m").exists()
    r = _run("bake-prepare", "--blend", blend, "--object", "Cloth", "--out", tmp_path / "c", "--resolution", "512")
    assert r.returncode == 1 and "Resolution (resolution) is used by MAPS bakes only, not by a PC2 bake" in r.stderr


def test_a_farm_map_bake_of_a_moving_base_installs_what_a_one_process_bake_does(tmp_path, registered_extension,
                                                                                factory_scene):
    """A deforming base: ``bake-prepare`` keeps its tangent frames of every frame in the job, the
    chunks bake each frame's normal map in its own frames, and the finish installs the one-process
    bake's files and record."""
    import bpy
    from _maps_helpers import bending_sheet
    from complex_wrinkle_fields.cwf_addon import api, farm
    from complex_wrinkle_fields.pipeline import chunks

    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "sheet.blend"))
    obj = bending_sheet(bpy, api)
    settings = dict(mode="MAPS", levels=1, resolution=128, normal_convention="DIRECTX")
    api.bake(obj, out="//one", **settings)
    one = _maps_of(tmp_path / "one")
    record = {k: getattr(obj.cwf_bake, k) for k in ("baked_mode", "baked_frame_start", "baked_frame_end",
                                                    "baked_resolution", "baked_maps", "baked_uv_map")}
    job = farm.prepare_bake(obj, api.bake_request(obj, out="//farm", **settings))
    assert job.maps and len(job.map_inputs()[1]) == 5  # the tangent frames of each baked frame
    for a, b in ((4, 5), (1, 3)):
        chunks.bake_chunk(job.path, a, b)
    res = farm.finish_bake(job.path)
    assert _maps_of(tmp_path / "farm") == one and len(one) == 11
    assert res.info["chunked"] and res.files[-1] == "//farm/Sheet_maps.json" and not job.path.exists()
    assert {k: getattr(obj.cwf_bake, k) for k in record} == record
