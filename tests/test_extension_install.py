"""The built zip installs into a fresh Blender session, registers everything, and leaves cleanly.

Each check runs ``tests/blender_install_check.py`` in a new Python with bpy whose user folders
(``BLENDER_USER_RESOURCES`` and friends) are a temporary directory, so nothing touches the
developer's own Blender. The zip is built (or reused when up to date) by
``tools/build_extension.py``, which needs the wheels (downloaded once into ``wheels/``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
CHECK = Path(__file__).with_name("blender_install_check.py")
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


def run_check(zip_path: Path, user_dir: Path) -> tuple[dict, str]:
    user_dir.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    for var in ("CONFIG", "SCRIPTS", "EXTENSIONS", "DATAFILES"):
        env.pop(f"BLENDER_USER_{var}", None)
    env["BLENDER_USER_RESOURCES"] = str(user_dir)
    env["BLENDER_USER_EXTENSIONS"] = str(user_dir / "extensions")
    env["BLENDER_USER_CONFIG"] = str(user_dir / "config")
    env["BLENDER_USER_SCRIPTS"] = str(user_dir / "scripts")
    proc = subprocess.run(
        [sys.executable, str(CHECK), str(zip_path), PACKAGE_ID],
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


@pytest.fixture(scope="module")
def linux_py311_zip() -> Path:
    return build_zip("3.11")


def test_zip_installs_registers_unregisters_and_reenables(linux_py311_zip, tmp_path, extension):
    res, out = run_check(linux_py311_zip, tmp_path / "user")
    assert res["user_extensions"].startswith(str(tmp_path)), "the Blender session is not using the temp user dir"
    assert res["before"] == {"types": [], "props": [], "handlers": []}
    # The operator returns FINISHED even for a missing file: judge by what got registered.
    assert res["imported"] and res["enabled_after_install"], out
    assert res["package_file"].startswith(str(tmp_path)), "loaded some other copy of the extension"

    classes = res["classes"]
    assert set(classes) == source_class_names(extension), "installed CLASSES differ from the source tree"
    assert "ui.CWF_PT_main" in classes
    not_registered = [n for n, c in classes.items() if not c["is_registered"] or c["in_bpy_types"] is False]
    assert not not_registered, f"not registered after install: {not_registered}"
    assert res["preferences_type"] == "CWF_AddonPreferences", "installed add-on should see its real preferences"

    # Bundled wheels: the check process refuses any copy outside the extension's site-packages.
    assert res["site_on_sys_path"]
    for name, info in res["wheels"].items():
        assert "error" not in info, f"bundled {name} not importable: {info['error']}"
        assert info["file"].startswith(res["site_packages"]), f"{name} came from {info['file']}"
    assert res["wheels"]["scipy"]["version"] == "1.16.3"
    compute = res["compute"]
    assert "error" not in compute, compute.get("error")
    assert compute["cot_rowsum"] < 1e-12  # cotangent Laplacian rows sum to zero
    assert compute["cvxopt_sum"] == 6.0

    disabled = res["disabled"]
    assert not disabled["in_addons"]
    still = [n for n, c in disabled["classes"].items() if c["is_registered"] or c["in_bpy_types"]]
    assert not still, f"still registered after disable: {still}"
    assert disabled["leftovers"] == {"types": [], "props": [], "handlers": []}, disabled["leftovers"]

    reenabled = res["reenabled"]
    assert reenabled["in_addons"]
    missing = [n for n, c in reenabled["classes"].items() if not c["is_registered"]]
    assert not missing, f"not registered after re-enable: {missing}"
    assert res["disabled_again"]["leftovers"] == {"types": [], "props": [], "handlers": []}


def test_python313_zip_is_refused_by_this_python311_blender(tmp_path):
    """The cp313 zip must be refused by the manifest check (not crash at import) in Blender 5.0."""
    zip_path = build_zip("3.13")
    res, out = run_check(zip_path, tmp_path / "user")
    assert not res["enabled_after_install"], out
    assert not res["imported"], "the Python 3.13 build was imported by a Python 3.11 Blender"
    assert "isn't compatible" in res.get("install_error", "") + out, out
    site = Path(res["site_packages"])
    assert not (site / "scipy").exists(), "cp313 wheels were installed into a Python 3.11 Blender"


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
    for package in ("scipy==1.16.3", "libigl==2.6.3", "cvxopt==1.3.3"):
        assert f"{package} for windows-x64" in proc.stderr, proc.stderr
    assert not (tmp_path / "dist").exists()
