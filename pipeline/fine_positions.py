"""Coarse frames -> fine wrinkled positions: upsample, displace, stream (to a PC2 file).

The core of a bake, on plain arrays: each coarse ``(omega (nE,), z (nV,))`` is upsampled by
``solver.upsample.Upsampler`` (the paper's CWF upsampling; Loop rules for 1-forms in the
supplement §2) and displaced along the fine normals,
``x + scale * Re(z) * n``, one frame at a time, so memory stays at about one fine frame.
No bpy.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from . import bake_pool, pc2
from .errors import BakeCancelled

__all__ = ["UpsamplerLike", "BakeFrames", "iter_fine_positions", "fine_rest", "tick", "bake_pc2"]


class UpsamplerLike(Protocol):
    """What :mod:`solver.upsample`'s ``Upsampler`` offers (and test stand-ins implement)."""

    faces: np.ndarray
    n_vertices: int

    def frame(self, omega: np.ndarray, z: np.ndarray, V: np.ndarray | None = None) -> Any: ...


@dataclass
class BakeFrames:
    """The computed fine frames of a bake, ready to install: the baked object's mesh (``rest``
    ``(nV', 3) float32``, triangles ``faces (nF', 3)``, ``n_fine`` = nV'), the shape-key frames
    (``frames``: one ``(nV', 3) float32`` per scene frame) or None when they are in a PC2 cache
    already, and when the setup and the frames ended (``time.perf_counter()`` seconds).  A MAPS
    bake has no mesh (empty ``rest`` and ``faces``) and its baker's report in ``info``."""

    rest: np.ndarray
    faces: np.ndarray
    n_fine: int
    frames: list[np.ndarray] | None
    t_setup: float
    t_frames: float
    info: dict[str, Any] = field(default_factory=dict)


def fine_rest(upsampler: UpsamplerLike, timeline: Any) -> np.ndarray:
    """``(nV', 3) float32`` rest positions of the fine mesh (the baked object's mesh): the
    upsampler's static ``positions``, else the fine surface of the first frame of ``timeline``."""
    rest = getattr(upsampler, "positions", None)  # static fine rest positions: no extra frame
    if rest is None or np.shape(rest) != (int(upsampler.n_vertices), 3):
        omega0, z0 = timeline.coarse_frame(timeline.frame_start)
        rest = upsampler.frame(omega0, z0).positions
    return np.asarray(rest, dtype=np.float32)


def iter_fine_positions(
    upsampler: UpsamplerLike,
    coarse_frames: Iterable[tuple[np.ndarray, np.ndarray]],
    *,
    scale: float = 1.0,
    V: np.ndarray | None = None,
    workers: int = 1,
    positions: Iterable[np.ndarray] | None = None,
    offset_rest: np.ndarray | None = None,
) -> Iterator[np.ndarray]:
    """Upsample and displace each coarse ``(omega, z)``; yield ``(nV', 3) float32`` positions.

    ``positions``: per-frame coarse base positions ``(nV, 3)`` of a deforming base, one per coarse
    frame (each frame is upsampled on its own geometry; ``V`` is then ignored).  ``offset_rest``
    ``(nV', 3)``: yield ``offset_rest + (displaced - fine base)``, only the wrinkle offset on that
    shape, instead of the displaced positions.

    One frame at a time.  On a static base an upsampler with ``heights`` (``solver.upsample``'s)
    gives the offsets along the normals in float32 directly (3x faster than float64 ``frame``;
    within 1e-8 of it relative to the wrinkle amplitude, see ``tests/solver/test_upsample.py``).
    ``workers > 1`` uses a process pool: on a static base
    ``bake_pool.iter_positions`` (workers send back float32 ``Re(z)`` only, the parent adds it
    along the fine normals), else ``bake_pool.iter_frames`` (workers send back whole frames);
    frames come back in order, and a dead worker raises ``bake_pool.WorkerLostError``.  Forking is
    unsafe inside an interactive Blender, so keep ``workers=1`` there; the upsampler's own
    ``threads`` (numpy and scipy release the GIL in its per-frame work) are left as the caller
    set them (default 1: on the shared 2-core development machine, at load 7, two threads were
    not faster, 138-208 ms a frame against 115-176 ms at 508K fine vertices).
    """
    static = V is None and positions is None
    if workers > 1 and static and bake_pool.supports(upsampler):
        yield from bake_pool.iter_positions(
            upsampler, coarse_frames, scale=scale, processes=int(workers), base=offset_rest
        )
        return
    if static and bake_pool.has_heights(upsampler):
        yield from _static_heights(upsampler, coarse_frames, scale, offset_rest)
        return
    displace = _Displacer(scale)
    if offset_rest is not None:
        rest32 = np.asarray(offset_rest, dtype=np.float32)

        def out(fr: Any) -> np.ndarray:
            return rest32 + (displace(fr) - np.asarray(fr.positions, dtype=np.float32))
    else:
        out = displace
    if workers > 1 and hasattr(upsampler, "frame") and (V is None or positions is not None):
        for fr in bake_pool.iter_frames(upsampler, coarse_frames, positions, processes=int(workers)):
            yield out(fr)
        return
    if positions is not None:
        for (omega, z), Vf in zip(coarse_frames, positions, strict=True):
            yield out(upsampler.frame(omega, z, Vf))
        return
    for omega, z in coarse_frames:
        yield out(upsampler.frame(omega, z, V))


def _static_heights(
    upsampler: Any, coarse_frames: Iterable[tuple[np.ndarray, np.ndarray]], scale: float, offset_rest: np.ndarray | None
) -> Iterator[np.ndarray]:
    """The static-base path: ``upsampler.heights`` (float32 ``scale * Re z'``, see
    :func:`bake_pool.heights32`) along the float32 fine normals, plus the fine rest positions
    (or ``offset_rest`` + the offset), as :func:`bake_pool.iter_positions` does in workers."""
    P32 = np.asarray(upsampler.positions, dtype=np.float32)
    N32 = np.asarray(upsampler.normals, dtype=np.float32)
    rest32 = None if offset_rest is None else np.asarray(offset_rest, dtype=np.float32)
    for omega, z in coarse_frames:
        out = np.multiply(N32, bake_pool.heights32(upsampler, omega, z, scale)[:, None])
        out += P32 if rest32 is None else rest32
        yield out


class _Displacer:
    """``fr -> (nV', 3) float32`` wrinkled positions ``x + scale * Re(z) * n`` of a frame.

    A static base mesh gives every frame the same read-only fine ``positions``/``normals``;
    they are converted to float32 once and a frame costs one float32 multiply-add (measured at
    508K fine vertices: 3 ms against 7 ms for ``displaced()`` in float64 plus the cast).
    Per-frame geometry (a deforming base mesh) or frames without ``z`` go through
    ``fr.displaced``.  The result differs from rounding the float64 value by at most one
    float32 ulp.
    """

    def __init__(self, scale: float) -> None:
        self.scale = float(scale)
        self._static: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None

    def __call__(self, fr: Any) -> np.ndarray:
        P, N, z = getattr(fr, "positions", None), getattr(fr, "normals", None), getattr(fr, "z", None)
        static = (
            isinstance(P, np.ndarray) and isinstance(N, np.ndarray) and isinstance(z, np.ndarray)
            and not P.flags.writeable and not N.flags.writeable
        )
        if not static:
            return np.asarray(fr.displaced(self.scale), dtype=np.float32)
        if self._static is None or self._static[0] is not P or self._static[1] is not N:
            self._static = (P, N, np.asarray(P, dtype=np.float32), np.asarray(N, dtype=np.float32))
        P32, N32 = self._static[2], self._static[3]
        out = np.multiply(N32, (self.scale * z.real).astype(np.float32)[:, None])
        out += P32
        return out


def tick(
    frames: Iterable[np.ndarray],
    n: int,
    progress: Callable[[int, int], None] | None,
    cancel: Callable[[], bool] | None,
) -> Iterator[np.ndarray]:
    """Pass ``frames`` through, calling ``progress(done, n)`` after each and raising
    :class:`BakeCancelled` when ``cancel()`` turns True before one."""
    for i, P in enumerate(frames):
        if cancel is not None and cancel():
            raise BakeCancelled(f"bake cancelled at frame {i}/{n}")
        yield P
        if progress is not None:
            progress(i + 1, n)


def bake_pc2(
    frames: Iterable[np.ndarray],
    n_verts: int,
    path: str | os.PathLike[str],
    *,
    n_frames: int | None = None,
    start: float = 0.0,
    progress: Callable[[int, int], None] | None = None,
    cancel: Callable[[], bool] | None = None,
) -> pc2.PC2Header:
    """Stream ``(n_verts, 3)`` frames into a PC2 file at ``path`` (atomically).

    On any error or cancellation no file (temporary or partial) is left and a previous file at
    ``path`` is untouched.  ``n_frames`` (if given) must match the number written.
    """
    with pc2.PC2Writer(path, n_verts, start=start, expected_frames=n_frames) as w:
        for P in tick(frames, n_frames or 0, progress, cancel):
            w.write_frame(P)
    return pc2.read_pc2_header(path)

