"""Solve: interpolate every consecutive keyframe pair.

Interactive (``invoke``): the modal runner (``modal.ModalJob``) drives a
``cwf_addon.solve_session.SolveTask``: a worker process or thread (add-on preference) computes,
the progress shows in the status bar and the Solve panel, provisional results on the object and
its preview, and Esc or Cancel stops the worker and leaves the scene as it was.  Background /
scripted (``execute``, and ``invoke`` under ``bpy.app.background``): ``api.solve`` blocks and
logs progress (INFO: shown where the log is configured, e.g. by ``cwf_cli.py``).  Either way a running solve or bake refuses it (``cwf_addon.jobs``).
"""

from __future__ import annotations

import logging
import time

import bpy
from bpy.props import EnumProperty, IntProperty

from ..cwf_addon import api, jobs, redraw
from ..cwf_addon.jobs import JobKind
from ..cwf_addon.preferences import get_preferences
from ..cwf_addon.solve_session import SolveTask
from ..pipeline.solve_jobs import Progress
from ._common import USER_ERRORS, fail, poll_idle_for, poll_mesh
from .modal import ModalJob

log = logging.getLogger(__name__)


def log_progress(p: Progress) -> None:
    """One INFO line per Newton iteration (a blocking solve from ``execute``)."""
    if log.isEnabledFor(logging.INFO):
        log.info("solve pair %d/%d iteration %d energy %.6g |grad| %.3e (%.0f%%)", p.seg + 1, p.n_seg, p.iteration,
                 p.energy, p.gnorm, 100 * p.fraction)


class CWF_OT_solve(ModalJob, bpy.types.Operator):
    """Solve the wrinkle animation between consecutive keyframes (Esc cancels; the scene stays as it was)"""

    bl_idname = "cwf.solve"
    bl_label = "Solve Wrinkle Animation"
    bl_options = {"REGISTER", "UNDO"}

    frames: IntProperty(  # type: ignore[valid-type]
        name="Guide Frames", description="Solver frames per keyframe pair (0: the object's setting)", default=0,
        soft_min=0, soft_max=400,
    )
    worker: EnumProperty(  # type: ignore[valid-type]
        name="Worker",
        items=[
            ("PREFS", "Preferences", "As set in the add-on preferences"),
            ("PROCESS", "Process", "A separate Python process"),
            ("THREAD", "Thread", "A numpy-only thread"),
        ],
        default="PREFS",
    )

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if not (poll_mesh(cls, context) and poll_idle_for(cls, "solve")):  # greyed out during a bake too
            return False
        if len(context.active_object.cwf.keyframes) < 2:
            cls.poll_message_set("A solve needs at least two keyframes: generate wrinkles and add an edited keyframe")
            return False
        return True

    def _n_frames(self) -> int | None:
        return self.frames or None  # None: the object's setting

    def execute(self, context: bpy.types.Context) -> set[str]:
        obj = context.active_object
        try:
            jobs.require_idle("solve")
            if obj.mode == "EDIT":
                bpy.ops.object.mode_set(mode="OBJECT")
            t0 = time.perf_counter()
            log.info("solve of '%s': %d keyframe pair(s), %d frames each%s", obj.name, len(obj.cwf.keyframes) - 1,
                     self._n_frames() or obj.cwf.frames_per_segment, " on the deforming base" if obj.cwf.deforming else "")
            sol = api.solve(obj, guide_frames=self._n_frames(), progress=log_progress)
        except USER_ERRORS as exc:
            return fail(self, exc)
        dt = time.perf_counter() - t0
        log.info("solve of '%s' done in %.2f s", obj.name, dt)
        self.report({"INFO"}, f"Solved {sol.n_segments} keyframe pair(s) in {dt:.1f} s")
        redraw.sidebars()  # what the panels show changed: at once
        return {"FINISHED"}

    def invoke(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        if bpy.app.background or context.window is None:
            return self.execute(context)
        obj = context.active_object
        mode = self.worker if self.worker != "PREFS" else get_preferences(context).worker_mode
        try:
            jobs.require_idle("solve")
            if obj.mode == "EDIT":
                bpy.ops.object.mode_set(mode="OBJECT")
            task = SolveTask(obj, self._n_frames(), mode)
        except USER_ERRORS as exc:
            return fail(self, exc)
        return self.start_job(context, JobKind.SOLVE, task)


CLASSES = (CWF_OT_solve,)
