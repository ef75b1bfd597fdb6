"""cwf_cli.py under the bpy module: the full headless job, and clear errors with exit code 1."""

from __future__ import annotations

import json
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
