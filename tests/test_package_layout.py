"""The package's shape: solver and pipeline without bpy, the source tree loads and registers cleanly, ruff, the
preferences fallback, and the tooling's own promises (manifest, build paths)."""

from __future__ import annotations

import importlib
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent

# The folders that never import bpy: the solver, and the pipeline (which may import the solver).
BPY_FREE = ("solver", "pipeline")

# A process in which ``import bpy`` fails, as in a plain Python or a worker process.  The
# repository is mounted as a bare package (its ``__init__`` registers bpy classes, so it is not
# run) so that ``pipeline``'s relative imports of ``..solver`` resolve.
NO_BPY = r"""
import importlib.abc, pkgutil, sys, types

class NoBpy(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == "bpy" or name.startswith("bpy.") or name in ("mathutils", "bmesh", "addon_utils"):
            raise ImportError(f"{name} is blocked in this test: this folder must not import it")
        return None

sys.meta_path.insert(0, NoBpy())
root = types.ModuleType("cwf_bare")
root.__path__ = [sys.argv[1]]
sys.modules["cwf_bare"] = root
pkg = __import__("cwf_bare." + sys.argv[2], fromlist=["_"])
names = [sys.argv[2]]
for info in pkgutil.walk_packages(pkg.__path__, "cwf_bare." + sys.argv[2] + "."):
    __import__(info.name)
    names.append(info.name.removeprefix("cwf_bare."))
assert not any(m == "bpy" or m.startswith("bpy.") for m in sys.modules), "bpy got imported"
print("IMPORTED", " ".join(names))
"""


@pytest.mark.parametrize("folder", BPY_FREE)
def test_folder_imports_without_bpy(folder):
    proc = subprocess.run(
        [sys.executable, "-c", NO_BPY, str(REPO), folder], capture_output=True, text=True, timeout=120, cwd=REPO
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    imported = proc.stdout.split("IMPORTED", 1)[1].split()
    expected = {f"{folder}.{p.stem}" for p in (REPO / folder).glob("*.py") if p.stem != "__init__"}
    assert expected, f"{folder}/ has no modules"
    assert expected <= set(imported), f"not imported: {expected - set(imported)}"


@pytest.mark.parametrize("folder", BPY_FREE)
def test_no_bpy_free_module_mentions_bpy_import(folder):
    pattern = re.compile(r"^\s*(import\s+bpy\b|from\s+bpy\b|import\s+(mathutils|bmesh)\b)|import_module\(\s*['\"]bpy", re.M)
    offenders = [
        str(p.relative_to(REPO)) for p in (REPO / folder).rglob("*.py") if pattern.search(p.read_text(encoding="utf-8"))
    ]
    assert not offenders, f"{folder}/ must stay bpy-free: {offenders}"


def test_pipeline_imports_no_blender_layer():
    """``pipeline`` sits below the Blender layer: it may import ``solver``, never ``cwf_addon``,
    ``operators`` or ``ui``."""
    pattern = re.compile(r"^\s*from\s+\.\.(cwf_addon|operators|ui)\b|^\s*from\s+\.\.\s+import\s+(cwf_addon|operators|ui)\b", re.M)
    offenders = [
        str(p.relative_to(REPO)) for p in (REPO / "pipeline").rglob("*.py") if pattern.search(p.read_text(encoding="utf-8"))
    ]
    assert not offenders, offenders


def test_ruff_check_passes():
    ruff = shutil.which("ruff", path=str(Path(sys.executable).parent)) or shutil.which("ruff")
    cmd = [ruff] if ruff else [sys.executable, "-m", "ruff"]
    proc = subprocess.run([*cmd, "check", "."], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_source_tree_loads_registers_and_unregisters_cleanly(factory_scene, extension):
    bpy = factory_scene
    assert extension.__name__ == "complex_wrinkle_fields"
    subpackages = {n: m for n, m in vars(extension).items() if hasattr(m, "__path__") and hasattr(m, "CLASSES")}
    assert {"cwf_addon", "operators", "ui"} <= set(subpackages)
    classes = [cls for m in subpackages.values() for cls in m.CLASSES]
    assert classes, "no classes to register"
    for cls in classes:
        assert not getattr(cls, "is_registered", False), f"{cls.__name__} registered before register()"

    extension.register()
    try:
        extension.register()  # idempotent: a second call must not raise "already registered"
        not_registered = [cls.__name__ for cls in classes if not cls.is_registered]
        assert not not_registered, not_registered
        assert hasattr(bpy.types, "CWF_PT_main")
    finally:
        extension.unregister()
    still = [cls.__name__ for cls in classes if getattr(cls, "is_registered", False)]
    assert not still, f"still registered after unregister(): {still}"
    assert not [n for n in dir(bpy.types) if n.startswith("CWF_")]
    leftovers = [
        f"{t}.{p.identifier}"
        for t in ("Scene", "Object", "Mesh", "WindowManager", "Material", "MeshPolygon", "MeshVertex")
        for p in getattr(bpy.types, t).bl_rna.properties
        if p.identifier.lower().startswith("cwf")
    ]
    assert not leftovers, leftovers
    extension.unregister()  # a second unregister is a no-op


def test_preferences_fall_back_to_declared_defaults(factory_scene, extension):
    bpy = factory_scene
    prefs_mod = importlib.import_module(f"{extension.__name__}.cwf_addon.preferences")
    assert prefs_mod.ADDON_ID == extension.__name__
    assert bpy.context.preferences.addons.get(prefs_mod.ADDON_ID) is None  # plain package, not an add-on

    import inspect

    declared = inspect.get_annotations(prefs_mod.CWF_AddonPreferences, eval_str=True)
    assert declared, "no preferences declared"
    for ctx in (None, bpy.context):
        prefs = prefs_mod.get_preferences(ctx)
        assert not isinstance(prefs, bpy.types.AddonPreferences)
        for name, prop in declared.items():
            want = prop.keywords.get("default")
            if want is not None:
                assert getattr(prefs, name) == want, name
            else:
                assert hasattr(prefs, name), name
    with pytest.raises(AttributeError):
        prefs.preview_vertices = 3
    # Registered but still not an enabled add-on: still the defaults, no crash.
    extension.register()
    try:
        assert not isinstance(prefs_mod.get_preferences(), bpy.types.AddonPreferences)
    finally:
        extension.unregister()


def test_manifest_and_build_paths():
    manifest = tomllib.loads((REPO / "blender_manifest.toml").read_text(encoding="utf-8"))
    assert manifest["id"] == "complex_wrinkle_fields"
    assert manifest["type"] == "add-on"
    assert manifest["blender_version_min"] == "4.2.0"
    assert manifest["license"] == ["SPDX:GPL-3.0-or-later"]
    assert set(manifest["platforms"]) == {"linux-x64", "windows-x64", "macos-arm64"}
    assert "wheels" not in manifest, "wheels are generated per Python ABI by tools/build_extension.py"
    excluded = manifest["build"]["paths_exclude_pattern"]
    for folder in ("/tests/", "/tools/", "/bench/", "/.venv/", "/wheels/", "/dist/", "/build/"):
        assert folder in excluded


def test_every_subpackage_uses_relative_imports_only():
    """``__package__`` differs between source tree and installed extension: no absolute self-imports."""
    pattern = re.compile(r"^\s*(from|import)\s+(complex_wrinkle_fields|cwf_addon|operators|ui|solver|pipeline)\b", re.M)
    offenders = []
    for folder in ("cwf_addon", "operators", "ui", "solver", "pipeline"):
        for p in (REPO / folder).rglob("*.py"):
            if pattern.search(p.read_text(encoding="utf-8")):
                offenders.append(str(p.relative_to(REPO)))
    if pattern.search((REPO / "__init__.py").read_text(encoding="utf-8")):
        offenders.append("__init__.py")
    assert not offenders, offenders

