"""The UI's background bake as a ``jobs.Task`` (main thread; the frames in a worker process).

:class:`BakeTask` samples a deforming base on the main thread a few frames per timer tick, a
worker process upsamples and writes the frames (``pipeline.bake_process``: arrays and files only,
the same core as ``bake_scene.compute_frames``; a thread would share the interpreter lock with the
UI), and :meth:`BakeTask.finish` installs the result on the main thread.  The modal runner
(``operators.modal``) drives it; cancel leaves the scene and the files as they were.  A MAPS bake
of a deforming base also reads the base's tangent frames per frame on the main thread, a few a
tick, before the worker stages the maps; the install swaps them in.
"""

from __future__ import annotations

import time

import bpy
import numpy as np

from ..pipeline.bake_process import BakeProcess, MapsWork
from ..pipeline.bake_request import BakeRequest
from ..pipeline.errors import CWFError
from ..pipeline.fine_positions import BakeFrames
from . import api, bake_scene, deform
from .deform import SliceSampler
from .modes import object_mode, select_only

SAMPLE_SHARE = 0.2  # share of the bar for sampling a deforming base
SLICE_SECONDS = 0.05  # main-thread work per timer tick (the timer runs every 0.1 s)


class BakeTask:
    """One bake of ``obj`` as a ``jobs.Task`` (see the module doc): the request (or the settings
    of ``api.plan_bake``) planned, a deforming base sampled, the frames computed by a
    ``pipeline.bake_process.BakeProcess``, the result installed by ``bake_scene.install_bake``."""

    label = "Wrinkle bake"

    def __init__(self, obj: bpy.types.Object, request: BakeRequest | None = None, **values) -> None:
        self.obj_name = obj.name
        self.plan = api.plan_bake(obj, request, **values)
        self.plan.staged = True
        self.times = self.plan.timeline.scene_frames.astype(np.float64)
        self.sampler = SliceSampler(obj.name, self.times)
        self.share = SAMPLE_SHARE if self.plan.needs_positions else 0.0
        self.fraction = 0.0
        self.message = "Sampling the moving base" if self.share else "Upsampling frames"
        self.error = ""
        self._proc: BakeProcess | None = None  # once the frames are being computed
        self._fine: BakeFrames | None = None
        self.t0 = time.perf_counter()

    def _obj(self) -> bpy.types.Object:
        obj = bpy.data.objects.get(self.obj_name)
        if obj is None:
            raise bake_scene.BakeError(f"Object '{self.obj_name}' was removed during the bake")
        return obj

    def _sample_slice(self) -> None:
        done = self.sampler.step()
        frames = 2 if self.plan.needs_map_frames else 1  # a moving base's normal map: its tangent frames too
        self.fraction = self.share * self.sampler.fraction / frames
        self.message = f"Sampling the moving base: frame {self.sampler.n} of {self.times.size}"
        if done:
            obj = self._obj()
            deform.check_motion(obj, self.times, self.sampler.positions)
            self.plan.set_positions(obj, self.sampler.positions)

    def _map_frames_slice(self) -> None:
        """A deforming base's tangent frames (main thread, ``calc_tangents``), a few frames a tick."""
        t = time.perf_counter()
        while self.plan.needs_map_frames and time.perf_counter() - t < SLICE_SECONDS:
            self.plan.add_map_frames(self._obj(), 1)
        n = len(self.plan.map_frames or [])
        self.fraction = self.share * (0.5 + 0.5 * n / self.times.size)
        self.message = f"Tangent frames of the moving base: frame {n} of {self.times.size}"

    def _maps_work(self) -> MapsWork | None:
        plan = self.plan
        if plan.maps is None:
            return None
        return MapsWork(plan.maps, plan.maps_folder, plan.map_staging, plan.map_frames)

    def step(self) -> str:
        plan = self.plan
        try:
            if self._proc is None:
                if plan.needs_positions:
                    self._sample_slice()
                    return "running"
                if plan.needs_map_frames:
                    self._map_frames_slice()
                    return "running"
                self._proc = BakeProcess.start(plan.request, plan.timeline, plan.source.V, plan.source.F,
                                               plan.positions, plan.pc2_write_path, self._maps_work())
        except CWFError as exc:
            self.error = str(exc)
            return "error"
        n = plan.timeline.n_frames
        done = self._proc.done
        self.fraction = max(self.fraction, self.share + (1.0 - self.share) * 0.99 * done / n)
        self.message = f"Frame {done} of {n}"
        st = self._proc.poll()
        if st == "running":
            return "running"
        if st == "error":
            self.error = self._proc.error
            self._proc.cleanup()
            return "error"
        self._fine = self._proc.result()
        self._proc.cleanup()
        self.fraction = 1.0
        return "done"

    def finish(self) -> str:
        obj = self._obj()
        assert self._fine is not None
        with object_mode(obj):  # the user may have entered Edit Mode during the bake
            res = bake_scene.install_bake(obj, self.plan, self._fine)
        select_only(bpy.context, res.object)
        return bake_report(res, time.perf_counter() - self.t0)

    def cancel(self) -> None:
        if self._proc is not None:
            self._proc.cancel()  # also removes a killed child's temporary file
            self._proc.cleanup()
        self.plan.discard()


def bake_report(res: bake_scene.BakeResult, seconds: float) -> str:
    """The one-line report of a finished bake."""
    if res.mode == "MAPS":
        rec = res.object.cwf_bake
        return (f"Baked {res.n_frames} frames of {rec.baked_resolution} x {rec.baked_resolution} wrinkle maps "
                f"({rec.baked_maps.replace(',', ', ')}) of '{res.object.name}' to {res.files[-1]} in {seconds:.1f} s")
    line = f"Baked {res.n_frames} frames x {res.n_vertices:,} vertices to '{res.object.name}' in {seconds:.1f} s"
    kept = res.info.get("kept_modifiers") or []
    if kept:  # the source's modifiers CWF does not replace (Mirror, Array, ...), copied above the bake
        line += f", with {', '.join(kept)} kept on it"
    warnings = res.info.get("warnings") or []
    return line + "".join(f"; warning: {w}" for w in warnings)
