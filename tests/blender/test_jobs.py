"""``cwf_addon.jobs``, the one job registry: the API, the operators' polls and the panels all ask it,
every refusal is the one ``JobBusyError``, and blocking (headless) solves and bakes register in it.

The modal runner needs a window (its timer), which the bpy module has not; its registration step
(``jobs.start`` with the task, what ``ModalJob.start_job`` does) is driven directly here with the
UI's real tasks.  The modal runs themselves are in ``tests/gui/workflow_session.py``.
"""

from __future__ import annotations

import types

import numpy as np
import pytest
from workflow_helpers import DrawnLayout, assert_same, cwf_snapshot, draw_panel, faces_near, select_faces


@pytest.fixture
def ball(factory_scene, registered_extension, tmp_path):
    """An authored, solved UV sphere in a saved .blend (a PC2 bake can go next to it); the registry
    is idle before and after the test."""
    bpy = factory_scene
    from complex_wrinkle_fields.cwf_addon import jobs

    bpy.ops.mesh.primitive_uv_sphere_add(segments=12, ring_count=6, radius=1.0)
    obj = bpy.context.active_object
    assert bpy.ops.cwf.generate(direction="AXIS", axis=(0, 0, 1), wavelength=0.6, amplitude=0.05, frame=1) == {"FINISHED"}
    select_faces(obj, faces_near(obj, (1, 0, 0), 4))
    assert bpy.ops.cwf.patch_from_selection(rotate_deg=90, interface=1) == {"FINISHED"}
    assert bpy.ops.cwf.edit_keyframe(frame=9) == {"FINISHED"}
    assert bpy.ops.cwf.solve(frames=5) == {"FINISHED"}
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "ball.blend"))
    assert jobs.current() is None
    yield bpy, obj
    assert jobs.current() is None, "a test left a job registered"


@pytest.fixture
def m(registered_extension):
    from complex_wrinkle_fields.cwf_addon import api, bake_session, jobs, solve_session
    from complex_wrinkle_fields.operators import bake, modal
    from complex_wrinkle_fields.pipeline import errors, solve_jobs
    from complex_wrinkle_fields.ui import bake_panel, panels

    return types.SimpleNamespace(api=api, jobs=jobs, solve_session=solve_session, bake_session=bake_session, bake=bake, modal=modal,
                                 errors=errors, solve_jobs=solve_jobs, panels=panels, bake_panel=bake_panel)


def _authoring_steps(api, name: str):
    """Every API step that writes keyframes or a solve, with arguments it would accept when idle."""
    return {
        "generate wrinkles": lambda: api.generate(name, wavelength=0.6, amplitude=0.05, frame=30),
        "add a patch": lambda: api.add_patch(name, faces=[0, 1, 2]),
        "remove a patch": lambda: api.remove_patch(name, keyframe=0),
        "create an edited keyframe": lambda: api.edit(name, frame=40, keyframe=0),
        "add a keyframe": lambda: api.add_keyframe(name, frame=50),
        "remove a keyframe": lambda: api.remove_keyframe(name, keyframe=1),
        "clear the wrinkles": lambda: api.clear(name),
        "solve": lambda: api.solve(name, guide_frames=5),
        "bake": lambda: api.bake(name, mode="SHAPE_KEYS", levels=0),
    }


def test_registry_basics(m):
    jobs = m.jobs
    assert jobs.current() is None and not jobs.busy()
    jobs.require_idle("anything")  # idle: no error
    job = jobs.start(jobs.JobKind.BAKE, "Ball")
    try:
        assert jobs.current() is job and (job.kind, job.object_name, job.task) == (jobs.JobKind.BAKE, "Ball", None)
        assert jobs.busy() and jobs.busy(jobs.JobKind.BAKE) and not jobs.busy(jobs.JobKind.SOLVE)
        with pytest.raises(m.errors.JobBusyError, match=r"^Cannot add a patch: a wrinkle bake of 'Ball' is already running: "
                                                        r"wait for it or cancel it first$"):
            jobs.require_idle("add a patch")
        with pytest.raises(m.errors.JobBusyError, match="Cannot solve: a wrinkle bake of 'Ball'"):
            jobs.start(jobs.JobKind.SOLVE, "Other")
        assert jobs.current() is job  # the refused one did not replace it
        jobs.end(jobs.RunningJob(jobs.JobKind.BAKE, "Ball"))  # not the running one: a no-op
        assert jobs.current() is job
        import bpy

        assert not bpy.ops.cwf.job_cancel.poll()  # a blocking job runs in its caller: no Cancel button
    finally:
        jobs.end(job)
    assert jobs.current() is None
    with pytest.raises(RuntimeError), jobs.running(jobs.JobKind.SOLVE, "Ball") as j:
        assert jobs.current() is j
        raise RuntimeError("a bug in the job")
    assert jobs.current() is None  # ended however the block exits


def test_one_busy_error_everywhere(ball, m):
    """The API's steps, the registry, the pipeline's runner and the operators refuse with the same
    class (a SolveError and a BakeError, as the two busy errors it replaced were); nothing changes."""
    bpy, obj = ball
    JobBusyError = m.errors.JobBusyError
    assert m.api.JobBusyError is m.jobs.JobBusyError is m.solve_jobs.JobBusyError is JobBusyError
    assert issubclass(JobBusyError, m.errors.SolveError) and issubclass(JobBusyError, m.errors.BakeError)
    obj.cwf.active_keyframe = 0  # the one with the patch (for Remove Patch)
    before = cwf_snapshot(bpy, obj.name)
    job = m.jobs.start(m.jobs.JobKind.SOLVE, obj.name)
    try:
        for action, step in _authoring_steps(m.api, obj.name).items():
            with pytest.raises(JobBusyError) as exc:
                step()
            assert type(exc.value) is JobBusyError, action
            assert str(exc.value).startswith(f"Cannot {action}") and f"a wrinkle solve of '{obj.name}'" in str(exc.value)
        with pytest.raises(RuntimeError, match=rf"Cannot solve: a wrinkle solve of '{obj.name}' is already running"):
            bpy.ops.cwf.solve(frames=5)
        with pytest.raises(RuntimeError, match=rf"Cannot remove a patch on '{obj.name}': a wrinkle solve"):
            bpy.ops.cwf.patch_remove()  # no poll for it: the API step refuses
    finally:
        m.jobs.end(job)
    assert_same(before, cwf_snapshot(bpy, obj.name))
    runner = m.solve_jobs.JobRunner()  # the runner's own refusal: the same class and form
    selftest = {"task": np.array("selftest"), "n_frames": np.array(3), "iters": np.array(500), "delay": np.array(0.01)}
    first = runner.start(selftest, mode="THREAD")
    try:
        with pytest.raises(JobBusyError, match="^Cannot solve: a wrinkle solve is already running"):
            runner.start(selftest, mode="THREAD")
    finally:
        first.cancel()
        first.cleanup()


def test_a_ui_bake_is_busy_for_the_api_the_polls_and_the_panels(ball, m):
    """A background bake registered as the modal runner registers it (``jobs.start`` with the
    operator's real ``bake_session.BakeTask``): ``_authorable`` sees it (it used to see the solve runner only),
    every authoring operator's poll is off with the message, the bake panel draws the bar and the
    solve panel its Solve button, by the kind, whatever the bar's label says."""
    bpy, obj = ball
    jobs, api = m.jobs, m.api
    task = m.bake_session.BakeTask(obj, mode="SHAPE_KEYS", levels=0, frames=None, out="", scale=1.0, hide_source=True,
                           allow_provisional=False)
    before = cwf_snapshot(bpy, obj.name)
    job = jobs.start(jobs.JobKind.BAKE, task.obj_name, task)
    wm = bpy.context.window_manager
    try:
        for action, step in _authoring_steps(api, obj.name).items():
            with pytest.raises(m.errors.JobBusyError, match=rf"^Cannot {action}.*: a wrinkle bake of '{obj.name}' is already running"):
                step()
        for op in ("generate", "edit_keyframe", "keyframe_add", "keyframe_remove", "clear", "patch_from_selection",
                   "patch_from_vertex_group", "bake_shape_keys", "bake_pc2", "solve"):
            assert not getattr(bpy.ops.cwf, op).poll(), op
        with pytest.raises(RuntimeError, match=jobs.POLL_MESSAGE):
            bpy.ops.cwf.generate(frame=30)
        assert bpy.ops.cwf.job_cancel.poll()  # a modal job: its Cancel button works
        with pytest.raises(RuntimeError, match=rf"Cannot solve: a wrinkle bake of '{obj.name}' is already running"):
            bpy.ops.cwf.solve(frames=5)
        wm.cwf_job.running, wm.cwf_job.label, wm.cwf_job.progress = True, "Wrinkle solve", 0.25  # a label that lies
        solve_panel, bake_panel = _draw(m.panels.CWF_PT_solve, bpy, obj), _draw(m.bake_panel.CWF_PT_bake, bpy, obj)
        assert bake_panel.bars == ["Wrinkle solve: 25%"] and "cwf.job_cancel" in bake_panel.ops
        assert not solve_panel.bars and "cwf.solve" in solve_panel.ops
    finally:
        task.cancel()
        jobs.end(job)
        wm.cwf_job.running = False
    assert_same(before, cwf_snapshot(bpy, obj.name))
    assert bpy.ops.cwf.generate.poll() and not bpy.ops.cwf.job_cancel.poll()


def test_the_solve_panel_shows_a_solve_by_its_kind(ball, m):
    """The UI's solve task registered (sampling a deforming base first, when no worker runs yet:
    the panel used to miss that stage): the solve panel draws the bar, the bake panel its settings."""
    bpy, obj = ball
    jobs = m.jobs
    wm = bpy.context.window_manager
    task = types.SimpleNamespace(label="Wrinkle bake", obj_name=obj.name, fraction=0.1, message="Sampling", error="")
    job = jobs.start(jobs.JobKind.SOLVE, obj.name, task)
    try:
        wm.cwf_job.running, wm.cwf_job.label, wm.cwf_job.progress = True, task.label, 0.5
        assert m.solve_jobs.RUNNER.active is None or not m.solve_jobs.RUNNER.active.running  # no worker yet
        solve_panel, bake_panel = _draw(m.panels.CWF_PT_solve, bpy, obj), _draw(m.bake_panel.CWF_PT_bake, bpy, obj)
        assert solve_panel.bars == ["Wrinkle bake: 50%"] and "cwf.solve" not in solve_panel.ops
        assert not bake_panel.bars and "levels" in bake_panel.props
    finally:
        jobs.end(job)
        wm.cwf_job.running = False


def test_blocking_api_jobs_register(ball, m, tmp_path):
    """Headless ``api.solve`` and ``api.bake`` are registered jobs while they run: from their own
    callbacks another job or an authoring step is refused, the registry names them; a job that
    fails or is cancelled leaves the registry idle."""
    bpy, obj = ball
    jobs, api = m.jobs, m.api
    JobBusyError = m.errors.JobBusyError
    seen = {}

    def during(kind):
        def check(*_):
            if kind in seen:
                return
            cur = jobs.current()
            seen[kind] = (cur.kind, cur.object_name, cur.task)
            for action, step in _authoring_steps(api, obj.name).items():
                with pytest.raises(JobBusyError, match=rf"^Cannot {action}"):
                    step()
        return check

    api.solve(obj.name, guide_frames=5, progress=during("solve"))
    assert seen["solve"] == (jobs.JobKind.SOLVE, obj.name, None) and jobs.current() is None
    res = api.bake(obj.name, mode="SHAPE_KEYS", levels=0, progress=during("bake"))
    assert seen["bake"] == (jobs.JobKind.BAKE, obj.name, None) and jobs.current() is None
    assert res.object.name == f"{obj.name}_CWF"
    with pytest.raises(m.errors.BakeError, match="Unknown bake mode"):
        api.bake(obj.name, mode="NOPE", levels=0)
    assert jobs.current() is None
    from complex_wrinkle_fields.solver import SolveCancelled

    with pytest.raises(SolveCancelled):
        api.solve(obj.name, guide_frames=5, cancel=lambda: True)
    assert jobs.current() is None


def test_the_modal_runner_refuses_a_second_job_and_cancels_its_task(ball, m):
    """``ModalJob.start_job`` registers through the registry: while a job runs it reports the busy
    error, cancels the task it was given (its worker stops, its staged files go) and starts nothing."""
    bpy, obj = ball
    jobs = m.jobs
    reports = []
    runner = type("Op", (m.modal.ModalJob,), {"report": lambda self, kind, msg: reports.append((kind, msg))})()
    job = jobs.start(jobs.JobKind.BAKE, "Other")
    try:
        task = m.solve_session.SolveTask(obj, 5, "THREAD")  # prepared; its worker starts at its first step
        assert task.s.job is None
        ctx = types.SimpleNamespace(window_manager=bpy.context.window_manager, window=None)
        assert runner.start_job(ctx, jobs.JobKind.SOLVE, task) == {"CANCELLED"}
    finally:
        jobs.end(job)
    assert reports == [({"ERROR"}, "Cannot solve: a wrinkle bake of 'Other' is already running: wait for it or cancel it first")]
    assert task.s.job is None and jobs.current() is None  # no worker was started


def test_a_cancel_shows_and_reports_the_last_reported_progress(ball, m):
    """Esc or the Cancel button: the worker's reports since the last tick are taken first, so the
    bar shows where the solve was and the report says it ("cancelled at 57%"), not a stale value."""
    bpy, obj = ball
    jobs = m.jobs
    reports = []
    runner = type("Op", (m.modal.ModalJob,), {"report": lambda self, kind, msg: reports.append((kind, msg))})()
    task = m.solve_session.SolveTask(obj, 25, "THREAD")
    ctx = types.SimpleNamespace(window_manager=bpy.context.window_manager, window=None, workspace=None)
    # registered as start_job does (it needs a window for its timer): the task and the job
    runner._task, runner._job = task, jobs.start(jobs.JobKind.SOLVE, task.obj_name, task)
    m.modal.show_progress(bpy.context.window_manager, task, True)
    assert task.step() == "running"  # the first tick starts the worker
    import time

    t_end = time.perf_counter() + 60
    # reports arrive in the worker's queue; no tick takes them (Job.poll counts them, so not .lines)
    while task.s.job._queue.qsize() < 3 and time.perf_counter() < t_end:
        time.sleep(0.01)
    assert task.s.job._queue.qsize() >= 3 and task.s.job.progress.lines == 0
    shown_before = bpy.context.window_manager.cwf_job.progress
    assert runner.modal(ctx, types.SimpleNamespace(type="ESC")) == {"CANCELLED"}
    last = task.s.fraction
    assert last > shown_before and bpy.context.window_manager.cwf_job.progress == pytest.approx(last)
    assert reports == [({"WARNING"}, f"Wrinkle solve cancelled at {100 * last:.0f}%; nothing was changed")]
    assert task.s.job.state == "cancelled" and jobs.current() is None


def test_a_ui_solve_of_a_mesh_that_does_not_deform_is_not_refused_by_its_own_worker(ball, m):
    """The modal runner registers the task before its worker starts (a worker started first was a
    running solve that the registration refused: every non-deforming UI solve)."""
    bpy, obj = ball
    jobs = m.jobs
    obj.cwf.keyframes[-1].frame = 8  # stale: a solve to do
    task = m.solve_session.SolveTask(obj, 5, "THREAD")
    job = jobs.start(jobs.JobKind.SOLVE, task.obj_name, task)  # what ModalJob.start_job does first
    try:
        assert task.step() == "running" and task.s.job is not None
        import time

        t_end = time.perf_counter() + 120
        while (st := task.step()) == "running" and time.perf_counter() < t_end:
            time.sleep(0.02)
        assert st == "done", task.error
        task.finish()
    finally:
        jobs.end(job)
    assert obj.cwf.solve_current


def _draw(panel, bpy, obj) -> DrawnLayout:
    return draw_panel(panel, bpy, obj)
