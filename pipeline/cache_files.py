"""Cache files that cannot collide: each belongs to one object of one .blend, by name and by record.

A bake's cache is named ``<cleaned object name>-<key>.<ext>`` where ``key`` is 8 hex digits of a
hash of its :class:`Owner`: the object's persistent cache id (``Object.cwf_bake.cache_id``, drawn
at random the first time the object is baked and saved with it) and the absolute path of the
.blend.  So two shots baking objects of the same name into one folder (the default
``//cwf_cache`` beside both), objects whose names clean to the same text (``Ball.L``,
``Ball_L``) and a copy of a .blend saved elsewhere all get their own file, at once or one after
the other, without any lock.

Beside every cache a hidden owner record ``.<cache name>.owner`` (JSON: the cache id, the object's
name, the .blend) says whose it is.  A bake only writes over a cache that is its own
(:func:`owned_by`), and Remove Bake only deletes what its object owns: a file recorded by an
object but owned by another object or by another .blend (e.g. the copy a .blend was saved from)
is left alone.  A cache whose .blend no longer exists at the recorded path (the project was
moved, or it was baked before the .blend was first saved) counts as its object's own.

A bake killed before its cache reached its place (``kill -9``: no clean-up runs) leaves an owner
record without a cache and a hidden temporary cache; :func:`remove_orphans` removes both once the
process that wrote them is gone (``pipeline.stale_files``), before a bake writes into the folder.

A wrinkle-map bake (``pipeline.maps``) writes a *sequence*: ``<name>_height.<frame>.exr``,
``<name>_normal.<frame>.png`` and the sidecar ``<name>_maps.json`` (the names the issue and the
engines' importers want, so no key in them).  Its one owner record is the sidecar's
(``.<name>_maps.json.owner``), and every frame of the sequence is owned by it
(:func:`record_holder`): the same checks keep one object's maps from being written over or
deleted by another's.

No bpy.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import secrets
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from . import stale_files

__all__ = ["Owner", "cache_name", "owner_path", "read_owner", "write_owner", "owned_by", "remove", "new_cache_id",
           "remove_orphans", "record_holder", "MAP_SIDECAR_SUFFIX", "MAP_FRAME_TAIL"]

OWNER_SUFFIX = ".owner"
#: an owner record without its cache is left alone this long (s): a bake records its owner just
#: before its first frame, a staged or farm bake just before the rename
ORPHAN_AGE = 60.0
#: the files that show a bake of a cache is under way: staged (UI), farm staging, being written
_IN_PROGRESS = (".new", ".farm")
#: hex digits of the owner key in a cache's name (32 bits: two owners in one folder share a name
#: with odds of 1 in 4e9)
KEY_DIGITS = 8


@dataclass(frozen=True)
class Owner:
    """Who a cache belongs to: ``cache_id`` (the object's persistent id), ``object`` (its name, for
    messages) and ``blend`` (the .blend's absolute path; '' when it was never saved)."""

    cache_id: str
    object: str
    blend: str

    @property
    def key(self) -> str:
        """The part of the cache's name that is this owner's (see the module doc)."""
        return hashlib.sha256(f"{self.cache_id}\0{self.blend}".encode()).hexdigest()[:KEY_DIGITS]

    def describe(self) -> str:
        return f"'{self.object}' of {self.blend or 'a .blend that was never saved'}"


def new_cache_id() -> str:
    """A fresh random cache id (16 hex digits)."""
    return secrets.token_hex(8)


def cache_name(clean_name: str, owner: Owner, ext: str) -> str:
    """``<clean_name>-<owner key><ext>``, e.g. ``Ball-1a2b3c4d.pc2``."""
    return f"{clean_name}-{owner.key}{ext}"


#: the sidecar of a map sequence: ``<name>_maps.json``
MAP_SIDECAR_SUFFIX = "_maps.json"
#: what follows ``<name>`` in a map sequence's frame file (``pipeline.maps.writers.map_file_name``)
MAP_FRAME_TAIL = r"_(?:height\.-?\d+\.exr|normal\.-?\d+\.png)"
_MAP_FRAME = re.compile(rf"(?P<stem>.+){MAP_FRAME_TAIL}")


def record_holder(path: str | os.PathLike[str]) -> Path:
    """The file whose owner record covers ``path``: ``path`` itself (a point cache, a sidecar), or
    for a frame of a map sequence its sidecar (``Ball_height.0007.exr`` -> ``Ball_maps.json``)."""
    path = Path(path)
    m = _MAP_FRAME.fullmatch(path.name)
    return path.with_name(f"{m['stem']}{MAP_SIDECAR_SUFFIX}") if m else path


def owner_path(cache: str | os.PathLike[str]) -> Path:
    """The owner record of ``cache``: ``.<name>.owner`` beside it (of its sidecar, for a map frame)."""
    holder = record_holder(cache)
    return holder.with_name(f".{holder.name}{OWNER_SUFFIX}")


def read_owner(cache: str | os.PathLike[str]) -> Owner | None:
    """The owner recorded beside ``cache``, or None when there is no (readable, well-formed) record."""
    try:
        data = json.loads(owner_path(cache).read_text())
        return Owner(str(data["cache_id"]), str(data["object"]), str(data["blend"]))
    except (OSError, ValueError, KeyError, TypeError):
        return None


def write_owner(cache: str | os.PathLike[str], owner: Owner) -> bool:
    """Record ``owner`` beside ``cache`` (atomically), with where the record was written; True when
    there was no record before."""
    path = owner_path(cache)
    existed = path.is_file()
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(json.dumps({**asdict(owner), "file": str(record_holder(cache).resolve())}))
        os.replace(tmp, path)
    except BaseException:
        _unlink_quietly(tmp)
        raise
    return not existed


def owned_by(cache: str | os.PathLike[str], owner: Owner) -> bool:
    """True when the record beside ``cache`` names ``owner``'s object, of ``owner``'s .blend or of a
    .blend that is no longer at its recorded path (moved, or never saved when it was baked), or
    when the record was written for a file at another place: it was copied along with its folder
    (a project folder copied to start a new version), so the copy is the copied object's own."""
    rec = read_owner(cache)
    if rec is None or rec.cache_id != owner.cache_id:
        return False
    written = _written_at(cache)
    if written and Path(written) != record_holder(cache).resolve():
        return True
    return rec.blend == owner.blend or not rec.blend or not Path(rec.blend).exists()


def _written_at(cache: str | os.PathLike[str]) -> str:
    """Where the owner record of ``cache`` was written ('' for a record without it)."""
    try:
        return str(json.loads(owner_path(cache).read_text()).get("file", ""))
    except (OSError, ValueError, AttributeError):
        return ""


def remove(cache: str | os.PathLike[str]) -> bool:
    """Delete ``cache`` and its owner record (a map frame: the record stays with its sidecar);
    True when the cache was there.  ``OSError`` (other than a missing file) propagates."""
    cache = Path(cache)
    try:
        cache.unlink()
        found = True
    except FileNotFoundError:
        found = False
    if record_holder(cache) == cache:
        owner_path(cache).unlink(missing_ok=True)
    return found


def remove_orphans(folder: str | os.PathLike[str], ext: str = ".pc2") -> list[Path]:
    """In ``folder``: remove the hidden temporary caches of bakes whose process is gone, then the
    owner records of caches (``*<ext>``) that do not exist, are not being baked (no staged, farm or
    temporary file of them) and are older than :data:`ORPHAN_AGE`.  Returns what was removed."""
    folder = Path(folder)
    removed = stale_files.remove_stale(folder / f"x{ext}", ".tmp", (ext, f"{ext}.new"))
    try:
        names = {p.name for p in folder.iterdir()}
    except OSError:
        return removed
    now = time.time()
    for name in sorted(names):
        if not (name.startswith(".") and name.endswith(f"{ext}{OWNER_SUFFIX}")):
            continue
        cache = name[1: -len(OWNER_SUFFIX)]
        busy = cache in names or f"{cache}.new" in names or f".{cache}.farm" in names or any(
            n.startswith(f".{cache}.") and n.endswith(".tmp") for n in names)
        path = folder / name
        try:
            if busy or now - path.stat().st_mtime < ORPHAN_AGE:
                continue
            path.unlink()
        except OSError:
            continue
        removed.append(path)
    return removed


def _unlink_quietly(path: Path) -> None:
    try:
        path.unlink(missing_ok=True)
    except OSError:  # e.g. a read-only folder: the write failed first, keep that error
        pass
