"""Solve: interpolate every consecutive keyframe pair.

Interactive (``invoke``): a worker process or thread (add-on preference) computes; the modal
runner (``_jobs``) polls it at every timer tick, shows the progress in the status bar and the
Solve panel, and Esc or Cancel stops the worker and leaves the scene unchanged.  Background /
scripted (``execute``, and ``invoke`` under ``bpy.app.background``): blocks and prints progress.

Provisional results (interactive only): the worker reports the best result so far of the pair it
solves (its first guess at once, then after each coarse time level and at most once a second
while Newton iterates; ``solver.interpolate``).  On the main thread :class:`SolveSession` stores
each one on the object as its solve, flagged provisional (``state``: the bake refuses it unless
asked; the panel and the status bar say so), and rebuilds the preview with it: the first at
once, then at most one per :data:`PROVISIONAL_APPLY_INTERVAL` (a preview rebuild costs the UI
a few tenths of a second on a big mesh).  Pairs not reached yet show a linear blend of their
keyframes, pairs done their final frames.  The final result replaces it and clears the flag;
a cancelled or failed solve puts back the solve stored before it (or none) and its preview.

:class:`SolveSession` is the modal task without the operator, so tests can drive it headless;
:class:`SolveProgress` turns the solver's reports into a bar that moves steadily.
"""

from __future__ import annotations

import math
import sys
import time

import bpy
import numpy as np
from bpy.props import EnumProperty, IntProperty

from ..cwf_addon import api, bridge, state, workflow
from ..cwf_addon.preferences import get_preferences
from ..pipeline.solve_jobs import RUNNER, Job, JobBusyError, Progress
from ..solver.deforming import lerp_in_time
from ..solver.interpolate import COARSEST_GLOBAL, COARSEST_LOCAL, GRAD_TOL, time_levels
from . import _jobs
from ._common import USER_ERRORS, fail, poll_mesh

EXPECTED_ITERS = api.EXPECTED_ITERS
#: seconds between two provisional results applied to the object (and its preview rebuilt)
PROVISIONAL_APPLY_INTERVAL = 1.0


class SolveProgress:
    """A steady progress estimate from the solver's reports ``(pair, iteration, |grad|)``.

    The solver runs each pair coarse-to-fine in time (``solver.interpolate.time_levels``), each
    level a Newton solve that ends when ``|grad|`` reaches ~1e-6.  Counting iterations against a
    fixed guess (the old bar) stopped at 57% when a solve converged early; here a level's share
    of the pair is its number of frames (its cost), and inside a level the estimate is
    ``it / (it + remaining)`` with the remaining iterations guessed from ``|grad|``: Newton needs
    about two steps per decade to the tolerance, so the bar nears the level's end as the
    gradient falls.  A new level shows as the gradient jumping up from below 1e-2 (each level
    but the last stops there).  The fraction never decreases and stays below 1 until the end.
    """

    def __init__(self, n_frames: int, local: list[bool]) -> None:
        self.weights = []
        for is_local in local:
            lv = time_levels(int(n_frames), COARSEST_LOCAL if is_local else COARSEST_GLOBAL)
            tot = float(sum(lv))
            self.weights.append([f / tot for f in lv])
        self.seg = 0
        self.level = 0
        self.it0 = 0  # iteration count at the start of the current level
        self.last_g = math.inf
        self.fraction = 0.0

    def update(self, seg: int, it: int, gnorm: float) -> float:
        n_seg = len(self.weights)
        if seg != self.seg:
            self.seg, self.level, self.it0, self.last_g = seg, 0, 0, math.inf
        w = self.weights[min(seg, n_seg - 1)]
        g = gnorm if gnorm == gnorm else math.inf
        if self.last_g < 1e-2 and g > 100 * self.last_g and self.level < len(w) - 1:
            self.level += 1  # converged on a coarse level; the next one starts further away
            self.it0 = it - 1
        self.last_g = g
        k = max(it - self.it0, 0)
        remaining = 2.0 * max(math.log10(max(g, GRAD_TOL) / GRAD_TOL), 0.0) + 1.0
        within = k / (k + remaining)
        done_levels = sum(w[: self.level])
        est = (seg + done_levels + w[self.level] * within) / n_seg
        self.fraction = max(self.fraction, min(est, 0.99))
        return self.fraction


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
        self.estimate = SolveProgress(job.n_frames, [bool(h) for h in self.payload["has_flag"]])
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
        self.job = RUNNER.start(self.payload, mode=self.mode, expected_iters=EXPECTED_ITERS,
                                provisional=self.provisional)
        job_on_progress = self.job._on_progress

        def on_progress(msg: dict) -> None:  # every report, not only the last before a poll: levels show
            job_on_progress(msg)
            self.fraction = self.estimate.update(int(msg["seg"]), int(msg["it"]), float(msg["gnorm"]))
            self.trace.append(self.fraction)

        self.job._on_progress = on_progress
        if wm is not None:
            j = wm.cwf_job
            j.running, j.progress, j.iteration, j.gnorm, j.energy = True, 0.0, 0, 0.0, 0.0
            j.segment, j.n_segments, j.object_name = 0, len(self.kfs) - 1, self.obj_name
            j.cancel_requested, j.message, j.label = False, self.message, self.label
            j.provisional = 0
        return self.job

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
        if obj.cwf.preview_object is not None and obj.cwf.preview_mode == "TIMELINE":
            from ..cwf_addon import preview

            preview.refresh_safely(obj, bpy.context.scene)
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
            from ..cwf_addon import preview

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
            from ..cwf_addon import preview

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


def print_progress(p: Progress) -> None:
    """One line per Newton iteration on stdout (background solves; the CLI's unless --quiet)."""
    sys.stdout.write(
        f"CWF solve: pair {p.seg + 1}/{p.n_seg} iteration {p.iteration} energy {p.energy:.6g} "
        f"|grad| {p.gnorm:.3e} ({100 * p.fraction:.0f}%)\n"
    )
    sys.stdout.flush()


class CWF_OT_solve(_jobs.ModalJob, bpy.types.Operator):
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
        if not poll_mesh(cls, context):
            return False
        if len(context.active_object.cwf.keyframes) < 2:
            cls.poll_message_set("A solve needs at least two keyframes: generate wrinkles and add an edited keyframe")
            return False
        return True

    def _n_frames(self) -> int | None:
        return self.frames or None  # None: the object's setting

    def _check_busy(self) -> None:
        if RUNNER.busy or _jobs.busy():
            raise JobBusyError("A wrinkle solve or bake is already running: wait for it or cancel it first")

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
            task = _SolveTask(obj, self._n_frames(), mode)
        except USER_ERRORS as exc:
            return fail(self, exc)
        return self.start_job(context, task)


class _SolveTask:
    """:class:`SolveSession` as a ``_jobs.Task``: on a deforming base its guide frames are first
    sampled a few per timer tick (``_jobs.SliceSampler``), then the worker solves; cleans the
    worker's files when it ends."""

    label = SolveSession.label
    SAMPLE_SHARE = 0.1  # share of the bar for sampling a deforming base

    def __init__(self, obj: bpy.types.Object, n_frames: int | None, mode: str) -> None:
        self.obj_name, self.n_frames, self.mode = obj.name, n_frames, mode
        self.s: SolveSession | None = None
        self.sampler = None
        self.error = ""
        if obj.cwf.deforming:
            self.n_frames, times = api.solve_sample_times(obj, n_frames)
            self.sampler = _jobs.SliceSampler(obj.name, times)
        else:
            self._start(obj, None)

    def _start(self, obj: bpy.types.Object, sampled) -> None:
        self.s = SolveSession(obj, self.n_frames, self.mode, sampled=sampled, provisional=True)
        self.s.start(bpy.context.window_manager)

    @property
    def provisional(self) -> int:
        """Provisional results applied to the object so far (``_jobs`` shows it)."""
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

    def step(self) -> str:
        if self.s is None:
            try:
                if self.sampler.step():
                    obj = bpy.data.objects.get(self.obj_name)
                    if obj is None:
                        raise state.StaleDataError(f"Object '{self.obj_name}' was removed during the solve")
                    self._start(obj, self.sampler.positions)
            except USER_ERRORS as exc:
                self.error = str(exc)
                return "error"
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


CLASSES = (CWF_OT_solve,)
