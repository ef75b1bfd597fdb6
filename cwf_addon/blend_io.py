"""Saving a .blend so that a failed or truncated write is caught and the previous file survives.

Blender's ``wm.save_as_mainfile`` does not raise when the disk fills part-way: it leaves a
truncated file ("Missing DNA block" on opening) over the previous one.  :func:`save_blend`
writes a copy to a hidden temporary file beside the target (same folder: same relative paths,
same filesystem for the rename), checks it, and only then renames it over the target
(``os.replace``, atomic on POSIX and Windows).  On any failure the temporary file is removed,
the target is as it was, and :class:`SaveError` says why.

The check: the file is not empty, starts with a .blend header (``BLENDER``, or a zstd frame
when file compression is on) and, uncompressed, ends with the ``ENDB`` block Blender writes
last (a truncated file does not); then Blender reads the copy's datablock list back
(``bpy.data.libraries.load``), which fails on a damaged file.

SIGINT/SIGTERM during a save (``pipeline.guards.interruptible``, deferred) is taken just before the
rename: Blender's own write and its handlers run to their end (an exception raised inside a
depsgraph handler is printed by Blender, which then goes on), the copy is removed and the target
is as it was.  A copy left by a save that was killed (``kill -9``) is removed by the next save of
the same file (``pipeline.stale_files``).
"""

from __future__ import annotations

import os
from pathlib import Path

import bpy

from ..pipeline import stale_files
from ..pipeline.errors import SaveError
from ..pipeline.guards import interruptible

__all__ = ["SaveError", "save_blend", "check_blend_file", "check_save_target"]

_ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"


def check_blend_file(path: str | os.PathLike[str]) -> None:
    """Raise :class:`SaveError` unless ``path`` is a complete .blend file (see the module doc)."""
    path = Path(path)
    try:
        size = path.stat().st_size
        with open(path, "rb") as fh:
            head = fh.read(12)
            fh.seek(max(size - 64, 0))
            tail = fh.read()
    except OSError as exc:
        raise SaveError(f"cannot read back the written copy {path.name}: {exc.strerror or exc}") from exc
    if size == 0:
        raise SaveError(f"the written copy {path.name} is empty (disk full?)")
    if head.startswith(b"BLENDER"):
        # the last block header is ENDB: 32 bytes in format 1 ("BLENDER17-01"), else 24 or 20
        # (8- or 4-byte pointers, "BLENDER-v405" / "BLENDER_v405")
        bhead = 32 if head[7:9] == b"17" else (24 if head[7:8] == b"-" else 20)
        if len(tail) < bhead or tail[-bhead:][:4] != b"ENDB":
            raise SaveError(f"the written copy {path.name} is truncated ({size} bytes, no end block; disk full?)")
    elif not head.startswith(_ZSTD_MAGIC):
        raise SaveError(f"the written copy {path.name} is not a .blend file (header {head[:7]!r})")
    try:
        with bpy.data.libraries.load(str(path)) as (data_from, _):
            n = sum(len(getattr(data_from, a)) for a in ("objects", "meshes", "scenes"))
    except (OSError, RuntimeError) as exc:
        why = " ".join(str(exc).split()).removeprefix("Error: ")
        raise SaveError(f"the written copy {path.name} cannot be read back ({why})") from exc
    if n == 0:
        raise SaveError(f"the written copy {path.name} holds no scenes, objects or meshes")


def check_save_target(target: str | os.PathLike[str] | None = None) -> Path:
    """The absolute path :func:`save_blend` would write (default: the open .blend's), checked
    before any work: :class:`SaveError` when there is none, when it is a folder, or when its folder
    is missing or not writable (a read-only mount included)."""
    target = Path(target or bpy.data.filepath)
    if not str(target) or str(target) == ".":
        raise SaveError("this .blend was never saved: give a path to save it to")
    target = target.expanduser().resolve()
    if target.is_dir():
        raise SaveError(f"cannot save to {target}: it is a folder; give the path of a .blend file")
    if target.suffix.lower() != ".blend":  # Blender would write a .blend under any name: a typo'd path
        raise SaveError(f"cannot save to {target}: give the path of a .blend file (ending in .blend)")
    if not target.parent.is_dir():
        raise SaveError(f"cannot save {target}: the folder {target.parent} does not exist")
    if not os.access(target.parent, os.W_OK | os.X_OK):
        raise SaveError(f"cannot save {target}: the folder {target.parent} is not writable (read-only?)")
    return target


def save_blend(target: str | os.PathLike[str] | None = None) -> Path:
    """Save the open .blend to ``target`` (default: its own path), verified; return the path.

    Saved as a copy (File > Save Copy): ``bpy.data.filepath`` stays what it was, so a script
    can go on working on the open file.  Raises
    :class:`SaveError` (nothing changed) when the folder is missing, the write fails or the
    written file does not check out.
    """
    target = check_save_target(target)
    tmp = stale_files.temporary_path(target, ".saving.blend")
    stale_files.remove_stale(target, ".saving.blend")
    with interruptible(f"save of {target.name}", deferred=True, outcome="the previous file is unchanged") as intr:
        _save_copy(target, tmp, intr.check)
    return target


def _save_copy(target: Path, tmp: Path, interrupted) -> None:
    """Write the copy ``tmp``, check it, and rename it onto ``target`` unless ``interrupted()``
    raises first; on any failure ``tmp`` is removed and ``target`` is as it was."""
    try:
        try:
            bpy.ops.wm.save_as_mainfile(filepath=str(tmp), copy=True, check_existing=False)
        except RuntimeError as exc:
            why = " ".join(str(exc).split()).removeprefix("Error: ")
            raise SaveError(f"cannot save {target}: {why}; the previous file is unchanged") from exc
        if not tmp.is_file():
            raise SaveError(f"cannot save {target}: Blender wrote no file (disk full or not writable?); "
                            "the previous file is unchanged")
        try:
            check_blend_file(tmp)
        except SaveError as exc:
            raise SaveError(f"cannot save {target}: {exc}; the previous file is unchanged") from exc
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())  # the bytes are on the disk before the rename makes them the file
        interrupted()  # the last moment a signal can stop the save: nothing is replaced yet
        try:
            os.replace(tmp, target)
        except OSError as exc:
            raise SaveError(f"cannot save {target}: {exc.strerror or exc}; the previous file is unchanged") from exc
    except BaseException:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:  # e.g. a read-only folder: keep the error that stopped the save
            pass
        raise
