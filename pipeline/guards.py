"""Process guards for long jobs: signals as exceptions, and the errors for lost workers.

A bake streams into a hidden temporary file that only its own ``except``/``finally`` removes
(``pc2.PC2Writer.abort``).  Python's default SIGTERM ends the process without running them, so
:func:`interruptible` turns SIGTERM and SIGINT into :class:`BakeInterrupted` while a job runs:
the job unwinds, stops its worker processes, removes its temporary files, and the command line
reports it and exits 1.  No bpy.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

from .errors import BakeError

__all__ = ["BakeInterrupted", "Interrupt", "WorkerLostError", "interruptible", "SIGNALS"]

SIGNALS = tuple(s for s in (getattr(signal, "SIGTERM", None), getattr(signal, "SIGINT", None)) if s is not None)


class BakeInterrupted(BakeError):  # noqa: N818 (as BakeCancelled)
    """The process got SIGTERM or SIGINT during a job; its partial output was removed."""


class WorkerLostError(BakeError):
    """A worker process died (killed, out of memory) or a cluster lost a task for good."""


class Interrupt:
    """What :func:`interruptible` yields: ``signal`` (its name once one arrived) and
    :meth:`check`, a ``cancel()`` callback for a job's safe points."""

    def __init__(self, what: str) -> None:
        self.what, self.signal = what, ""

    def error(self) -> BakeInterrupted:
        return BakeInterrupted(f"the {self.what} was interrupted by {self.signal}: stopped its workers and removed "
                               "its partial files")

    def check(self) -> bool:
        """Raise :class:`BakeInterrupted` if a signal arrived; else False (not cancelled)."""
        if self.signal:
            raise self.error()
        return False


@contextlib.contextmanager
def interruptible(what: str = "bake", *, deferred: bool = False) -> Iterator[Interrupt]:
    """Raise :class:`BakeInterrupted` in the main thread on SIGTERM/SIGINT inside the block.

    ``deferred=False``: raised from the signal handler, wherever the main thread is.
    ``deferred=True``: the handler only records the signal; the job raises it at its next safe
    point through the yielded ``Interrupt.check`` (pass it as the job's ``cancel``), or the block
    does when it ends.  An exception raised at an arbitrary bytecode can land inside a process
    pool's ``submit`` between a lock's acquire and release, or between its bookkeeping steps,
    so the pool's shutdown can then hang or its manager thread fail at exit: a job with such a
    pool uses ``deferred=True``.
    After the first signal both are ignored until the block exits, so the clean-up that the
    exception triggers is not cut short by a second one.  Previous handlers come back on exit.
    Outside the main thread (where Python cannot set handlers) this does nothing.
    """
    intr = Interrupt(what)
    if threading.current_thread() is not threading.main_thread():
        yield intr
        return
    previous = {s: signal.getsignal(s) for s in SIGNALS}
    mine = [s for s, h in previous.items() if h is not None]  # None: a handler not set from Python

    def handler(signum: int, frame: object) -> None:
        for s in mine:
            signal.signal(s, signal.SIG_IGN)
        intr.signal = signal.Signals(signum).name
        if not deferred:
            raise intr.error()

    for s in mine:
        signal.signal(s, handler)
    try:
        yield intr
        intr.check()  # a signal after the job's last safe point
    finally:
        for s in mine:
            signal.signal(s, previous[s])


def reset_in_child() -> None:
    """In a forked worker: default SIGTERM (the parent stops it with that), SIGINT ignored (a
    terminal's Ctrl+C reaches the whole process group; the parent alone decides)."""
    if hasattr(signal, "SIGTERM"):
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
