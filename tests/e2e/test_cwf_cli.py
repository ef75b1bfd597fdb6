"""cwf_cli.py under the bpy module: the full headless job, and clear errors with exit code 1."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from _bake_helpers import cache_of

REPO = Path(__file__).resolve().parents[2]
CLI = REPO / "cwf_cli.py"

MAKE_BLEND = """
import sys
sys.path[:0] = [sys.argv[1]]
import bpy
from _bake_helpers import grid
bpy.ops.wm.read_factory_settings(use_empty=True)
V, F = grid(10)
me = bpy.data.meshes.new("Cloth"); me.from_pydata(V.tolist(), [], F.tolist()); me.update()
ob = bpy.data.objects.new("Cloth", me); bpy.context.scene.collection.objects.link(ob)
bpy.context.view_layer.objects.active = ob
bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 12
bpy.ops.wm.save_as_mainfile(filepath=sys.argv[2])
"""


def _run(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(CLI), *args], capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def shot(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("cli")
    blend = d / "shot.blend"
    subprocess.run([sys.executable, "-c", MAKE_BLEND, str(REPO / "tests"), str(blend)], check=True,
                   capture_output=True, timeout=120)
    return blend


def test_full_job_generate_edit_solve_bake_render(shot):
    blend = shot.parent / "job.blend"
    r = _run("--blend", str(shot), "--object", "Cloth", "--generate", "--wavelength", "0.5", "--amplitude", "0.03",
             "--axis", "1,0,0", "--edit-rotate", "90", "--patch-center", "0.5,0.5,0", "--patch-radius", "0.7",
             "--frames", "1-12", "--guide-frames", "5", "--levels", "1", "--mode", "pc2", "--render", "cycles",
             "--samples", "1", "--resolution", "32x24", "--render-every", "11", "--add-camera", "--save", str(blend))
    assert r.returncode == 0, r.stderr[-2000:]
    assert "cwf: baked 12 frames" in r.stdout
    cache = cache_of(shot.parent / "cwf_cache")
    frames = sorted(p.name for p in (shot.parent / "frames").iterdir())
    assert cache.is_file() and frames == ["frame_0001.png", "frame_0012.png"]
    # the saved file plays the bake: check with a fresh process
    check = f"""
import bpy, numpy as np, json
bpy.ops.wm.open_mainfile(filepath={str(blend)!r})
ob = bpy.data.objects["Cloth_CWF"]
out = []
for f in (1, 12):
    bpy.context.scene.frame_set(f)
    dg = bpy.context.evaluated_depsgraph_get(); m = ob.evaluated_get(dg).to_mesh()
    a = np.empty(len(m.vertices) * 3, np.float32); m.vertices.foreach_get("co", a)
    out.append(a.tolist())
raw = np.fromfile({str(cache)!r}, dtype="<f4", offset=32).reshape(12, -1)
print("RESULT", json.dumps([float(np.abs(np.array(out[0]) - raw[0]).max()), float(np.abs(np.array(out[1]) - raw[11]).max()),
      ob.modifiers["CWF Cache"].filepath]))
"""
    c = subprocess.run([sys.executable, "-c", check], capture_output=True, text=True, timeout=120)
    line = next(ln for ln in c.stdout.splitlines() if ln.startswith("RESULT"))
    e0, e1, path = json.loads(line[len("RESULT"):])
    assert e0 < 1e-6 and e1 < 1e-6 and path == f"//cwf_cache/{cache.name}"


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--object", "Nope"], "no object named 'Nope'"),
        (["--object", "Cloth"], "No solved frames on 'Cloth'"),
        (["--object", "Cloth", "--render", "cycles"], "has no camera"),
        (["--object", "Cloth", "--edit-rotate", "90"], "has no keyframe to edit"),
    ],
)
def test_errors_exit_1_with_a_clear_message(shot, args, message):
    r = _run("--blend", str(shot), *args)
    assert r.returncode == 1, (r.stdout[-1000:], r.stderr[-1000:])
    assert f"cwf: error: {message}" in r.stderr or message in r.stderr, r.stderr[-1000:]


def test_bad_arguments_exit_2():
    r = _run("--frames", "20-3")
    assert r.returncode == 2 and "frame range must look like" in r.stderr
    r = _run("--blend", "/nonexistent/x.blend")
    assert r.returncode == 1 and "no such .blend" in r.stderr


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--generate", "--wavelength", "0"], "Wavelength (wavelength) must be a finite number > 0, got 0.0"),
        (["--generate", "--amplitude", "-1"], "Amplitude (amplitude) must be a finite number >= 0, got -1.0"),
        (["--edit-rotate", "1e6"], "Rotate (rotate_deg) must be a finite number in -360..360, got 1000000.0"),
        (["--solve", "--guide-frames", "-3"], "Guide Frames (guide_frames) must be an integer in 3..400, got -3"),
        (["--workers", "0"], "Workers (workers) must be an integer in 1..256, got 0"),
        (["--levels", "7"], "Levels (levels) must be an integer in 0..6, got 7"),
        (["--mode", "shape_keys", "--scale", "nan", "--save"], "Wrinkle Scale (scale) must be a finite number >= 0, got nan"),
        (["--scale", "inf"], "Wrinkle Scale (scale) must be a finite number >= 0, got inf"),
        (["--render", "cycles", "--render-every", "0"], "Render Every (render_every) must be an integer >= 1, got 0"),
        # the wrinkle maps (issue 20 item 7)
        (["--mode", "maps", "--resolution", "50"], "Resolution (resolution) must be an integer in 64..16384, got 50"),
        (["--mode", "maps", "--resolution", "2048.5"], "Resolution (resolution) must be an integer in 64..16384, got 2048.5"),
        (["--mode", "maps", "--resolution", "20000"], "Resolution (resolution) must be an integer in 64..16384, got 20000"),
        (["--mode", "maps", "--margin", "-1"], "Margin (margin) must be an integer >= 0, got -1"),
        (["--mode", "maps", "--maps", "height,albedo"], "Maps (maps) must be one or more of height, normal, got 'albedo'"),
        (["--mode", "maps", "--normal-depth", "12"], "Normal Bit Depth (normal_depth) must be one of 8, 16, got 12"),
        (["--mode", "maps", "--normal-convention", "vulkan"],
         "Normal Convention (normal_convention) must be one of OPENGL, DIRECTX, got 'vulkan'"),
        (["--mode", "maps", "--generate", "--save"],
         "Mesh 'Cloth' has no UV map: unwrap it first (UV > Unwrap or Smart UV Project)"),
        (["--mode", "pc2", "--resolution", "1024"],
         "Resolution (resolution) is used by MAPS bakes only, not by a PC2 bake: leave it out, got 1024"),
        (["--mode", "shape_keys", "--uv-map", "UVMap"],
         "UV Map (uv_map) is used by MAPS bakes only, not by a SHAPE_KEYS bake: leave it out, got 'UVMap'"),
        (["--mode", "none", "--export", "x.obj"], "Export path must end in .usd, .usda, .usdc, .abc, got 'x.obj'"),
    ],
)
def test_out_of_domain_options_are_refused_before_any_work(shot, args, message):
    before = shot.read_bytes()
    r = _run("--blend", str(shot), "--object", "Cloth", *args)
    assert r.returncode == 1, (r.stdout[-1000:], r.stderr[-1000:])
    last = r.stderr.strip().splitlines()[-1]
    assert last == f"cwf: error: {message}", r.stderr[-1000:]
    assert "Error: " not in last and "Traceback" not in r.stderr
    assert shot.read_bytes() == before  # nothing saved, nothing changed
    assert not (shot.parent / "cwf_maps").exists()  # nothing written


@pytest.fixture(scope="module")
def uv_shot(tmp_path_factory) -> Path:
    """A solved 12 x 12 grid with a UV map (frames 1-12)."""
    from _bake_helpers import solved_grid_blend

    return solved_grid_blend(tmp_path_factory.mktemp("cli_maps"), n=12, last=12, uv=True)


def test_maps_mode_bakes_wires_renders_exports_and_saves(uv_shot, tmp_path):
    """``--mode maps`` with every map option, ``--use-maps``, a render and ``--export``: the maps
    written by the command line are the API's bytes, the saved .blend records them on the object."""
    import shutil

    blend = tmp_path / "shot.blend"
    shutil.copy(uv_shot, blend)
    opts = ["--resolution", "128", "--maps", "height,normal", "--uv-map", "UVMap", "--margin", "4",
            "--normal-convention", "directx", "--normal-depth", "16", "--height-precision", "full"]
    r = _run("--blend", str(blend), "--object", "Cloth", "--levels", "1", "--mode", "maps", *opts, "--use-maps",
             "--render", "cycles", "--samples", "1", "--render-resolution", "32x24", "--render-every", "11",
             "--add-camera", "--export", "//cloth.usdc", "--save")
    assert r.returncode == 0, r.stderr[-2000:]
    assert "cwf: baked 12 frames" in r.stdout and "24 maps and //cwf_maps/Cloth_maps.json" in r.stdout, r.stdout
    assert f"cwf: exported the bake of Cloth to {tmp_path / 'cloth.usdc'}" in r.stdout
    maps = tmp_path / "cwf_maps"
    side = json.loads((maps / "Cloth_maps.json").read_text())
    assert (side["resolution"], side["margin"], side["normal"]["convention"], side["frames"]) == (128, 4, "DIRECTX",
                                                                                                  list(range(1, 13)))
    assert side["normal"]["encoding"].startswith("PNG RGB 16-bit") and side["height"]["encoding"].endswith("float32")
    assert sorted(p.name for p in (tmp_path / "frames").iterdir()) == ["frame_0001.png", "frame_0012.png"]
    assert (tmp_path / "cloth.usdc").stat().st_size > 0
    check = f"""
import sys, json, bpy
sys.path.insert(0, {str(REPO)!r})
import cwf_cli
bpy.ops.wm.open_mainfile(filepath={str(blend)!r})
ext = cwf_cli.load_extension()
from importlib import import_module
api = import_module(ext.__name__ + ".cwf_addon.api")
mm = import_module(ext.__name__ + ".cwf_addon.material_maps")
ob = bpy.data.objects["Cloth"]
r = ob.cwf_bake
api.bake(ob, mode="MAPS", levels=1, resolution=128, uv_map="UVMap", margin=4, normal_convention="DIRECTX",
         normal_depth=16, height_precision="FULL", out={str(tmp_path / "api")!r})
print("RESULT", json.dumps([r.baked_mode, r.baked_resolution, mm.has_maps(ob), "Cloth_CWF" in bpy.data.objects]))
"""
    c = subprocess.run([sys.executable, "-c", check], capture_output=True, text=True, timeout=300)
    line = next((ln for ln in c.stdout.splitlines() if ln.startswith("RESULT")), None)
    assert line is not None, c.stderr[-2000:]
    assert json.loads(line[len("RESULT"):]) == ["MAPS", 128, True, False]
    for p in sorted(maps.iterdir()):
        if p.suffix in (".exr", ".png"):
            assert (tmp_path / "api" / p.name).read_bytes() == p.read_bytes(), p.name


def test_a_maps_bake_with_uvs_outside_the_tile_is_refused_naming_the_share(uv_shot, tmp_path):
    import shutil

    blend = tmp_path / "shot.blend"
    shutil.copy(uv_shot, blend)
    moved = f"""
import bpy, numpy as np
bpy.ops.wm.open_mainfile(filepath={str(blend)!r})
uv = bpy.data.objects["Cloth"].data.uv_layers["UVMap"].data
co = np.empty(len(uv) * 2); uv.foreach_get("uv", co); uv.foreach_set("uv", co + 0.4)
bpy.ops.wm.save_mainfile()
"""
    subprocess.run([sys.executable, "-c", moved], check=True, capture_output=True, timeout=120)
    before = blend.read_bytes()
    r = _run("--blend", str(blend), "--object", "Cloth", "--mode", "maps", "--resolution", "128", "--save")
    assert r.returncode == 1
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("cwf: error: UV map 'UVMap' of 'Cloth' has UVs outside 0..1") and "% of its texels" in last
    r = _run("--blend", str(blend), "--object", "Cloth", "--mode", "maps", "--uv-map", "Nope")
    assert r.stderr.strip().splitlines()[-1] == "cwf: error: Mesh 'Cloth' has no UV map 'Nope' (its UV maps: UVMap)"
    assert blend.read_bytes() == before and not (tmp_path / "cwf_maps").exists()


def test_quiet_silences_the_steps_and_the_solver(shot, tmp_path):
    out = tmp_path / "q.blend"
    r = _run("--blend", str(shot), "--object", "Cloth", "--generate", "--wavelength", "0.5", "--axis", "1,0,0", "--edit-rotate", "45",
             "--frames", "1-9", "--guide-frames", "5", "--mode", "none", "--quiet", "--save", str(out))
    assert r.returncode == 0, r.stderr[-2000:]
    ours = [ln for ln in r.stdout.splitlines() if ln.lower().startswith("cwf")]  # Blender's own "Info: Saved" stays
    assert ours == [], ours
    loud = _run("--blend", str(shot), "--object", "Cloth", "--generate", "--wavelength", "0.5", "--axis", "1,0,0", "--edit-rotate", "45",
                "--frames", "1-9", "--guide-frames", "5", "--mode", "none")
    assert loud.returncode == 0, loud.stderr[-2000:]
    assert "cwf: solve pair 1/1 iteration 1 " in loud.stdout and "cwf: solved in" in loud.stdout
    # what the solve will cost, said before it starts (a global edit: pipeline.solve_cost)
    said = [ln for ln in loud.stdout.splitlines() if ln.startswith("cwf: solving 1 keyframe pair(s) of Cloth: about ")]
    assert len(said) == 1 and said[0].endswith(" on this machine"), loud.stdout[-2000:]
    assert loud.stdout.index(said[0]) < loud.stdout.index("cwf: solve pair 1/1 iteration 1 ")


def test_user_errors_and_bugs_are_told_apart():
    import importlib.util

    spec = importlib.util.spec_from_file_location("cwf_cli_under_test", CLI)
    cli = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cli)

    class CWFError(ValueError):  # as pipeline.errors.CWFError, from whichever copy of the package
        pass

    CWFError.__module__ = "bl_ext.user_default.complex_wrinkle_fields.pipeline.errors"

    class SettingError(CWFError):
        pass

    assert cli.is_user_error(SettingError("x")) and cli.is_user_error(cli.CLIError("x"))
    assert not cli.is_user_error(ValueError("a bug")) and not cli.is_user_error(KeyError("k"))
    assert cli._one_line(RuntimeError("Error: Error: cannot write\n  the file")) == "cannot write the file"


@pytest.mark.parametrize("frames", [["--frames=-10-20"], ["--frames", "-10-20"], ["--frames", "-5--1"]])
def test_negative_frame_ranges_parse(shot, frames):
    """They reach the bake (which refuses the unsolved object), not argparse's exit 2."""
    r = _run("--blend", str(shot), "--object", "Cloth", *frames)
    assert r.returncode == 1 and r.stderr.strip() == "cwf: error: No solved frames on 'Cloth': add keyframes and run Solve " \
        "before baking", r.stderr[-1000:]


def test_verbose_default_and_quiet_levels(shot):
    base = ("--blend", str(shot), "--object", "Cloth", "--generate", "--wavelength", "0.5", "--axis", "1,0,0",
            "--edit-rotate", "45", "--frames", "1-9", "--guide-frames", "5", "--mode", "none")
    lines = {}
    for level in ("--verbose", None, "--quiet"):
        r = _run(*base, *([level] if level else []))
        assert r.returncode == 0 and r.stderr == "", r.stderr[-2000:]
        lines[level] = r.stdout.splitlines()
    ours = {k: [ln for ln in v if ln.startswith("cwf: ")] for k, v in lines.items()}
    assert "cwf: object 'Cloth', bake request None" in ours["--verbose"] and "cwf: generated a keyframe at frame 1" in ours["--verbose"]
    assert "cwf: object 'Cloth', bake request None" not in ours[None] and "cwf: generated a keyframe at frame 1" in ours[None]
    assert ours["--quiet"] == [] and len(ours[None]) < len(ours["--verbose"])
    solving = {k: [ln for ln in v if ln.startswith("cwf: solve pair ")] for k, v in ours.items()}
    assert len(solving["--verbose"]) > 22 >= len(solving[None]) >= 1  # every iteration / every 5% (or 10 s)
    r = _run(*base, "--verbose", "--quiet")
    assert r.returncode == 2 and "not allowed with argument" in r.stderr


def test_save_to_a_folder_or_a_read_only_mount_is_refused_before_any_work(shot, tmp_path):
    folder = tmp_path / "a_folder"
    folder.mkdir()
    r = _run("--blend", str(shot), "--object", "Cloth", "--generate", "--wavelength", "0.5", "--axis", "1,0,0",
             "--edit-rotate", "45", "--frames", "1-9", "--guide-frames", "5", "--out", str(tmp_path / "cache"),
             "--save", str(folder))
    assert r.returncode == 1 and r.stderr.strip() == f"cwf: error: cannot save to {folder}: it is a folder; give the " \
        "path of a .blend file", r.stderr[-2000:]
    assert not (tmp_path / "cache").exists() and "cwf: generated" not in r.stdout  # refused before any work
    mnt = tmp_path / "ro"
    mnt.mkdir()
    if not sys.platform.startswith("linux") or os.geteuid() != 0:
        pytest.skip("needs root on Linux to mount a read-only tmpfs")
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m,ro", "tmpfs", str(mnt)], capture_output=True).returncode:
        pytest.skip("mount failed")
    try:
        r = _run("--blend", str(shot), "--object", "Cloth", "--out", str(tmp_path / "cache"), "--save", str(mnt / "s.blend"))
        assert r.returncode == 1 and r.stderr.strip() == (f"cwf: error: cannot save {mnt / 's.blend'}: the folder {mnt} is "
                                                          "not writable (read-only?)"), r.stderr[-2000:]
        assert not (tmp_path / "cache").exists()
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


# the command line with the memory that is available made tiny: the bake's upsampler refuses
LOW_MEMORY = """
import sys
sys.path[:0] = [sys.argv[1]]
import cwf_cli
ext = cwf_cli.load_extension()
import importlib
importlib.import_module(ext.__name__ + ".solver.sysmem").available_memory = lambda: 1024**2
sys.exit(cwf_cli.main(sys.argv[2:]))
"""


def test_the_memory_budget_refusal_is_one_line(shot, tmp_path):
    r = subprocess.run([sys.executable, "-c", LOW_MEMORY, str(REPO), "--blend", str(shot), "--object", "Cloth",
                        "--generate", "--wavelength", "0.5", "--axis", "1,0,0", "--edit-rotate", "45", "--frames", "1-9",
                        "--guide-frames", "5", "--levels", "2", "--out", str(tmp_path / "cache")],
                       capture_output=True, text=True, timeout=300)
    err = r.stderr.strip().splitlines()
    assert r.returncode == 1 and len(err) == 1 and "Traceback" not in r.stderr, r.stderr[-2000:]
    assert err[0].startswith("cwf: error: Cannot bake 'Cloth' at 2 levels: ") and "memory budget of 0.00 GB" in err[0], err
    assert sorted(p.name for p in (tmp_path / "cache").iterdir()) == []  # no cache, no owner record, no temporary file


# a signal that arrives in the middle of the save (from a handler Blender runs while it writes)
SIGNAL_IN_SAVE = """
import os, runpy, signal, sys
import bpy
from bpy.app.handlers import persistent

sig = getattr(signal, sys.argv[1])


@persistent
def interrupt(*_):
    os.kill(os.getpid(), sig)


bpy.app.handlers.save_pre.append(interrupt)
sys.argv = sys.argv[2:]
runpy.run_path(sys.argv[0], run_name="__main__")
"""


@pytest.mark.parametrize(("sig", "code"), [("SIGINT", 130), ("SIGTERM", 143)])
def test_a_signal_during_the_save_stops_it_with_the_file_unchanged(shot, tmp_path, sig, code):
    blend = tmp_path / "shot.blend"
    blend.write_bytes(shot.read_bytes())
    r = subprocess.run([sys.executable, "-c", SIGNAL_IN_SAVE, sig, str(CLI), "--blend", str(blend), "--object", "Cloth",
                        "--generate", "--wavelength", "0.5", "--axis", "1,0,0", "--edit-rotate", "45", "--frames", "1-9",
                        "--guide-frames", "5", "--mode", "shape_keys", "--levels", "1", "--save"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == code, (r.returncode, r.stderr[-2000:])
    assert r.stderr.strip() == f"cwf: error: the save of shot.blend was interrupted by {sig}: the previous file is " \
        "unchanged", r.stderr[-2000:]
    assert "cwf: saved" not in r.stdout and blend.read_bytes() == shot.read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["shot.blend"]  # no hidden copy left


def test_a_bake_that_is_not_saved_puts_back_the_bake_the_blend_on_disk_plays(shot, tmp_path):
    """Without --save the .blend on disk still plays the previous bake: a re-bake elsewhere deleted
    its cache, one in the same folder at other levels overwrote it (found by an exploratory TD
    run).  The previous files go back at the end; the new ones stay where they differ."""
    import shutil

    blend = tmp_path / "shot.blend"
    shutil.copy(shot, blend)
    r = _run("--blend", str(blend), "--object", "Cloth", "--generate", "--axis", "1,0,0", "--edit-rotate", "45",
             "--frames", "1-6", "--guide-frames", "3", "--levels", "1", "--save")
    assert r.returncode == 0, r.stderr[-2000:]
    cache = cache_of(tmp_path / "cwf_cache")
    saved, blend_bytes = cache.read_bytes(), blend.read_bytes()
    for extra in (("--out", str(tmp_path / "other")), ("--levels", "2")):  # elsewhere; the same file, bigger
        r = _run("--blend", str(blend), "--object", "Cloth", "--frames", "1-6", *("--levels", "1"), *extra)
        assert r.returncode == 0, r.stderr[-2000:]
        assert f"cwf: not saved (--save): put back 1 file(s) of the bake shot.blend plays: {cache}" in r.stdout
        assert cache.read_bytes() == saved and blend.read_bytes() == blend_bytes
    assert cache_of(tmp_path / "other").is_file()  # the unsaved bake's own file stays
