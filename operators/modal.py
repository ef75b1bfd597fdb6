"""The modal runner of the UI's background jobs (solve, bake): one modal timer drives a task.

:class:`ModalJob` registers its task in the job registry (``cwf_addon.jobs``: the kind, the
object, the task), calls the task's ``step()`` at every timer tick on the main thread, copies its
progress into ``WindowManager.cwf_job`` (which the status bar and the panels draw: ``ui.progress``),
and ends the job on done, error, Esc or the Cancel button (``cwf.job_cancel``, which only asks).
What the task does (sample, poll its worker, write the result) is the data layer's
(``cwf_addon.solve_session.SolveTask``, the bake operator's task).

Redraws are targeted: only the status bar and the 3D viewports' sidebar regions are redrawn, and
only when the shown text or fraction changed, so a big preview mesh in the viewport is not
redrawn ten times a second.  :data:`TIMER_TIMES` keeps the times of the last timer events, from
which the real-UI session measures how regularly the UI ran during a job.
"""

from __future__ import annotations

import time
from collections import deque

import bpy

from ..cwf_addon import jobs
from ..cwf_addon.jobs import JobKind, Task
from ._common import USER_ERRORS, fail

#: seconds between timer events while a job runs
INTERVAL = 0.1
#: ``time.perf_counter()`` of recent timer events of running jobs (for measuring UI fluidity)
TIMER_TIMES: deque[float] = deque(maxlen=20000)


def tag_progress_regions(context: bpy.types.Context) -> None:
    """Redraw the status bar and the 3D viewports' sidebars (not the viewports themselves)."""
    for window in context.window_manager.windows:
        for area in window.screen.areas:
            if area.type == "VIEW_3D":
                for region in area.regions:
                    if region.type == "UI":
                        region.tag_redraw()
    # The status bar is a global area of the window, not in ``screen.areas``; clearing the
    # status text (there is none while this modal runs) is the API that redraws it.
    ws = getattr(context, "workspace", None)
    if ws is not None and context.window is not None and hasattr(ws, "status_text_set_internal"):
        ws.status_text_set_internal(None)


def show_progress(wm: bpy.types.WindowManager, task: Task, running: bool) -> bool:
    """Copy the task's progress into ``wm.cwf_job``; True when what is drawn changed."""
    j = wm.cwf_job
    pct = round(100 * task.fraction)
    prov = int(getattr(task, "provisional", 0))
    changed = (j.running != running or round(100 * j.progress) != pct or j.message != task.message
               or j.provisional != prov)
    j.running, j.label, j.message, j.provisional = running, task.label, task.message, prov
    j.progress = min(max(task.fraction, 0.0), 1.0)
    return changed


class ModalJob:
    """Mixin of a modal operator running one :class:`~cwf_addon.jobs.Task` (Esc or
    ``cwf.job_cancel`` stop it)."""

    _task: Task | None = None
    _job: jobs.RunningJob | None = None
    _timer = None

    def start_job(self, context: bpy.types.Context, kind: JobKind, task: Task) -> set[str]:
        """Register ``task`` as the running job of ``kind`` on ``task.obj_name`` and drive it; a
        job that started meanwhile refuses it (the task is cancelled)."""
        wm = context.window_manager
        try:
            self._job = jobs.start(kind, task.obj_name, task)
        except USER_ERRORS as exc:
            task.cancel()
            return fail(self, exc)
        self._task = task
        wm.cwf_job.cancel_requested = False
        show_progress(wm, task, True)
        self._timer = wm.event_timer_add(INTERVAL, window=context.window)
        wm.modal_handler_add(self)
        tag_progress_regions(context)
        return {"RUNNING_MODAL"}

    def _end(self, context: bpy.types.Context, result: set[str]) -> set[str]:
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        if self._task is not None:
            show_progress(wm, self._task, False)
        self._task = None
        if self._job is not None:
            jobs.end(self._job)
            self._job = None
        tag_progress_regions(context)
        return result

    def modal(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        wm = context.window_manager
        task = self._task
        if task is None:
            return self._end(context, {"CANCELLED"})
        if event.type == "ESC" or wm.cwf_job.cancel_requested:
            # the worker's reports since the last tick first: the bar and the report show where it was
            refresh = getattr(task, "poll_progress", None)
            if refresh is not None:
                refresh()
            show_progress(wm, task, True)
            task.cancel()
            self.report({"WARNING"}, f"{task.label} cancelled at {100 * task.fraction:.0f}%; nothing was changed")
            return self._end(context, {"CANCELLED"})
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        TIMER_TIMES.append(time.perf_counter())
        st = task.step()
        if st == "running":
            if show_progress(wm, task, True):
                tag_progress_regions(context)
            return {"PASS_THROUGH"}
        if st == "done":
            try:
                msg = task.finish()
            except USER_ERRORS as exc:
                self.report({"ERROR"}, str(exc))
                return self._end(context, {"CANCELLED"})
            self.report({"INFO"}, msg)
            return self._end(context, {"FINISHED"})
        self.report({"ERROR"}, f"{task.label} failed: {task.error}")
        return self._end(context, {"CANCELLED"})

    def cancel(self, context: bpy.types.Context) -> None:
        # Blender calls this when the window closes or another file is loaded mid-job.
        if self._task is not None:
            self._task.cancel()
        self._end(context, {"CANCELLED"})


class CWF_OT_job_cancel(bpy.types.Operator):
    """Stop the running wrinkle solve or bake (the scene stays as it was before it)"""

    bl_idname = "cwf.job_cancel"
    bl_label = "Cancel"
    bl_options = {"REGISTER"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        job = jobs.current()
        if job is None or job.task is None:  # a blocking job runs in its caller: nothing to click
            cls.poll_message_set("No wrinkle solve or bake is running")
            return False
        return True

    def execute(self, context: bpy.types.Context) -> set[str]:
        context.window_manager.cwf_job.cancel_requested = True  # the modal handler cancels
        return {"FINISHED"}


CLASSES = (CWF_OT_job_cancel,)
