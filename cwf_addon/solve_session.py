"""One solve of an object, on the main thread: what the UI's modal solve runs (Blender data layer).

A worker process or thread (``pipeline.solve_jobs``) computes; :class:`SolveSession` starts it,
turns its reports into a steady bar (``pipeline.solve_progress.SolveProgress``, fed by the job's
progress listener, ``Job.add_listener``), and writes the result into the object on the main
thread, refusing it if the mesh or its keyframes changed meanwhile.  :class:`SolveTask` is the
session as a ``cwf_addon.jobs.Task`` for the modal runner (``operators.modal.ModalJob``): on a
deforming base its guide frames are first sampled a few per timer tick
(``deform.SliceSampler``).  Tests drive both headless, without a window.

Provisional results (``provisional=True``, the UI's solve): the worker reports the best result so
far of the pair it solves (its first guess at once, then after each coarse time level and at most
once a second while Newton iterates; ``solver.interpolate``).  The session stores each one on the
object as its solve, flagged provisional (``state``: the bake refuses it unless asked; the panel
and the status bar say so), and rebuilds the preview with it: the first at once, then at most one
per :data:`PROVISIONAL_APPLY_INTERVAL` (a preview rebuild costs the UI a few tenths of a second
on a big mesh).  Pairs not reached yet show a linear blend of their keyframes, pairs done their
final frames.  The final result replaces it and clears the flag; a cancelled or failed solve
puts back the solve stored before it (or none) and its preview.
"""

from __future__ import annotations

import math
import time

import bpy
import numpy as np

from ..pipeline.errors import CWFError
from ..pipeline.solve_jobs import RUNNER, Job, Progress, pairs_at_once
from ..pipeline.solve_progress import SolveProgress
from ..solver.deforming import lerp_in_time
from . import api, bridge, preview, state, workflow
from .deform import SliceSampler

__all__ = ["SolveSession", "SolveTask", "PROVISIONAL_APPLY_INTERVAL"]

#: seconds between two provisional results applied to the object (and its preview rebuilt)
PROVISIONAL_APPLY_INTERVAL = 1.0


class SolveSession:
    """One solve of ``obj``: ``start()``, then ``step()`` until it returns not 'running'.

    ``provisional``: apply the worker's provisional results to the object while it runs (see
    the module doc); :attr:`provisional_applied` counts them, :attr:`t_first_provisional` is the
    ``time.perf_counter()`` when the first one was applied."""

    label = "Wrinkle solve"

    def __init__(self, obj: bpy.types.Object, n_frames: int | None, mode: str, sampled=None, *,
                 provisional: bool = False) -> None:
        self.obj_name = obj.name
        self.mode = mode
        job = api.prepare_solve(obj, n_frames, sampled=sampled)
        self.snap, self.payload, self.kfs = job.snap, job.payload, job.keyframes
        self.kf_uids = [k.uid for k in self.kfs]
        self.digest = state.keyframes_digest(obj, self.kfs)
        self.job: Job | None = None
        self.estimate = SolveProgress(job.n_frames, [bool(h) for h in self.payload["has_flag"]],
                                      concurrent=pairs_at_once(self.payload, mode))
        self.fraction = 0.0
        self.message = "Starting solver"
        self.error = ""
        self.trace: list[float] = []  # the estimate after each solver report
        self.provisional = provisional
        # the last complete solve, put back if this one is cancelled or fails after writing
        # provisional results over it
        self.stash = state.stash_solution(obj)
        self._pairs: list[dict | None] = [None] * (len(self.kfs) - 1)  # newest provisional per pair
        self._fresh = False  # a provisional result arrived that is not applied yet
        self.provisional_applied = 0
        self.previews_rebuilt = 0  # preview rebuilds with a provisional result (the viewport redraws)
        self.t_first_provisional: float | None = None
        self._t_applied = -math.inf

    def start(self, wm: bpy.types.WindowManager | None = None) -> Job:
        self.job = RUNNER.start(self.payload, mode=self.mode, expected_iters=api.EXPECTED_ITERS,
                                provisional=self.provisional)
        self.job.add_listener(self._on_report)  # every report, not only the last before a poll: levels show
        if wm is not None:
            j = wm.cwf_job
            j.running, j.progress, j.iteration, j.gnorm, j.energy = True, 0.0, 0, 0.0, 0.0
            j.segment, j.n_segments, j.object_name = 0, len(self.kfs) - 1, self.obj_name
            j.cancel_requested, j.message, j.label = False, self.message, self.label
            j.provisional = 0
        return self.job

    def _on_report(self, p: Progress) -> None:
        self.fraction = self.estimate.update(p.seg, p.iteration, p.gnorm)
        self.trace.append(self.fraction)

    def step(self, wm: bpy.types.WindowManager | None = None) -> str:
        assert self.job is not None
        st = self.job.poll()
        p = self.job.progress
        if p.lines > 0:
            self.message = f"Pair {p.seg + 1} of {max(p.n_seg, 1)}, step {p.iteration}"
        if st == "done":
            self.fraction = 1.0
        elif st == "running" and self.provisional:
            self._take_provisional()
            preview.apply_pending()  # a finished background preview refresh (also where no timer runs)
        self.error = self.job.error
        if wm is not None:
            j = wm.cwf_job
            j.progress, j.iteration, j.segment, j.message = self.fraction, p.iteration, p.seg, self.message
            j.gnorm = p.gnorm if p.gnorm == p.gnorm else 0.0
            j.energy = p.energy if p.energy == p.energy else 0.0
        return st

    def _take_provisional(self) -> None:
        """Keep the newest provisional result of each pair; apply them when due (main thread)."""
        assert self.job is not None
        for msg in self.job.take_provisional():
            self._pairs[int(msg["seg"])] = msg
            self._fresh = True
        now = time.perf_counter()
        if self._fresh and (self.provisional_applied == 0 or now - self._t_applied >= PROVISIONAL_APPLY_INTERVAL):
            self.apply_provisional()

    def provisional_result(self) -> dict:
        """The whole solve as it stands (``workflow.apply_result``'s ``result``): each pair's newest
        provisional frames, or a linear blend of its keyframes for a pair not reached yet."""
        n = int(self.payload["n_frames"])
        t = np.linspace(0.0, 1.0, n)
        z, om, ts = [], [], []
        for s, msg in enumerate(self._pairs):
            if msg is not None:
                z.append(np.asarray(msg["z"]))
                om.append(np.asarray(msg["omega"]))
                ts.append(np.asarray(msg["times"], dtype=np.float64))
                continue
            ends = np.array([0.0, 1.0])
            z.append(lerp_in_time(ends, self.payload["z"][s:s + 2], t))
            om.append(lerp_in_time(ends, self.payload["omega"][s:s + 2], t))
            ts.append(t)
        return {"z": np.stack(z), "omega": np.stack(om), "times": np.stack(ts)}

    def apply_provisional(self) -> bool:
        """Store the provisional solve on the object and rebuild its preview (main thread).
        Skipped (False) when the object or its keyframes changed: the final apply reports it."""
        self._fresh = False
        obj = bpy.data.objects.get(self.obj_name)
        if obj is None or obj.mode != "OBJECT":  # attribute and ID-property writes need Object Mode
            return False
        try:
            snap, kfs = self._check_unchanged(obj)
        except state.StaleDataError:
            return False
        workflow.apply_result(obj, snap, kfs, self.provisional_result(), deforming="positions" in self.payload,
                              provisional=True)
        # the preview follows if there is one showing the timeline (as after a solve; an Edit
        # preview shows the keyframe being edited, not the solve)
        # (computed in a worker thread, written by a timer: a few ms of main-thread work per
        # result instead of a whole rebuild)
        if obj.cwf.preview_object is not None and obj.cwf.preview_mode == "TIMELINE":
            if preview.refresh_in_background(obj, bpy.context.scene):
                self.previews_rebuilt += 1
        self.provisional_applied += 1
        self._t_applied = time.perf_counter()
        if self.t_first_provisional is None:
            self.t_first_provisional = self._t_applied
        return True

    def restore(self) -> None:
        """Put back the solve stored before this one (or none) and its preview, if provisional
        results were written over it (cancel, worker failure, a result that no longer fits)."""
        if not self.provisional_applied:
            return
        obj = bpy.data.objects.get(self.obj_name)
        # only where our provisional data still is (not after a file load or an undo past it)
        if obj is None or not state.is_provisional(obj):
            return
        state.restore_solution(obj, self.stash)
        if obj.cwf.preview_object is not None:
            preview.refresh_safely(obj, bpy.context.scene)

    def finish(self) -> str:
        """Apply the result (main thread) and refresh the preview once with it."""
        try:
            self.apply()
        except BaseException:
            self.restore()  # no provisional data left as if it were a result
            raise
        obj = bpy.data.objects.get(self.obj_name)
        if obj is not None and obj.cwf.preview_object is not None:
            preview.refresh_safely(obj, bpy.context.scene)
        assert self.job is not None
        return f"Wrinkle solve finished in {self.job.elapsed:.1f} s"

    def apply(self) -> state.Solution:
        """Write the result (main thread).  Refuses if the object changed during the solve."""
        obj = bpy.data.objects.get(self.obj_name)
        if obj is None:
            raise state.StaleDataError(f"Object '{self.obj_name}' was removed during the solve")
        snap, kfs = self._check_unchanged(obj)
        assert self.job is not None
        return workflow.apply_result(obj, snap, kfs, self.job.result(), deforming="positions" in self.payload)

    def _check_unchanged(self, obj: bpy.types.Object) -> tuple[bridge.MeshSnapshot, list]:
        """The object's snapshot and the solved keyframes, if neither changed since the start."""
        snap = bridge.snapshot(obj)
        kfs = self._current_kfs(obj)
        if snap.fingerprint != self.snap.fingerprint or state.keyframes_digest(obj, kfs) != self.digest:
            raise state.StaleDataError("The mesh or its keyframes changed during the solve: result discarded, solve again")
        return snap, kfs

    def _current_kfs(self, obj: bpy.types.Object) -> list:
        by_uid = {k.uid: k for k in obj.cwf.keyframes}
        if any(u not in by_uid for u in self.kf_uids):
            raise state.StaleDataError("A keyframe was removed during the solve: result discarded")
        return [by_uid[u] for u in self.kf_uids]

    def cancel(self) -> None:
        """Stop the worker and put back the last complete solve (see :meth:`restore`)."""
        if self.job is not None:
            self.job.cancel()
            self.job.cleanup()
        self.restore()

    def end(self, wm: bpy.types.WindowManager | None = None) -> None:
        if self.job is not None:
            self.job.cleanup()
        if wm is not None:
            wm.cwf_job.running = False


class SolveTask:
    """:class:`SolveSession` as a ``jobs.Task``: on a deforming base its guide frames are first
    sampled a few per timer tick (``deform.SliceSampler``), then the worker solves; cleans the
    worker's files when it ends.

    The solve is prepared (and its input checked) when the task is made, but its worker starts
    at the first :meth:`step`, once the modal runner has registered the task as the running job:
    a worker started before would be a running solve the registration itself refuses (every
    solve of a mesh that does not deform was refused that way, "a wrinkle solve is already
    running")."""

    label = SolveSession.label
    SAMPLE_SHARE = 0.1  # share of the bar for sampling a deforming base

    def __init__(self, obj: bpy.types.Object, n_frames: int | None, mode: str) -> None:
        self.obj_name, self.n_frames, self.mode = obj.name, n_frames, mode
        self.s: SolveSession | None = None
        self.sampler = None
        self.error = ""
        if obj.cwf.deforming:
            self.n_frames, times = api.solve_sample_times(obj, n_frames)
            self.sampler = SliceSampler(obj.name, times)
        else:
            self.s = SolveSession(obj, self.n_frames, self.mode, provisional=True)  # its worker: at step()

    def _start(self, obj: bpy.types.Object, sampled) -> None:
        self.s = SolveSession(obj, self.n_frames, self.mode, sampled=sampled, provisional=True)
        self.s.start(bpy.context.window_manager)

    @property
    def provisional(self) -> int:
        """Provisional results applied to the object so far (the modal runner shows it)."""
        return 0 if self.s is None else self.s.provisional_applied

    @property
    def _share(self) -> float:
        return self.SAMPLE_SHARE if self.sampler is not None else 0.0

    @property
    def fraction(self) -> float:
        if self.s is None:
            return self._share * self.sampler.fraction
        return self._share + (1.0 - self._share) * self.s.fraction

    @property
    def message(self) -> str:
        if self.s is None:
            return f"Sampling the moving base: {self.sampler.n} of {self.sampler.times.size} frames"
        return self.s.message

    def poll_progress(self) -> None:
        """Take the worker's reports that arrived since the last step (the bar's estimate), nothing
        else: the modal runner calls it before a cancel, so the bar shows the last value."""
        if self.s is not None and self.s.job is not None:
            self.s.job.poll()

    def step(self) -> str:
        if self.s is None:
            try:
                if self.sampler.step():
                    obj = bpy.data.objects.get(self.obj_name)
                    if obj is None:
                        raise state.StaleDataError(f"Object '{self.obj_name}' was removed during the solve")
                    self._start(obj, self.sampler.positions)
            except CWFError as exc:
                self.error = str(exc)
                return "error"
            return "running"
        if self.s.job is None:  # registered by now: start the worker
            self.s.start(bpy.context.window_manager)
            return "running"
        st = self.s.step(bpy.context.window_manager)
        self.error = self.s.error
        if st not in ("running", "done"):
            self.s.restore()  # a failed worker: the last complete solve is the result again
            self.s.end()
        return st

    def finish(self) -> str:
        assert self.s is not None
        try:
            return self.s.finish()
        finally:
            self.s.end()

    def cancel(self) -> None:
        if self.s is not None:
            self.s.cancel()
            self.s.end()
