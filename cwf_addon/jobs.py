"""The one job registry: which solve or bake runs now, for the API, the operators and the panels.

CWF runs one job at a time (a solve or a bake; they read and write the same object data).  This
module is the only place that decides whether one runs:

- :func:`current` is the running job (:class:`RunningJob`: its :class:`JobKind`, the object's
  name and, for a job the UI's modal runner drives, its :class:`Task`), or None;
- :func:`busy` (``busy()`` any job, ``busy(JobKind.BAKE)`` a bake) for polls and panels;
- :func:`require_idle` raises the one busy error, :class:`~pipeline.errors.JobBusyError`, for
  every step that would start a job or change what a job reads;
- :func:`start` / :func:`end` register a job (the modal runner, ``operators.modal.ModalJob``)
  and :func:`running`, a context manager, a blocking one (``api.solve``, ``api.bake``: headless
  jobs are refused and refuse others the same way).

A solve started on ``pipeline.solve_jobs.RUNNER`` without registering (a :class:`SolveSession`
driven by a test or a script, not by the modal runner) still counts: the runner allows one solve
at a time itself, so :func:`current` reports it as a solve of an unknown object.

A :class:`Task` is what the modal runner drives, on the main thread: its worker (a process or a
thread) computes on arrays and never touches bpy; ``step()`` polls it or does a short slice of
main-thread work (sampling a deforming base: ``deform.SliceSampler``), ``finish()`` writes the
result into the scene.  Nothing here imports bpy: the registry is plain module state.
"""

from __future__ import annotations

import contextlib
import enum
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Protocol

from ..pipeline.errors import JobBusyError
from ..pipeline.solve_jobs import RUNNER

__all__ = ["JobKind", "RunningJob", "Task", "current", "busy", "require_idle", "start", "end", "running",
           "POLL_MESSAGE", "JobBusyError"]

#: what a disabled button's tooltip says while a job runs (operators' polls)
POLL_MESSAGE = "A wrinkle solve or bake is running: wait for it or cancel it"


class JobKind(enum.Enum):
    """What a job does; panels and polls decide by this, never by a label's text."""

    SOLVE = "solve"
    BAKE = "bake"


class Task(Protocol):
    """What the modal runner drives.  All methods run on the main thread."""

    label: str  # "Wrinkle solve", shown in the status bar
    obj_name: str  # the object it works on
    fraction: float  # 0..1, never decreasing
    message: str  # one line for the sidebar
    error: str

    def step(self) -> str:
        """Advance (poll the worker or do a short slice of work): 'running', 'done' or 'error'."""
        ...

    def finish(self) -> str:
        """Write the result into the scene; return the report.  Raises a CWF user error."""
        ...

    def cancel(self) -> None:
        """Stop the worker and discard its result; the scene stays as it was."""
        ...

    # optional: ``provisional`` (int), the provisional results the task applied so far (a solve)


@dataclass(frozen=True, eq=False)
class RunningJob:
    """The running job: ``kind``, ``object_name`` ('' when unknown) and ``task`` (None for a
    blocking job, which runs in the caller's own call stack and cannot be cancelled from the UI)."""

    kind: JobKind
    object_name: str
    task: Task | None = None

    def describe(self) -> str:
        """'a wrinkle solve of 'Ball'' (for messages)."""
        on = f" of '{self.object_name}'" if self.object_name else ""
        return f"a wrinkle {self.kind.value}{on}"


_CURRENT: list[RunningJob] = []  # at most one


def current() -> RunningJob | None:
    """The running job, or None."""
    if _CURRENT:
        return _CURRENT[0]
    if RUNNER.busy:  # a solve started on the pipeline's runner directly (see the module doc)
        return RunningJob(JobKind.SOLVE, "")
    return None


def busy(kind: JobKind | None = None) -> bool:
    """Whether a job runs (of ``kind``, if given)."""
    job = current()
    return job is not None and (kind is None or job.kind is kind)


def require_idle(action: str) -> None:
    """Refuse ``action`` (``'solve'``, ``'generate wrinkles'``, ...) while a job runs:
    :class:`JobBusyError` naming the running job.  Nothing is changed."""
    job = current()
    if job is not None:
        raise JobBusyError(
            f"Cannot {action}: {job.describe()} is already running: wait for it or cancel it first"
        )


def start(kind: JobKind, object_name: str, task: Task | None = None, *, action: str | None = None) -> RunningJob:
    """Register a job (refused with :class:`JobBusyError` while one runs); :func:`end` it."""
    require_idle(action or kind.value)
    job = RunningJob(JobKind(kind), str(object_name), task)
    _CURRENT[:] = [job]
    return job


def end(job: RunningJob) -> None:
    """Unregister ``job`` (a no-op if it is not the running one: ended already, or replaced)."""
    if _CURRENT and _CURRENT[0] is job:
        _CURRENT.clear()


@contextlib.contextmanager
def running(kind: JobKind, object_name: str, action: str | None = None) -> Iterator[RunningJob]:
    """A blocking job: registered for the ``with`` block, ended however it exits."""
    job = start(kind, object_name, action=action)
    try:
        yield job
    finally:
        end(job)


def clear() -> None:
    """Forget the running job (unregister of the extension, whose modal runner is gone)."""
    _CURRENT.clear()
