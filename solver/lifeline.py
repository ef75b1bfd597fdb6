"""Worker processes end when their parent dies, however it dies.

A parent that is stopped normally stops its workers itself (``pipeline.bake_pool``,
``pipeline.solve_jobs``, ``pipeline.bake_process``).  A parent killed with SIGKILL, or by the
out-of-memory killer, runs no clean-up: its workers went on (two bake workers of a ``--workers 2``
bake were seen alive minutes later, 400 MB each, blocked sending a frame into a pipe that their
sibling still held open).  :func:`die_with_parent` makes the worker follow its parent:

- on Linux, ``prctl(PR_SET_PDEATHSIG, SIGTERM)`` (``man 2 prctl``): the kernel sends SIGTERM to
  the worker when the thread that started it exits.  Workers are started from the main thread
  (the modal timer, the command line), which lives as long as the process;
- elsewhere (macOS, the BSDs), a daemon thread that looks at ``os.getppid()`` twice a second: an
  orphan is re-parented (to ``launchd``/``init``), so its parent's pid changes.  On Windows a
  parent's death changes nothing a child can read without a third-party package: not covered
  (the parent's pipes close, and the workers that read them end with it).

SIGTERM, not SIGKILL: a bake child's handler removes its temporary file on the way out.  Both
check the parent once more after arming, for a parent that died before.  No bpy, no pipeline.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import sys
import threading
import time

__all__ = ["PARENT_ENV", "die_with_parent", "child_env"]

#: the environment variable that carries the parent's pid into a worker started by ``subprocess``
PARENT_ENV = "CWF_PARENT_PID"
PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
WATCH_INTERVAL = 0.5  # s between two looks at the parent (not Linux)


def child_env(env: dict[str, str]) -> dict[str, str]:
    """``env`` with this process as the parent a worker must follow (``PARENT_ENV``)."""
    return {**env, PARENT_ENV: str(os.getpid())}


def _parent_pid(parent: int | None) -> int | None:
    if parent is not None:
        return int(parent)
    text = os.environ.get(PARENT_ENV, "")
    return int(text) if text.isdigit() else None


def _end() -> None:
    os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(5.0)  # a SIGTERM handler that unwinds gets its time; then go for good
    os._exit(1)


def die_with_parent(parent: int | None = None) -> str:
    """Arm this worker to end (SIGTERM) when ``parent`` (default: ``CWF_PARENT_PID``) dies.
    Returns how: ``"prctl"``, ``"watchdog"`` or ``""`` (not possible here, or no parent given: a
    worker's entry point called in-process, e.g. by a test, is not a worker).  A parent already
    gone ends the worker at once."""
    parent = _parent_pid(parent)
    if parent is None:
        return ""
    how = ""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
            if libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) == 0:
                how = "prctl"
        except (OSError, AttributeError):  # no libc with prctl: the watchdog below
            how = ""
    if not how and os.name == "posix":
        threading.Thread(target=_watch, args=(parent,), name="cwf-lifeline", daemon=True).start()
        how = "watchdog"
    if os.name == "posix" and os.getppid() != parent:  # the parent died before we were armed
        _end()
    return how


def _watch(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(WATCH_INTERVAL)
    _end()
