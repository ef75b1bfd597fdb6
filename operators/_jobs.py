"""Background jobs in the UI (solve, bake): one modal timer drives a task; the progress shows in
Blender's status bar (as its own jobs do, with a cancel button; Esc cancels too) and in the
sidebar panels.

A task (:class:`Task`) does its heavy work in a worker (a process or a thread that computes on
arrays and never touches bpy); its ``step()`` runs on the main thread at every timer tick: it
polls the worker, or does a short slice of work that needs bpy (sampling a deforming base), and
``finish()`` writes the result into the scene on the main thread.

Redraws are targeted: only the status bar and the 3D viewports' sidebar regions are redrawn, and
only when the shown text or fraction changed, so a big preview mesh in the viewport is not
redrawn ten times a second.  :data:`TIMER_TIMES` keeps the times of the last timer events, from
which the real-UI session measures how regularly the UI ran during a job.
"""

from __future__ import annotations

import time
from collections import deque
from typing import Protocol

import bpy
import numpy as np

from ._common import USER_ERRORS

#: seconds between timer events while a job runs
INTERVAL = 0.1
#: ``time.perf_counter()`` of recent timer events of running jobs (for measuring UI fluidity)
TIMER_TIMES: deque[float] = deque(maxlen=20000)


class Task(Protocol):
    """What the modal runner drives.  All methods run on the main thread."""

    label: str  # "Wrinkle solve", shown in the status bar
    fraction: float  # 0..1, never decreasing
    message: str  # one line for the sidebar
    error: str

    def step(self) -> str:
        """Advance (poll the worker or do a short slice of work): 'running', 'done' or 'error'."""
        ...

    def finish(self) -> str:
        """Write the result into the scene; return the report.  Raises a CWF user error."""
        ...

    def cancel(self) -> None:
        """Stop the worker and discard its result; the scene stays as it was."""
        ...

    # optional: ``provisional`` (int), the provisional results the task applied so far (a solve)


_ACTIVE: list[Task] = []


def active_task() -> Task | None:
    return _ACTIVE[0] if _ACTIVE else None


def busy() -> bool:
    return bool(_ACTIVE)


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


def _show(wm: bpy.types.WindowManager, task: Task, running: bool) -> bool:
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
    """Mixin of a modal operator running one :class:`Task` (Esc or ``cwf.job_cancel`` stop it)."""

    _task: Task | None = None
    _timer = None

    def start_job(self, context: bpy.types.Context, task: Task) -> set[str]:
        wm = context.window_manager
        self._task = task
        _ACTIVE[:] = [task]
        wm.cwf_job.cancel_requested = False
        _show(wm, task, True)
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
            _show(wm, self._task, False)
        self._task = None
        _ACTIVE.clear()
        tag_progress_regions(context)
        return result

    def modal(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        wm = context.window_manager
        task = self._task
        if task is None:
            return self._end(context, {"CANCELLED"})
        if event.type == "ESC" or wm.cwf_job.cancel_requested:
            task.cancel()
            self.report({"WARNING"}, f"{task.label} cancelled; nothing was changed")
            return self._end(context, {"CANCELLED"})
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        TIMER_TIMES.append(time.perf_counter())
        st = task.step()
        if st == "running":
            if _show(wm, task, True):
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


class SliceSampler:
    """The evaluated positions of a deforming base at scene ``times``, sampled on the main thread
    a few frames per timer tick (``deform.sample_positions`` restores the frame after each call),
    so a long cloth or armature never blocks the UI.  ``positions (T, nV, 3)`` once :meth:`step`
    returned True."""

    SLICE_S = 0.05  # main-thread time per tick

    def __init__(self, obj_name: str, times: np.ndarray) -> None:
        self.obj_name = obj_name
        self.times = np.asarray(times, dtype=np.float64)
        self.chunks: list[np.ndarray] = []
        self.n = 0
        self.positions: np.ndarray | None = None

    @property
    def fraction(self) -> float:
        return self.n / max(self.times.size, 1)

    def step(self) -> bool:
        from ..cwf_addon import deform

        obj = bpy.data.objects.get(self.obj_name)
        if obj is None:
            raise deform.DeformError(f"Object '{self.obj_name}' was removed while its frames were sampled")
        t_end = time.perf_counter() + self.SLICE_S
        first = True
        while self.n < self.times.size and (first or time.perf_counter() < t_end):  # at least one chunk
            first = False
            k = min(self.n + 4, self.times.size)
            self.chunks.append(deform.sample_positions(obj, self.times[self.n:k], require_motion=False))
            self.n = k
        if self.n == self.times.size and self.positions is None:
            self.positions = np.concatenate(self.chunks)
            self.chunks = []
        return self.positions is not None


class CWF_OT_job_cancel(bpy.types.Operator):
    """Stop the running wrinkle solve or bake (the scene stays as it was before it)"""

    bl_idname = "cwf.job_cancel"
    bl_label = "Cancel"
    bl_options = {"REGISTER"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if not busy():
            cls.poll_message_set("No wrinkle solve or bake is running")
            return False
        return True

    def execute(self, context: bpy.types.Context) -> set[str]:
        context.window_manager.cwf_job.cancel_requested = True  # the modal handler cancels
        return {"FINISHED"}


def draw_progress(layout: bpy.types.UILayout, job, *, cancel_text: str = "") -> None:
    """The job's bar (``UILayout.progress``, Blender >= 4.0) and a cancel button: beside the bar
    (status bar, icon only) or, with ``cancel_text`` (a panel), under it so the bar's text fits."""
    box = layout.column(align=True) if cancel_text else layout.row(align=True)
    text = f"{job.label}: {100 * job.progress:.0f}%"
    if job.provisional:  # the object shows the best result so far, not the result
        text += " (provisional result)"
    if hasattr(box, "progress"):
        box.progress(factor=job.progress, type="BAR", text=text)
    else:
        box.label(text=text)
    box.operator(CWF_OT_job_cancel.bl_idname, text=cancel_text, icon="CANCEL")


def _draw_status_bar(self, context: bpy.types.Context) -> None:
    job = getattr(context.window_manager, "cwf_job", None)
    if job is None or not job.running:
        return
    self.layout.separator()
    row = self.layout.row()
    row.ui_units_x = 18 if job.provisional else 14  # a bar long enough to read its text
    draw_progress(row, job)


CLASSES = (CWF_OT_job_cancel,)


def register() -> None:
    bpy.types.STATUSBAR_HT_header.append(_draw_status_bar)


def unregister() -> None:
    bpy.types.STATUSBAR_HT_header.remove(_draw_status_bar)
    _ACTIVE.clear()
