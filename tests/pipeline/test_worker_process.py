"""``pipeline.worker_process``: what the solve's worker processes share: the boot code that loads the
stand-alone ``solver`` (no add-on, no bpy), the JSON lines they report on, their environment and
which interpreter runs them (no bpy)."""

from __future__ import annotations

import io
import os
import subprocess
import sys
from pathlib import Path

import pytest
from _bake_helpers import bare_module


@pytest.fixture(scope="module")
def wp():
    return bare_module("pipeline.worker_process")


def test_json_lines_skip_what_is_not_a_report(wp):
    stream = io.StringIO('{"type": "ready"}\nOMP: a library printing\n  {"type": "progress", "it": 3}  \n{"broken"\n\n[1, 2]\n')
    assert list(wp.json_lines(stream)) == [{"type": "ready"}, {"type": "progress", "it": 3}]


def test_the_boot_code_loads_the_solver_alone(wp, tmp_path):
    code = wp.BOOT_SOLVER + (
        "import cwf_solver.mesh as m, json\n"
        "print(json.dumps({'file': m.__file__, 'bpy': 'bpy' in sys.modules,"
        " 'addon': any(k.startswith(('complex_wrinkle_fields', 'cwf_bare_tree', 'pipeline')) for k in sys.modules)}))\n"
    )
    r = subprocess.run([wp.python_executable(), "-c", code, str(wp.SOLVER_DIR)], capture_output=True, text=True,
                       env=wp.child_env(), timeout=120, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    (msg,) = wp.json_lines(io.StringIO(r.stdout))
    assert Path(msg["file"]).parent == wp.SOLVER_DIR and (wp.SOLVER_DIR / "__init__.py").is_file()
    assert not msg["bpy"] and not msg["addon"]


def test_the_child_environment(wp, monkeypatch, tmp_path):
    monkeypatch.setattr(sys, "path", [str(tmp_path), "", str(tmp_path / "missing"), *sys.path])
    env = wp.child_env()
    paths = env["PYTHONPATH"].split(os.pathsep)
    assert paths[0] == str(tmp_path) and str(tmp_path / "missing") not in paths and "" not in paths
    assert env["PYTHONUNBUFFERED"] == "1"
    assert env is not os.environ


def test_the_interpreter_is_pythons_own_or_the_bundled_one(wp, monkeypatch, tmp_path):
    assert wp.python_executable() == sys.executable  # a python binary: used as it is
    ver = f"python{sys.version_info.major}.{sys.version_info.minor}"
    monkeypatch.setattr(sys, "executable", str(tmp_path / "blender"))  # a Blender build reporting itself
    (tmp_path / "bin").mkdir()
    (tmp_path / "bin" / ver).write_text("")
    monkeypatch.setattr(sys, "prefix", str(tmp_path))
    assert wp.python_executable() == str(tmp_path / "bin" / ver)
    (tmp_path / "bin" / ver).unlink()
    monkeypatch.setattr(wp.shutil, "which", lambda name: f"/usr/bin/{name}" if name == ver else None)
    assert wp.python_executable() == f"/usr/bin/{ver}"
    monkeypatch.setattr(wp.shutil, "which", lambda name: None)
    with pytest.raises(bare_module("pipeline.errors").JobFailedError, match="no Python interpreter found .*Thread worker"):
        wp.python_executable()
