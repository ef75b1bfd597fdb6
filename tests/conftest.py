"""Shared fixtures.

- ``shared_dir``: the team's reference data (``<repo>/../shared`` or ``$CWF_SHARED_DIR``);
  skipped when absent, a failure when ``CWF_REQUIRE_SHARED=1`` (``.ci/run`` sets it).
- ``extension`` / :func:`load_extension`: the extension imported from the source tree under its
  real package name ``complex_wrinkle_fields`` (so relative imports and ``__package__`` behave as
  in Blender, where it is ``bl_ext.user_default.complex_wrinkle_fields``).
- ``registered_extension``: the same, registered for the test and unregistered after it.
- ``factory_scene``: bpy reset to an empty factory scene.

The repository root is on ``sys.path`` (``pythonpath`` in pyproject.toml), so ``import solver``
works; bpy is imported lazily, so solver-only tests never pay for it.

The tests live in one folder per layer (``solver/``, ``pipeline/``, ``blender/``, ``e2e/``; see
``docs/development.md``, Tests); the shared helpers (``workflow_helpers``, ``_bake_helpers``, ``_procedural``,
``_fd``, ``_maps_helpers``, ``_cloth_helpers``, ``_rigs``) stay here in ``tests/``, which this file puts
on ``sys.path`` so ``from _bake_helpers import grid`` works from every folder (pytest's default
import mode only adds the test file's own folder). ``from tests._procedural import grid`` works too
(the repository root is on the path). Without ``__init__.py`` files, test basenames stay unique.
"""

from __future__ import annotations

import importlib
import os
import sys
import types
from collections.abc import Iterator
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent
PACKAGE = "complex_wrinkle_fields"

if str(REPO) not in sys.path:  # also when pytest runs without pyproject.toml's pythonpath
    sys.path.insert(0, str(REPO))
if str(TESTS) not in sys.path:  # the shared helpers, from every test folder
    sys.path.insert(0, str(TESTS))


def require_shared() -> bool:
    return os.environ.get("CWF_REQUIRE_SHARED", "") == "1"


def skip_or_fail(reason: str) -> None:
    """Skip, or fail under CI (``CWF_REQUIRE_SHARED=1``), where a skip would hide a missing input."""
    if require_shared():
        pytest.fail(f"{reason} (CWF_REQUIRE_SHARED=1: not skipping)")
    pytest.skip(reason)


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    """The shared reference folder (with ``data/``), e.g. ``shared_dir / "data" / ...``."""
    env = os.environ.get("CWF_SHARED_DIR")
    path = Path(env) if env else REPO.parent / "shared"
    if not path.is_dir():
        skip_or_fail(
            f"shared reference data not found at {path} "
            f"({'from $CWF_SHARED_DIR' if env else 'set CWF_SHARED_DIR to point elsewhere'})"
        )
    return path


def load_extension(link_dir: Path) -> types.ModuleType:
    """Import the source tree as package ``complex_wrinkle_fields``.

    ``link_dir`` gets a symlink named after the package pointing at the repository root and is put
    first on ``sys.path``. Importing twice returns the cached module.
    """
    if PACKAGE in sys.modules:
        return sys.modules[PACKAGE]
    link = link_dir / PACKAGE
    if not link.exists():
        link.symlink_to(REPO, target_is_directory=True)
    if str(link_dir) not in sys.path:
        sys.path.insert(0, str(link_dir))
    return importlib.import_module(PACKAGE)


@pytest.fixture(scope="session")
def extension(tmp_path_factory: pytest.TempPathFactory) -> types.ModuleType:
    """The extension package, imported (not registered) from the source tree."""
    return load_extension(tmp_path_factory.mktemp("ext_link"))


@pytest.fixture
def registered_extension(extension: types.ModuleType) -> Iterator[types.ModuleType]:
    """The extension registered for one test; unregistered afterwards even if the test failed."""
    extension.register()
    try:
        yield extension
    finally:
        extension.unregister()


@pytest.fixture
def factory_scene():
    """bpy reset to Blender's empty factory scene; returns the ``bpy`` module."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy
