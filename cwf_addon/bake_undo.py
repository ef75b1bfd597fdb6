"""Undo and redo of bakes and of Remove Bake: the cache files follow the scene (Blender data layer).

Blender's undo restores the baked object, its Mesh Cache and its record, but not the files: an
undone Remove Bake used to bring back an object whose cache was deleted.  Here every cache a bake
writes is kept (``pipeline.kept_caches``: a hard link beside it, one per bake, told apart by the
bake id in the cache's owner record and in ``Object.cwf_bake.bake_id``) before anything deletes
or replaces it, and after every undo and redo :func:`reconcile` makes the files match the scene:

- a recorded cache that is missing, or holds another bake (a re-bake's, undone), is put back;
- a kept cache that no object records any more (the undo of a bake, the redo of a Remove Bake)
  is deleted again (it stays kept).

What cannot be put back (deleted for good by Remove Bake's **Delete Files**, by hand, or a cache
kept no more) is said by :func:`cache_problem` ("Cache file missing: re-bake"), which the Bake
panel shows with a **Re-bake** button.  The kept files are deleted when no undo step can bring
them back: another file is opened (``load_post``), the add-on is disabled or Blender quits, and
beyond the undo steps Blender keeps (Preferences > System > Undo Steps) for each cache.
Main thread only.
"""

from __future__ import annotations

import atexit
import json
import logging
from collections.abc import Iterable
from pathlib import Path

import bpy
from bpy.app.handlers import persistent

from ..pipeline import cache_files
from ..pipeline.kept_caches import KeptCaches
from . import bake_files

__all__ = ["KEPT", "keep", "keep_recorded", "recorded", "put_back", "watch", "reconcile", "cache_problem", "missing_files", "forget",
           "register", "unregister"]

log = logging.getLogger(__name__)

#: the caches kept by this Blender session
KEPT = KeptCaches()


def _limit() -> int:
    """Generations of one cache worth keeping: one per undo step Blender keeps, and the current."""
    try:
        steps = int(bpy.context.preferences.edit.undo_steps)
    except AttributeError:  # no preferences (should not happen): keep them all
        return 1 << 30
    return steps + 1 if steps > 0 else 0


def _recorded(rec) -> list[Path]:
    return [bake_files.absolute_path(f) for f in json.loads(rec.baked_files or "[]")]


def keep(paths: Iterable[Path], *, move: bool = False) -> None:
    """Keep the caches at ``paths`` (see ``KeptCaches.keep``; ``move``: for a delete)."""
    for p in paths:
        KEPT.keep(p, limit=_limit(), move=move)


def keep_recorded(obj: bpy.types.Object) -> None:
    """Keep the caches ``obj``'s bake record names (before a re-bake may replace them)."""
    if obj.cwf_bake.baked_files:
        keep(_recorded(obj.cwf_bake))


def forget(paths: Iterable[Path]) -> None:
    """Delete every kept generation of ``paths`` (Remove Bake's Delete Files)."""
    for p in paths:
        KEPT.forget(p)


def missing_files(obj: bpy.types.Object) -> list[str]:
    """The files ``obj``'s bake record names that are not there, or hold another bake."""
    rec = obj.cwf_bake
    out = []
    for p in _recorded(rec):
        owner = cache_files.read_owner(p)
        if not p.is_file() or (rec.bake_id and owner is not None and owner.bake_id and owner.bake_id != rec.bake_id):
            out.append(str(p))
    return out


def cache_problem(obj: bpy.types.Object) -> str:
    """'' when ``obj``'s bake (a source or a result) has its cache files, else what is wrong, for
    the panel ("Cache file missing: re-bake")."""
    rec = obj.cwf_bake
    if rec.baked_mode != "PC2" or not rec.baked_files:
        return ""
    bad = missing_files(obj)
    if not bad:
        return ""
    gone = [p for p in bad if not Path(p).is_file()]
    return "Cache file missing: re-bake" if gone else "Cache file holds another bake: re-bake"


def reconcile() -> dict[str, int]:
    """Make the cache files match the scene after an undo or redo (see the module doc).

    Returns counts ``{"restored", "put_away", "missing"}``."""
    counts = {"restored": 0, "put_away": 0, "missing": 0}
    wanted: set[Path] = set()
    for obj in bpy.data.objects:
        rec = getattr(obj, "cwf_bake", None)
        if rec is None or not rec.baked_files:
            continue
        files = _recorded(rec)
        wanted.update(files)
        if rec.is_result or not bake_files.holds_record(obj) or not rec.bake_id:
            continue
        for p in files:
            owner = cache_files.read_owner(p)
            if p.is_file() and owner is not None and owner.bake_id == rec.bake_id:
                continue
            if KEPT.restore(p, rec.bake_id, limit=_limit()):
                counts["restored"] += 1
                if rec.result is not None:
                    rec.result.update_tag()  # the Mesh Cache reads the file again
            else:
                counts["missing"] += 1
    for p in KEPT.caches():
        owner = cache_files.read_owner(p)
        if p not in wanted and p.is_file() and owner is not None and KEPT.known(p, owner.bake_id):
            KEPT.keep(p, limit=_limit(), move=True)
            if KEPT.put_away(p) or not p.exists():
                counts["put_away"] += 1
    if any(counts.values()):
        log.info("bake files after undo/redo: %s", counts)
    return counts


def recorded(obj: bpy.types.Object) -> list[tuple[Path, str]]:
    """``(file, bake id)`` of each file ``obj``'s bake record names (none for shape keys), for a
    later :func:`put_back`."""
    rec = obj.cwf_bake
    return [(p, rec.bake_id) for p in _recorded(rec)] if rec.baked_files and rec.bake_id else []


def put_back(files: list[tuple[Path, str]]) -> tuple[list[Path], list[Path]]:
    """Put the kept generations ``files`` (:func:`recorded` before a re-bake) back where they
    were: what a .blend that was not saved after the re-bake still plays (the command line
    without ``--save``).  A file there now that holds another bake is kept aside first.  Returns
    ``(put back, not kept)``; a file that already holds its bake is neither."""
    done, lost = [], []
    for p, bake_id in files:
        owner = cache_files.read_owner(p)
        if p.is_file() and owner is not None and owner.bake_id == bake_id:
            continue
        (done if KEPT.restore(p, bake_id, limit=_limit()) else lost).append(p)
    return done, lost


def watch(path: Path, bake_id: str) -> None:
    """A bake installed generation ``bake_id`` at ``path``: an undo of it puts the file away
    (kept), its redo back."""
    KEPT.watch(path, bake_id)


@persistent
def _on_undo_redo(*_args) -> None:
    # no catch-all: a bug here is Blender's to print with its traceback (the undo itself is done
    # by then, and the Bake panel shows what is missing)
    reconcile()


@persistent
def _on_load(*_args) -> None:
    KEPT.clear()  # another file: no undo step can come back to the kept caches


_HANDLERS = (
    (bpy.app.handlers.undo_post, _on_undo_redo),
    (bpy.app.handlers.redo_post, _on_undo_redo),
    (bpy.app.handlers.load_post, _on_load),
)


def register() -> None:
    for handlers, fn in _HANDLERS:
        if fn not in handlers:
            handlers.append(fn)
    atexit.register(KEPT.clear)


def unregister() -> None:
    for handlers, fn in _HANDLERS:
        if fn in handlers:
            handlers.remove(fn)
    atexit.unregister(KEPT.clear)
    KEPT.clear()
