"""``operators.modal``: the modal runner of the UI's jobs, driven by hand (the bpy module has no event
loop): the job registered while it runs, the task stepped at each timer event and its progress copied
for the status bar, done / failed / Esc / the Cancel button each ending the job, a second job refused;
``cwf.job_cancel`` only asks."""

from __future__ import annotations

import types

import pytest


class _Task:
    label = "Solve"

    def __init__(self, states, finish="Solved 1 keyframe pair(s)") -> None:
        self.states = list(states)
        self.obj_name = "Sphere"
        self.fraction, self.message, self.provisional, self.error = 0.0, "", 0, ""
        self.cancelled = False
        self._finish = finish

    def step(self) -> str:
        st = self.states.pop(0)
        self.fraction = min(self.fraction + 0.25, 1.0)
        self.message = f"step {self.fraction:.2f}"
        if st == "error":
            self.error = "the worker died"
        return st

    def finish(self) -> str:
        if isinstance(self._finish, Exception):
            raise self._finish
        return self._finish

    def cancel(self) -> None:
        self.cancelled = True


@pytest.fixture
def env(factory_scene, registered_extension):
    from complex_wrinkle_fields.cwf_addon import jobs
    from complex_wrinkle_fields.operators import modal

    bpy = factory_scene
    wm = bpy.context.window_manager
    timers = []
    fake_wm = types.SimpleNamespace(
        cwf_job=wm.cwf_job, windows=[], modal_handler_add=lambda op: timers.append(("handler", op)),
        event_timer_add=lambda interval, window=None: timers.append(("timer", interval)) or "T",
        event_timer_remove=lambda t: timers.append(("removed", t)),
    )
    ctx = types.SimpleNamespace(window_manager=fake_wm, window=None, workspace=None)

    class Op(modal.ModalJob):
        def __init__(self) -> None:
            self.reports = []

        def report(self, kind, message) -> None:
            self.reports.append((next(iter(kind)), message))

    yield bpy, jobs, modal, ctx, Op, timers
    wm.cwf_job.cancel_requested = False
    jobs.clear()


def _event(kind="TIMER"):
    return types.SimpleNamespace(type=kind)


def test_a_job_runs_to_its_end_on_timer_events(env):
    bpy, jobs, modal, ctx, Op, timers = env
    op, task = Op(), _Task(["running", "running", "done"])
    assert op.start_job(ctx, jobs.JobKind.SOLVE, task) == {"RUNNING_MODAL"}
    assert jobs.busy() and jobs.current().task is task and ("timer", modal.INTERVAL) in timers
    j = ctx.window_manager.cwf_job
    assert j.running and j.label == "Solve"
    assert op.modal(ctx, _event("MOUSEMOVE")) == {"PASS_THROUGH"} and task.states == ["running", "running", "done"]
    n = len(modal.TIMER_TIMES)
    assert op.modal(ctx, _event()) == {"PASS_THROUGH"}
    assert j.progress == pytest.approx(0.25) and j.message == "step 0.25" and len(modal.TIMER_TIMES) == n + 1
    assert op.modal(ctx, _event()) == {"PASS_THROUGH"}
    assert op.modal(ctx, _event()) == {"FINISHED"}
    assert op.reports == [("INFO", "Solved 1 keyframe pair(s)")]
    assert not jobs.busy() and not j.running and ("removed", "T") in timers


@pytest.mark.parametrize("how", ["ESC", "button"])
def test_esc_or_the_cancel_button_cancels_the_task(env, how):
    bpy, jobs, modal, ctx, Op, timers = env
    op, task = Op(), _Task(["running"] * 5)
    op.start_job(ctx, jobs.JobKind.BAKE, task)
    assert op.modal(ctx, _event()) == {"PASS_THROUGH"}
    if how == "button":
        assert bpy.ops.cwf.job_cancel.poll()
        assert bpy.ops.cwf.job_cancel() == {"FINISHED"}  # only asks: the task still runs
        assert not task.cancelled and ctx.window_manager.cwf_job.cancel_requested
    assert op.modal(ctx, _event("ESC" if how == "ESC" else "TIMER")) == {"CANCELLED"}
    assert task.cancelled and not jobs.busy()
    # the report says where it was (the bar drew the task's last value before the cancel)
    assert op.reports == [("WARNING", f"Solve cancelled at {100 * task.fraction:.0f}%; nothing was changed")]
    assert task.fraction == 0.25
    with pytest.raises(RuntimeError, match="No wrinkle solve or bake is running"):
        bpy.ops.cwf.job_cancel()


def test_a_failed_task_or_a_refused_result_is_an_error(env):
    bpy, jobs, modal, ctx, Op, timers = env
    from complex_wrinkle_fields.pipeline.errors import SolveError

    op, task = Op(), _Task(["error"])
    op.start_job(ctx, jobs.JobKind.SOLVE, task)
    assert op.modal(ctx, _event()) == {"CANCELLED"}
    assert op.reports == [("ERROR", "Solve failed: the worker died")] and not jobs.busy()
    op, task = Op(), _Task(["done"], finish=SolveError("the keyframes changed during the solve"))
    op.start_job(ctx, jobs.JobKind.SOLVE, task)
    assert op.modal(ctx, _event()) == {"CANCELLED"}
    assert op.reports == [("ERROR", "the keyframes changed during the solve")] and not jobs.busy()


def test_a_second_job_is_refused_and_its_task_cancelled(env):
    bpy, jobs, modal, ctx, Op, timers = env
    first, second = Op(), Op()
    first.start_job(ctx, jobs.JobKind.SOLVE, _Task(["running"] * 3))
    task = _Task(["running"])
    assert second.start_job(ctx, jobs.JobKind.BAKE, task) == {"CANCELLED"}
    assert task.cancelled and second.reports and second.reports[0][0] == "ERROR"
    first.cancel(ctx)  # Blender's call when the file changes mid-job
    assert not jobs.busy()


def test_show_progress_says_when_the_drawing_changes(env):
    bpy, jobs, modal, ctx, Op, timers = env
    wm = ctx.window_manager
    task = _Task([])
    task.fraction, task.message = 0.5, "half"
    assert modal.show_progress(wm, task, True)
    assert not modal.show_progress(wm, task, True)  # nothing new to draw: no redraw
    task.fraction = 0.504  # the same whole percent
    assert not modal.show_progress(wm, task, True)
    task.fraction = 1.7  # clamped for the bar
    assert modal.show_progress(wm, task, True) and wm.cwf_job.progress == 1.0
    task.provisional = 2
    assert modal.show_progress(wm, task, True) and wm.cwf_job.provisional == 2
    assert modal.show_progress(wm, task, False) and not wm.cwf_job.running
