"""Keyframe pairs in parallel worker processes (``pipeline.pair_pool``), without bpy.

Bit for bit the sequential solve, whatever the number of workers; one merged progress; cancel
stops every worker; a dead worker is an error (not a hang); workers die with their parent.
"""

from __future__ import annotations

import importlib
import json
import os
import queue
import signal
import subprocess
import sys
import textwrap
import time
import types
from pathlib import Path

import numpy as np
import pytest
from _procedural import grid

from solver.design import plane_wave_keyframe

REPO = Path(__file__).resolve().parents[2]
# ``pipeline`` imports ``..solver``: load both under a bare root package (no bpy, no add-on
# ``__init__``), as the worker processes load ``solver``
_BARE = "cwf_bare_pairs"
if _BARE not in sys.modules:
    _root = types.ModuleType(_BARE)
    _root.__path__ = [str(REPO)]
    sys.modules[_BARE] = _root
pair_pool = importlib.import_module(f"{_BARE}.pipeline.pair_pool")
solve_jobs = importlib.import_module(f"{_BARE}.pipeline.solve_jobs")
worker_process = importlib.import_module(f"{_BARE}.pipeline.worker_process")
SettingError = importlib.import_module(f"{_BARE}.pipeline.errors").SettingError


def _payload(n_keys: int = 4, n: int = 12, frames: int = 5, deforming: bool = False) -> dict:
    """A grid with ``n_keys`` plane-wave keyframes turning 40 degrees from one to the next."""
    mesh = grid(n=n, size=2.0)
    keys = [plane_wave_keyframe(mesh, (np.cos(a), np.sin(a), 0.0), 0.5, 0.03)
            for a in np.radians(40.0) * np.arange(n_keys)]
    p = {"task": np.array("interpolate"), "V": mesh.V, "F": mesh.F,
         "omega": np.stack([k.omega for k in keys]), "amp": np.stack([k.amp for k in keys]),
         "z": np.stack([k.z for k in keys]), "face_flag": np.zeros((n_keys - 1, mesh.nF), dtype=np.int8),
         "has_flag": np.zeros(n_keys - 1, dtype=bool), "n_frames": np.array(frames)}
    if deforming:  # the sheet shrinks along x over the shot
        s = np.linspace(1.0, 0.8, (n_keys - 1) * (frames - 1) + 1)
        P = np.stack([mesh.V * [si, 1.0, 1.0] for si in s])
        p["positions"] = np.stack([P[i * (frames - 1):i * (frames - 1) + frames] for i in range(n_keys - 1)])
    return p


def _one_process_reference(payload: dict, tmp_path: Path) -> dict:
    """The pairs solved one by one in one worker process (``solver.worker``'s main), one BLAS thread."""
    inp, out = tmp_path / "ref_in.npz", tmp_path / "ref_out.npz"
    np.savez(inp, **payload)
    env = worker_process.child_env()
    env.update({v: "1" for v in pair_pool.THREAD_VARS})
    subprocess.run([worker_process.python_executable(), "-c", solve_jobs._BOOT, str(worker_process.SOLVER_DIR), str(inp), str(out)],
                   env=env, check=True, capture_output=True, timeout=600)
    with np.load(out) as d:
        return {k: d[k] for k in d.files}


def _run(payload: dict, workers: int, **kw) -> tuple[pair_pool.PairPool, list[dict]]:
    q: queue.Queue = queue.Queue()
    pool = pair_pool.PairPool(payload, q, workers=workers, **kw).start()
    msgs = []
    t_end = time.perf_counter() + 600
    while True:
        msg = q.get(timeout=max(t_end - time.perf_counter(), 0.1))
        msgs.append(msg)
        if msg["type"] in ("done", "error"):
            break
    pool.cleanup()
    return pool, msgs


@pytest.mark.parametrize("deforming", [False, True])
def test_pool_is_bit_identical_to_the_pairs_one_by_one(tmp_path, deforming):
    p = _payload(deforming=deforming)
    ref = _one_process_reference(p, tmp_path)
    for workers in (1, 2, 3):
        pool, msgs = _run(p, workers)
        assert pool.n_workers == workers and pool.state == "done"
        res = msgs[-1]["result"]
        assert sorted(res) == sorted(ref)
        for k in ref:
            assert res[k].dtype == ref[k].dtype and np.array_equal(res[k], ref[k]), (workers, k)
    assert ref["z"].shape == (3, 5, p["V"].shape[0])


def test_progress_is_one_merged_bar():
    pool, msgs = _run(_payload(n_keys=5), workers=2)
    prog = [m for m in msgs if m["type"] == "progress"]
    assert {m["seg"] for m in prog} == {0, 1, 2, 3} and all(m["n_seg"] == 4 for m in prog)
    fr = [m["fraction"] for m in prog]
    assert fr == sorted(fr) and 0 < fr[0] and fr[-1] <= 0.99
    assert msgs[-1]["type"] == "done"
    # pairs that take longer than a worker's start-up (1 s of fake iterations each): two at once,
    # their reports interleave (pair 1 reports before pair 0 is done)
    pool, msgs = _run(_selftest(K=5, iters=20, delay=0.05), workers=2)
    prog = [m for m in msgs if m["type"] == "progress"]
    first_of = {s: next(i for i, m in enumerate(prog) if m["seg"] == s) for s in range(4)}
    last_of = {s: max(i for i, m in enumerate(prog) if m["seg"] == s) for s in range(4)}
    assert first_of[1] < last_of[0] and first_of[3] < last_of[2]
    fr = [m["fraction"] for m in prog]
    # each pair counts 20 / 100 expected iterations while it runs and 1 when done: the last report
    # comes with at least two pairs done and one at its end
    assert fr == sorted(fr) and (2 + 0.2) / 4 - 1e-9 <= fr[-1] <= 0.99


def test_provisional_reports_name_their_pair():
    pool, msgs = _run(_payload(n_keys=4, n=16, frames=9), workers=2, provisional=True)
    prov = [m for m in msgs if m["type"] == "provisional"]
    assert {m["seg"] for m in prov} == {0, 1, 2}
    final = [m for m in prov if m["stage"] == "pair"]  # finished pairs, sent while others still run
    assert len(final) >= 2 and all(m["z"].shape == (9, 256) for m in final)
    done = msgs[-1]["result"]
    for m in final:
        assert np.array_equal(m["z"], done["z"][m["seg"]])


def _selftest(K: int, iters: int, delay: float) -> dict:
    return {"task": np.array("selftest"), "n_frames": np.array(4), "iters": np.array(iters),
            "delay": np.array(delay), "K": np.array(K)}


def _wait_started(pool: pair_pool.PairPool, q: queue.Queue, n: int) -> list[dict]:
    """Messages until ``n`` pairs have reported progress."""
    seen, msgs = set(), []
    while len(seen) < n:
        m = q.get(timeout=60)
        msgs.append(m)
        if m["type"] == "progress":
            seen.add(m["seg"])
    return msgs


def test_cancel_kills_every_worker():
    q: queue.Queue = queue.Queue()
    pool = pair_pool.PairPool(_selftest(K=5, iters=2000, delay=0.01), q, workers=2).start()
    _wait_started(pool, q, 2)
    assert len(pool.alive()) == 2
    t = time.perf_counter()
    pool.cancel()
    assert time.perf_counter() - t < 5
    assert pool.state == "cancelled" and pool.alive() == []
    pool.cleanup()
    assert not Path(pool.tmp).exists()


def test_a_dead_worker_is_an_error_not_a_hang():
    q: queue.Queue = queue.Queue()
    pool = pair_pool.PairPool(_selftest(K=4, iters=2000, delay=0.01), q, workers=2).start()
    _wait_started(pool, q, 2)
    os.kill(pool.pids[0], signal.SIGKILL)
    t = time.perf_counter()
    while True:
        m = q.get(timeout=30)
        if m["type"] == "error":
            break
    assert time.perf_counter() - t < 10
    assert re_search(r"worker process exited with code -9 while solving keyframe pair \d of 3", m["message"])
    assert pool.state == "error"
    deadline = time.perf_counter() + 10
    while pool.alive() and time.perf_counter() < deadline:
        time.sleep(0.05)
    assert pool.alive() == []  # the other worker was stopped too
    pool.cleanup()


def re_search(pattern: str, text: str) -> bool:
    import re

    return re.search(pattern, text) is not None


def _gone(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
    except FileNotFoundError:
        return True
    return state == "Z"  # a zombie nobody reaped (a container's init): not running


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads process states from /proc")
def test_workers_die_with_their_parent(tmp_path):
    script = textwrap.dedent(f"""
        import importlib, json, queue, sys, time, types
        root = types.ModuleType("cwf_bare"); root.__path__ = [{str(REPO)!r}]; sys.modules["cwf_bare"] = root
        import numpy as np
        pair_pool = importlib.import_module("cwf_bare.pipeline.pair_pool")
        q = queue.Queue()
        p = {{"task": np.array("selftest"), "n_frames": np.array(4), "iters": np.array(100000),
              "delay": np.array(0.01), "K": np.array(4)}}
        pool = pair_pool.PairPool(p, q, workers=2).start()
        seen = set()
        while len(seen) < 2:
            m = q.get(timeout=60)
            if m["type"] == "progress":
                seen.add(m["seg"])
        print(json.dumps(pool.pids), flush=True)
        time.sleep(600)
    """)
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        pids = json.loads(parent.stdout.readline())
        assert len(pids) == 2 and not any(_gone(p) for p in pids)
    finally:
        parent.kill()  # SIGKILL: no cleanup code of the parent runs
        parent.wait()
    deadline = time.perf_counter() + 10
    while not all(_gone(p) for p in pids) and time.perf_counter() < deadline:
        time.sleep(0.05)
    assert all(_gone(p) for p in pids), [Path(f"/proc/{p}/stat").read_text() for p in pids if not _gone(p)]


def test_job_runner_uses_the_pool_for_several_pairs(tmp_path, extension):
    from complex_wrinkle_fields.pipeline import solve_jobs as jobs
    from complex_wrinkle_fields.pipeline.errors import JobFailedError
    from complex_wrinkle_fields.solver.newton import SolveCancelled

    p = _payload()
    runner = jobs.JobRunner()
    job = runner.start(p, mode="PROCESS", workers=2)
    assert job._pool is not None and job._pool.n_workers == 2
    assert job.wait(timeout=600) == "done", job.error
    ref = _one_process_reference(p, tmp_path)
    assert all(np.array_equal(job.result()[k], ref[k]) for k in ref)
    job.cleanup()
    # blocking (headless): the same pool, the same bits; progress callbacks; cancel
    seen = []
    res = runner.run_blocking(p, on_progress=lambda pr: seen.append(pr.fraction), workers=2)
    assert all(np.array_equal(res[k], ref[k]) for k in ref)
    assert seen and seen == sorted(seen) and seen[-1] < 1.0
    t0 = time.perf_counter()
    with pytest.raises(SolveCancelled):
        runner.run_blocking(p, cancel=lambda: time.perf_counter() - t0 > 0.3, workers=2)
    bad = {**p, "amp": np.full_like(p["amp"], np.nan)}
    with pytest.raises(JobFailedError, match="keyframe pair 1 of 3 failed"):
        runner.run_blocking(bad, workers=1)


def test_worker_count():
    assert pair_pool.worker_count(0, 5) == min(os.cpu_count() or 1, 5)
    assert pair_pool.worker_count(8, 3) == 3 and pair_pool.worker_count(1, 3) == 1
    with pytest.raises(SettingError, match=r"solve_workers\) must be an integer >= 0, got -1"):
        pair_pool.worker_count(-1, 3)
