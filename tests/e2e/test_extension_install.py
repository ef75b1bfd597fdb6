"""The built zip installs into a fresh Blender session, registers everything, runs a small job
(generate, edit, solve, bake, playback) and leaves cleanly; the other Python's zip is refused.

Runs on both test Blenders (./dev test): bpy 5.0.1 checks the py311 zip, bpy 5.3.1 the py313 one.

Each check runs ``tests/blender_install_check.py`` in a new Python with bpy whose user folders
(``BLENDER_USER_RESOURCES`` and friends) are a temporary directory, so nothing touches the
developer's own Blender. The zip is built (or reused when up to date) by
``tools/build_extension.py``, which needs the wheels (downloaded once into ``wheels/``).
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "matrix"))
import verdict  # noqa: E402  (tests/matrix/verdict.py: also used by tools/matrix.py)

REPO = Path(__file__).resolve().parents[2]
CHECK = Path(__file__).resolve().parents[1] / "blender_install_check.py"
MANIFEST = tomllib.loads((REPO / "blender_manifest.toml").read_text(encoding="utf-8"))
PACKAGE_ID = MANIFEST["id"]

pytestmark = pytest.mark.slow


def build_zip(python: str, platform: str = "linux-x64") -> Path:
    proc = subprocess.run(
        [sys.executable, str(REPO / "tools" / "build_extension.py"), "--platform", platform, "--python", python],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, f"build failed:\n{proc.stdout}\n{proc.stderr}"
    tag = "py" + python.replace(".", "")
    path = REPO / "dist" / f"{PACKAGE_ID}-{MANIFEST['version']}-{tag}-{platform.replace('-', '_')}.zip"
    assert path.is_file(), f"build reported success but {path} is missing:\n{proc.stdout}"
    return path


def run_check(zip_path: Path, user_dir: Path, workflow: Path | None = None) -> tuple[dict, str]:
    user_dir.mkdir(parents=True, exist_ok=True)
    if workflow:
        workflow.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    for var in ("CONFIG", "SCRIPTS", "EXTENSIONS", "DATAFILES"):
        env.pop(f"BLENDER_USER_{var}", None)
    env["BLENDER_USER_RESOURCES"] = str(user_dir)
    env["BLENDER_USER_EXTENSIONS"] = str(user_dir / "extensions")
    env["BLENDER_USER_CONFIG"] = str(user_dir / "config")
    env["BLENDER_USER_SCRIPTS"] = str(user_dir / "scripts")
    proc = subprocess.run(
        [sys.executable, str(CHECK), str(zip_path), PACKAGE_ID, *(["--workflow", str(workflow)] if workflow else [])],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
        cwd=user_dir,
    )
    out = proc.stdout + proc.stderr
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("CWF_RESULT ")]
    assert lines, f"no result from the Blender process (exit {proc.returncode}):\n{out}"
    result = json.loads(lines[-1].removeprefix("CWF_RESULT "))
    assert "fatal" not in result, result["fatal"] + "\n" + out
    return result, out


def source_class_names(extension) -> set[str]:
    """``sub_package.ClassName`` for every class in the source tree's ``CLASSES`` tuples."""
    names = set()
    for sub_name, sub in vars(extension).items():
        classes = getattr(sub, "CLASSES", None)
        if isinstance(classes, tuple) and hasattr(sub, "__path__"):
            names |= {f"{sub_name}.{cls.__name__}" for cls in classes}
    return names


# The zip for the Python running these tests (3.11: bpy 5.0, 3.13: bpy 5.3) and the other one.
THIS_PYTHON = f"{sys.version_info[0]}.{sys.version_info[1]}"
OTHER_PYTHON = {"3.11": "3.13", "3.13": "3.11"}.get(THIS_PYTHON)


@pytest.fixture(scope="module")
def this_python_zip() -> Path:
    if OTHER_PYTHON is None:
        pytest.fail(f"the zips are built for Python 3.11 and 3.13; this test runs on {THIS_PYTHON}")
    return build_zip(THIS_PYTHON)


def test_zip_installs_registers_runs_unregisters_and_reenables(this_python_zip, tmp_path, extension):
    user = tmp_path / "user"
    res, out = run_check(this_python_zip, user, workflow=tmp_path / "job")
    assert res["python"] == list(sys.version_info[:2])
    problems = verdict.install_problems(res, str(tmp_path), source_class_names(extension))
    problems += verdict.workflow_problems(res) + verdict.own_warnings(res)
    assert not problems, "\n".join(problems) + "\n" + out[-3000:]
    assert res["workflow"]["pc2_moves"]["1-5"] > 1e-3  # the edit turns the waves between the keyframes
    # both bakes play the same solve on the same fine mesh
    assert res["workflow"]["pc2_vertices"] == res["workflow"]["keys_vertices"]


def test_other_python_zip_is_refused_by_this_blender(tmp_path):
    """The other Python's zip is refused at install (not a crash at import): by the Python check
    (Blender 5.0 gets the cp313 zip) or the version range (Blender 5.3 gets the 4.2-5.0 cp311 zip)."""
    zip_path = build_zip(OTHER_PYTHON)
    res, out = run_check(zip_path, tmp_path / "user")
    assert not res["enabled_after_install"], out
    assert not res["imported"], f"the Python {OTHER_PYTHON} build was imported by a Python {THIS_PYTHON} Blender"
    why = res.get("install_error", "") + out
    assert "isn't compatible" in why or "must be less than the maximum version" in why, out
    site = Path(res["site_packages"])
    assert not (site / "scipy").exists(), f"Python {OTHER_PYTHON} wheels were installed into a Python {THIS_PYTHON} Blender"


def test_build_without_wheels_names_what_is_missing(tmp_path):
    proc = subprocess.run(
        [
            sys.executable, str(REPO / "tools" / "build_extension.py"),
            "--platform", "windows-x64", "--python", "3.11", "--offline",
            "--wheels-dir", str(tmp_path / "empty"), "--dist", str(tmp_path / "dist"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2, proc.stdout + proc.stderr
    for package in ("scipy==1.16.3", "libigl==2.6.3", "cvxopt==1.3.3", "OpenEXR==3.5.3", "pypng==0.20220715.0"):
        assert f"{package} for windows-x64" in proc.stderr, proc.stderr
    assert not (tmp_path / "dist").exists()


def _build_module():
    if "build_extension" not in sys.modules:  # registered first: its dataclasses look themselves up there
        spec = importlib.util.spec_from_file_location("build_extension", REPO / "tools" / "build_extension.py")
        sys.modules["build_extension"] = mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
    return sys.modules["build_extension"]


@pytest.fixture(scope="module")
def all_zips() -> dict[tuple[str, str], Path]:
    """Every zip (both Pythons, all three platforms): the build runs its zip checks on each."""
    proc = subprocess.run([sys.executable, str(REPO / "tools" / "build_extension.py")],
                          capture_output=True, text=True, timeout=1800)
    assert proc.returncode == 0, f"build failed:\n{proc.stdout[-3000:]}\n{proc.stderr}"
    out = {}
    for python in ("3.11", "3.13"):
        for platform in ("linux-x64", "windows-x64", "macos-arm64"):
            tag = "py" + python.replace(".", "")
            out[python, platform] = REPO / "dist" / f"{PACKAGE_ID}-{MANIFEST['version']}-{tag}-{platform.replace('-', '_')}.zip"
    return out


def test_every_zip_holds_its_platforms_wheels_only(all_zips):
    """What can be checked of the Windows and macOS zips without their Blender."""
    build = _build_module()
    for (python, platform), path in all_zips.items():
        assert build.zip_problems(path, build.VARIANTS[python], platform) == []
        with zipfile.ZipFile(path) as zf:
            wheels = [n for n in zf.namelist() if n.endswith(".whl")]
        assert len(wheels) == 5, wheels
        assert all(build.WHEEL_OS[platform] in w for w in wheels if not w.endswith("-py3-none-any.whl")), wheels
        assert [w for w in wheels if w.endswith("-py3-none-any.whl")] == ["wheels/pypng-0.20220715.0-py3-none-any.whl"]


def _doctored(src: Path, dst: Path, *, drop: str | None = None, add: tuple[str, bytes] | None = None,
              manifest=lambda text: text) -> Path:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            if item.filename == drop:
                continue
            data = zin.read(item.filename) if not item.filename.endswith(".whl") else b""
            if item.filename == "blender_manifest.toml":
                data = manifest(data.decode()).encode()
            zout.writestr(item, data)
        if add:
            zout.writestr(*add)
    return dst


def test_zip_checks_catch_a_wrong_platform_a_missing_and_a_foreign_wheel(all_zips, tmp_path):
    build = _build_module()
    variant, src = build.VARIANTS["3.11"], all_zips["3.11", "windows-x64"]
    with zipfile.ZipFile(src) as zf:
        wheel = next(n for n in zf.namelist() if n.startswith("wheels/scipy"))
    problems = build.zip_problems(_doctored(src, tmp_path / "a.zip", drop=wheel), variant, "windows-x64")
    assert any("not in the zip" in p for p in problems) and any("bundled packages" in p for p in problems), problems
    foreign = "wheels/scipy-1.16.3-cp313-cp313-manylinux2014_x86_64.whl"
    problems = build.zip_problems(_doctored(src, tmp_path / "b.zip", add=(foreign, b"")), variant, "windows-x64")
    assert any("is not windows-x64" in p for p in problems), problems
    assert any("does not run on Python 3.11" in p for p in problems), problems
    assert any("not listed in its manifest" in p for p in problems), problems
    wrong = _doctored(src, tmp_path / "c.zip", manifest=lambda t: t.replace('platforms = ["windows-x64"]', 'platforms = ["linux-x64"]'))
    assert any("manifest platforms ['linux-x64']" in p for p in build.zip_problems(wrong, variant, "windows-x64"))
    venv = _doctored(src, tmp_path / "d.zip", add=(".venvs/bpy53/bin/python", b""))
    assert any("must not ship" in p for p in build.zip_problems(venv, variant, "windows-x64"))


def _matrix_module():
    if "cwf_matrix" not in sys.modules:
        spec = importlib.util.spec_from_file_location("cwf_matrix", REPO / "tools" / "matrix.py")
        sys.modules["cwf_matrix"] = mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
    return sys.modules["cwf_matrix"]


def _minor(version: str) -> tuple[int, int]:
    major, minor = version.split(".")[:2]
    return int(major), int(minor)


def test_manifests_claim_only_blenders_the_matrix_runs():
    """Each zip's Blender range covers exactly the minor lines that ./dev matrix runs it in.

    Official Blender minors and their Python: 4.2-5.0 run 3.11, 5.1 on 3.13 (up to 5.9 here; a
    range reaching past that, or without a max, fails until the matrix runs those Blenders).
    """
    build, matrix = _build_module(), _matrix_module()
    official = {(4, m): "3.11" for m in range(2, 6)} | {(5, 0): "3.11"} | {(5, m): "3.13" for m in range(1, 10)}
    for variant in build.VARIANTS.values():
        assert variant.blender_max is not None, f"{variant.tag}: no blender_version_max claims every later Blender"
        lo, hi = _minor(variant.blender_min), _minor(variant.blender_max)
        assert hi <= (5, 9), f"{variant.tag}: max {variant.blender_max} is past the Blenders this test knows"
        claimed = {m for m, py in official.items() if lo <= m < hi and py == variant.python}
        run = {_minor(b.version) for b in matrix.BLENDERS if b.python == variant.python}
        assert run == claimed, f"{variant.tag}: manifest claims {sorted(claimed)}, the matrix runs {sorted(run)}"
    floors = {b.version for b in matrix.BLENDERS}
    assert build.VARIANTS["3.11"].blender_min in floors, "the py311 floor itself is not in the matrix"


def test_verdict_reports_each_kind_of_failure():
    """The judge shared with the matrix is not blind: each broken fact gives a problem."""
    good_wf = {"steps": list(verdict.WORKFLOW_STEPS), "cache_files": ["Grid.pc2"], "coarse_vertices": 169,
               "preview_vertices": 625}
    for tag in ("pc2", "keys"):
        good_wf |= {f"{tag}_vertices": 625, f"{tag}_finite": True, f"{tag}_moves": {"1-5": 0.01, "5-10": 0.01}}
    assert verdict.workflow_problems({"workflow": good_wf}) == []
    for change, words in (
        ({"steps": verdict.WORKFLOW_STEPS[:5]}, "workflow steps"),
        ({"cache_files": []}, "no .pc2"),
        ({"preview_vertices": None}, "no upsampled preview"),
        ({"pc2_vertices": 169}, "pc2 bake is not finer"),
        ({"keys_finite": False}, "keys bake played back non-finite"),
        ({"pc2_moves": {"1-5": 0.0, "5-10": 0.01}}, "pc2 bake's frames do not move"),
    ):
        problems = verdict.workflow_problems({"workflow": good_wf | change})
        assert any(words in p for p in problems), (change, problems)
    assert verdict.workflow_problems({}) and verdict.install_problems({"fatal": "boom"}, "/tmp")
    refused = {"user_extensions": "/u/ext", "before": verdict.EMPTY, "imported": False, "enabled_after_install": False}
    assert any("not enabled" in p for p in verdict.install_problems(refused, "/u"))
    own = {"package_file": "/u/ext/cwf/__init__.py", "warnings": [
        {"category": "DeprecationWarning", "message": "old", "file": "/u/ext/cwf/ops.py", "line": 3},
        {"category": "ResourceWarning", "message": "unclosed", "file": "/blender/bl_pkg/x.py", "line": 9}]}
    assert [w.split(":")[0] for w in verdict.own_warnings(own)] == ["DeprecationWarning"]
    assert [w.split(":")[0] for w in verdict.other_warnings(own)] == ["ResourceWarning"]
