"""One error channel (``pipeline/errors.py``, issue 22 item 4): every error class of the package is
defined there, one ``is_user_error`` for every copy of the package, exit codes for interrupts, no
``print`` left in the package and no catch-all that hides a bug (read from the source with ``ast``)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
from _bake_helpers import bare_module

REPO = Path(__file__).resolve().parents[2]
PACKAGE_DIRS = ("cwf_addon", "pipeline", "operators", "ui", "solver")
#: the solver imports nothing of ``pipeline`` (it is a library on its own): its two classes stay
# the solver's own classes (it imports nothing of pipeline): the API re-raises them as CWFErrors
SOLVER_CLASSES = {("solver/newton.py", "SolveCancelled"), ("solver/linsolve.py", "NotPositiveDefiniteError"),
                  ("solver/compression.py", "DegenerateFaceError"), ("solver/compression.py", "NotCompressedError")}


def _sources() -> list[Path]:
    files = [p for d in PACKAGE_DIRS for p in sorted((REPO / d).rglob("*.py"))]
    return [*files, REPO / "cwf_cli.py", REPO / "__init__.py"]


def _trees():
    for path in _sources():
        yield path.relative_to(REPO).as_posix(), ast.parse(path.read_text(), str(path))


def _is_exception_class(node: ast.ClassDef, known: set[str]) -> bool:
    names = {b.id if isinstance(b, ast.Name) else b.attr if isinstance(b, ast.Attribute) else "" for b in node.bases}
    return bool(names & known) or any(n.endswith(("Error", "Exception")) for n in names)


def test_every_error_class_is_in_pipeline_errors():
    known = {"Exception", "BaseException", "ValueError", "RuntimeError", "ArithmeticError", "OSError"}
    found = []
    for rel, tree in _trees():
        for node in ast.walk(tree):
            if isinstance(node, ast.ClassDef) and _is_exception_class(node, known):
                found.append((rel, node.name))
    outside = sorted(set(found) - SOLVER_CLASSES - {(r, n) for r, n in found if r == "pipeline/errors.py"})
    assert outside == [], f"error classes outside pipeline/errors.py: {outside}"
    assert {n for r, n in found if r == "pipeline/errors.py"} >= {"CWFError", "SaveError", "WorkerLostError",
                                                                   "Interrupted", "CLIError"}


def test_no_print_left_in_the_package():
    calls = [f"{rel}:{node.lineno}" for rel, tree in _trees() for node in ast.walk(tree)
             if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "print"]
    assert calls == [], f"print() in the package (use logging.getLogger(__name__)): {calls}"


def _catch_all(handler: ast.ExceptHandler) -> bool:
    t = handler.type
    names = [t] if not isinstance(t, ast.Tuple) else list(t.elts)
    return t is None or any(isinstance(n, ast.Name) and n.id in ("Exception", "BaseException") for n in names)


def _reports_whole(handler: ast.ExceptHandler) -> bool:
    """The handler re-raises, or sends the whole traceback on (``traceback.format_exc()``)."""
    for node in ast.walk(ast.Module(body=handler.body, type_ignores=[])):
        if isinstance(node, ast.Raise):
            return True
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "format_exc":
            return True
    return False


def test_no_catch_all_hides_a_bug():
    """Every ``except Exception`` / ``except BaseException`` / bare ``except`` re-raises (clean up
    and re-raise) or hands the whole traceback on (a worker reporting to its parent)."""
    hiding = [f"{rel}:{node.lineno}" for rel, tree in _trees() for node in ast.walk(tree)
              if isinstance(node, ast.ExceptHandler) and _catch_all(node) and not _reports_whole(node)]
    assert hiding == [], f"catch-alls that neither re-raise nor send the traceback: {hiding}"


def test_the_ast_checks_see_what_they_forbid(tmp_path):
    """The three checks above on a small source that breaks each rule."""
    bad = ast.parse("class OwnError(ValueError):\n    pass\n\ntry:\n    print(1)\nexcept Exception:\n    pass\n")
    classes = [n for n in ast.walk(bad) if isinstance(n, ast.ClassDef) and _is_exception_class(n, {"ValueError"})]
    prints = [n for n in ast.walk(bad) if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "print"]
    handlers = [n for n in ast.walk(bad) if isinstance(n, ast.ExceptHandler)]
    assert classes and prints and _catch_all(handlers[0]) and not _reports_whole(handlers[0])
    ok = ast.parse("try:\n    pass\nexcept BaseException:\n    cleanup()\n    raise\n")
    assert _reports_whole(next(n for n in ast.walk(ok) if isinstance(n, ast.ExceptHandler)))


@pytest.fixture(scope="module")
def errors():
    return bare_module("pipeline.errors")


def test_one_is_user_error_for_every_copy_of_the_package(errors, extension):
    from complex_wrinkle_fields.pipeline import errors as installed

    for mod in (errors, installed):  # the bare tree's copy (command line, farm) and the extension's
        for e in (mod.SettingError("x"), mod.CLIError("x"), mod.SaveError("x"), mod.WorkerLostError("x"),
                  mod.Interrupted("x", 2)):
            assert errors.is_user_error(e) and installed.is_user_error(e)
    shipped = type("CWFError", (ValueError,), {"__module__": "cwf_farm_0123abcd.pipeline.errors"})  # a Dask worker's
    assert errors.is_user_error(type("BakeError", (shipped,), {})("x"))
    for bug in (ValueError("a bug"), KeyError("k"), type("CWFError", (ValueError,), {})("not ours")):
        assert not errors.is_user_error(bug)


def test_exit_codes(errors):
    import signal

    assert errors.exit_code(errors.Interrupted("x", signal.SIGINT)) == 130
    assert errors.exit_code(errors.Interrupted("x", signal.SIGTERM)) == 143
    assert errors.exit_code(errors.BakeError("x")) == errors.exit_code(errors.Interrupted("x")) == 1
    assert issubclass(errors.WorkerLostError, errors.BakeError) and issubclass(errors.WorkerLostError, errors.SolveError)


def test_the_package_is_quiet_unless_a_command_configures_its_log(extension):
    """Inside Blender nothing configures the log: the package's loggers have no handler and no level
    of their own, so Python shows warnings and errors only (no progress lines in the console)."""
    import logging

    for name in (extension.__name__, f"{extension.__name__}.pipeline.solve_jobs", f"{extension.__name__}.operators.solve"):
        logger = logging.getLogger(name)
        assert not logger.handlers and logger.level == logging.NOTSET and logger.propagate
    assert logging.getLogger(f"{extension.__name__}.operators.solve").getEffectiveLevel() == logging.WARNING
