"""Cache files kept aside while an undo step can still bring them back (bpy-free).

Undo in Blender restores the scene (a baked object, its Mesh Cache, its record) but never the
files a step deleted or replaced.  So a cache that Remove Bake deletes, or that a re-bake or an
undo replaces, is first kept here: a hard link (no copy: the bytes stay where they are, and cost
no disk until the cache itself is deleted or replaced) in a hidden folder beside it,

    <cache folder>/.cwf_undo/<session>/<seq>-<bake id>/<cache name>   (+ its owner record)

one folder per *generation* of the cache: the bake id of its owner record
(``cache_files.Owner.bake_id``, drawn for every bake), so two bakes of one object, which write the
same path, are told apart.  :meth:`KeptCaches.restore` puts a generation back at its path (after
keeping whatever is there now), which is what undo and redo need; :meth:`KeptCaches.clear` deletes
the session's kept files once no undo step can come back (another file opened, Blender quit).
``<session>`` is ``<pid>-<random>``: folders of a Blender process that is no longer running are
deleted the next time a cache is kept in that folder.  At most ``limit`` generations of one cache
are kept (the undo steps Blender keeps: an older one cannot be reached any more).

Where the file system has no hard links (FAT, some network shares) a cache that is deleted is
moved here instead, and one that is replaced is not kept (the scene then says that its cache was
replaced: ``cwf_addon.bake_undo``).

No bpy.
"""

from __future__ import annotations

import logging
import os
import secrets
import shutil
from pathlib import Path

from . import cache_files

__all__ = ["STORE", "KeptCaches"]

log = logging.getLogger(__name__)

#: the hidden folder beside the caches
STORE = ".cwf_undo"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # e.g. EPERM: it exists
        return True
    return True


class KeptCaches:
    """The generations of cache files kept by one process (one Blender session).

    ``session``: the name of this process's folder in each store (default ``<pid>-<random>``).
    Paths are absolute; every method is safe to call for a cache that does not exist.
    """

    def __init__(self, session: str | None = None) -> None:
        self.session = session or f"{os.getpid()}-{secrets.token_hex(4)}"
        self._seq = 0
        self._folders: set[Path] = set()  # cache folders where this session kept something
        # caches this session wrote (path -> bake ids), kept only once something changes them
        self._watched: dict[Path, set[str]] = {}

    # --- where -------------------------------------------------------------------------------
    def _root(self, folder: Path) -> Path:
        return folder / STORE / self.session

    def _entries(self, cache: Path) -> list[tuple[int, str, Path]]:
        """``(seq, bake id, kept file)`` of the kept generations of ``cache``, oldest first."""
        root = self._root(cache.parent)
        found = []
        try:
            dirs = list(root.iterdir())
        except OSError:
            return []
        for d in dirs:
            seq, _, bake_id = d.name.partition("-")
            f = d / cache.name
            if seq.isdigit() and bake_id and f.is_file():
                found.append((int(seq), bake_id, f))
        return sorted(found)

    def kept(self, cache: str | os.PathLike[str], bake_id: str) -> Path | None:
        """The kept file of generation ``bake_id`` of ``cache``, or None."""
        return next((f for _, b, f in self._entries(Path(cache)) if b == bake_id), None)

    def bake_ids(self, cache: str | os.PathLike[str]) -> list[str]:
        """The bake ids of the kept generations of ``cache``, oldest first."""
        return [b for _, b, _ in self._entries(Path(cache))]

    def watch(self, cache: str | os.PathLike[str], bake_id: str) -> None:
        """Remember that a bake of this session wrote generation ``bake_id`` at ``cache`` (for
        :meth:`caches` and :meth:`known`), keeping nothing yet."""
        self._watched.setdefault(Path(cache), set()).add(bake_id)

    def known(self, cache: str | os.PathLike[str], bake_id: str) -> bool:
        """Generation ``bake_id`` of ``cache`` was written or kept by this session."""
        cache = Path(cache)
        return bool(bake_id) and (bake_id in self._watched.get(cache, ()) or self.kept(cache, bake_id) is not None)

    def caches(self) -> list[Path]:
        """Every cache path this session watches or kept a generation of."""
        out: set[Path] = set(self._watched)
        for folder in self._folders:
            try:
                for d in self._root(folder).iterdir():
                    out.update(folder / f.name for f in d.iterdir() if not f.name.startswith("."))
            except OSError:
                continue
        return sorted(out)

    # --- keep, restore, forget ---------------------------------------------------------------
    def keep(self, cache: str | os.PathLike[str], *, limit: int | None = None, move: bool = False) -> str | None:
        """Keep the cache now at ``cache`` (a hard link; with ``move``, moved when links fail).

        Returns its bake id, or None when nothing was kept: no file, no bake id in its owner record
        (a cache of version 0.1), ``limit == 0``, or no hard link possible and not ``move``.
        Already kept: nothing to do.  ``limit``: keep at most this many generations of ``cache``
        (the oldest are deleted)."""
        cache = Path(cache)
        owner = cache_files.read_owner(cache)
        if owner is None or not owner.bake_id or not cache.is_file() or limit == 0:
            return None
        if self.kept(cache, owner.bake_id) is not None:
            return owner.bake_id
        self._sweep(cache.parent)
        self._seq += 1
        entry = self._root(cache.parent) / f"{self._seq:06d}-{owner.bake_id}"
        try:
            entry.mkdir(parents=True, exist_ok=True)
            self._folders.add(cache.parent)
            try:
                os.link(cache, entry / cache.name)
            except OSError:
                if not move:
                    log.info("cannot hard-link %s into %s: this generation is not kept for undo", cache, entry)
                    shutil.rmtree(entry, ignore_errors=True)
                    return None
                os.replace(cache, entry / cache.name)
            shutil.copyfile(cache_files.owner_path(cache), cache_files.owner_path(entry / cache.name))
        except OSError as exc:
            log.warning("cannot keep %s for undo: %s", cache, exc)
            shutil.rmtree(entry, ignore_errors=True)
            return None
        if limit is not None:
            self._trim(cache, limit)
        return owner.bake_id

    def restore(self, cache: str | os.PathLike[str], bake_id: str, *, limit: int | None = None) -> bool:
        """Put generation ``bake_id`` back at ``cache`` (and its owner record); what is there now is
        kept first.  False when that generation is not kept."""
        cache = Path(cache)
        src = self.kept(cache, bake_id)
        if src is None:
            return False
        now = cache_files.read_owner(cache)
        if now is not None and now.bake_id == bake_id and cache.is_file():
            return True
        if cache.exists() and self.keep(cache) is None:
            log.warning("not restoring %s: the file there now cannot be kept aside", cache)
            return False
        tmp = cache.with_name(f".{cache.name}.{os.getpid()}.restore")
        try:
            os.link(src, tmp)
        except OSError:
            shutil.copyfile(src, tmp)
        os.replace(tmp, cache)
        shutil.copyfile(cache_files.owner_path(src), cache_files.owner_path(cache))
        if limit is not None:
            self._trim(cache, limit)
        return True

    def put_away(self, cache: str | os.PathLike[str]) -> bool:
        """Delete ``cache`` (and its owner record) if its generation is kept; True when deleted."""
        cache = Path(cache)
        owner = cache_files.read_owner(cache)
        if owner is None or not owner.bake_id or self.kept(cache, owner.bake_id) is None:
            return False
        return cache_files.remove(cache)

    def forget(self, cache: str | os.PathLike[str]) -> int:
        """Delete every kept generation of ``cache`` (the cache itself stays); returns how many."""
        entries = self._entries(Path(cache))
        for _, _, f in entries:
            shutil.rmtree(f.parent, ignore_errors=True)
        return len(entries)

    def clear(self) -> None:
        """Delete everything this session kept (no undo step can bring it back any more)."""
        for folder in list(self._folders):
            shutil.rmtree(self._root(folder), ignore_errors=True)
            _rmdir_quietly(folder / STORE)
        self._folders.clear()
        self._watched.clear()

    def _trim(self, cache: Path, limit: int) -> None:
        for _, _, f in self._entries(cache)[:-limit] if limit > 0 else self._entries(cache):
            shutil.rmtree(f.parent, ignore_errors=True)

    def _sweep(self, folder: Path) -> None:
        """Delete the store folders of sessions whose process is gone (a crash, a kill)."""
        if folder in self._folders:
            return
        try:
            others = [d for d in (folder / STORE).iterdir() if d.name != self.session]
        except OSError:
            return
        for d in others:
            pid = d.name.partition("-")[0]
            if pid.isdigit() and not _pid_alive(int(pid)):
                shutil.rmtree(d, ignore_errors=True)


def _rmdir_quietly(path: Path) -> None:
    try:
        path.rmdir()  # only when empty: another session may keep files there
    except OSError:
        pass
