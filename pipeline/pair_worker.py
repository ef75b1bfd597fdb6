"""The child side of :mod:`pipeline.pair_pool`: one worker process solving keyframe pairs, a task at a time.

The pool starts ``python -c <boot> solver_dir this_file``; the boot code loads ``solver`` as the
stand-alone package ``cwf_solver`` (as ``pipeline.solve_jobs`` does) and this file by its path, so
the child imports neither the add-on nor bpy, and then calls :func:`serve` with
``cwf_solver.worker``.  This module needs only the standard library and numpy.

Protocol, one JSON object per line:

- stdin, one per task: ``{"pair": s, "in": "<pair payload .npz>", "out": "<result .npz>",
  "provisional": bool}``; the payload is ``solver.worker``'s for the two keyframes of pair ``s``.
- stdout: ``{"type": "ready"}`` once, then per task ``{"type": "progress", "pair": s, "it": i,
  "energy": e, "gnorm": g}`` after each Newton iteration, ``{"type": "provisional", "pair": s,
  "path": p, "stage": st, "index": i}`` (``p`` = ``out`` + ``.provisional.npz``, replaced
  atomically; only when the task asks), and ``{"type": "done", "pair": s, "path": out}`` or
  ``{"type": "error", "pair": s, "message": text}``.

The worker exits when its stdin closes: the pool closes it when no task is left, and the system
closes it when the pool's process dies (killed, crashed), so a worker never outlives its parent,
also in the middle of a solve (a thread watches stdin and ends the process at once).
"""

from __future__ import annotations

import json
import os
import queue
import sys
import threading
import traceback

import numpy as np


def _emit(obj: dict) -> None:
    sys.stdout.write(json.dumps(obj) + "\n")
    sys.stdout.flush()


def _watch_stdin(tasks: queue.Queue) -> None:
    """Forward task lines; on end of file (the parent closed the pipe or died) end the process."""
    for line in sys.stdin:
        line = line.strip()
        if line:
            tasks.put(json.loads(line))
    os._exit(0)  # not sys.exit: the main thread may be inside a solve, which must not finish


def _provisional_writer(pair: int, out_path: str):
    path = f"{out_path}.provisional.npz"

    def write(seg: int, n_seg: int, frames, info: dict) -> None:
        tmp = path + ".tmp"
        with open(tmp, "wb") as fh:
            np.savez(fh, z=frames.z, omega=frames.omega, times=frames.times)
        try:
            os.replace(tmp, path)
        except OSError:  # Windows: the reader has the old file open; a newer one follows
            os.remove(tmp)
            return
        _emit({"type": "provisional", "pair": pair, "path": path, "stage": info["stage"], "index": int(info["index"])})

    return write


def _solve(worker, task: dict) -> None:
    pair = int(task["pair"])
    try:
        with np.load(task["in"], allow_pickle=False) as data:
            payload = {k: data[k] for k in data.files}

        def progress(seg: int, n_seg: int, it: int, energy: float, gnorm: float) -> None:
            _emit({"type": "progress", "pair": pair, "it": it, "energy": energy, "gnorm": gnorm})

        prov = _provisional_writer(pair, task["out"]) if task.get("provisional") else None
        result = worker.solve_segments(payload, progress, provisional=prov)
        np.savez(task["out"], **result)
        _emit({"type": "done", "pair": pair, "path": task["out"]})
    except Exception as exc:  # reported whole to the pool, which stops the others and logs the traceback
        _emit({"type": "error", "pair": pair, "message": f"{type(exc).__name__}: {exc}",
               "bad_input": isinstance(exc, ValueError), "traceback": traceback.format_exc()})


def serve(worker) -> int:
    """Solve tasks from stdin until it closes (see the module doc); ``worker`` is
    ``solver.worker`` as loaded in this process."""
    tasks: queue.Queue = queue.Queue()
    threading.Thread(target=_watch_stdin, args=(tasks,), daemon=True).start()
    _emit({"type": "ready"})
    while True:
        _solve(worker, tasks.get())
