"""Hidden temporary files beside a target, named after the process that writes them, and their
removal once that process is gone.

A PC2 bake streams into ``.<cache>.<host>-<pid>.tmp`` and a save writes
``.<file>.<host>-<pid>.saving.blend``, each renamed onto its target when complete and removed by
the writer's own clean-up on any error or signal.  A process killed with SIGKILL (or by the
out-of-memory killer, or a machine that lost power) runs no clean-up and leaves its file behind;
nobody else would ever remove it.  :func:`remove_stale` removes those whose writer is gone: the
host in the name is this one and no process of that pid runs here.  A file of another host (a
folder shared by a farm) or of a process that still runs is left alone, so two bakes of the same
target on two machines never remove each other's file.  The same goes for the job folders of the
solve and bake worker processes in the system's temporary folder (:func:`temporary_folder`).  On
Windows nothing is removed (there is no safe way to ask whether a pid runs without a third-party
package).

No bpy.
"""

from __future__ import annotations

import logging
import os
import shutil
import socket
import tempfile
from pathlib import Path

__all__ = ["temporary_path", "remove_stale", "temporary_folder", "host"]

log = logging.getLogger(__name__)


def host() -> str:
    """This machine's name as it appears in temporary file names (no dots or dashes: they separate
    the fields)."""
    name = socket.gethostname() or "localhost"
    return "".join(c if c.isalnum() else "_" for c in name)


def temporary_path(target: str | os.PathLike[str], suffix: str, pid: int | None = None) -> Path:
    """``.<target name>.<host>-<pid><suffix>`` beside ``target``: the temporary file process
    ``pid`` (default: this one) writes before renaming it onto ``target``."""
    target = Path(target)
    return target.with_name(f".{target.name}.{host()}-{os.getpid() if pid is None else int(pid)}{suffix}")


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process: it runs
        return True
    return True


def remove_stale(target: str | os.PathLike[str], suffix: str, targets: tuple[str, ...] = ()) -> list[Path]:
    """Remove the temporary files of ``target`` (see :func:`temporary_path`) whose process is gone
    (this host, no such pid); with ``targets`` (name endings, e.g. ``(".pc2",)``) those of every
    target in ``target``'s folder whose name ends so (a killed bake of an object whose cache name
    changed since).  Returns those removed.  Never raises for a file it cannot remove (a read-only
    folder: the write that follows reports the folder)."""
    if os.name != "posix":
        return []
    target = Path(target)
    tag = f".{host()}-"
    removed = []
    try:
        names = [p.name for p in target.parent.iterdir()]
    except OSError:
        return []
    for name in names:
        if not (name.startswith(".") and name.endswith(suffix)) or tag not in name:
            continue
        what, _, pid = name[1: len(name) - len(suffix)].rpartition(tag)
        if not (what == target.name or (targets and what.endswith(targets))) or not _gone(pid, "", ""):
            continue
        p = target.parent / name
        try:
            p.unlink()
        except OSError:
            continue
        log.info("removed %s, left by a process that no longer runs", p)
        removed.append(p)
    return removed


def _gone(name: str, head: str, tail: str) -> bool:
    """Whether ``name`` is ``<head><pid><tail...>`` of a process of this host that no longer runs."""
    pid = name[len(head):]
    pid = pid[: pid.index(tail)] if tail and tail in pid else pid
    return pid.isdigit() and int(pid) != os.getpid() and not _running(int(pid))


def temporary_folder(prefix: str) -> str:
    """A new folder ``<tmp>/<prefix><host>-<pid>_<random>`` (``tempfile.mkdtemp``), after removing
    those of ``prefix`` left by processes of this host that no longer run (a Blender or command
    line killed while its worker ran)."""
    head = f"{prefix}{host()}-"
    if os.name == "posix":
        root = Path(tempfile.gettempdir())
        try:
            found = [p for p in root.iterdir() if p.name.startswith(head) and _gone(p.name, head, "_")]
        except OSError:
            found = []
        for p in found:
            shutil.rmtree(p, ignore_errors=True)
            log.info("removed %s, left by a process that no longer runs", p)
    return tempfile.mkdtemp(prefix=f"{head}{os.getpid()}_")
