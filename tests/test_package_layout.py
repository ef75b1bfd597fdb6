"""The package's shape: solver and pipeline without bpy, the import graph (``docs/development.md``'s whole
"may import" table, folder by folder and package by package; no ``ui -> operators``, no cycle, no private
name across packages), the source tree loads and registers cleanly, ruff, and the tooling's own promises
(manifest, build paths).  (The preferences fallback is in ``tests/blender/test_preferences.py``.)"""

from __future__ import annotations

import ast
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


# ------------------------------------------------------------------------------ the import graph (ast)
#: the extension's code folders (each a layer); the root ``__init__`` and ``cwf_cli`` are modules of their own
LAYERS = ("solver", "pipeline", "cwf_addon", "operators", "ui")


def _modules(root: Path) -> dict[str, Path]:
    """Dotted module name (relative to the extension root, '' for its ``__init__``) -> file."""
    mods = {"": root / "__init__.py", "cwf_cli": root / "cwf_cli.py"}
    for layer in LAYERS:
        for p in (root / layer).rglob("*.py"):
            rel = p.relative_to(root).with_suffix("")
            mods[".".join(rel.parts[:-1] if rel.name == "__init__" else rel.parts)] = p
    return {m: p for m, p in mods.items() if p.is_file()}


def _layer(module: str) -> str:
    return module.split(".", 1)[0]


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _imports(module: str, path: Path, modules: dict[str, Path]) -> list[tuple[str, str | None, str, int]]:
    """Every relative import of ``module``, also those inside functions (a deferred import is still a
    dependency): ``(imported module, name taken from it or None when the name is a module, bound
    name, line)``.  ``from . import x`` of a submodule ``x`` is an edge to ``x``, not to the package;
    ``from .. import __package__`` (set by the import system, not by the package's code) is none."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if not isinstance(node, ast.ImportFrom) or not node.level:
            continue
        base = package.split(".") if package else []
        assert node.level - 1 <= len(base), f"{path}:{node.lineno}: relative import beyond the extension"
        base = base[: len(base) - (node.level - 1)]
        target = ".".join([*base, *(node.module.split(".") if node.module else [])])
        for alias in node.names:
            if alias.name.startswith("__") and alias.name.endswith("__"):
                continue
            sub = f"{target}.{alias.name}" if target else alias.name
            bound = alias.asname or alias.name
            if sub in modules:
                out.append((sub, None, bound, node.lineno))
            else:
                out.append((target, alias.name, bound, node.lineno))
    return out


def import_graph(root: Path) -> dict[str, set[str]]:
    """Module -> the modules it imports (relative imports only: the extension uses no others)."""
    mods = _modules(root)
    return {m: {t for t, _, _, _ in _imports(m, p, mods) if t != m} for m, p in mods.items()}


def layer_violations(root: Path, forbidden: dict[str, tuple[str, ...]]) -> list[str]:
    """Imports from a layer of ``forbidden``'s keys into one of the layers it lists."""
    mods = _modules(root)
    return [f"{m} imports {t} ({p.relative_to(root)}:{line})"
            for m, p in mods.items() for t, _, _, line in _imports(m, p, mods)
            if _layer(t) in forbidden.get(_layer(m), ())]


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return cycles


def private_imports_across_layers(root: Path) -> list[str]:
    """``from ..x.m import _name``, ``from ..x import _m`` and ``m._name`` (``m`` an imported module) where the
    importer is in another layer than the module it takes the private name from."""
    mods = _modules(root)
    found = []
    for m, p in mods.items():
        bound_modules = {}
        for t, name, bound, line in _imports(m, p, mods):
            if _layer(t) == _layer(m):
                continue
            private = _private(name) if name is not None else _private(t.rpartition(".")[2])
            if private:
                found.append(f"{p.relative_to(root)}:{line} imports {t}{'.' + name if name else ''}")
            if name is None:
                bound_modules[bound] = t
        for node in ast.walk(ast.parse(p.read_text(encoding="utf-8"))):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                    and node.value.id in bound_modules and _private(node.attr)):
                found.append(f"{p.relative_to(root)}:{node.lineno} uses {bound_modules[node.value.id]}.{node.attr}")
    return found


# ------------------------------------------------------------------------------ the "may import" table
#: Blender's own modules (the ``bpy`` row of the table)
BLENDER = frozenset({"bpy", "bpy_extras", "mathutils", "bmesh"})
#: ``docs/development.md``'s Layout table, row by row: the extension's folders a module may import
#: (relative imports) and the packages beyond the standard library (absolute imports, deferred ones
#: too).  ``pipeline``'s optional packages, each imported where it is used: ``distributed``
#: (``dask_engine``: the Dask engine), ``OpenEXR`` and ``png`` (pypng; ``maps.writers``: the map
#: files).  numpy is the arrays every layer hands on; ``cwf_cli.py`` loads .blend files (``bpy``)
#: and reads arrays (numpy).
MAY_IMPORT: dict[str, tuple[frozenset, frozenset]] = {
    "solver": (frozenset({"solver"}), frozenset({"numpy", "scipy", "igl", "cvxopt"})),
    "pipeline": (frozenset({"pipeline", "solver"}), frozenset({"numpy", "scipy", "distributed", "OpenEXR", "png"})),
    "cwf_addon": (frozenset({"cwf_addon", "pipeline", "solver"}), BLENDER | {"numpy"}),
    "operators": (frozenset({"operators", "cwf_addon", "pipeline"}), BLENDER),
    "ui": (frozenset({"ui", "cwf_addon", "pipeline"}), BLENDER),
    "cwf_cli": (frozenset({"", *LAYERS}), BLENDER | {"numpy"}),  # the extension package
    "": (frozenset(LAYERS), frozenset()),  # the root __init__: register/unregister of the folders
}
#: Known breaks of the table, each to be fixed in the code (then removed here: the test fails on a
#: stale entry too): ``workflow.curvature_directions`` calls libigl's ``principal_curvature``
#: itself; libigl belongs to ``solver`` (move the function there).
KNOWN_BREAKS = {("cwf_addon.workflow", "igl")}


def _third_party(path: Path) -> list[tuple[str, int]]:
    """The top-level packages ``path`` imports absolutely (inside functions too), outside the
    standard library: ``(package, line)``."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        out += [(n.split(".")[0], node.lineno) for n in names if n.split(".")[0] not in sys.stdlib_module_names]
    return out


def may_import_violations(root: Path) -> list[tuple[str, str, str]]:
    """Every import the table does not allow: ``(module, imported folder or package, where)``."""
    mods = _modules(root)
    found = []
    for m, p in mods.items():
        layers, packages = MAY_IMPORT[_layer(m) if m else ""]
        where = f"{p.relative_to(root)}"
        found += [(m, _layer(t), f"{where}:{line}") for t, _, _, line in _imports(m, p, mods) if _layer(t) not in layers]
        found += [(m, pkg, f"{where}:{line}") for pkg, line in _third_party(p) if pkg not in packages]
    return found


def test_each_folder_imports_only_what_its_row_allows():
    """The whole table: folders (relative imports) and packages (absolute ones) per row."""
    assert set(MAY_IMPORT) == {"", "cwf_cli", *LAYERS}  # a row for every folder
    found = may_import_violations(REPO)
    new = [f"{m} imports {t} ({w})" for m, t, w in found if (m, t) not in KNOWN_BREAKS]
    assert not new, new
    stale = KNOWN_BREAKS - {(m, t) for m, t, _ in found}
    assert not stale, f"fixed, remove from KNOWN_BREAKS: {stale}"


def test_the_may_import_table_can_fail(tmp_path):
    """A small tree that breaks each row once (a deferred import among them), beside an allowed
    import of each kind per row, which must not be reported."""
    files = {
        "__init__.py": "from . import cwf_addon, operators, ui\n",
        "cwf_cli.py": "import numpy\nimport bpy\nimport scipy\nfrom .cwf_addon import api\n",
        "solver/__init__.py": "import os\nimport numpy as np\nfrom scipy import sparse\nimport igl, cvxopt\n",
        "solver/bad.py": "from ..pipeline import errors\n\ndef f():\n    import bpy\n",
        "pipeline/__init__.py": "from ..solver import mesh\nimport distributed\nimport OpenEXR, png\n",
        "pipeline/errors.py": "",
        "pipeline/bad.py": "from ..cwf_addon import api\nimport igl\n",
        "cwf_addon/__init__.py": "import bpy, bmesh\nfrom mathutils import Vector\nfrom ..solver import mesh\nfrom ..pipeline import errors\n",
        "cwf_addon/api.py": "from ..operators import generate\n",
        "cwf_addon/bad.py": "def f():\n    from ..ui import panels\n    import scipy.sparse\n",
        "operators/__init__.py": "import bpy\nfrom ..cwf_addon import api\nfrom ..pipeline import errors\n",
        "operators/generate.py": "from ..solver import mesh\nimport numpy\n",
        "ui/__init__.py": "import bpy\nfrom ..cwf_addon import api\nfrom ..pipeline import errors\n",
        "ui/panels.py": "from ..operators import generate\nfrom ..solver import mesh\n",
    }
    for rel, text in files.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text, encoding="utf-8")
    found = sorted((m, t, w) for m, t, w in may_import_violations(tmp_path))
    assert found == sorted([
        ("cwf_cli", "scipy", "cwf_cli.py:3"),
        ("solver.bad", "pipeline", "solver/bad.py:1"),
        ("solver.bad", "bpy", "solver/bad.py:4"),
        ("pipeline.bad", "cwf_addon", "pipeline/bad.py:1"),
        ("pipeline.bad", "igl", "pipeline/bad.py:2"),
        ("cwf_addon.api", "operators", "cwf_addon/api.py:1"),
        ("cwf_addon.bad", "ui", "cwf_addon/bad.py:2"),
        ("cwf_addon.bad", "scipy", "cwf_addon/bad.py:3"),
        ("operators.generate", "solver", "operators/generate.py:1"),
        ("operators.generate", "numpy", "operators/generate.py:2"),
        ("ui.panels", "operators", "ui/panels.py:1"),
        ("ui.panels", "solver", "ui/panels.py:2"),
    ]), found


def test_ui_never_imports_operators():
    """Panels only draw: they read properties and ``cwf_addon`` (the job registry), never the operators."""
    assert not layer_violations(REPO, {"ui": ("operators",)}), layer_violations(REPO, {"ui": ("operators",)})


def test_no_import_cycle():
    graph = import_graph(REPO)
    assert {"operators.modal", "operators._common", "cwf_addon.jobs", "ui.progress"} <= set(graph)
    assert "cwf_addon.jobs" in graph["operators._common"]  # (the graph sees the imports it checks)
    assert not import_cycles(graph)


def test_no_private_name_imported_across_layers():
    assert not private_imports_across_layers(REPO), private_imports_across_layers(REPO)


def test_the_import_graph_checks_can_fail(tmp_path):
    """The three checks above on a small tree that breaks each rule once (including a deferred import)."""
    files = {
        "__init__.py": "from . import ui\n",
        "cwf_cli.py": "",
        "operators/__init__.py": "",
        "operators/_jobs.py": "from ._common import fail\n\ndef busy():\n    return False\n",
        "operators/_common.py": "def fail():\n    from ._jobs import busy\n    return busy()\n",
        "ui/__init__.py": "from . import panels\n",
        "ui/panels.py": "from ..operators import _jobs\nfrom ..cwf_addon.api import _object\n"
                        "from ..cwf_addon import state\n\ndef draw():\n    return state._read()\n",
        "cwf_addon/__init__.py": "",
        "cwf_addon/api.py": "from . import state\n\ndef _object():\n    return state._read()\n",
        "cwf_addon/state.py": "def _read():\n    return 0\n",
    }
    for rel, text in files.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text, encoding="utf-8")
    assert layer_violations(tmp_path, {"ui": ("operators",)}) == ["ui.panels imports operators._jobs (ui/panels.py:1)"]
    assert import_cycles(import_graph(tmp_path)) == [["operators._common", "operators._jobs"]]
    assert sorted(private_imports_across_layers(tmp_path)) == [
        "ui/panels.py:1 imports operators._jobs",
        "ui/panels.py:2 imports cwf_addon.api._object",
        "ui/panels.py:6 uses cwf_addon.state._read",
    ]  # cwf_addon.api's own state._read() is within its layer: allowed
