"""Solve: interpolate every consecutive keyframe pair.

Interactive (``invoke``): a worker process or thread (add-on preference), a modal timer that
copies progress into ``WindowManager.cwf_job`` (drawn with ``layout.progress``), Esc or the
Cancel button stops the worker and leaves the scene unchanged.  Background / scripted
(``execute``, and ``invoke`` under ``bpy.app.background``): blocks and prints progress.

:class:`SolveSession` is the modal logic without the operator, so tests can drive it headless.
"""

from __future__ import annotations

import sys
import time

import bpy
from bpy.props import EnumProperty, IntProperty

from ..cwf_addon import api, bridge, state, workflow
from ..cwf_addon.preferences import get_preferences
from ..pipeline.solve_jobs import RUNNER, Job, JobBusyError, Progress
from ._common import USER_ERRORS, fail, poll_mesh

EXPECTED_ITERS = api.EXPECTED_ITERS


class SolveSession:
    """One solve of ``obj``: ``start()``, then ``step()`` until it returns not 'running'."""

    def __init__(self, obj: bpy.types.Object, n_frames: int | None, mode: str) -> None:
        self.obj_name = obj.name
        self.mode = mode
        job = api.prepare_solve(obj, n_frames)
        self.snap, self.payload, self.kfs = job.snap, job.payload, job.keyframes
        self.kf_uids = [k.uid for k in self.kfs]
        self.digest = state.keyframes_digest(obj, self.kfs)
        self.job: Job | None = None

    def start(self, wm: bpy.types.WindowManager | None = None) -> Job:
        self.job = RUNNER.start(self.payload, mode=self.mode, expected_iters=EXPECTED_ITERS)
        if wm is not None:
            j = wm.cwf_job
            j.running, j.progress, j.iteration, j.gnorm, j.energy = True, 0.0, 0, 0.0, 0.0
            j.segment, j.n_segments, j.object_name = 0, len(self.kfs) - 1, self.obj_name
            j.cancel_requested, j.message = False, "Starting solver"
        return self.job

    def step(self, wm: bpy.types.WindowManager | None = None) -> str:
        assert self.job is not None
        st = self.job.poll()
        if wm is not None:
            p = self.job.progress
            j = wm.cwf_job
            j.progress, j.iteration, j.segment = p.fraction, p.iteration, p.seg
            j.gnorm = p.gnorm if p.gnorm == p.gnorm else 0.0
            j.energy = p.energy if p.energy == p.energy else 0.0
            j.message = f"Pair {p.seg + 1}/{max(p.n_seg, 1)}  iteration {p.iteration}  |grad| {j.gnorm:.2e}"
        return st

    def apply(self) -> state.Solution:
        """Write the result (main thread).  Refuses if the object changed during the solve."""
        obj = bpy.data.objects.get(self.obj_name)
        if obj is None:
            raise state.StaleDataError(f"Object '{self.obj_name}' was removed during the solve")
        snap = bridge.snapshot(obj)
        if snap.fingerprint != self.snap.fingerprint or state.keyframes_digest(obj, self._current_kfs(obj)) != self.digest:
            raise state.StaleDataError("The mesh or its keyframes changed during the solve: result discarded, solve again")
        assert self.job is not None
        return workflow.apply_result(obj, snap, self._current_kfs(obj), self.job.result(), deforming="positions" in self.payload)

    def _current_kfs(self, obj: bpy.types.Object) -> list:
        by_uid = {k.uid: k for k in obj.cwf.keyframes}
        if any(u not in by_uid for u in self.kf_uids):
            raise state.StaleDataError("A keyframe was removed during the solve: result discarded")
        return [by_uid[u] for u in self.kf_uids]

    def cancel(self) -> None:
        if self.job is not None:
            self.job.cancel()
            self.job.cleanup()

    def end(self, wm: bpy.types.WindowManager | None = None) -> None:
        if self.job is not None:
            self.job.cleanup()
        if wm is not None:
            wm.cwf_job.running = False


def print_progress(p: Progress) -> None:
    """One line per Newton iteration on stdout (background solves; the CLI's unless --quiet)."""
    sys.stdout.write(
        f"CWF solve: pair {p.seg + 1}/{p.n_seg} iteration {p.iteration} energy {p.energy:.6g} "
        f"|grad| {p.gnorm:.3e} ({100 * p.fraction:.0f}%)\n"
    )
    sys.stdout.flush()


class CWF_OT_solve(bpy.types.Operator):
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

    _session: SolveSession | None = None
    _timer = None

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if not poll_mesh(cls, context):
            return False
        if len(context.active_object.cwf.keyframes) < 2:
            cls.poll_message_set("A solve needs at least two keyframes: generate wrinkles and add an edited keyframe")
            return False
        return True

    def _n_frames(self) -> int | None:
        return self.frames or None  # None: the object's setting

    def _check_busy(self) -> None:
        if RUNNER.busy:
            raise JobBusyError("A wrinkle solve is already running: wait for it or cancel it first")

    def execute(self, context: bpy.types.Context) -> set[str]:
        obj = context.active_object
        try:
            self._check_busy()
            if obj.mode == "EDIT":
                bpy.ops.object.mode_set(mode="OBJECT")
            t0 = time.perf_counter()
            print(f"CWF solve: '{obj.name}', {len(obj.cwf.keyframes) - 1} keyframe pair(s), "
                  f"{self._n_frames() or obj.cwf.frames_per_segment} frames each"
                  + (" on the deforming base" if obj.cwf.deforming else ""))
            sol = api.solve(obj, guide_frames=self._n_frames(), progress=print_progress)
        except USER_ERRORS as exc:
            return fail(self, exc)
        dt = time.perf_counter() - t0
        print(f"CWF solve: done in {dt:.2f} s")
        self.report({"INFO"}, f"Solved {sol.n_segments} keyframe pair(s) in {dt:.1f} s")
        return {"FINISHED"}

    def invoke(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        if bpy.app.background or context.window is None:
            return self.execute(context)
        obj = context.active_object
        mode = self.worker if self.worker != "PREFS" else get_preferences(context).worker_mode
        try:
            self._check_busy()
            if obj.mode == "EDIT":
                bpy.ops.object.mode_set(mode="OBJECT")
            self._session = SolveSession(obj, self._n_frames(), mode)
            self._session.start(context.window_manager)
        except USER_ERRORS as exc:
            return fail(self, exc)
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.1, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def _redraw(self, context: bpy.types.Context) -> None:
        for window in context.window_manager.windows:
            for area in window.screen.areas:
                if area.type in {"VIEW_3D", "PROPERTIES"}:
                    area.tag_redraw()

    def _finish(self, context: bpy.types.Context, result: set[str]) -> set[str]:
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        if self._session is not None:
            self._session.end(wm)
        self._redraw(context)
        return result

    def modal(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        wm = context.window_manager
        assert self._session is not None
        if event.type == "ESC" or wm.cwf_job.cancel_requested:
            self._session.cancel()
            self.report({"WARNING"}, "Wrinkle solve cancelled; nothing was changed")
            return self._finish(context, {"CANCELLED"})
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        st = self._session.step(wm)
        self._redraw(context)
        if st == "running":
            return {"PASS_THROUGH"}
        if st == "done":
            try:
                self._session.apply()
            except USER_ERRORS as exc:
                self.report({"ERROR"}, str(exc))
                return self._finish(context, {"CANCELLED"})
            obj = bpy.data.objects.get(self._session.obj_name)
            if obj is not None and obj.cwf.preview_object is not None:
                from ..cwf_addon import preview

                preview.refresh_safely(obj, context.scene)
            self.report({"INFO"}, f"Wrinkle solve finished in {self._session.job.elapsed:.1f} s")
            return self._finish(context, {"FINISHED"})
        self.report({"ERROR"}, f"Wrinkle solve failed: {self._session.job.error}")
        return self._finish(context, {"CANCELLED"})

    def cancel(self, context: bpy.types.Context) -> None:
        # Blender calls this when the window closes or a file is loaded mid-solve.
        if self._session is not None:
            self._session.cancel()
        self._finish(context, {"CANCELLED"})


class CWF_OT_solve_cancel(bpy.types.Operator):
    """Stop the running wrinkle solve (the scene stays as it was before the solve)"""

    bl_idname = "cwf.solve_cancel"
    bl_label = "Cancel Wrinkle Solve"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if not RUNNER.busy:
            cls.poll_message_set("No wrinkle solve is running")
            return False
        return True

    def execute(self, context: bpy.types.Context) -> set[str]:
        context.window_manager.cwf_job.cancel_requested = True
        return {"FINISHED"}


CLASSES = (CWF_OT_solve, CWF_OT_solve_cancel)
