"""``pipeline.solve_jobs``: the job runner (worker process / thread), its progress, cancel and errors.

The modal solve logic on top of it (``SolveSession``) is in ``tests/blender/test_solve_session.py``."""

from __future__ import annotations

import time

import numpy as np
import pytest


def _selftest(iters=8, delay=0.01, K=3):
    return {"task": np.array("selftest"), "n_frames": np.array(4), "iters": np.array(iters), "delay": np.array(delay), "K": np.array(K)}


@pytest.fixture
def jobs(extension):
    from complex_wrinkle_fields.pipeline import solve_jobs as jobs

    assert not jobs.RUNNER.busy
    return jobs


@pytest.mark.parametrize("mode", ["PROCESS", "THREAD"])
def test_runner_progress_reaches_100(jobs, mode):
    runner = jobs.JobRunner()
    job = runner.start(_selftest(), mode=mode, expected_iters=8)
    seen = []
    assert job.wait(timeout=60, on_progress=lambda p: seen.append(p.fraction)) == "done", job.error
    assert job.progress.fraction == 1.0
    assert job.progress.lines == 2 * 8  # every progress line of both pairs arrived
    assert seen == sorted(seen) and seen[-1] < 1.0  # monotone, and 100% only when done
    res = job.result()
    assert res["z"].shape == (2, 4, 4) and res["times"].shape == (2, 4)
    job.cleanup()


@pytest.mark.parametrize("mode", ["PROCESS", "THREAD"])
def test_runner_cancel_and_busy(jobs, mode):
    runner = jobs.JobRunner()
    job = runner.start(_selftest(iters=500, delay=0.01), mode=mode)
    with pytest.raises(jobs.JobBusyError):
        runner.start(_selftest(), mode=mode)
    time.sleep(0.5)
    job.poll()
    t = time.perf_counter()
    job.cancel()
    assert time.perf_counter() - t < 5
    assert job.state == "cancelled" and not runner.busy
    if mode == "PROCESS":  # two pairs: the pair pool's worker processes are gone
        assert job._pool is not None and job._pool.pids and not job._pool.alive()
    with pytest.raises(jobs.JobFailedError):
        job.result()
    job.cleanup()
    # the runner is free again
    job2 = runner.start(_selftest(iters=2), mode=mode)
    assert job2.wait(timeout=60) == "done"
    job2.cleanup()


@pytest.mark.parametrize("mode", ["PROCESS", "THREAD"])
def test_a_bug_in_the_worker_arrives_with_its_traceback(jobs, mode, caplog):
    """A payload without its amplitudes: a KeyError deep in the worker (a bug, not bad input).  The
    UI gets one line (``Job.error``); the whole traceback is on the job and logged at ERROR."""
    runner = jobs.JobRunner()
    bad = {"task": np.array("interpolate"), "n_frames": np.array(3), "omega": np.zeros((2, 3)), "V": np.eye(3),
           "F": np.array([[0, 1, 2]])}
    with caplog.at_level("ERROR", logger=jobs.__name__):
        job = runner.start(bad, mode=mode)
        assert job.wait(timeout=60) == "error"
    assert job.error == "KeyError: 'amp'" and "\n" not in job.error  # the one line the UI reports
    assert job.traceback.startswith("Traceback (most recent call last):") and "in solve_segments" in job.traceback
    logged = [r for r in caplog.records if r.levelname == "ERROR"]
    assert len(logged) == 1 and "KeyError: 'amp'" in logged[0].getMessage() and "in solve_segments" in logged[0].getMessage()
    job.cleanup()


def test_bad_input_is_the_solvers_refusal_logged_at_debug_only(jobs, caplog):
    runner = jobs.JobRunner()
    bad = {"task": np.array("interpolate"), "n_frames": np.array(3), "omega": np.zeros((2, 3)), "V": np.zeros((1, 3)),
           "F": np.zeros((1, 3), dtype=np.int64)}
    with caplog.at_level("DEBUG", logger=jobs.__name__):
        job = runner.start(bad, mode="PROCESS")
        assert job.wait(timeout=60) == "error"
    assert job.error.startswith("ValueError: 1 faces repeat a vertex") and job.traceback
    assert [r.levelname for r in caplog.records] == ["DEBUG"]
    job.cleanup()


def test_a_worker_that_dies_is_reported_with_its_last_words(jobs, caplog):
    import os
    import signal

    runner = jobs.JobRunner()
    job = runner.start(_selftest(iters=500, delay=0.01, K=2), mode="PROCESS")  # one pair: the single worker
    time.sleep(0.5)
    os.kill(job._proc.pid, signal.SIGKILL)
    with caplog.at_level("ERROR", logger=jobs.__name__):
        assert job.wait(timeout=60) == "error"
    assert job.error == "the solver process ended (killed by SIGKILL) without a result"
    assert any("killed by SIGKILL" in r.getMessage() for r in caplog.records)
    job.cleanup()
