"""The errors a user can cause, as one hierarchy under :class:`CWFError`.

Operators, the command line and :mod:`cwf_addon.api` catch :class:`CWFError` only: it carries a
message for a person (what, where, what to do) and means "nothing was changed".  Any other
exception is a bug and keeps its traceback.  ``CWFError`` is a ``ValueError`` so callers that
already catch ``ValueError`` keep working, and so the solver's own ``ValueError`` for bad input can
be re-raised as a subclass at the API boundary (``raise MeshError(str(exc)) from exc``).

Cancellation is not an error: :class:`BakeCancelled` (and ``solver.SolveCancelled``) derive from
``Exception`` and are caught where a caller asked for it.  An interrupt (SIGINT, SIGTERM) is
:class:`Interrupted`: a user error whose exit code is ``128 + signal`` (130, 143).

:func:`is_user_error` is the one test of "a person's mistake, not a bug": every layer (the command
line, the farm commands, the Dask tasks, the worker processes) asks it, so the copy of the package
that raised the error does not matter (the extension's, the command line's bare source tree, the
code shipped to a Dask worker).  No bpy.  The solver keeps its own two classes
(``solver.SolveCancelled``, ``solver.linsolve.NotPositiveDefiniteError``): it imports nothing of
``pipeline``.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

__all__ = [
    "CWFError",
    "MeshError",
    "DeformError",
    "StaleDataError",
    "SettingError",
    "SelectionError",
    "KeyframeError",
    "SolveError",
    "JobBusyError",
    "JobFailedError",
    "BakeError",
    "BakeSettingError",
    "ProvisionalSolveError",
    "RenderError",
    "BakeCancelled",
    "SaveError",
    "WorkerLostError",
    "Interrupted",
    "CLIError",
    "user_errors",
    "is_user_error",
    "exit_code",
]


class CWFError(ValueError):
    """Base of every user-facing CWF error; the message says what, where and what to do."""


class MeshError(CWFError):
    """The mesh cannot be used by CWF (not triangles, non-manifold, loose parts, degenerate faces)."""


class DeformError(MeshError):
    """The animated (deforming) base cannot be sampled at the frames a solve or bake needs."""


class StaleDataError(CWFError):
    """Stored CWF data no longer fits the mesh or its keyframes (edited since it was made)."""


class SettingError(CWFError):
    """A setting is outside its domain; the message names the setting, the value and the range."""


class SelectionError(CWFError):
    """A selection, vertex group or patch cannot be used (empty, or the whole mesh)."""


class KeyframeError(CWFError):
    """The keyframe list does not allow the step (no keyframe, two on one frame)."""


class SolveError(CWFError):
    """A solve cannot start or did not finish (too few keyframes, worker failure)."""


class JobFailedError(SolveError):
    """The solve worker reported an error or died."""


class BakeError(CWFError):
    """A bake cannot run or failed (no solve, bad folder, bad frames); nothing is left behind."""


class JobBusyError(SolveError, BakeError):
    """A solve or bake is already running (one job at a time: ``cwf_addon.jobs``); nothing was
    started or changed.  The one busy error of the API, the operators and ``pipeline.solve_jobs``;
    a ``SolveError`` and a ``BakeError`` both, as the solve's and the bake's busy errors were."""


class BakeSettingError(SettingError, BakeError):
    """A field of a bake request (``pipeline.bake_request.BakeRequest``) is malformed or outside its
    domain: both a setting error and a bake error, so a caller catching either sees it."""


class ProvisionalSolveError(BakeError):
    """The stored solve is provisional (a solve still refining, or stopped before it finished):
    a bake refuses it unless asked (``allow_provisional``)."""


class RenderError(CWFError):
    """Rendering cannot run (no camera, no GPU context for the engine, no image written)."""


class SaveError(CWFError):
    """The .blend could not be written completely (``cwf_addon.blend_io``); the previous file is
    unchanged."""


class WorkerLostError(SolveError, BakeError):
    """A worker process died (killed, out of memory) or a cluster lost a task for good, or has no
    worker at all (``pipeline.dask_engine``): the job was stopped and nothing was written."""


class Interrupted(CWFError):  # noqa: N818 (as BakeCancelled)
    """The process got SIGTERM or SIGINT during a job (``pipeline.guards.interruptible``); its
    workers were stopped and its partial files removed.  ``signum`` is the signal's number: the
    command line exits with ``128 + signum`` (130 for SIGINT, 143 for SIGTERM), as a shell does."""

    def __init__(self, message: str, signum: int = 0) -> None:
        super().__init__(message)
        self.signum = int(signum)


class CLIError(CWFError):
    """A command-line argument that the .blend cannot satisfy (no such object or file, no camera,
    nothing to edit): one ``cwf: error:`` line, exit code 1."""


class BakeCancelled(Exception):  # noqa: N818 (as solver.SolveCancelled)
    """The caller's ``cancel()`` returned True; nothing of the new bake is left behind."""


@contextlib.contextmanager
def user_errors(kind: type[CWFError], prefix: str = "") -> Iterator[None]:
    """Re-raise a ``ValueError`` from the solver (bad input) as ``kind``, chained to it.

    A :class:`CWFError` passes through unchanged; any other exception is a bug and passes too.
    """
    try:
        yield
    except CWFError:
        raise
    except ValueError as exc:
        raise kind(f"{prefix}{exc}") from exc


def is_user_error(exc: BaseException) -> bool:
    """True for a :class:`CWFError` of any copy of this module (the extension's, a bare source
    tree's, the code shipped to a Dask worker): the class is matched by name and module suffix,
    so a copy loaded under another package name counts too.  Anything else is a bug."""
    return any(c.__name__ == "CWFError" and c.__module__.endswith("pipeline.errors") for c in type(exc).__mro__)


def exit_code(exc: BaseException) -> int:
    """The command line's exit code for a user error: ``128 + signal`` for an :class:`Interrupted`
    (matched by name, as :func:`is_user_error`), else 1."""
    signum = getattr(exc, "signum", 0) if any(c.__name__ == "Interrupted" for c in type(exc).__mro__) else 0
    return 128 + int(signum) if signum else 1
