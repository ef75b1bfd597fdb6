"""The job runner (worker process / thread) and the modal solve logic, driven without a window."""

from __future__ import annotations

import time

import numpy as np
import pytest
from workflow_helpers import assert_same, cwf_snapshot, faces_near, select_faces, working_sphere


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


def test_worker_error_is_reported(jobs):
    runner = jobs.JobRunner()
    bad = {"task": np.array("interpolate"), "n_frames": np.array(3), "omega": np.zeros((2, 3)), "V": np.zeros((1, 3)), "F": np.zeros((1, 3), dtype=np.int64)}
    job = runner.start(bad, mode="PROCESS")
    assert job.wait(timeout=60) == "error"
    assert "Error" in job.error and job.error  # the worker's exception text reaches the UI
    job.cleanup()


@pytest.fixture
def flow(factory_scene, registered_extension):
    bpy = factory_scene
    obj = working_sphere(bpy, segments=16, rings=8)
    assert bpy.ops.cwf.generate(wavelength=0.6, amplitude=0.05, frame=1) == {"FINISHED"}
    select_faces(obj, faces_near(obj, (1, 0, 0), 4))
    assert bpy.ops.cwf.patch_from_selection(rotate_deg=90, radius=1, interface=2) == {"FINISHED"}
    assert bpy.ops.cwf.edit_keyframe(frame=11) == {"FINISHED"}
    return bpy, obj


def test_modal_session_matches_execute(flow, capsys):
    """The modal operator's logic (SolveSession) in a worker process gives the execute() result."""
    bpy, obj = flow
    from complex_wrinkle_fields.cwf_addon import state
    from complex_wrinkle_fields.cwf_addon.solve_session import SolveSession

    wm = bpy.context.window_manager
    t = time.perf_counter()
    sess = SolveSession(obj, 9, "PROCESS")
    sess.start(wm)
    assert wm.cwf_job.running
    fractions = []
    while sess.step(wm) == "running":
        fractions.append(wm.cwf_job.progress)
        time.sleep(0.02)
    assert sess.job.state == "done", sess.job.error
    sess.step(wm)
    assert wm.cwf_job.progress == 1.0 and wm.cwf_job.iteration > 0
    assert fractions == sorted(fractions)
    sol = sess.apply()
    sess.end(wm)
    t_modal = time.perf_counter() - t
    assert not wm.cwf_job.running
    modal = state.read_solution(obj)
    state.clear_solution(obj)
    t = time.perf_counter()
    assert bpy.ops.cwf.solve(frames=9) == {"FINISHED"}
    t_exec = time.perf_counter() - t
    direct = state.read_solution(obj)
    np.testing.assert_allclose(modal.z, direct.z, atol=1e-8)
    np.testing.assert_allclose(modal.omega, direct.omega, atol=1e-8)
    assert sol.digest == direct.digest
    print(f"modal (process) {t_modal:.2f} s, execute {t_exec:.2f} s")


def test_modal_cancel_leaves_no_data(flow):
    bpy, obj = flow
    from complex_wrinkle_fields.cwf_addon.solve_session import SolveSession

    before = cwf_snapshot(bpy, obj.name)
    wm = bpy.context.window_manager
    sess = SolveSession(obj, 9, "PROCESS")
    sess.start(wm)
    sess.step(wm)
    sess.cancel()
    sess.end(wm)
    assert sess.job.state == "cancelled" and not wm.cwf_job.running
    assert_same(before, cwf_snapshot(bpy, obj.name))


def test_modal_result_discarded_if_mesh_changed(flow):
    bpy, obj = flow
    from complex_wrinkle_fields.cwf_addon.solve_session import SolveSession

    sess = SolveSession(obj, 5, "THREAD")
    sess.start()
    assert sess.job.wait(timeout=120) == "done"
    obj.cwf.keyframes[1].frame = 20  # the keyframes changed while the solve ran
    before = cwf_snapshot(bpy, obj.name)
    with pytest.raises(ValueError, match="changed during the solve"):
        sess.apply()
    sess.end()
    assert_same(before, cwf_snapshot(bpy, obj.name))
