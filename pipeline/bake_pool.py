"""Parallel upsampling for bakes on a static base mesh: workers send back only what a bake needs.

``solver.upsample.Upsampler.iter_frames(processes=P)`` returns each frame's full fine
``z (nV',) complex128`` (16 bytes a vertex) through the pool's pipe.  A bake only needs
``scale * Re(z)`` as float32 (4 bytes a vertex): the fine positions and normals of a static base
are the same for every frame and are already in the parent.  Measured at 508K fine vertices on
the 2-core development machine (loaded by other jobs): a pool of one worker returning the complex
array cost 53 ms wall and 20 ms of the parent's CPU per frame, returning float32 ``Re(z)`` 5 ms
and 2.5 ms.  With two workers on two cores that parent CPU is taken from the workers.

A worker that dies (``kill -9``, the kernel's out-of-memory killer) is an error, not a hang:
``concurrent.futures.ProcessPoolExecutor`` marks the pool broken and every pending frame fails,
so :func:`iter_positions` raises :class:`~.guards.WorkerLostError` naming the worker and its exit
status, after stopping the other workers (``multiprocessing.Pool`` replaces a dead worker and
waits for ever for the frame it held).  Workers ignore SIGINT and keep the default SIGTERM, so
the parent alone decides to stop (see :func:`.guards.interruptible`).

The pool forks (where available; else spawns and pickles the upsampler once per worker), as
``iter_frames`` does, so it is for headless bakes (the bpy module or ``blender -b``): forking an
interactive Blender is not safe.  No bpy.
"""

from __future__ import annotations

import collections
import multiprocessing as mp
import signal
from collections.abc import Iterable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

import numpy as np

from .guards import WorkerLostError, reset_in_child

__all__ = ["supports", "iter_positions", "iter_frames", "WorkerLostError"]

_UP: Any = None
_SCALE = 1.0
_STOP_TIMEOUT = 5.0  # s a worker gets to exit after SIGTERM before SIGKILL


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
    reset_in_child()
    _UP, _SCALE = upsampler, float(scale)


def _real_z32(frame: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    omega, z = frame
    zf = _UP.upsample_z(omega, z)
    return (_SCALE * zf.real).astype(np.float32)  # as bake._Displacer rounds it: same bits


class _Pool:
    """A process pool that remembers its workers, so a dead one can be named and the rest stopped."""

    def __init__(self, processes: int, upsampler: Any, scale: float) -> None:
        methods = mp.get_all_start_methods()
        ctx = mp.get_context("fork" if "fork" in methods else "spawn")
        self.ex = ProcessPoolExecutor(int(processes), mp_context=ctx, initializer=_init, initargs=(upsampler, scale))
        self.seen: dict[int, Any] = {}

    def submit(self, frame: tuple, fn: Any = None) -> Future:
        fut = self.ex.submit(fn or _real_z32, frame)
        self.seen.update(getattr(self.ex, "_processes", None) or {})  # workers start on demand
        return fut

    def dead(self) -> str:
        out = []
        for pid, p in self.seen.items():
            if p.exitcode is None:  # the pool's own thread may be reaping it right now
                p.join(1.0)
            code = p.exitcode
            if code is not None and code != 0:
                why = f"killed by {signal.Signals(-code).name}" if code < 0 else f"exit code {code}"
                out.append((code == -signal.SIGTERM, f"pid {pid} ({why})"))
        # the broken pool SIGTERMs the survivors itself: name the others first, those only if alone
        first = [t for by_pool, t in out if not by_pool] or [t for _, t in out]
        return ", ".join(first) or "a worker"

    def stop(self) -> None:
        """Cancel pending frames, SIGTERM then SIGKILL every worker, and wait for them."""
        self.ex.shutdown(wait=False, cancel_futures=True)
        procs = list(self.seen.values())
        for p in procs:
            if p.exitcode is None:
                p.terminate()
        for p in procs:
            p.join(_STOP_TIMEOUT)
            if p.exitcode is None:
                p.kill()
                p.join(_STOP_TIMEOUT)


def _frame(args: tuple[np.ndarray, np.ndarray, np.ndarray | None]) -> Any:
    omega, z, V = args
    return _UP.frame(omega, z, V)


def _ordered(pool: _Pool, items: Iterator[tuple], processes: int, fn: Any = None) -> Iterator[Any]:
    """Results of ``fn`` over ``items`` in order, at most ``2 * processes`` in flight; a dead
    worker raises :class:`WorkerLostError`."""
    pending: collections.deque[Future] = collections.deque()
    for it in items:
        pending.append(pool.submit(it, fn))
        if len(pending) >= 2 * int(processes):
            break
    done = 0
    while pending:
        try:
            res = pending.popleft().result()
        except BrokenProcessPool as exc:
            raise WorkerLostError(
                f"a bake worker process died ({pool.dead()}) while computing frame {done + 1}: the bake was "
                "stopped and nothing was written (out of memory? try fewer workers or levels)"
            ) from exc
        nxt = next(items, None)
        if nxt is not None:
            pending.append(pool.submit(nxt, fn))
        done += 1
        yield res


def iter_frames(
    upsampler: Any,
    coarse_frames: Iterable[tuple[np.ndarray, np.ndarray]],
    positions: Iterable[np.ndarray] | None,
    *,
    processes: int = 2,
) -> Iterator[Any]:
    """``upsampler.frame(omega, z, V)`` of each coarse frame (``V`` from ``positions``, a
    deforming base's coarse positions per frame, or None), in order, by ``processes`` workers;
    the same arrays as computing them here.  A dead worker raises :class:`WorkerLostError`."""
    pos = iter(positions) if positions is not None else None
    items = ((np.asarray(om), np.asarray(z), None if pos is None else np.asarray(next(pos))) for om, z in coarse_frames)
    pool = _Pool(processes, upsampler, 1.0)
    try:
        yield from _ordered(pool, items, processes, _frame)
    finally:
        pool.stop()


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
    ``fine_positions.iter_fine_positions(..., workers=1)`` for that base.  At most
    ``2 * processes`` frames are in flight.  Raises :class:`WorkerLostError` when a worker dies;
    the pool is stopped on any exit (error, signal, the consumer closing the generator).
    """
    P32 = np.asarray(upsampler.positions if base is None else base, dtype=np.float32)
    N32 = np.asarray(upsampler.normals, dtype=np.float32)
    frames = ((np.asarray(om), np.asarray(z)) for om, z in coarse_frames)
    pool = _Pool(processes, upsampler, scale)
    try:
        for zr in _ordered(pool, frames, processes):
            out = np.multiply(N32, zr[:, None])
            out += P32
            yield out
    finally:
        pool.stop()
