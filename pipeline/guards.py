"""Process guards for long jobs: signals as exceptions.

A bake streams into a hidden temporary file that only its own ``except``/``finally`` removes
(``pc2.PC2Writer.abort``).  Python's default SIGTERM ends the process without running them, so
:func:`interruptible` turns SIGTERM and SIGINT into :class:`~.errors.Interrupted` while a job
runs: the job unwinds, stops its worker processes, removes its temporary files, and the command
line reports it and exits 130 (SIGINT) or 143 (SIGTERM).  Blocks nest: a signal that arrived in an
outer block is seen by the checks of an inner one (a save inside a command), so no step goes on
after it.  The errors live in ``pipeline.errors`` (``Interrupted``, ``WorkerLostError``).  No bpy.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

from .errors import Interrupted, WorkerLostError

__all__ = ["Interrupted", "BakeInterrupted", "Interrupt", "WorkerLostError", "interruptible", "SIGNALS"]

SIGNALS = tuple(s for s in (getattr(signal, "SIGTERM", None), getattr(signal, "SIGINT", None)) if s is not None)

#: the name the interrupt had before it was ``errors.Interrupted`` (not only bakes are interrupted)
BakeInterrupted = Interrupted

#: the signal (number) that arrived in the outermost :func:`interruptible` block still open (or 0),
#: and how many blocks are open.  Kept on the ``signal`` module, not here: the command line runs its
#: outer block from a bare copy of the source tree and the steps inside it from the extension's
#: copy, and both must see one signal (a save must not go on after a signal that came before it)
_ARRIVED: dict[str, int] = signal.__dict__.setdefault("_cwf_interrupt_state", {"signum": 0, "depth": 0})


#: what an interrupted job did before it stopped (:func:`interruptible`'s ``outcome``)
OUTCOME = "stopped its workers and removed its partial files"


class Interrupt:
    """What :func:`interruptible` yields: ``signal`` (its name once one arrived, in this block or
    an enclosing one) and :meth:`check`, a ``cancel()`` callback for a job's safe points."""

    def __init__(self, what: str, outcome: str = OUTCOME) -> None:
        self.what, self.outcome = what, outcome

    @property
    def signal(self) -> str:
        return signal.Signals(_ARRIVED["signum"]).name if _ARRIVED["signum"] else ""

    def error(self) -> Interrupted:
        return Interrupted(f"the {self.what} was interrupted by {self.signal}: {self.outcome}", _ARRIVED["signum"])

    def check(self) -> bool:
        """Raise :class:`~.errors.Interrupted` if a signal arrived; else False (not cancelled)."""
        if _ARRIVED["signum"]:
            raise self.error()
        return False


@contextlib.contextmanager
def interruptible(what: str = "bake", *, deferred: bool = False, outcome: str = OUTCOME,
                  final_check: bool = True) -> Iterator[Interrupt]:
    """Raise :class:`~.errors.Interrupted` in the main thread on SIGTERM/SIGINT inside the block.

    ``deferred=False``: raised from the signal handler, wherever the main thread is.
    ``deferred=True``: the handler only records the signal; the job raises it at its next safe
    point through the yielded ``Interrupt.check`` (pass it as the job's ``cancel``), or the block
    does when it ends.  An exception raised at an arbitrary bytecode can land inside a process
    pool's ``submit`` between a lock's acquire and release, or between its bookkeeping steps,
    so the pool's shutdown can then hang or its manager thread fail at exit: a job with such a
    pool uses ``deferred=True``.
    After the first signal both are ignored until the outermost block exits, so the clean-up that
    the exception triggers is not cut short by a second one.  Previous handlers come back on exit.
    Outside the main thread (where Python cannot set handlers) this does nothing.  The error says
    ``the <what> was interrupted by SIGINT: <outcome>``.  ``final_check=False``: a signal after the
    block's last safe point is not raised when the block ends (the block's work is done; the
    caller reads ``Interrupt.signal``).
    """
    intr = Interrupt(what, outcome)
    if threading.current_thread() is not threading.main_thread():
        yield intr
        return
    previous = {s: signal.getsignal(s) for s in SIGNALS}
    mine = [s for s, h in previous.items() if h is not None]  # None: a handler not set from Python

    def handler(signum: int, frame: object) -> None:
        for s in mine:
            signal.signal(s, signal.SIG_IGN)
        _ARRIVED["signum"] = _ARRIVED["signum"] or int(signum)
        if not deferred:
            raise intr.error()

    if not _ARRIVED["signum"]:  # after a signal the outer block ignores them: keep it so
        for s in mine:
            signal.signal(s, handler)
    _ARRIVED["depth"] += 1
    try:
        intr.check()  # a signal that arrived in an enclosing block before this one began
        yield intr
        if final_check:
            intr.check()  # a signal after the job's last safe point
    finally:
        _ARRIVED["depth"] -= 1
        if not _ARRIVED["depth"]:
            _ARRIVED["signum"] = 0
        for s in mine:
            signal.signal(s, previous[s])


def reset_in_child() -> None:
    """In a forked worker: default SIGTERM (the parent stops it with that), SIGINT ignored (a
    terminal's Ctrl+C reaches the whole process group; the parent alone decides)."""
    if hasattr(signal, "SIGTERM"):
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
