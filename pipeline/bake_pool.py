"""Parallel upsampling for bakes on a static base mesh: workers send back only what a bake needs.

``solver.upsample.Upsampler.iter_frames(processes=P)`` returns each frame's full fine
``z (nV',) complex128`` (16 bytes a vertex) through the pool's pipe.  A bake only needs
``scale * Re(z)`` as float32 (4 bytes a vertex): the fine positions and normals of a static base
are the same for every frame and are already in the parent.  Measured at 508K fine vertices on
the 2-core development machine (loaded by other jobs): a pool of one worker returning the complex
array cost 53 ms wall and 20 ms of the parent's CPU per frame, returning float32 ``Re(z)`` 5 ms
and 2.5 ms.  With two workers on two cores that parent CPU is taken from the workers.

The pool forks (where available; else spawns and pickles the upsampler once per worker), as
``iter_frames`` does, so it is for headless bakes (the bpy module or ``blender -b``): forking an
interactive Blender is not safe.  No bpy here.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Iterable, Iterator
from typing import Any

import numpy as np

__all__ = ["supports", "iter_positions"]

_UP: Any = None
_SCALE = 1.0


def supports(upsampler: Any) -> bool:
    """True when ``upsampler`` has a static fine mesh (``positions``/``normals`` (nV', 3)) and
    ``upsample_z`` (``solver.upsample.Upsampler`` does; test stand-ins may not)."""
    P, N = getattr(upsampler, "positions", None), getattr(upsampler, "normals", None)
    n = getattr(upsampler, "n_vertices", -1)
    return (
        callable(getattr(upsampler, "upsample_z", None))
        and isinstance(P, np.ndarray) and isinstance(N, np.ndarray)
        and P.shape == (n, 3) and N.shape == (n, 3)
    )


def _init(upsampler: Any, scale: float) -> None:
    global _UP, _SCALE
    _UP, _SCALE = upsampler, float(scale)


def _real_z32(frame: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    omega, z = frame
    zf = _UP.upsample_z(omega, z)
    return (_SCALE * zf.real).astype(np.float32)  # as fine_positions._Displacer rounds it: same bits


def iter_positions(
    upsampler: Any,
    coarse_frames: Iterable[tuple[np.ndarray, np.ndarray]],
    *,
    scale: float = 1.0,
    processes: int = 2,
    base: np.ndarray | None = None,
) -> Iterator[np.ndarray]:
    """Yield ``(nV', 3) float32`` wrinkled positions ``base + scale * Re(z) * n`` per coarse
    ``(omega (nE,), z (nV,))``, in order, computed by ``processes`` worker processes.

    ``base`` defaults to the upsampler's fine rest positions.  Bit-identical to
    ``fine_positions.iter_fine_positions(..., workers=1)`` for that base.
    """
    P32 = np.asarray(upsampler.positions if base is None else base, dtype=np.float32)
    N32 = np.asarray(upsampler.normals, dtype=np.float32)
    methods = mp.get_all_start_methods()
    ctx = mp.get_context("fork" if "fork" in methods else "spawn")
    with ctx.Pool(int(processes), initializer=_init, initargs=(upsampler, scale)) as pool:
        frames = ((np.asarray(om), np.asarray(z)) for om, z in coarse_frames)
        for zr in pool.imap(_real_z32, frames):
            out = np.multiply(N32, zr[:, None])
            out += P32
            yield out
