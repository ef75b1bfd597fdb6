"""The Blender side of farm and cluster work: prepare and finish chunked bakes and solves.

``pipeline.chunks`` does the bpy-free middle (a chunk, a keyframe pair: no .blend needed); this
module reads the object at the start and writes the result into the scene at the end:

- :func:`prepare_bake` checks the request as a bake does, snapshots the solved animation (and a
  deforming base's coarse positions) into a job folder beside the cache, allocates the cache;
- :func:`finish_bake` refuses when a frame is missing or damaged (naming the frames) or the
  object changed since the prepare, else renames the finished cache into place and installs the
  result object with its Mesh Cache, exactly as ``bake_scene.bake`` does;
- :func:`prepare_solve` / :func:`apply_solve` the same for the keyframe pairs of a solve;
- :func:`bake_on_cluster` / :func:`solve_on_cluster` do prepare, the pieces as Dask tasks
  (``pipeline.dask_engine``) and finish in one call (what ``--scheduler`` runs).

Main thread only.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import bpy
import numpy as np

from ..pipeline import chunks, settings
from ..pipeline.errors import BakeError, SolveError, StaleDataError
from ..pipeline.fine_positions import fine_rest
from ..pipeline.settings import default
from ..pipeline.timeline import Timeline
from . import bake_scene, bridge, state, workflow
from .bake_scene import BakeResult
from .bake_writers import new_mesh

__all__ = ["prepare_bake", "finish_bake", "bake_on_cluster", "prepare_solve", "apply_solve", "solve_on_cluster",
           "DEFAULT_CHUNK_FRAMES"]

#: frames per Dask task: small enough that a lost worker costs little and two workers share the
#: end of the range, large enough that the per-task overhead (~10 ms) stays under 1% of a chunk
DEFAULT_CHUNK_FRAMES = int(default("chunk_frames"))


def _object_named(name: str) -> bpy.types.Object:
    obj = bpy.data.objects.get(name)
    if obj is None:
        raise BakeError(f"the job is for object '{name}', which is not in this .blend")
    return obj


# --- bakes ----------------------------------------------------------------------------------------
def prepare_bake(
    obj: bpy.types.Object,
    *,
    levels: int = 2,
    frames: tuple[int, int] | None = None,
    out: str = "//cwf_cache",
    scale: float = 1.0,
    offset_only: bool | None = None,
    allow_provisional: bool = False,
) -> chunks.BakeJob:
    """Prepare a chunked PC2 bake of ``obj``; the job folder is ``<out>/<Name>.cwfbake``.

    Same checks as ``bake_scene.bake`` (mode, levels, solve present, current and not provisional
    unless ``allow_provisional``, output folder).
    """
    bake_scene._check_request(obj, "PC2", levels)
    scale = settings.check("scale", scale)
    source = bake_scene.load_solved(obj, allow_provisional=allow_provisional)
    source.check(obj.name)
    first, last = source.frame_range if frames is None else (int(frames[0]), int(frames[1]))
    timeline = Timeline(list(source.segments), first, last)
    if offset_only is None:
        offset_only = bool(obj.cwf_bake.offset_only)
    positions = bake_scene._base_positions(obj, source, timeline, None)
    target, _ = bake_scene._pc2_target(obj, out)
    n_fine = chunks.fine_vertex_count(source.V, source.F, levels)
    info = {"object": obj.name, "fingerprint": source.fingerprint, "keyframes_digest": state.keyframes_digest(obj)}
    return chunks.prepare_bake(
        target.parent / f"{target.stem}{chunks.BAKE_SUFFIX}", source, target=target, frames=(first, last),
        levels=int(levels), n_verts=n_fine, scale=float(scale), offset_only=bool(offset_only), positions=positions,
        info=info,
    )


def _check_unchanged(obj: bpy.types.Object, meta: dict[str, Any], what: str) -> None:
    snap_fp = bridge.topology_fingerprint(obj.data)
    if meta.get("fingerprint") and snap_fp != meta["fingerprint"]:
        raise StaleDataError(f"the mesh of '{obj.name}' changed since the {what} was prepared: prepare it again")
    if state.keyframes_digest(obj) != meta.get("keyframes_digest"):
        raise StaleDataError(f"the keyframes of '{obj.name}' changed since the {what} was prepared: prepare it again")


def finish_bake(
    job_dir: str | os.PathLike[str], obj: bpy.types.Object | None = None, *, hide_source: bool = True,
) -> BakeResult:
    """Verify every frame of a prepared bake, move the cache into place and attach it.

    ``obj`` defaults to the object the job was prepared for.  Raises :class:`BakeError` naming
    the missing or damaged frames (the scene and the job are left as they were, so the chunks
    can be re-run) or :class:`StaleDataError` when the object changed since the prepare.
    """
    t0 = time.perf_counter()
    job = chunks.BakeJob.open(job_dir)
    obj = obj or _object_named(job.meta["object"])
    _check_unchanged(obj, job.meta, "bake")
    bake_scene._check_request(obj, "PC2", job.meta["levels"])
    checked = chunks.check_bake(job)  # before building anything
    if checked[0] or checked[1]:
        chunks.finish_bake(job, checked)  # raises, naming them
    source, _ = job.source()
    from ..solver.upsample import Upsampler

    up = Upsampler(source.V, source.F, int(job.meta["levels"]))
    timeline = Timeline(list(source.segments), job.frame_start, job.frame_end)
    rest = fine_rest(up, timeline)
    name = f"{obj.name}{bake_scene.RESULT_SUFFIX}"
    me = new_mesh(name, rest, up.faces)
    result = bpy.data.objects.new(name, me)
    try:
        target = chunks.finish_bake(job, checked)
    except BaseException:
        bake_scene._remove_new(result, me, None)
        raise
    stored = bake_scene._stored_path(target)
    if bake_scene.find_result(obj) is not None or obj.cwf_bake.baked_files:
        bake_scene.remove_bake(obj, keep_files=[target])
    bake_scene._install(obj, result, name)
    bake_scene._add_mesh_cache(result, stored, job.frame_start, bool(job.meta["offset_only"]))
    bake_scene._record(obj, result, "PC2", timeline, int(job.meta["levels"]), up.n_vertices, [stored], None, hide_source)
    chunks.discard_bake(job)
    t1 = time.perf_counter()
    return BakeResult(result, "PC2", job.frame_start, job.frame_end, int(up.n_vertices), [stored], t1 - t0,
                      {"total_s": t1 - t0, "chunked": True})


def bake_on_cluster(
    obj: bpy.types.Object,
    scheduler: str | Any,
    *,
    levels: int = 2,
    frames: tuple[int, int] | None = None,
    out: str = "//cwf_cache",
    scale: float = 1.0,
    hide_source: bool = True,
    offset_only: bool | None = None,
    chunk_frames: int = DEFAULT_CHUNK_FRAMES,
    progress: Callable[[int, int], None] | None = None,
    stats: Any = None,
    allow_provisional: bool = False,
) -> BakeResult:
    """Bake ``obj`` as PC2 with its frames computed by the Dask cluster at ``scheduler``.

    The cache folder must be shared with the workers (they write their frames into it).
    ``progress(frames_done, n_frames)`` runs as chunks finish.  On any failure the job and the
    staging cache are removed and the scene is unchanged.
    """
    from ..pipeline import dask_engine

    chunk_frames = settings.check("chunk_frames", chunk_frames)
    bake_scene.refuse_provisional(obj, allow_provisional)  # before connecting to anything
    client = dask_engine.connect(scheduler)
    job = prepare_bake(obj, levels=levels, frames=frames, out=out, scale=scale, offset_only=offset_only,
                       allow_provisional=allow_provisional)
    try:
        ranges = chunks.split_frames(job.frame_start, job.frame_end, int(chunk_frames))
        n = job.frame_end - job.frame_start + 1
        done = [0]

        def on_result(i: int, marker: dict) -> None:
            done[0] += ranges[i][1] - ranges[i][0] + 1
            if progress is not None:
                progress(done[0], n)

        dask_engine.run_tasks(client, "pipeline.chunks", "bake_chunk", [(str(job.path), a, b) for a, b in ranges],
                              what="bake chunk", on_result=on_result, stats=stats, error=BakeError)
        return finish_bake(job.path, obj, hide_source=hide_source)
    except BaseException:
        if job.path.is_dir():
            chunks.discard_bake(job)
        raise
    finally:
        if client is not scheduler:
            client.close()


# --- solves ---------------------------------------------------------------------------------------
def _n_frames(obj: bpy.types.Object, n_frames: int | None) -> int:
    return int(n_frames) if n_frames else int(obj.cwf.frames_per_segment)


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
    obj = obj or _object_named(job.meta["object"])
    return _apply(obj, job.meta, chunks.gather_solve(job))


def solve_on_cluster(
    obj: bpy.types.Object,
    scheduler: str | Any,
    *,
    n_frames: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    stats: Any = None,
) -> state.Solution:
    """Solve every keyframe pair of ``obj`` as one Dask task each and store the result.

    Tasks carry their pair's arrays (no shared folder needed); results are bit-identical to a
    one-process solve.  ``progress(pairs_done, n_pairs)`` as pairs finish.
    """
    from ..pipeline import dask_engine

    client = dask_engine.connect(scheduler)
    try:
        snap = bridge.snapshot(obj)
        payload, kfs = workflow.build_payload(obj, snap, _n_frames(obj, n_frames))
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
                                      on_result=on_result, stats=stats, error=SolveError)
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
