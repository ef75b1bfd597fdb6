"""Keyframe pairs solved in parallel worker processes: one job, one progress, one cancel (no bpy).

A solve payload (``solver.worker``) with K keyframes has K - 1 independent pairs.  A
:class:`PairPool` starts ``n`` worker processes (``pipeline.pair_worker``; plain Python running
the stand-alone ``solver`` package, as ``pipeline.solve_jobs``'s single worker, so they work
inside an interactive Blender too: no fork) and hands each pair to the next idle one as one task.
Everything the workers report goes to one queue, in the messages ``solve_jobs.Job`` reads:

- ``{"type": "progress", "seg": pair, "n_seg": K - 1, "it", "energy", "gnorm", "fraction"}``,
  ``fraction`` the mean over the pairs of each one's progress (1 when done, else
  ``it / expected_iters`` capped at 0.95), below 1 until every pair is done;
- ``{"type": "provisional", "seg": pair, ...}``: a worker's provisional result file, and each
  finished pair's final frames (arrays in the message) while others still run;
- ``{"type": "done", "result": {...}}`` once, the pairs' results stacked in pair order exactly as
  ``solver.worker.solve_segments`` returns them for the whole payload;
- ``{"type": "error", "message": ...}`` when a worker reports an error or dies (its exit code and
  the last line it wrote to stderr); the other workers are stopped.  A dead worker is never a hang.

:meth:`PairPool.cancel` kills every worker.  Workers die with the parent: each watches its stdin,
which the system closes when this process ends however it ends (``pair_worker``).

**Bit for bit.**  Each pair is solved by the same ``interpolate`` call on the same arrays as in a
sequential solve, so the result does not depend on the number of workers or the order they finish
in.  It does depend on the BLAS thread count (a multithreaded reduction rounds differently), so
every worker runs with one BLAS thread unless the environment sets ``OMP_NUM_THREADS`` /
``OPENBLAS_NUM_THREADS`` itself: one thread also keeps two workers from oversubscribing two cores,
and a second thread does not pay for these factorizations (README, Performance).  A pool of one
worker is therefore the reference "one by one" solve.
"""

from __future__ import annotations

import os
import queue
import shutil
import subprocess
import tempfile
import threading
from pathlib import Path

import numpy as np

from .errors import SettingError
from .worker_process import BOOT_SOLVER, SOLVER_DIR, child_env, json_lines, python_executable

__all__ = ["PairPool", "n_pairs", "pair_payload", "worker_count", "THREAD_VARS"]

WORKER_FILE = Path(__file__).resolve().parent / "pair_worker.py"
#: environment variables pinned to 1 in the workers (when not set): BLAS thread counts
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")

_BOOT = BOOT_SOLVER + (
    "import cwf_solver.worker as w\n"
    "s = u.spec_from_file_location('cwf_pair_worker', sys.argv[2])\n"
    "p = u.module_from_spec(s); s.loader.exec_module(p)\n"
    "sys.exit(p.serve(w))\n"
)


def worker_count(workers: int, n_pairs: int) -> int:
    """Worker processes for ``n_pairs`` pairs: ``workers`` (0: one per CPU core), at most one per pair."""
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 0:
        raise SettingError(f"Solve Processes (solve_workers) must be an integer >= 0, got {workers!r}")
    n = int(workers) or (os.cpu_count() or 1)
    return max(1, min(n, int(n_pairs)))


def n_pairs(payload: dict) -> int:
    """Keyframe pairs of a ``solver.worker`` payload (``K - 1``; the ``selftest`` task's ``K`` too)."""
    if str(payload.get("task", "interpolate")) == "selftest":
        return int(payload.get("K", 2)) - 1
    return int(np.asarray(payload["omega"]).shape[0]) - 1


def pair_payload(payload: dict, s: int) -> dict:
    """The ``solver.worker`` payload of pair ``s`` alone (keyframes ``s`` and ``s + 1``)."""
    if str(payload.get("task", "interpolate")) == "selftest":  # the protocol exercise: fake pairs
        return {**payload, "K": np.array(2)}
    out = {k: v for k, v in payload.items() if k not in ("omega", "amp", "z", "face_flag", "has_flag", "positions")}
    for k in ("omega", "amp", "z"):
        out[k] = np.asarray(payload[k])[s:s + 2]
    for k in ("face_flag", "has_flag", "positions"):
        if k in payload:
            out[k] = np.asarray(payload[k])[s:s + 1]
    return out


class PairPool:
    """The pairs of ``payload`` solved by ``workers`` processes; reports go to ``out`` (module doc).

    Start with :meth:`start`; :attr:`state` is ``running``, ``done``, ``error`` or ``cancelled``.
    """

    def __init__(self, payload: dict, out: queue.Queue, *, workers: int = 0, provisional: bool = False,
                 expected_iters: int = 100) -> None:
        self.payload = payload
        self.n_pairs = n_pairs(payload)
        if self.n_pairs < 1:
            raise SettingError("a solve needs at least two keyframes (one pair)")
        self.n_workers = worker_count(workers, self.n_pairs)
        self.out = out
        self.provisional = bool(provisional)
        self.expected_iters = max(int(expected_iters), 1)
        self.state = "idle"
        self._lock = threading.Lock()
        self._todo = list(range(self.n_pairs))
        self._busy: dict[int, int] = {}  # worker -> the pair it solves
        self._frac = np.zeros(self.n_pairs)
        self._results: list[dict | None] = [None] * self.n_pairs
        self._procs: list[subprocess.Popen] = []
        self.tmp = tempfile.mkdtemp(prefix="cwf_pairs_")
        self.pids: list[int] = []

    # --- start ------------------------------------------------------------------------------------
    def _env(self) -> dict[str, str]:
        env = child_env()
        for var in THREAD_VARS:
            env.setdefault(var, "1")
        return env

    def start(self) -> PairPool:
        """Write each pair's payload and start the workers (they ask for tasks when ready)."""
        for s in range(self.n_pairs):
            np.savez(os.path.join(self.tmp, f"in{s}.npz"), **pair_payload(self.payload, s))
        env, exe = self._env(), python_executable()
        self.state = "running"
        for w in range(self.n_workers):
            err = open(os.path.join(self.tmp, f"worker{w}.err"), "wb")  # noqa: SIM115 (the child owns it)
            try:
                proc = subprocess.Popen(
                    [exe, "-c", _BOOT, str(SOLVER_DIR), str(WORKER_FILE)], stdin=subprocess.PIPE,
                    stdout=subprocess.PIPE, stderr=err, text=True, env=env, bufsize=1)
            finally:
                err.close()
            self._procs.append(proc)
            self.pids.append(proc.pid)
            threading.Thread(target=self._read, args=(w,), daemon=True).start()
        return self

    # --- the workers' reports (one reader thread each) ----------------------------------------------
    def _read(self, w: int) -> None:
        proc = self._procs[w]
        assert proc.stdout is not None
        for msg in json_lines(proc.stdout):
            self._handle(w, msg)
        self._ended(w, proc.wait())

    def _handle(self, w: int, msg: dict) -> None:
        kind = msg.get("type")
        if kind == "ready":
            self._dispatch(w)
        elif kind == "progress":
            s = int(msg["pair"])
            with self._lock:  # queued under the lock: the fractions arrive in the order they grow
                self._frac[s] = max(self._frac[s], min(int(msg["it"]) / self.expected_iters, 0.95))
                self.out.put({"type": "progress", "seg": s, "n_seg": self.n_pairs, "it": int(msg["it"]),
                              "energy": float(msg["energy"]), "gnorm": float(msg["gnorm"]),
                              "fraction": min(float(self._frac.mean()), 0.99)})
        elif kind == "provisional":
            self.out.put({**msg, "seg": int(msg["pair"]), "n_seg": self.n_pairs})
        elif kind == "done":
            self._finished(w, int(msg["pair"]), msg["path"])
        elif kind == "error":
            self._fail(f"the solve of keyframe pair {int(msg['pair']) + 1} of {self.n_pairs} failed: {msg.get('message', '')}",
                       msg.get("traceback", ""), bool(msg.get("bad_input")))

    def _dispatch(self, w: int) -> None:
        """Give worker ``w`` the next pair, or close its stdin (it exits) when none is left."""
        import json

        with self._lock:
            if self.state != "running":
                return
            s = self._todo.pop(0) if self._todo else None
            if s is not None:
                self._busy[w] = s
        proc = self._procs[w]
        try:
            if s is None:
                proc.stdin.close()
                return
            task = {"pair": s, "in": os.path.join(self.tmp, f"in{s}.npz"),
                    "out": os.path.join(self.tmp, f"out{s}.npz"), "provisional": self.provisional}
            proc.stdin.write(json.dumps(task) + "\n")
            proc.stdin.flush()
        except (OSError, ValueError):  # the worker is gone (or its pipe closed): its reader reports it
            pass

    def _finished(self, w: int, s: int, path: str) -> None:
        with np.load(path, allow_pickle=False) as data:
            res = {k: data[k] for k in data.files}
        with self._lock:
            if self.state != "running":
                return
            self._results[s] = res
            self._frac[s] = 1.0
            self._busy.pop(w, None)
            all_done = all(r is not None for r in self._results)
            if all_done:
                self.state = "done"
        if all_done:
            keys = self._results[0].keys()
            result = {k: np.concatenate([r[k] for r in self._results], axis=0) for k in keys}
            self.out.put({"type": "done", "result": result})
            self._close_all()
            return
        if self.provisional:  # a finished pair is final in the provisional previews
            self.out.put({"type": "provisional", "seg": s, "n_seg": self.n_pairs, "stage": "pair", "index": 0,
                          "z": res["z"][0], "omega": res["omega"][0], "times": res["times"][0]})
        self._dispatch(w)

    def _ended(self, w: int, code: int) -> None:
        with self._lock:
            s = self._busy.pop(w, None)
            lost = self.state == "running" and (s is not None or bool(self._todo))
        if lost:
            what = f"while solving keyframe pair {s + 1} of {self.n_pairs}" if s is not None else "before its first task"
            self._fail(f"a solver worker process exited with code {code} {what}{self._stderr_tail(w)}")

    def _stderr_tail(self, w: int) -> str:
        try:
            lines = Path(self.tmp, f"worker{w}.err").read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return f" ({lines[-1].strip()})" if lines else ""

    # --- ending -------------------------------------------------------------------------------------
    def _fail(self, message: str, traceback: str = "", bad_input: bool = False) -> None:
        """End in error: one line for the user, the worker's ``traceback`` (a bug: logged by the
        job at ERROR; ``bad_input``: the solver's refusal of its input, at DEBUG)."""
        with self._lock:
            if self.state != "running":
                return
            self.state = "error"
        self.out.put({"type": "error", "message": message, "traceback": traceback, "bad_input": bad_input})
        self._kill()

    def cancel(self) -> None:
        """Stop every worker now; no result."""
        with self._lock:
            if self.state != "running":
                return
            self.state = "cancelled"
        self._kill()

    def _close_all(self) -> None:
        for proc in self._procs:
            try:
                proc.stdin.close()
            except (OSError, ValueError):
                pass

    def _kill(self) -> None:
        for proc in self._procs:
            if proc.poll() is None:
                proc.terminate()
        self._reap()
        self._close_all()

    def _reap(self) -> None:
        """Wait for every worker to end (5 s each, then killed)."""
        for proc in self._procs:
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()

    def alive(self) -> list[int]:
        """The pids of the workers still running."""
        return [p.pid for p in self._procs if p.poll() is None]

    def cleanup(self) -> None:
        """Stop any worker still running and remove the pool's files."""
        if self.state == "running":
            self.cancel()
        self._close_all()
        self._reap()
        shutil.rmtree(self.tmp, ignore_errors=True)
