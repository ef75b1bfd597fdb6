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

No bpy.
"""

from __future__ import annotations

import hashlib
import json
import os
import secrets
from dataclasses import asdict, dataclass
from pathlib import Path

__all__ = ["Owner", "cache_name", "owner_path", "read_owner", "write_owner", "owned_by", "remove", "new_cache_id"]

OWNER_SUFFIX = ".owner"
#: hex digits of the owner key in a cache's name (32 bits: two owners in one folder share a name
#: with odds of 1 in 4e9)
KEY_DIGITS = 8


@dataclass(frozen=True)
class Owner:
    """Who a cache belongs to: ``cache_id`` (the object's persistent id), ``object`` (its name, for
    messages) and ``blend`` (the .blend's absolute path; '' when it was never saved).  ``bake_id``
    tells one bake of the object from another (they write the same path): drawn for every bake and
    kept in the bake's record, so undo can tell which bake a file holds (``pipeline.kept_caches``);
    '' in records of older versions.  It is not part of who owns the cache."""

    cache_id: str
    object: str
    blend: str
    bake_id: str = ""

    @property
    def key(self) -> str:
        """The part of the cache's name that is this owner's (see the module doc)."""
        return hashlib.sha256(f"{self.cache_id}\0{self.blend}".encode()).hexdigest()[:KEY_DIGITS]

    def describe(self) -> str:
        return f"'{self.object}' of {self.blend or 'a .blend that was never saved'}"


def new_cache_id() -> str:
    """A fresh random cache id (16 hex digits); also a bake's ``Owner.bake_id``."""
    return secrets.token_hex(8)


def cache_name(clean_name: str, owner: Owner, ext: str) -> str:
    """``<clean_name>-<owner key><ext>``, e.g. ``Ball-1a2b3c4d.pc2``."""
    return f"{clean_name}-{owner.key}{ext}"


def owner_path(cache: str | os.PathLike[str]) -> Path:
    """The owner record beside ``cache``: ``.<name>.owner``."""
    cache = Path(cache)
    return cache.with_name(f".{cache.name}{OWNER_SUFFIX}")


def read_owner(cache: str | os.PathLike[str]) -> Owner | None:
    """The owner recorded beside ``cache``, or None when there is no (readable, well-formed) record."""
    try:
        data = json.loads(owner_path(cache).read_text())
        return Owner(str(data["cache_id"]), str(data["object"]), str(data["blend"]), str(data.get("bake_id", "")))
    except (OSError, ValueError, KeyError, TypeError):
        return None


def write_owner(cache: str | os.PathLike[str], owner: Owner) -> bool:
    """Record ``owner`` beside ``cache`` (atomically); True when there was no record before."""
    path = owner_path(cache)
    existed = path.is_file()
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(json.dumps(asdict(owner)))
        os.replace(tmp, path)
    except BaseException:
        _unlink_quietly(tmp)
        raise
    return not existed


def owned_by(cache: str | os.PathLike[str], owner: Owner) -> bool:
    """True when the record beside ``cache`` names ``owner``'s object, of ``owner``'s .blend or of a
    .blend that is no longer at its recorded path (moved, or never saved when it was baked)."""
    rec = read_owner(cache)
    if rec is None or rec.cache_id != owner.cache_id:
        return False
    return rec.blend == owner.blend or not rec.blend or not Path(rec.blend).exists()


def remove(cache: str | os.PathLike[str]) -> bool:
    """Delete ``cache`` and its owner record; True when the cache was there.  ``OSError`` (other than
    a missing file) propagates."""
    cache = Path(cache)
    try:
        cache.unlink()
        found = True
    except FileNotFoundError:
        found = False
    owner_path(cache).unlink(missing_ok=True)
    return found


def _unlink_quietly(path: Path) -> None:
    try:
        path.unlink(missing_ok=True)
    except OSError:  # e.g. a read-only folder: the write failed first, keep that error
        pass
