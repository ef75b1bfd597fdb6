"""Plumbing shared by the worker processes of a solve (``solve_jobs``' single worker and the pair
pool's workers): how a child loads the stand-alone ``solver`` package, its environment and
interpreter, and the JSON lines it reports on.  No bpy."""

from __future__ import annotations

import json
import os
import shutil
import sys
from collections.abc import Iterator
from pathlib import Path

from ..solver.lifeline import child_env as lifeline_env
from .errors import JobFailedError

SOLVER_DIR = Path(__file__).resolve().parent.parent / "solver"

#: the child's first lines: ``sys.argv[1]``'s ``solver`` folder as the package ``cwf_solver``
BOOT_SOLVER = (
    "import sys, importlib.util as u\n"
    "d = sys.argv[1]\n"
    "s = u.spec_from_file_location('cwf_solver', d + '/__init__.py', submodule_search_locations=[d])\n"
    "m = u.module_from_spec(s); sys.modules['cwf_solver'] = m; s.loader.exec_module(m)\n"
)
def json_lines(stream) -> Iterator[dict]:
    """The JSON objects a worker writes, one a line, until its stdout closes (other lines skipped:
    stray prints from libraries)."""
    for line in stream:
        line = line.strip()
        if not line.startswith("{"):
            continue
        try:
            yield json.loads(line)
        except json.JSONDecodeError:
            continue


def child_env() -> dict[str, str]:
    """The environment of a worker process: this one's, with this interpreter's ``sys.path`` as
    ``PYTHONPATH`` (Blender's bundled packages), unbuffered output (one line per report) and this
    process as the parent the worker follows when it dies (``solver.lifeline``)."""
    env = dict(os.environ)
    paths = [p for p in sys.path if p and os.path.isdir(p)]
    env["PYTHONPATH"] = os.pathsep.join(paths)
    env["PYTHONUNBUFFERED"] = "1"
    return lifeline_env(env)


def python_executable() -> str:
    """The Python that runs the worker: Blender's own (``sys.executable``) when usable."""
    exe = sys.executable
    if exe and os.path.basename(exe).lower().startswith("python") and os.path.exists(exe):
        return exe
    # Some builds report the Blender binary: find the bundled interpreter next to the stdlib.
    cand = Path(sys.prefix) / "bin" / f"python{sys.version_info.major}.{sys.version_info.minor}"
    if cand.exists():
        return str(cand)
    found = shutil.which(f"python{sys.version_info.major}.{sys.version_info.minor}")
    if found:
        return found
    raise JobFailedError("no Python interpreter found for the solver process; use the Thread worker")
