"""Map files: EXR (height) and PNG (normal) writers, and the staged, all-or-nothing map sequence.

Encoders are maintained libraries, never our own: the ASWF ``OpenEXR`` bindings (pip
``OpenEXR``, the reference implementation's own Python module) for EXR, and ``pypng`` (pip
``pypng``, pure Python over ``zlib``) for PNG.  Both are bundled with the extension as wheels, so
they work where there is no bpy (farm chunks, Dask workers, the bake worker), and inside Blender
the same bytes come out as anywhere else.  Pillow, which the development venv has, writes 8-bit
RGB but no 16-bit RGB PNG (it has no 3 x 16-bit mode); measured alternatives are in
``docs/performance.md``, Wrinkle maps.

Images are handed over bottom row first (Blender's pixel order, ``raster``'s ``iy``) and written
top row first, as both file formats store them.

:class:`MapSequence` writes every frame into a hidden staging folder (each file written beside
its name and renamed, so even the staging folder holds whole files only) and only
:meth:`MapSequence.commit` moves the new sequence over the previous one, after every frame is
there; :meth:`MapSequence.discard` (a failed or cancelled bake, a full disk) removes the staging
folder and leaves the previous maps as they were.  No bpy.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from ..cache_files import MAP_FRAME_TAIL, MAP_SIDECAR_SUFFIX
from ..errors import BakeError

__all__ = ["write_exr", "read_exr", "write_png", "read_png", "MapSequence", "map_file_name", "sidecar_name",
           "safe_name", "staging_folder"]

SIDECAR_SUFFIX = MAP_SIDECAR_SUFFIX  # pipeline.cache_files names the sequence (its owner record is the sidecar's)
EXTENSIONS = {"height": "exr", "normal": "png"}


def safe_name(name: str) -> str:
    """A file-name-safe form of an object name (as ``bpy.path.clean_name``: other characters -> ``_``)."""
    out = re.sub(r"[^A-Za-z0-9_.\-]", "_", name)
    return out.strip(".") or "object"


def map_file_name(obj: str, kind: str, frame: int) -> str:
    """``<object>_<kind>.<frame:04d>.<ext>``, e.g. ``Ball_height.0007.exr``."""
    return f"{safe_name(obj)}_{kind}.{int(frame):04d}.{EXTENSIONS[kind]}"


def sidecar_name(obj: str) -> str:
    return f"{safe_name(obj)}{SIDECAR_SUFFIX}"


def staging_folder(out: str | os.PathLike[str], obj: str) -> Path:
    """Where a one-process bake stages ``obj``'s maps: ``<out>/.<object>_maps.staging``."""
    return Path(out) / f".{safe_name(obj)}_maps.staging"


def _openexr():
    try:
        import OpenEXR  # a bundled wheel; imported when a map is written
    except ImportError as exc:  # pragma: no cover - the extension bundles it
        raise BakeError("The OpenEXR module is missing: install the 'OpenEXR' package (pip) to write height maps") from exc
    return OpenEXR


def _pypng():
    try:
        import png  # pypng, a bundled wheel
    except ImportError as exc:  # pragma: no cover - the extension bundles it
        raise BakeError("The pypng module is missing: install the 'pypng' package (pip) to write normal maps") from exc
    return png


def write_exr(path: str | os.PathLike[str], image: np.ndarray, *, half: bool = True) -> None:
    """Write ``image (R, C) float`` (bottom row first) as a one-channel (``Y``) EXR, ZIP-compressed,
    float16 when ``half`` else float32."""
    exr = _openexr()
    img = np.ascontiguousarray(np.asarray(image)[::-1], dtype=np.float16 if half else np.float32)
    header = {"compression": exr.ZIP_COMPRESSION, "type": exr.scanlineimage}
    try:
        exr.File(header, {"Y": img}).write(str(path))
    except RuntimeError as exc:  # the bindings report I/O failures (a full disk) as RuntimeError
        raise OSError(str(exc)) from exc


def read_exr(path: str | os.PathLike[str]) -> np.ndarray:
    """``(R, C) float32`` the ``Y`` channel of an EXR written by :func:`write_exr`, bottom row first."""
    exr = _openexr()
    with exr.File(str(path)) as f:
        return np.asarray(f.channels()["Y"].pixels, dtype=np.float32)[::-1].copy()


def write_png(path: str | os.PathLike[str], rgb: np.ndarray, *, compression: int = 1) -> None:
    """Write ``rgb (R, C, 3) uint8 | uint16`` (bottom row first) as an 8- or 16-bit RGB PNG.

    zlib level 1: measured on 2048 x 2048 normal maps, level 6 took 2x the time for a 25% smaller
    8-bit file (``docs/performance.md``, Wrinkle maps).  Rows go to pypng's ``write_packed`` as bytes (16-bit
    big-endian, PNG's order) so no per-pixel Python runs.
    """
    png = _pypng()
    a = np.asarray(rgb)
    if a.ndim != 3 or a.shape[2] != 3 or a.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"rgb must be (R, C, 3) uint8 or uint16, got {a.shape} {a.dtype}")
    bits = 8 * a.dtype.itemsize
    rows = np.ascontiguousarray(a[::-1], dtype=">u2" if bits == 16 else np.uint8).reshape(a.shape[0], -1)
    raw = rows.view(np.uint8)
    w = png.Writer(a.shape[1], a.shape[0], greyscale=False, bitdepth=bits, compression=compression)
    with open(path, "wb") as fh:
        w.write_packed(fh, (r.tobytes() for r in raw))


def read_png(path: str | os.PathLike[str]) -> np.ndarray:
    """``(R, C, planes) uint8 | uint16`` a PNG (RGB: 3 planes; RGBA 4, grey 1), bottom row first."""
    png = _pypng()
    with open(path, "rb") as fh:  # pypng's Reader(filename=) leaves its file open
        width, height, rows, info = png.Reader(file=fh).asDirect()
        dt = np.uint16 if info["bitdepth"] > 8 else np.uint8
        a = np.vstack([np.asarray(r, dtype=dt) for r in rows]).reshape(height, width, info["planes"])
    return a[::-1].copy()


class MapSequence:
    """The files of one object's map bake in folder ``out``, written staged, swapped in whole.

    Args:
        out: the output folder (created if missing).
        obj: the object's name (file names: :func:`map_file_name`).
        maps: the map kinds written (``"height"``, ``"normal"``).
        staging: the staging folder (default ``<out>/.<object>_maps.staging``); a farm's chunks
            share one, and the finish step commits it.

    Raises :class:`BakeError` when ``out`` cannot be created or written.
    """

    def __init__(self, out: str | os.PathLike[str], obj: str, maps: Iterable[str], *,
                 staging: str | os.PathLike[str] | None = None) -> None:
        self.out = Path(out)
        self.obj = obj
        self.maps = tuple(maps)
        self.staging = Path(staging) if staging is not None else staging_folder(out, obj)
        try:
            self.staging.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise BakeError(f"Cannot create the map folder {self.staging}: {exc.strerror or exc}") from exc
        if not (os.access(self.out, os.W_OK) and os.access(self.staging, os.W_OK)):
            raise BakeError(f"The map folder {self.out} is not writable")

    def path(self, kind: str, frame: int) -> Path:
        """Where frame ``frame`` of map ``kind`` is staged."""
        return self.staging / map_file_name(self.obj, kind, frame)

    def write(self, kind: str, frame: int, writer, *args, **kwargs) -> Path:
        """Stage one file: ``writer(tmp_path, *args, **kwargs)``, then rename it into place.

        An ``OSError`` (full disk, removed folder) becomes :class:`BakeError`; no partial file stays.
        """
        final = self.path(kind, frame)
        tmp = final.with_name(f".{final.name}.part.{os.getpid()}")
        try:
            writer(tmp, *args, **kwargs)
            os.replace(tmp, final)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise BakeError(f"Cannot write the map {final.name} to {self.out}: {exc.strerror or exc}") from exc
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        return final

    def names(self, frames: Iterable[int]) -> list[str]:
        return [map_file_name(self.obj, k, f) for f in frames for k in self.maps]

    def commit(self, frames: Iterable[int], sidecar: dict, *, keep: str | os.PathLike[str] | None = None) -> list[Path]:
        """Move the staged sequence over the previous one; returns the new files (sidecar last).

        Refuses (:class:`BakeError`, nothing moved) while a frame is missing.  The previous maps of
        this object (the files its old sidecar lists, and any file named like one of its maps) are
        moved aside first and deleted only when every new file is in place; on an error they are
        put back.  ``keep`` (a folder): the previous maps are moved there and kept, and so is the
        staging folder, until the caller discards both, or :meth:`uncommit` puts everything back
        (a farm finish, until its .blend is saved).
        """
        frames = [int(f) for f in frames]
        new = self.names(frames)
        missing = [n for n in new if not (self.staging / n).is_file()]
        if missing:
            raise BakeError(f"The map bake of '{self.obj}' is incomplete: {len(missing)} files missing "
                            f"(first: {missing[0]}) in {self.staging}")
        side = sidecar_name(self.obj)
        doc = dict(sidecar, files=new)
        self.write_json(self.staging / side, doc)
        new.append(side)
        trash = Path(keep) if keep is not None else self.out / f".{safe_name(self.obj)}_maps.old"
        if keep is None:
            shutil.rmtree(trash, ignore_errors=True)
        old = self.previous_files()
        moved_old: list[str] = []
        moved_new: list[str] = []
        try:
            trash.mkdir(parents=True, exist_ok=keep is not None)
            for n in old:
                os.replace(self.out / n, trash / n)
                moved_old.append(n)
            for n in new:
                os.replace(self.staging / n, self.out / n)
                moved_new.append(n)
        except OSError as exc:
            for n in moved_new:
                os.replace(self.out / n, self.staging / n)
            for n in moved_old:
                os.replace(trash / n, self.out / n)
            if keep is None:
                shutil.rmtree(trash, ignore_errors=True)
            raise BakeError(f"Cannot move the new maps of '{self.obj}' into {self.out}: {exc.strerror or exc}; "
                            "the previous maps are kept") from exc
        if keep is None:
            shutil.rmtree(trash, ignore_errors=True)
            shutil.rmtree(self.staging, ignore_errors=True)
        return [self.out / n for n in new]

    def uncommit(self, keep: str | os.PathLike[str]) -> None:
        """Undo :meth:`commit` with ``keep``: the sequence it moved in back into the staging folder,
        the previous maps from ``keep`` back into place."""
        keep = Path(keep)
        side = self.out / sidecar_name(self.obj)
        try:
            listed = json.loads(side.read_text(encoding="utf-8")).get("files", []) if side.is_file() else []
        except (OSError, ValueError):
            listed = []
        self.staging.mkdir(parents=True, exist_ok=True)
        for n in listed:
            if isinstance(n, str) and "/" not in n and (self.out / n).is_file():
                os.replace(self.out / n, self.staging / n)
        side.unlink(missing_ok=True)  # commit writes it anew
        for p in sorted(keep.iterdir()) if keep.is_dir() else ():
            os.replace(p, self.out / p.name)

    @staticmethod
    def existing_frames(out: str | os.PathLike[str], obj: str) -> list[str]:
        """Names of the files in ``out`` named like frames of ``obj``'s maps (sorted)."""
        pat = re.compile(rf"{re.escape(safe_name(obj))}{MAP_FRAME_TAIL}")
        out = Path(out)
        return sorted(p.name for p in out.iterdir() if p.is_file() and pat.fullmatch(p.name)) if out.is_dir() else []

    def previous_files(self) -> list[str]:
        """Names of this object's current map files in ``out`` (sidecar last)."""
        names = self.existing_frames(self.out, self.obj)
        side = self.out / sidecar_name(self.obj)
        if side.is_file():
            try:
                listed = json.loads(side.read_text(encoding="utf-8")).get("files", [])
            except (OSError, ValueError):
                listed = []
            names += [n for n in listed if isinstance(n, str) and "/" not in n and "\\" not in n
                      and n not in names and (self.out / n).is_file()]
            names.append(side.name)
        return names

    def discard(self) -> None:
        """Remove the staging folder (a failed or cancelled bake): the previous maps stay."""
        shutil.rmtree(self.staging, ignore_errors=True)

    @staticmethod
    def write_json(path: Path, doc: dict) -> None:
        tmp = path.with_name(f".{path.name}.part.{os.getpid()}")
        try:
            tmp.write_text(json.dumps(doc, indent=1, sort_keys=True), encoding="utf-8")
            os.replace(tmp, path)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise BakeError(f"Cannot write {path.name} to {path.parent}: {exc.strerror or exc}") from exc
