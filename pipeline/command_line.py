"""What the two command lines share (``cwf_cli.py`` and its farm commands, ``pipeline.farm_cli``).

- **One log channel**: every module logs to its own ``logging.getLogger(__name__)``; the command
  line attaches one handler to the package's loggers (:func:`configure_logging`), with one format:
  ``cwf: <message>`` for progress (stdout), ``cwf: warning: ...`` and ``cwf: error: ...`` on stderr.
  ``--verbose`` shows the debug lines too, ``--quiet`` only warnings and errors
  (:func:`add_verbosity`, :func:`log_level`).  Inside Blender nothing is configured, so the
  package is quiet (Python's default: warnings and errors only, on the console).
- **One error rule** (:func:`run`): a user error (``errors.is_user_error``, whichever copy of the
  package raised it) is one ``cwf: error:`` line and exit code 1, or 130/143 for SIGINT/SIGTERM
  (``errors.exit_code``); anything else is a bug and keeps its traceback.  The whole command runs
  inside ``guards.interruptible(deferred=True)``: a signal is taken at the next safe point (a
  Newton iteration, a baked frame, just before a save's rename), never inside a Blender handler.
- **Frame ranges** ``A-B`` with negative frames: ``--frames -10-20`` (argparse would take
  ``-10-20`` for an option) is glued to ``--frames=-10-20`` first (:func:`glue_values`).

No bpy.
"""

from __future__ import annotations

import argparse
import logging
import re
import sys
from collections.abc import Callable, Iterable, Sequence

from .errors import exit_code, is_user_error
from .guards import interruptible

__all__ = ["PREFIX", "frame_range", "glue_values", "add_verbosity", "log_level", "configure_logging", "one_line",
           "run"]

#: every line a command prints starts with it
PREFIX = "cwf"
_RANGE = re.compile(r"\s*(-?\d+)\s*(?:-|:|\.\.)\s*(-?\d+)\s*")
_SINGLE = re.compile(r"\s*-?\d+\s*")  # one frame: N is N-N
_HANDLER_TAG = "_cwf_command_line"


def frame_range(text: str) -> tuple[int, int]:
    """argparse type of a frame range ``A-B`` (also ``A:B``, ``A..B``; negative frames allowed:
    ``-10-20``, ``-5--1``), first <= last; one frame ``N`` is ``N-N``."""
    if _SINGLE.fullmatch(text):
        return int(text), int(text)
    m = _RANGE.fullmatch(text)
    if not m or int(m[2]) < int(m[1]):
        raise argparse.ArgumentTypeError(f"frame range must look like 1-200 (first <= last) or 5 (one frame), got {text!r}")
    return int(m[1]), int(m[2])


def glue_values(argv: Sequence[str], options: Iterable[str]) -> list[str]:
    """``argv`` with ``OPTION VALUE`` written ``OPTION=VALUE`` where VALUE starts with ``-`` and is
    a frame range: argparse would read ``--frames -10-20`` as two options."""
    options = set(options)
    out: list[str] = []
    args = list(argv)
    i = 0
    while i < len(args):
        a = args[i]
        value = args[i + 1] if i + 1 < len(args) else ""
        if a in options and value.startswith("-") and (_RANGE.fullmatch(value) or _SINGLE.fullmatch(value)):
            out.append(f"{a}={args[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def add_verbosity(parser: argparse.ArgumentParser) -> None:
    """``--verbose`` / ``--quiet`` (one of them) on ``parser``."""
    g = parser.add_mutually_exclusive_group()
    g.add_argument("--verbose", "-v", action="store_true", help="print debug lines too")
    g.add_argument("--quiet", "-q", action="store_true", help="print nothing but warnings and errors (no progress)")


def log_level(args: argparse.Namespace) -> int:
    """The level :func:`add_verbosity`'s options ask for: DEBUG, INFO (the default) or WARNING."""
    if getattr(args, "verbose", False):
        return logging.DEBUG
    return logging.WARNING if getattr(args, "quiet", False) else logging.INFO


class _Format(logging.Formatter):
    """``cwf: message``; ``cwf: warning: message`` and ``cwf: error: message`` (a traceback, if any,
    after it); the message on one line where it is a user's (a record's ``exc_info`` keeps its own)."""

    def format(self, record: logging.LogRecord) -> str:
        level = "" if record.levelno < logging.WARNING else ("warning: " if record.levelno < logging.ERROR else "error: ")
        text = f"{PREFIX}: {level}{record.getMessage()}"
        if record.exc_info:
            text += "\n" + self.formatException(record.exc_info)
        return text


class _Below(logging.Filter):
    def __init__(self, level: int) -> None:
        super().__init__()
        self.level = level

    def filter(self, record: logging.LogRecord) -> bool:
        return record.levelno < self.level


def configure_logging(level: int, names: Iterable[str]) -> None:
    """Send the records of the loggers ``names`` (packages: their modules' loggers are children) at
    ``level`` and above to stdout (below WARNING) and stderr (WARNING and above), in one format.
    Idempotent: a logger configured before gets its new level only."""
    for name in names:
        logger = logging.getLogger(name)
        logger.setLevel(level)
        logger.propagate = False
        if any(getattr(h, _HANDLER_TAG, False) for h in logger.handlers):
            continue
        out = logging.StreamHandler(sys.stdout)
        out.addFilter(_Below(logging.WARNING))
        err = logging.StreamHandler(sys.stderr)
        err.setLevel(logging.WARNING)
        for h in (out, err):
            h.setFormatter(_Format())
            setattr(h, _HANDLER_TAG, True)
            logger.addHandler(h)


def one_line(exc: BaseException) -> str:
    """The message of ``exc`` on one line, without Blender's ``Error: `` prefixes."""
    text = " ".join(str(exc).split())
    while text.startswith("Error: "):  # Blender's operator reports start with it
        text = text[len("Error: "):]
    return text


def run(command: Callable[[], object], log: logging.Logger, what: str = "command") -> int:
    """Run ``command()`` (the whole command) inside a deferred :func:`guards.interruptible`; its
    exit code: 0, or a user error logged as one line and 1 (130 SIGINT, 143 SIGTERM).  A bug
    propagates with its traceback."""
    try:
        with interruptible(what, deferred=True, final_check=False) as intr:
            command()
            if intr.signal:  # after the last step that could stop: its work is done (and saved)
                log.warning("%s arrived after the %s had finished", intr.signal, what)
    except KeyboardInterrupt:  # SIGINT before the handler was in place (while Python was importing)
        log.error("interrupted by SIGINT")
        return 130
    except Exception as exc:
        if not is_user_error(exc):
            raise  # a bug: its traceback (the exit code is still 1)
        log.error("%s", one_line(exc))
        return exit_code(exc)
    return 0
