"""Background solves: a worker process (default) or a numpy-only thread, with no bpy.

Pattern: the main thread snapshots the arrays, the worker runs
``solver.worker.solve_segments`` and reports progress; the main thread polls (modal timer,
or a blocking loop in background mode) and applies the result itself.  Nothing here touches
bpy, so :class:`JobRunner` is testable in plain Python.

Process mode runs ``python -c <boot> solver_dir in.npz out.npz``: the boot code loads the
``solver`` folder as a stand-alone package so the child never imports the add-on (nor bpy).
A payload with several keyframe pairs is solved by a ``pipeline.pair_pool.PairPool`` instead (the
pairs in parallel worker processes, one Job, one progress and one cancel for all of them).
The child's ``PYTHONPATH`` is the parent's ``sys.path`` so it finds the same numpy, scipy and
libigl (inside Blender: the extension's bundled wheels).  Cancel terminates the process.

Provisional results (``start(..., provisional=True)``): the worker reports the best guide frames
so far of the pair it solves (``solver.worker``); :meth:`Job.take_provisional` hands the newest
of each pair to the main thread, which decides what to show.

A failure in the worker arrives whole: :attr:`Job.error` is its one line (what the UI reports),
:attr:`Job.traceback` the worker's traceback, logged at ERROR (at DEBUG for the solver's refusal
of bad input, a ``ValueError``).  A worker process that dies without a word (killed, a crash in
a library) is reported with the last lines it wrote to stderr.  The worker process ends when its
parent does (``solver.lifeline``).
"""

from __future__ import annotations

import logging
import os
import queue
import shutil
import signal
import subprocess
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from . import stale_files
from .errors import JobBusyError, JobFailedError, SettingError, SolveError, user_errors
from .pair_pool import PairPool, n_pairs
from .worker_process import BOOT_SOLVER, SOLVER_DIR, child_env, json_lines, python_executable

log = logging.getLogger(__name__)

#: the runner's refusal of a second solve (the form of ``cwf_addon.jobs.require_idle``'s)
BUSY_MESSAGE = "Cannot solve: a wrinkle solve is already running: wait for it or cancel it first"

_BOOT = BOOT_SOLVER + "import cwf_solver.worker as w\nsys.exit(w.main(sys.argv[2:]))\n"


@dataclass
class Progress:
    """Latest progress of a job.  ``fraction`` in [0, 1]."""

    seg: int = 0
    n_seg: int = 1
    iteration: int = 0
    energy: float = float("nan")
    gnorm: float = float("nan")
    fraction: float = 0.0
    lines: int = 0


@dataclass
class Job:
    """One running solve.  Poll with :meth:`poll`; read :attr:`state` and :meth:`result`."""

    mode: str
    expected_iters: int = 100
    progress: Progress = field(default_factory=Progress)
    state: str = "running"  # running | done | error | cancelled
    error: str = ""
    #: the worker's traceback of :attr:`error` (empty for a cancel or a clean refusal)
    traceback: str = ""
    _queue: queue.Queue = field(default_factory=queue.Queue)
    _proc: subprocess.Popen | None = None
    _thread: threading.Thread | None = None
    _cancel: threading.Event = field(default_factory=threading.Event)
    _tmp: str = ""
    _result: dict | None = None
    _out_path: str = ""
    #: the ``pair_pool.PairPool`` solving the pairs in parallel (None: one worker)
    _pool: object | None = None
    #: newest provisional report per segment not yet taken (``take_provisional``)
    _provisional: dict[int, dict] = field(default_factory=dict)
    provisional_received: int = 0
    started: float = field(default_factory=time.perf_counter)
    finished: float = 0.0
    _listeners: list[Callable[[Progress], None]] = field(default_factory=list)

    @property
    def running(self) -> bool:
        return self.state == "running"

    def add_listener(self, fn: Callable[[Progress], None]) -> None:
        """Call ``fn(progress)`` after every progress report of the solver (one per Newton
        iteration), not only the last before a :meth:`poll`: a listener sees every time level.
        On the thread that reads the reports: the main thread (:meth:`poll`), or the solving
        thread of :meth:`JobRunner.run_blocking`."""
        self._listeners.append(fn)

    def _on_progress(self, msg: dict) -> None:
        p = self.progress
        p.seg, p.n_seg = int(msg["seg"]), max(int(msg["n_seg"]), 1)
        p.iteration, p.energy, p.gnorm = int(msg["it"]), float(msg["energy"]), float(msg["gnorm"])
        if "fraction" in msg:  # the pair pool's mean over pairs solved at once
            p.fraction = max(p.fraction, min(float(msg["fraction"]), 0.99))
        else:
            within = min(p.iteration / max(self.expected_iters, 1), 0.95)
            p.fraction = max(p.fraction, min((p.seg + within) / p.n_seg, 0.99))
        p.lines += 1
        for fn in self._listeners:
            fn(p)

    def poll(self) -> str:
        """Drain pending messages; returns :attr:`state`.  Call from the main thread only."""
        while True:
            try:
                msg = self._queue.get_nowait()
            except queue.Empty:
                break
            kind = msg.get("type")
            if kind == "progress":
                self._on_progress(msg)
            elif kind == "provisional" and self.state == "running":
                self._provisional[int(msg["seg"])] = msg  # a newer one of a segment replaces the older
                self.provisional_received += 1
            elif kind == "done" and self.state == "running":
                self._out_path = msg.get("path", "")
                self._result = msg.get("result")
                self.progress.fraction = 1.0
                self._finish("done")
            elif kind == "error" and self.state == "running":
                self._failed(msg.get("message", "worker failed"), msg.get("traceback", ""), bool(msg.get("bad_input")))
            elif kind == "eof" and self.state == "running":
                code = self._proc.wait() if self._proc is not None else -1
                why = f"killed by {_signal_name(-code)}" if code < 0 else f"exit code {code}"
                self._failed(f"the solver process ended ({why}) without a result", self._stderr_tail(), False)
        return self.state

    def _failed(self, message: str, tb: str, bad_input: bool) -> None:
        """End in ``error`` with ``message`` (one line); log the worker's traceback ``tb``: at
        ERROR for a bug or a crash, at DEBUG for the solver's refusal of its input."""
        self.error, self.traceback = message, tb
        if tb:
            log.log(logging.DEBUG if bad_input else logging.ERROR, "the solve worker failed: %s\n%s", message, tb.rstrip())
        else:
            log.log(logging.DEBUG if bad_input else logging.ERROR, "the solve worker failed: %s", message)
        self._finish("error")

    def _stderr_tail(self, lines: int = 20) -> str:
        """The last ``lines`` the worker process wrote to stderr (a crash's report), or ''."""
        try:
            with open(os.path.join(self._tmp, "stderr.txt"), errors="replace") as fh:
                return "".join(fh.readlines()[-lines:])
        except OSError:
            return ""

    def take_provisional(self) -> list[dict]:
        """The provisional results that arrived since the last call, the newest of each segment,
        in segment order: ``{"seg", "n_seg", "stage", "index", "z" (n_frames, nV), "omega"
        (n_frames, nE), "times" (n_frames,)}``.  Main thread (call after :meth:`poll`).  A file the
        worker replaced or removed meanwhile is skipped (a newer report of it follows)."""
        out = []
        for seg in sorted(self._provisional):
            msg = self._provisional[seg]
            if "z" not in msg:  # a process worker's report: the arrays are in its file
                try:
                    with np.load(msg["path"], allow_pickle=False) as data:
                        msg = {**msg, "z": data["z"], "omega": data["omega"], "times": data["times"]}
                except (OSError, ValueError, KeyError):
                    continue
            out.append(msg)
        self._provisional.clear()
        return out

    def _finish(self, state: str) -> None:
        self.state = state
        self.finished = time.perf_counter()

    def wait(self, timeout: float | None = None, interval: float = 0.05, on_progress: Callable[[Progress], None] | None = None,
             cancel: Callable[[], bool] | None = None) -> str:
        """Block until the job ends (background mode); ``on_progress`` after each poll with news;
        ``cancel()`` returning True cancels it."""
        t_end = None if timeout is None else time.perf_counter() + timeout
        seen = 0  # no report before the solver's first (it would be an empty one: iteration 0, no energy)
        while self.poll() == "running":
            if cancel is not None and cancel():
                self.cancel()
                break
            if on_progress is not None and self.progress.lines != seen:
                seen = self.progress.lines
                on_progress(self.progress)
            if t_end is not None and time.perf_counter() > t_end:
                self.cancel()
                self.error = f"timed out after {timeout} s"
                break
            time.sleep(interval)
        return self.state

    def result(self) -> dict:
        """The solver's output arrays (see ``solver.worker.solve_segments``)."""
        if self.state != "done":
            raise JobFailedError(self.error or f"job is {self.state}, not done")
        if self._result is None:
            with np.load(self._out_path, allow_pickle=False) as data:
                self._result = {k: data[k] for k in data.files}
        return self._result

    def cancel(self) -> None:
        """Stop the solve now; its result is discarded."""
        if self.state != "running":
            return
        self._cancel.set()
        if self._pool is not None:
            self._pool.cancel()
        if self._proc is not None and self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        if self._thread is not None:
            self._thread.join(timeout=30)
        self._finish("cancelled")

    def cleanup(self) -> None:
        if self._pool is not None:
            self._pool.cleanup()
        if self._tmp:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = ""

    @property
    def elapsed(self) -> float:
        return (self.finished or time.perf_counter()) - self.started


def _signal_name(signum: int) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


def _reader(proc: subprocess.Popen, q: queue.Queue) -> None:
    assert proc.stdout is not None
    for msg in json_lines(proc.stdout):
        q.put(msg)
    q.put({"type": "eof"})


class JobRunner:
    """Starts at most one job at a time.  ``start`` raises :class:`JobBusyError` if busy."""

    def __init__(self) -> None:
        self.active: Job | None = None

    @property
    def busy(self) -> bool:
        if self.active is None:
            return False
        self.active.poll()
        return self.active.running

    def start(self, payload: dict, mode: str = "PROCESS", expected_iters: int = 100, *, provisional: bool = False,
              workers: int = 0) -> Job:
        """Start a job; ``provisional``: the worker reports provisional results (see
        :meth:`Job.take_provisional`; the final result is the same with or without them).
        ``workers``: processes for a payload of several pairs (``pair_pool``; 0: one per core)."""
        if self.busy:
            raise JobBusyError(BUSY_MESSAGE)
        if self.active is not None:
            self.active.cleanup()
        job = Job(mode=mode, expected_iters=expected_iters)
        if pairs_at_once(payload, mode):
            _start_pool(job, payload, workers, provisional)
        elif mode == "PROCESS":
            self._start_process(job, {**payload, "provisional": np.array(True)} if provisional else payload)
        elif mode == "THREAD":
            self._start_thread(job, payload, provisional)
        else:
            raise SettingError(f"unknown worker mode {mode!r} (PROCESS or THREAD)")
        self.active = job
        return job

    def _start_process(self, job: Job, payload: dict) -> None:
        job._tmp = stale_files.temporary_folder("cwf_job_")
        in_path = os.path.join(job._tmp, "in.npz")
        out_path = os.path.join(job._tmp, "out.npz")
        np.savez(in_path, **payload)
        with open(os.path.join(job._tmp, "stderr.txt"), "wb") as err:  # a crash's last words (see _stderr_tail)
            job._proc = subprocess.Popen(
                [python_executable(), "-c", _BOOT, str(SOLVER_DIR), in_path, out_path],
                stdout=subprocess.PIPE,
                stderr=err,
                stdin=subprocess.DEVNULL,
                text=True,
                env=child_env(),  # the worker ends when this process does (solver.lifeline)
            )
        threading.Thread(target=_reader, args=(job._proc, job._queue), daemon=True).start()

    def _start_thread(self, job: Job, payload: dict, provisional: bool = False) -> None:
        from ..solver.worker import solve_segments

        def progress(seg: int, n_seg: int, it: int, energy: float, gnorm: float) -> None:
            job._queue.put({"type": "progress", "seg": seg, "n_seg": n_seg, "it": it, "energy": energy, "gnorm": gnorm})

        def on_provisional(seg: int, n_seg: int, frames, info: dict) -> None:
            # the arrays are fresh (interpolate's promise) and only read by the main thread
            job._queue.put({"type": "provisional", "seg": seg, "n_seg": n_seg, "stage": info["stage"],
                            "index": int(info["index"]), "z": frames.z, "omega": frames.omega, "times": frames.times})

        def run() -> None:
            try:
                res = solve_segments(payload, progress, job._cancel.is_set, on_provisional if provisional else None)
                job._queue.put({"type": "done", "result": res})
            except Exception as exc:  # reported whole to the main thread (poll), as a worker process does
                if job._cancel.is_set():
                    job._queue.put({"type": "cancelled"})
                else:
                    job._queue.put({"type": "error", "message": f"{type(exc).__name__}: {exc}",
                                    "bad_input": isinstance(exc, ValueError), "traceback": traceback.format_exc()})

        job._thread = threading.Thread(target=run, daemon=True)
        job._thread.start()

    def run_blocking(
        self,
        payload: dict,
        on_progress: Callable[[Progress], None] | None = None,
        expected_iters: int = 100,
        cancel: Callable[[], bool] | None = None,
        workers: int = 0,
    ) -> dict:
        """Solve in this thread (background mode): same code path as the worker, no process; a
        payload of several pairs in a ``pair_pool`` of ``workers`` processes (0: one per core).

        ``cancel()`` returning True stops it with ``solver.SolveCancelled``."""
        if self.busy:
            raise JobBusyError(BUSY_MESSAGE)
        if _pairs(payload) > 1:
            return _run_pool_blocking(payload, on_progress, expected_iters, cancel, workers)
        from ..solver.worker import solve_segments

        job = Job(mode="BLOCKING", expected_iters=expected_iters)
        if on_progress is not None:
            job.add_listener(on_progress)

        def progress(seg: int, n_seg: int, it: int, energy: float, gnorm: float) -> None:
            job._on_progress({"seg": seg, "n_seg": n_seg, "it": it, "energy": energy, "gnorm": gnorm})

        with user_errors(SolveError, "The solver refused its input: "):
            res = solve_segments(payload, progress, cancel)
        job.progress.fraction = 1.0
        return res


def pairs_at_once(payload: dict, mode: str) -> bool:
    """Whether :meth:`JobRunner.start` solves the pairs of ``payload`` at once (the pair pool: a
    process worker and more than one pair), so their progress reports interleave."""
    return mode == "PROCESS" and _pairs(payload) > 1


def _pairs(payload: dict) -> int:
    return n_pairs(payload)


def _start_pool(job: Job, payload: dict, workers: int, provisional: bool) -> None:
    job._pool = PairPool(payload, job._queue, workers=workers, provisional=provisional,
                         expected_iters=job.expected_iters).start()


def _run_pool_blocking(payload: dict, on_progress: Callable[[Progress], None] | None, expected_iters: int,
                       cancel: Callable[[], bool] | None, workers: int) -> dict:
    """:meth:`JobRunner.run_blocking` for several pairs: a pool polled here until it ends."""
    job = Job(mode="POOL", expected_iters=expected_iters)
    _start_pool(job, payload, workers, False)
    try:
        if job.wait(interval=0.05, on_progress=on_progress, cancel=cancel) == "cancelled":
            from ..solver.newton import SolveCancelled

            raise SolveCancelled("the solve was cancelled")
        if job.state == "error":
            raise JobFailedError(f"The wrinkle solve failed: {job.error}")
        return job.result()
    finally:
        job.cleanup()


RUNNER = JobRunner()
