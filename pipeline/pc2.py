"""PC2 point caches straight from numpy (no bpy), as read by Blender's Mesh Cache modifier.

Layout (``MOD_meshcache_pc2.cc`` in Blender; all little-endian):

- a 32-byte header: ``char[12] "POINTCACHE2\\0"``, ``int32 version`` (1), ``int32 n_verts``,
  ``float32 start``, ``float32 sampling``, ``int32 n_frames``;
- then ``n_frames x n_verts x 3`` ``float32`` positions, frame-major.

Blender seeks to the frame it needs and reads one frame (two when interpolating) per
evaluation, so a cache of any length plays with about one frame in memory.

Writes are atomic: frames go to a hidden temporary file beside the target, the header's frame
count is patched when the last frame is in, and only then is the file renamed over the target.
An error or an interrupted bake leaves neither a partial cache nor a temporary file behind, and a
previous cache at the same path stays intact until the new one is complete.  The temporary file
of a bake that was killed (SIGKILL: no clean-up runs) is removed by the next bake into the same
folder (``pipeline.stale_files``).
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

import numpy as np

from . import stale_files
from .errors import BakeError

__all__ = ["PC2Header", "PC2Writer", "write_pc2", "read_pc2_header", "read_pc2", "temporary_path", "HEADER_SIZE"]

MAGIC = b"POINTCACHE2\0"
_HEADER = struct.Struct("<12siiffi")
HEADER_SIZE = _HEADER.size  # 32 bytes
_FLOAT = np.dtype("<f4")


@dataclass(frozen=True)
class PC2Header:
    """The fields of a PC2 header. ``start`` and ``sampling`` are in frames (Blender's FRAME
    time mode ignores them; TIME mode divides seconds by them)."""

    version: int
    n_verts: int
    start: float
    sampling: float
    n_frames: int

    @property
    def frame_bytes(self) -> int:
        return self.n_verts * 12

    @property
    def file_size(self) -> int:
        return HEADER_SIZE + self.n_frames * self.frame_bytes

    def pack(self) -> bytes:
        return _HEADER.pack(MAGIC, self.version, self.n_verts, self.start, self.sampling, self.n_frames)


def temporary_path(path: str | os.PathLike[str], pid: int | None = None) -> Path:
    """The hidden temporary file beside ``path`` that the :class:`PC2Writer` of process ``pid``
    (default: this one) writes before renaming it onto ``path``: ``.<name>.<host>-<pid>.tmp``.  A
    process that was killed (not terminated) leaves it behind; its parent removes it by this name,
    and so does the next :class:`PC2Writer` of ``path`` once that process is gone."""
    return stale_files.temporary_path(path, ".tmp", pid)


class PC2Writer:
    """Stream frames of ``(n_verts, 3)`` positions into a PC2 file, atomically.

    Use as a context manager: a normal exit commits (renames the temporary file onto ``path``),
    an exception aborts (deletes the temporary file, leaves ``path`` as it was)::

        with PC2Writer(path, n_verts, start=1.0) as w:
            for P in frames:          # each (n_verts, 3), any float dtype
                w.write_frame(P)

    ``expected_frames``, when given, makes ``commit`` refuse a cache with a different count.
    Raises :class:`BakeError` (a ``ValueError``) for bad arguments or frames and ``OSError`` (with the path in the
    message) when the folder is missing, not writable, or full.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        n_verts: int,
        *,
        start: float = 0.0,
        sampling: float = 1.0,
        expected_frames: int | None = None,
        fsync: bool = False,
    ) -> None:
        n_verts = int(n_verts)
        if n_verts <= 0:
            raise BakeError(f"a PC2 cache needs at least one vertex, got n_verts={n_verts}")
        if not np.isfinite(start) or not np.isfinite(sampling) or sampling <= 0:
            raise BakeError(f"PC2 start must be finite and sampling > 0, got {start}, {sampling}")
        self.path = Path(path)
        self.n_verts = n_verts
        self.start = float(start)
        self.sampling = float(sampling)
        self.expected_frames = expected_frames
        self.fsync = fsync
        self.n_frames = 0
        self._tmp = temporary_path(self.path)
        folder = self.path.parent
        if not folder.is_dir():
            kind = "is not a folder" if folder.exists() else "does not exist"
            raise OSError(f"cannot write point cache {self.path}: the folder {folder} {kind}")
        stale_files.remove_stale(self.path, ".tmp", (".pc2", ".pc2.new"))  # left by killed bakes in this folder
        try:
            self._fh = open(self._tmp, "wb")  # noqa: SIM115 (closed in commit/abort)
        except OSError as exc:
            raise OSError(exc.errno, f"cannot write point cache {self.path}: {exc.strerror}") from exc
        self._closed = False
        try:
            self._fh.write(self._header().pack())
        except OSError as exc:
            self.abort()
            raise OSError(exc.errno, f"cannot write point cache {self.path}: {exc.strerror}") from exc

    def _header(self) -> PC2Header:
        return PC2Header(1, self.n_verts, self.start, self.sampling, self.n_frames)

    def write_frame(self, positions: np.ndarray) -> None:
        """Append one frame: ``(n_verts, 3)`` positions (converted to little-endian float32)."""
        if self._closed:
            raise RuntimeError("PC2Writer is closed")
        P = np.asarray(positions)
        if P.shape != (self.n_verts, 3):
            raise BakeError(
                f"PC2 frame {self.n_frames}: expected positions of shape ({self.n_verts}, 3), got {P.shape}"
            )
        P = np.ascontiguousarray(P, dtype=_FLOAT)
        if not np.isfinite(P).all():
            bad = int(np.flatnonzero(~np.isfinite(P).all(axis=1))[0])
            raise BakeError(f"PC2 frame {self.n_frames}: non-finite position at vertex {bad}")
        try:
            self._fh.write(memoryview(P).cast("B"))
        except OSError as exc:
            raise OSError(exc.errno, f"cannot write point cache {self.path}: {exc.strerror}") from exc
        self.n_frames += 1

    def commit(self) -> Path:
        """Finish the header, close, and rename onto ``path``. Returns ``path``."""
        if self._closed:
            raise RuntimeError("PC2Writer is closed")
        try:
            if self.n_frames == 0:
                raise BakeError(f"no frames were written to point cache {self.path}")
            if self.expected_frames is not None and self.n_frames != self.expected_frames:
                raise BakeError(
                    f"point cache {self.path}: {self.n_frames} frames written, {self.expected_frames} expected"
                )
            try:
                self._fh.seek(0)
                self._fh.write(self._header().pack())
                self._fh.flush()
                if self.fsync:
                    os.fsync(self._fh.fileno())
                self._fh.close()
                os.replace(self._tmp, self.path)
            except OSError as exc:
                raise OSError(exc.errno, f"cannot write point cache {self.path}: {exc.strerror}") from exc
        except BaseException:
            self.abort()
            raise
        self._closed = True
        return self.path

    def abort(self) -> None:
        """Close and delete the temporary file; ``path`` is left as it was. Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._fh.close()
        except OSError:
            pass
        try:
            os.unlink(self._tmp)
        except FileNotFoundError:
            pass

    def __enter__(self) -> PC2Writer:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.abort()


def write_pc2(
    path: str | os.PathLike[str],
    frames: Iterable[np.ndarray],
    n_verts: int | None = None,
    *,
    start: float = 0.0,
    sampling: float = 1.0,
    expected_frames: int | None = None,
) -> PC2Header:
    """Write an iterable of ``(n_verts, 3)`` frames to ``path`` (atomically); return the header.

    Consumes ``frames`` one at a time, so a generator keeps memory at one frame. ``n_verts``
    defaults to the first frame's row count.
    """
    it = iter(frames)
    if n_verts is None:
        try:
            first = np.asarray(next(it))
        except StopIteration:
            raise BakeError(f"no frames to write to point cache {path}") from None
        n_verts = first.shape[0] if first.ndim == 2 else -1
        if n_verts <= 0:
            raise BakeError(f"PC2 frame 0: expected positions of shape (n, 3), got {first.shape}")
        head: list[np.ndarray] = [first]
    else:
        head = []
    with PC2Writer(path, n_verts, start=start, sampling=sampling, expected_frames=expected_frames) as w:
        for P in head:
            w.write_frame(P)
        for P in it:
            w.write_frame(P)
    return w._header()


def read_pc2_header(path: str | os.PathLike[str]) -> PC2Header:
    """Read and check a PC2 header; :class:`BakeError` if it is not a PC2 file or is truncated."""
    path = Path(path)
    with open(path, "rb") as fh:
        raw = fh.read(HEADER_SIZE)
    if len(raw) < HEADER_SIZE:
        raise BakeError(f"{path}: {len(raw)} bytes, too short for a PC2 header ({HEADER_SIZE} bytes)")
    magic, version, n_verts, start, sampling, n_frames = _HEADER.unpack(raw)
    if magic != MAGIC:
        raise BakeError(f"{path}: not a PC2 file (magic {magic!r})")
    header = PC2Header(version, n_verts, start, sampling, n_frames)
    size = path.stat().st_size
    if n_verts <= 0 or n_frames < 0 or size != header.file_size:
        raise BakeError(
            f"{path}: header says {n_frames} frames x {n_verts} vertices ({header.file_size} bytes) "
            f"but the file has {size} bytes"
        )
    return header


def read_pc2(path: str | os.PathLike[str], *, mmap: bool = True) -> tuple[PC2Header, np.ndarray]:
    """The header and the ``(n_frames, n_verts, 3) float32`` positions (memory-mapped, read-only,
    unless ``mmap=False``)."""
    header = read_pc2_header(path)
    shape = (header.n_frames, header.n_verts, 3)
    if mmap and header.n_frames > 0:
        data = np.memmap(path, dtype=_FLOAT, mode="r", offset=HEADER_SIZE, shape=shape)
    else:
        with open(path, "rb") as fh:
            fh.seek(HEADER_SIZE)
            data = np.fromfile(fh, dtype=_FLOAT).reshape(shape)
    return header, data
