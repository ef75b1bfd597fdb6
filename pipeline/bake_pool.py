"""Parallel upsampling for bakes on a static base mesh: workers send back only what a bake needs.

``solver.upsample.Upsampler.iter_frames(processes=P)`` returns each frame's full fine
``z (nV',) complex128`` (16 bytes a vertex) through the pool's pipe.  A bake only needs
``scale * Re(z)`` as float32 (4 bytes a vertex): the fine positions and normals of a static base
are the same for every frame and are already in the parent.  Measured at 508K fine vertices on
the 2-core development machine (loaded by other jobs): a pool of one worker returning the complex
array cost 53 ms wall and 20 ms of the parent's CPU per frame, returning float32 ``Re(z)`` 5 ms
and 2.5 ms.  With two workers on two cores that parent CPU is taken from the workers.

A worker that dies (``kill -9``, the kernel's out-of-memory killer) is an error, not a hang: the
parent waits on each worker's pipe and its process sentinel together, so :func:`iter_positions`
raises :class:`~.errors.WorkerLostError` naming the worker and its exit status, after stopping
the others (``multiprocessing.Pool`` replaces a dead worker and waits for ever for the frame it
held; ``concurrent.futures``' pool notices, but its manager thread can then keep the process
from exiting).  Workers ignore SIGINT and keep the default SIGTERM, so the parent alone decides
to stop (see :func:`.guards.interruptible`); they get SIGTERM when the parent dies, however it dies
(``solver.lifeline``: a ``kill -9`` of the command line left both workers of a ``--workers 2``
bake blocked in a send, the parent's end of each pipe held open by the other worker's fork).

An exception in a worker's task arrives whole: a user error (``errors.is_user_error``) is re-raised
as it is, one line; any other (a bug) is logged at ERROR with the worker's traceback and re-raised
with that traceback as a note.

The pool forks (where available; else spawns and pickles the upsampler once per worker), as
``iter_frames`` does, so it is for headless bakes (the bpy module or ``blender -b``): forking an
interactive Blender is not safe.  No bpy.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import pickle
import signal
import traceback
from collections.abc import Callable, Iterable, Iterator
from multiprocessing.connection import Connection, wait
from typing import Any

import numpy as np

from ..solver.lifeline import die_with_parent
from .errors import WorkerLostError, is_user_error
from .guards import reset_in_child

log = logging.getLogger(__name__)

__all__ = ["supports", "has_heights", "heights32", "iter_positions", "iter_frames", "iter_maps", "WorkerLostError"]

_UP: Any = None
_SCALE = 1.0
_BAKER: Any = None  # a map bake's pipeline.maps.MapBaker (iter_maps)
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


def has_heights(upsampler: Any) -> bool:
    """True when ``upsampler`` computes the float32 offsets along the normals itself
    (``solver.upsample.Upsampler.heights``) and has a static fine mesh."""
    return callable(getattr(upsampler, "heights", None)) and supports(upsampler)


def heights32(upsampler: Any, omega: np.ndarray, z: np.ndarray, scale: float) -> np.ndarray:
    """``(nV',) float32`` ``scale * Re z'`` of one coarse frame: ``upsampler.heights`` (computed
    in float32) where it exists, else the float64 ``upsample_z`` rounded.  The one-process and
    the worker bakes both call this, so they give the same bits."""
    if callable(getattr(upsampler, "heights", None)):
        return upsampler.heights(omega, z, scale=scale, dtype=np.float32)
    return (scale * upsampler.upsample_z(omega, z).real).astype(np.float32)


def _prepare(upsampler: Any) -> None:
    """Build the upsampler's float32 arrays in the parent, so forked workers share them."""
    if callable(getattr(upsampler, "prepare", None)) and callable(getattr(upsampler, "heights", None)):
        upsampler.prepare(np.float32)


def _init(upsampler: Any, scale: float, parent: int, baker: Any = None) -> None:
    global _UP, _SCALE, _BAKER
    reset_in_child()
    die_with_parent(parent)
    _UP, _SCALE, _BAKER = upsampler, float(scale), baker


def _real_z32(frame: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    omega, z = frame
    return heights32(_UP, omega, z, _SCALE)  # as fine_positions computes it: same bits


class _Pool:
    """Worker processes, each with its own pipe, one task at a time per worker.

    The parent waits on the result pipes *and* the processes' sentinels
    (``multiprocessing.connection.wait``), so a worker that dies is seen at once, and it runs no
    helper threads (``concurrent.futures``' manager thread can keep an interrupted process from
    exiting).  One task per worker keeps the pipes from deadlocking on large frames: a worker is
    always reading when its next task is sent.
    """

    def __init__(self, processes: int, upsampler: Any, scale: float, fn: Callable[[Any], Any], baker: Any = None) -> None:
        methods = mp.get_all_start_methods()
        ctx = mp.get_context("fork" if "fork" in methods else "spawn")
        self.procs: list[Any] = []
        self.conns: list[Connection] = []
        try:
            for _ in range(int(processes)):
                parent, child = ctx.Pipe()
                p = ctx.Process(target=_worker_main, args=(child, upsampler, scale, fn, os.getpid(), baker),
                                daemon=True)
                p.start()
                child.close()
                self.procs.append(p)
                self.conns.append(parent)
        except BaseException:
            self.stop()
            raise

    def dead(self, p: Any) -> str:
        p.join(1.0)
        code = p.exitcode
        why = f"killed by {signal.Signals(-code).name}" if code is not None and code < 0 else f"exit code {code}"
        return f"pid {p.pid} ({why})"

    def ordered(self, items: Iterator[Any]) -> Iterator[Any]:
        """Results of the workers' function over ``items``, in order; a dead worker raises
        :class:`WorkerLostError`, a failing task re-raises its exception here."""
        busy: dict[int, int] = {}  # worker -> index of its task
        results: dict[int, Any] = {}
        sent = done = 0
        more = True

        def feed(w: int) -> None:
            nonlocal sent, more
            item = next(items, _END) if more else _END
            if item is _END:
                more = False
                return
            try:
                self.conns[w].send((sent, item))
            except OSError:  # the worker died since its last result (broken pipe, reset)
                raise self._lost(w, sent) from None
            busy[w] = sent
            sent += 1

        for w in range(len(self.procs)):
            feed(w)
        while done < sent:
            if done in results:
                yield results.pop(done)
                done += 1
                continue
            waiting = {self.conns[w]: w for w in busy} | {self.procs[w].sentinel: w for w in busy}
            for ready in wait(list(waiting)):
                w = waiting[ready]
                if w not in busy:
                    continue
                if ready is self.procs[w].sentinel and not self.conns[w].poll():
                    raise self._lost(w, busy[w], " (out of memory? try fewer workers or levels)")
                try:
                    i, ok, value = self.conns[w].recv()
                except (EOFError, OSError):  # closed, or reset by a killed worker (ECONNRESET)
                    raise self._lost(w, busy[w]) from None
                if not ok:
                    raise _arrived(*value, frame=i)
                results[i] = value
                del busy[w]
                feed(w)

    def _lost(self, w: int, frame: int, hint: str = "") -> WorkerLostError:
        """The error of worker ``w`` found dead with task ``frame`` (0-based) on hand."""
        return WorkerLostError(
            f"a bake worker process died ({self.dead(self.procs[w])}) while computing frame {frame + 1}: "
            f"the bake was stopped and nothing was written{hint}"
        )

    def stop(self) -> None:
        """SIGTERM then SIGKILL every worker, and wait for them."""
        for c in self.conns:
            c.close()
        for p in self.procs:
            if p.exitcode is None:
                p.terminate()
        for p in self.procs:
            p.join(_STOP_TIMEOUT)
            if p.exitcode is None:
                p.kill()
                p.join(_STOP_TIMEOUT)


_END = object()


def _arrived(exc: BaseException, tb: str, *, frame: int) -> BaseException:
    """A task's exception as the parent raises it: a user error as it is, a bug logged at ERROR
    with the worker's traceback ``tb``, which is also added to it as a note."""
    if not is_user_error(exc):
        log.error("a bake worker failed on frame %d: %s: %s\n%s", frame + 1, type(exc).__name__, exc, tb.rstrip())
        exc.add_note(f"raised in a bake worker process, on frame {frame + 1}:\n{tb.rstrip()}")
    return exc


def _worker_main(conn: Connection, upsampler: Any, scale: float, fn: Callable[[Any], Any], parent: int,
                 baker: Any = None) -> None:
    _init(upsampler, scale, parent, baker)
    while True:
        try:
            i, item = conn.recv()
        except (EOFError, OSError):
            return  # the parent closed the pipe: stop
        try:
            out = (i, True, fn(item))
        except Exception as exc:  # sent whole to the parent, which re-raises it (_arrived)
            out = (i, False, (_picklable(exc), traceback.format_exc()))
        conn.send(out)


def _picklable(exc: Exception) -> Exception:
    """``exc``, or a ``RuntimeError`` of its type and text when it cannot be pickled."""
    try:
        pickle.loads(pickle.dumps(exc))
    except (pickle.PicklingError, TypeError, AttributeError, ValueError):
        return RuntimeError(f"{type(exc).__name__}: {exc}")
    return exc


def _frame(args: tuple[np.ndarray, np.ndarray, np.ndarray | None]) -> Any:
    omega, z, V = args
    return _UP.frame(omega, z, V)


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
    if positions is None and callable(getattr(upsampler, "prepare", None)):
        upsampler.prepare(np.float64)  # the static frames' arrays, shared by the forked workers
    items = ((np.asarray(om), np.asarray(z), None if pos is None else np.asarray(next(pos))) for om, z in coarse_frames)
    pool = _Pool(processes, upsampler, 1.0, _frame)
    try:
        yield from pool.ordered(items)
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
    ``fine_positions.iter_fine_positions(..., workers=1)`` for that base.  One frame per
    worker is in flight.  Raises :class:`WorkerLostError` when a worker dies;
    the pool is stopped on any exit (error, signal, the consumer closing the generator).
    """
    P32 = np.asarray(upsampler.positions if base is None else base, dtype=np.float32)
    N32 = np.asarray(upsampler.normals, dtype=np.float32)
    frames = ((np.asarray(om), np.asarray(z)) for om, z in coarse_frames)
    _prepare(upsampler)
    pool = _Pool(processes, upsampler, scale, _real_z32)
    try:
        for zr in pool.ordered(frames):
            out = np.multiply(N32, zr[:, None])
            out += P32
            yield out
    finally:
        pool.stop()


def _maps(args: tuple) -> list[str]:
    frame, omega, z, V, frames = args
    return [str(p) for p in _BAKER.write_frame(frame, _UP.frame(omega, z, V), frames)]


def iter_maps(upsampler: Any, baker: Any, items: Iterable[tuple], *, processes: int = 2) -> Iterator[list[str]]:
    """Stage the wrinkle maps of each frame in worker processes: ``items`` are ``(scene frame,
    omega, z, V or None, CornerFrames or None)``; each worker upsamples its frame and writes its
    maps with ``baker`` (``pipeline.maps.MapBaker``, built once in the parent and inherited by the
    forked workers), and sends back only the staged files' paths, in order.  The files are the
    bytes one process writes.  A dead worker raises :class:`WorkerLostError`."""
    pool = _Pool(processes, upsampler, 1.0, _maps, baker)
    try:
        yield from pool.ordered(iter(items))
    finally:
        pool.stop()
