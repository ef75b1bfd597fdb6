"""The files of a bake on scene data: where they go, whose they are, which ones Remove Bake deletes.

The naming and owner records are ``pipeline.cache_files`` (bpy-free); this module supplies what
only the scene knows: the output folder relative to the .blend, the object's persistent cache id
(``Object.cwf_bake.cache_id``) and which other objects record a file.  Main thread only.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from pathlib import Path

import bpy

from ..pipeline import cache_files
from ..pipeline.cache_files import Owner
from ..pipeline.errors import BakeError

__all__ = ["resolve_output_dir", "stored_path", "absolute_path", "ensure_folder", "cache_owner", "pc2_target",
           "maps_target", "check_target", "owned_files", "delete", "holds_record"]


def resolve_output_dir(out: str) -> tuple[Path, str]:
    """``(absolute folder, path to store)`` for ``out``; '//' means next to the .blend.

    The stored path is '//'-relative when the .blend is saved (so a moved project keeps working).
    Raises :class:`BakeError` for a relative path in a never-saved .blend.
    """
    if not out:
        raise BakeError("No output folder given")
    blend = bpy.data.filepath
    if out.startswith("//") and not blend:
        raise BakeError(
            f"Output folder '{out}' is relative to the .blend, but this .blend has never been saved: "
            "save it first or give an absolute folder"
        )
    absolute = Path(bpy.path.abspath(out)).resolve() if out.startswith("//") else Path(out).expanduser().resolve()
    return absolute, stored_path(absolute)


def stored_path(path: Path) -> str:
    """``path`` as a bake records it: '//'-relative in a saved .blend."""
    if bpy.data.filepath:
        try:
            return bpy.path.relpath(str(path))
        except ValueError:  # another drive (Windows)
            pass
    return str(path)


def absolute_path(stored: str) -> Path:
    """The absolute path of a recorded file ('//' = next to the .blend)."""
    return Path(bpy.path.abspath(stored)).resolve() if stored.startswith("//") else Path(stored).resolve()


def ensure_folder(folder: Path) -> None:
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BakeError(f"Cannot create the output folder {folder}: {exc.strerror or exc}") from exc
    if not os.access(folder, os.W_OK):
        raise BakeError(f"The output folder {folder} is not writable")


def _blend() -> str:
    return str(Path(bpy.data.filepath).resolve()) if bpy.data.filepath else ""


def holds_record(obj: bpy.types.Object) -> bool:
    """False when ``obj``'s bake record is a copy (a duplicated baked object): its result object
    names another source, or another object holds a bake under the same cache id.

    A MAPS bake has no result object (the maps are on the object itself), and a duplicate's copied
    record is the same in every field but the name it was made under (``baked_object``): when two
    objects hold a MAPS record of one cache id, the one of that name holds it (neither, after
    both were renamed: then neither deletes the maps)."""
    rec = obj.cwf_bake
    if rec.result is not None:
        return rec.result.cwf_bake.source == obj
    if not rec.cache_id:
        return True
    if rec.baked_mode == "MAPS":
        twins = [o for o in bpy.data.objects if o != obj and o.cwf_bake.cache_id == rec.cache_id
                 and o.cwf_bake.baked_mode == "MAPS"]
        return not twins or rec.baked_object == obj.name
    return not any(
        o != obj and o.cwf_bake.cache_id == rec.cache_id and o.cwf_bake.result is not None
        and o.cwf_bake.result.cwf_bake.source == o for o in bpy.data.objects
    )


def cache_owner(obj: bpy.types.Object, cache_id: str | None = None) -> Owner:
    """The owner of ``obj``'s caches in this .blend: ``cache_id``, else the object's persistent id,
    else (none yet, or one it shares with another object: a duplicate) a new one, which the
    install records on the object."""
    cid = cache_id or obj.cwf_bake.cache_id
    if cid and cache_id is None:
        shared = [o for o in bpy.data.objects if o != obj and o.cwf_bake.cache_id == cid]
        baked = obj.cwf_bake.result is not None or obj.cwf_bake.baked_mode == "MAPS"
        if shared and not (holds_record(obj) and baked):
            cid = ""
    return Owner(cid or cache_files.new_cache_id(), obj.name, _blend())


def pc2_target(obj: bpy.types.Object, out: str, owner: Owner) -> tuple[Path, str]:
    """Absolute path of ``obj``'s point cache in ``out`` (folder made) and the path to record."""
    folder, _ = resolve_output_dir(out)
    ensure_folder(folder)
    path = folder / cache_files.cache_name(bpy.path.clean_name(obj.name) or "object", owner, ".pc2")
    return path, stored_path(path)


def maps_target(obj: bpy.types.Object, out: str, owner: Owner) -> tuple[Path, Path]:
    """``(folder, sidecar)`` of ``obj``'s wrinkle maps in ``out`` (absolute; folder made), after
    :func:`check_target` on the sequence: its sidecar and every file named like one of its maps
    must be free or ``owner``'s (the sequence's owner record is its sidecar's)."""
    from ..pipeline.maps.writers import MapSequence, sidecar_name

    folder, _ = resolve_output_dir(out)
    ensure_folder(folder)
    sidecar = folder / sidecar_name(obj.name)
    check_target(obj, sidecar, owner)
    if not sidecar.exists():  # frames without their sidecar: a bake cut short, or someone else's files
        strays = MapSequence.existing_frames(folder, obj.name)
        if strays and not cache_files.owned_by(sidecar, owner):
            raise BakeError(
                f"Cannot bake the wrinkle maps of {owner.describe()} into {folder}: {len(strays)} files there are named "
                f"like its maps (first: {strays[0]}) but no bake of this object wrote them; move them away or bake to "
                "another folder"
            )
    return folder, sidecar


def _recorded_by(obj: bpy.types.Object) -> set[Path]:
    return {absolute_path(f) for f in json.loads(obj.cwf_bake.baked_files or "[]")}


def check_target(obj: bpy.types.Object, target: Path, owner: Owner) -> None:
    """Refuse to write ``target`` unless it is free or ``owner``'s (a re-bake): a cache of another
    object or another .blend, or a file no CWF bake of ``obj`` wrote, is never written over."""
    if not (target.exists() or cache_files.owner_path(target).exists()):
        return
    if cache_files.owned_by(target, owner):
        return
    theirs = cache_files.read_owner(target)
    if theirs is None and target.resolve() in _recorded_by(obj) and holds_record(obj):
        return  # written by this object's bake before its owner record (an interrupted bake)
    whose = f"belongs to {theirs.describe()}" if theirs else "was not written by a bake of this object"
    raise BakeError(
        f"Cannot bake {owner.describe()} to {target}: that file {whose}; move it away or bake to another folder"
    )


def owned_files(
    source: bpy.types.Object, others: Iterable[bpy.types.Object], files: Iterable[str],
    keep: Iterable[str | os.PathLike[str]] = (),
) -> list[Path]:
    """The recorded ``files`` that ``source``'s bake owns (absolute), but ``keep``; a file another
    object or .blend owns is not among them, and one without an owner record (baked by version
    0.1) only when no other object of this .blend records it."""
    if not holds_record(source):
        return []
    owner = Owner(source.cwf_bake.cache_id, source.name, _blend())
    keep_set = {Path(p).resolve() for p in keep}
    others_files: set[Path] = set()
    for o in others:
        others_files |= _recorded_by(o)
    owned = []
    for f in dict.fromkeys(files):
        p = absolute_path(f)
        known = cache_files.read_owner(p) is not None
        if p not in keep_set and (cache_files.owned_by(p, owner) if known else p not in others_files):
            owned.append(p)
    return owned


def delete(paths: Iterable[Path]) -> list[str]:
    """Delete cache files and their owner records; returns those that were there."""
    removed = []
    for p in paths:
        try:
            if cache_files.remove(p):
                removed.append(str(p))
        except OSError as exc:
            raise BakeError(f"Cannot delete baked file {p}: {exc.strerror or exc}") from exc
    return removed
