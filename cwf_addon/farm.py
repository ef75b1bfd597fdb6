"""The Blender side of farm and cluster work: prepare and finish chunked bakes and solves.

``pipeline.chunks`` does the bpy-free middle (a chunk, a keyframe pair: no .blend needed); this
module reads the object at the start and writes the result into the scene at the end:

- :func:`prepare_bake` checks the request as a bake does, snapshots the solved animation (and a
  deforming base's coarse positions) into a job folder beside the cache, allocates the cache;
- :func:`finish_bake` refuses when a frame is missing or damaged (naming the frames) or the
  object changed since the prepare, else renames the finished cache into place and installs the
  result object with its Mesh Cache through ``bake_scene.install_bake``, the install every bake
  uses;
- :func:`prepare_solve` / :func:`apply_solve` the same for the keyframe pairs of a solve;
- :func:`bake_on_cluster` / :func:`solve_on_cluster` do prepare, the pieces as Dask tasks
  (``pipeline.dask_engine``) and finish in one call (what ``--scheduler`` runs).

Main thread only.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import bpy
import numpy as np

from ..pipeline import cache_files, chunks, settings
from ..pipeline.bake_request import BakeRequest
from ..pipeline.errors import BakeError, BakeSettingError, SolveError, StaleDataError
from . import bake_files, bake_scene, bridge, state, workflow
from .bake_scene import BakeResult

__all__ = ["prepare_bake", "finish_bake", "finishing_bake", "bake_on_cluster", "prepare_solve", "apply_solve",
           "solve_on_cluster"]


def _object_named(name: str) -> bpy.types.Object:
    obj = bpy.data.objects.get(name)
    if obj is None:
        raise BakeError(f"the job is for object '{name}', which is not in this .blend")
    return obj


# --- bakes ----------------------------------------------------------------------------------------
def _farm_request(request: BakeRequest, what: str) -> None:
    if request.mode not in chunks.FARM_MODES:
        raise BakeSettingError(f"{what} writes {' or '.join(chunks.FARM_MODES)} only, got mode {request.mode!r}")


def prepare_bake(obj: bpy.types.Object, request: BakeRequest) -> chunks.BakeJob:
    """Prepare a chunked PC2 or MAPS bake of ``obj`` by ``request``; the job folder is
    ``<out>/<Name>-<owner key>.cwfbake``.

    The same checks as ``bake_scene.bake`` (``bake_scene.plan_bake``: solve present, current and
    not provisional unless ``request.allow_provisional``, output folder; a MAPS bake's UV map, its
    UVs and its sequence's owner); the job's ``job.json`` holds the request with its frames
    resolved, which every chunk and the finish read back.  A MAPS bake's inputs (the UV map, the
    tangent frames, a deforming base's per frame) are read here, once, into the job.
    """
    _farm_request(request, "a farm bake")
    plan = bake_scene.plan_bake(obj, request)
    target = plan.owned_file
    n_fine = chunks.fine_vertex_count(plan.source.V, plan.source.F, plan.request.levels)
    info = {"object": obj.name, "fingerprint": plan.source.fingerprint, "keyframes_digest": state.keyframes_digest(obj),
            "cache_id": plan.owner.cache_id}
    name = cache_files.cache_name(bpy.path.clean_name(obj.name) or "object", plan.owner, chunks.BAKE_SUFFIX)
    return chunks.prepare_bake(target.parent / name, plan.source, plan.request, target=target, n_verts=n_fine,
                               positions=plan.positions, info=info, maps=plan.maps, map_frames=plan.map_frames)


def _check_unchanged(obj: bpy.types.Object, meta: dict[str, Any], what: str) -> None:
    snap_fp = bridge.topology_fingerprint(obj.data)
    if meta.get("fingerprint") and snap_fp != meta["fingerprint"]:
        raise StaleDataError(f"the mesh of '{obj.name}' changed since the {what} was prepared: prepare it again")
    if state.keyframes_digest(obj) != meta.get("keyframes_digest"):
        raise StaleDataError(f"the keyframes of '{obj.name}' changed since the {what} was prepared: prepare it again")


def finish_bake(job_dir: str | os.PathLike[str], obj: bpy.types.Object | None = None) -> BakeResult:
    """Verify every frame of a prepared bake, move the cache into place, attach it, remove the job.

    ``obj`` defaults to the object the job was prepared for.  The result is installed by
    ``bake_scene.install_bake``, as a one-process bake's (the same object, record and Mesh Cache;
    the source's preview removed).  Raises :class:`BakeError` naming the missing or damaged frames
    (the scene and the job are left as they were, so the chunks can be re-run) or
    :class:`StaleDataError` when the object changed since the prepare.  :func:`finishing_bake`
    keeps the job until the .blend is saved.
    """
    job = chunks.BakeJob.open(job_dir)
    res, _ = _finish(job, obj, keep=False, defer=None)
    chunks.discard_bake(job)
    return res


@contextlib.contextmanager
def finishing_bake(job_dir: str | os.PathLike[str], obj: bpy.types.Object | None = None) -> Iterator[BakeResult]:
    """:func:`finish_bake` as a transaction: the block saves the .blend (``bake-finish``).

    Until the block ends without an exception the job stays whole: a cache the finish replaced is
    kept in the job folder and the previous bake's other files are not deleted.  Then the job and
    those files go.  On an exception the cache goes back into the job's staging file, a cache it
    replaced back to its place and a new owner record away, so the same command can simply run
    again (the open scene is not restored: the .blend on disk, unchanged, is what counts).
    """
    job = chunks.BakeJob.open(job_dir)
    stale: list[Path] = []
    res, plan = _finish(job, obj, keep=True, defer=stale)
    try:
        yield res
    except BaseException:
        chunks.unfinish_bake(job)
        plan.release()
        raise
    chunks.discard_bake(job)
    bake_files.delete(stale)


def _finish(
    job: chunks.BakeJob, obj: bpy.types.Object | None, *, keep: bool, defer: list[Path] | None
) -> tuple[BakeResult, bake_scene.BakePlan]:
    job.require("object", "fingerprint", "keyframes_digest", "cache_id")
    obj = obj or _object_named(job.meta["object"])
    _check_unchanged(obj, job.meta, "bake")
    checked = chunks.check_bake(job)  # before building anything
    if checked[0] or checked[1]:
        chunks.finish_bake(job, checked)  # raises, naming them
    source, positions = job.source()
    inputs = job.map_inputs()[0] if job.maps else None
    plan = bake_scene.plan_bake(obj, job.request, source=source, positions=positions, cache_id=job.meta["cache_id"],
                                target=job.target, maps=inputs, sample=False)
    plan.maps_staging = job.staging if job.maps else None
    res = bake_scene.install_bake(obj, plan, bake_scene.cached_frames(plan), defer=defer,
                                  commit=lambda: chunks.finish_bake(job, checked, keep=keep))
    res.info["chunked"] = True
    return res, plan


def bake_on_cluster(
    obj: bpy.types.Object,
    scheduler: str | Any,
    request: BakeRequest,
    *,
    progress: Callable[[int, int], None] | None = None,
    stats: Any = None,
    worker_wait: float | None = None,
    cancel: Callable[[], bool] | None = None,
) -> BakeResult:
    """Bake ``obj`` by ``request`` (PC2 or MAPS) with its frames computed by the Dask cluster at
    ``scheduler``, ``request.chunk_frames`` frames a task.

    The cache (maps) folder must be shared with the workers (they write their frames into it; a
    MAPS bake's workers need ``OpenEXR`` and ``pypng`` too: ``dask_engine.PIP_LINE``).
    ``progress(frames_done, n_frames)`` runs as chunks finish.  ``worker_wait``, ``cancel``: see
    ``dask_engine.run_tasks`` (a cluster without workers ends after ``worker_wait`` seconds).  On
    any failure the job and the staging cache are removed and the scene is unchanged.
    """
    from ..pipeline import dask_engine

    _farm_request(request, "a bake on a Dask cluster")
    if request.workers != 1:
        raise BakeSettingError(
            f"Workers (workers) must be 1 for a bake on a Dask cluster (each task is one process: give the cluster "
            f"more workers instead), got {request.workers}"
        )
    bake_scene.refuse_provisional(obj, request.allow_provisional)  # before connecting to anything
    if worker_wait is not None:
        settings.check("worker_wait", worker_wait)
    client = dask_engine.connect(scheduler)
    job = prepare_bake(obj, request)
    try:
        ranges = chunks.split_frames(job.frame_start, job.frame_end, job.request.chunk_frames)
        n = job.frame_end - job.frame_start + 1
        done = [0]

        def on_result(i: int, marker: dict) -> None:
            done[0] += ranges[i][1] - ranges[i][0] + 1
            if progress is not None:
                progress(done[0], n)

        dask_engine.run_tasks(client, "pipeline.chunks", "bake_chunk", [(str(job.path), a, b) for a, b in ranges],
                              what="bake chunk", on_result=on_result, stats=stats, error=BakeError,
                              worker_wait=worker_wait, cancel=cancel)
        return finish_bake(job.path, obj)
    except BaseException:
        if job.path.is_dir():
            chunks.discard_bake(job)
        raise
    finally:
        if client is not scheduler:
            client.close()


# --- solves ---------------------------------------------------------------------------------------
def _n_frames(obj: bpy.types.Object, n_frames: int | None) -> int:
    """The guide frames of a solve (``n_frames``, else the object's setting), checked."""
    return int(settings.check("guide_frames", obj.cwf.frames_per_segment if n_frames is None else n_frames))


def prepare_solve(obj: bpy.types.Object, job_dir: str | os.PathLike[str], *, n_frames: int | None = None) -> chunks.SolveJob:
    """Write the solve input of all keyframe pairs of ``obj`` into ``job_dir``."""
    snap = bridge.snapshot(obj)
    payload, kfs = workflow.build_payload(obj, snap, _n_frames(obj, n_frames))
    info = {"object": obj.name, "fingerprint": snap.fingerprint, "keyframes_digest": state.keyframes_digest(obj, kfs),
            "key_uids": [int(k.uid) for k in kfs], "deforming": "positions" in payload}
    return chunks.prepare_solve(job_dir, payload, info)


def _apply(obj: bpy.types.Object, meta: dict[str, Any], result: dict[str, np.ndarray]) -> state.Solution:
    snap = bridge.snapshot(obj)
    if snap.fingerprint != meta["fingerprint"]:
        raise StaleDataError(f"the mesh of '{obj.name}' changed since the solve was prepared: prepare it again")
    by_uid = {int(k.uid): k for k in obj.cwf.keyframes}
    if any(u not in by_uid for u in meta["key_uids"]):
        raise StaleDataError(f"a keyframe of '{obj.name}' was removed since the solve was prepared: prepare it again")
    kfs = [by_uid[u] for u in meta["key_uids"]]
    if state.keyframes_digest(obj, kfs) != meta["keyframes_digest"]:
        raise StaleDataError(f"the keyframes of '{obj.name}' changed since the solve was prepared: prepare it again")
    return workflow.apply_result(obj, snap, kfs, result, deforming=bool(meta["deforming"]))


def apply_solve(job_dir: str | os.PathLike[str], obj: bpy.types.Object | None = None) -> state.Solution:
    """Store the results of every pair of a prepared solve on its object.

    Raises :class:`SolveError` naming the pairs without a result, :class:`StaleDataError` when
    the mesh or the keyframes changed since the prepare (nothing is written then).
    """
    job = chunks.SolveJob.open(job_dir)
    job.require("object", "fingerprint", "keyframes_digest", "key_uids", "deforming")
    obj = obj or _object_named(job.meta["object"])
    return _apply(obj, job.meta, chunks.gather_solve(job))


def solve_on_cluster(
    obj: bpy.types.Object,
    scheduler: str | Any,
    *,
    n_frames: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    stats: Any = None,
    worker_wait: float | None = None,
    cancel: Callable[[], bool] | None = None,
) -> state.Solution:
    """Solve every keyframe pair of ``obj`` as one Dask task each and store the result.

    Tasks carry their pair's arrays (no shared folder needed); results are bit-identical to a
    one-process solve.  ``progress(pairs_done, n_pairs)`` as pairs finish; ``worker_wait``,
    ``cancel``: as :func:`bake_on_cluster`.
    """
    from ..pipeline import dask_engine

    n_frames = _n_frames(obj, n_frames)  # before connecting to anything
    if worker_wait is not None:
        settings.check("worker_wait", worker_wait)
    client = dask_engine.connect(scheduler)
    try:
        snap = bridge.snapshot(obj)
        payload, kfs = workflow.build_payload(obj, snap, n_frames)
        n = len(kfs) - 1
        meta = {"fingerprint": snap.fingerprint, "keyframes_digest": state.keyframes_digest(obj, kfs),
                "key_uids": [int(k.uid) for k in kfs], "deforming": "positions" in payload}
        done = [0]

        def on_result(i: int, _res: dict) -> None:
            done[0] += 1
            if progress is not None:
                progress(done[0], n)

        parts = dask_engine.run_tasks(client, "pipeline.chunks", "solve_arrays",
                                      [(chunks.pair_payload(payload, k),) for k in range(n)], what="keyframe pair",
                                      on_result=on_result, stats=stats, error=SolveError, worker_wait=worker_wait,
                                      cancel=cancel)
        result = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
        return _apply(obj, meta, result)
    finally:
        if client is not scheduler:
            client.close()


def job_folder_for_solve(obj: bpy.types.Object, job: str | None) -> Path:
    """``job`` or ``<folder of the .blend>/<Name>.cwfsolve``."""
    if job:
        return Path(bpy.path.abspath(job) if job.startswith("//") else job).expanduser().resolve()
    if not bpy.data.filepath:
        raise SolveError("this .blend was never saved: give the solve job folder with --job")
    return Path(bpy.data.filepath).resolve().parent / f"{bpy.path.clean_name(obj.name)}{chunks.SOLVE_SUFFIX}"
