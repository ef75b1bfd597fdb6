"""The bake step on scene data: solved object in, a baked result object (and its files) out.

Three modes; the first two on a *generated* object whose mesh is the CWF upsampler's fine
topology (not Blender's Catmull-Clark subdivision, whose vertex order and scheme differ):

- ``'PC2'``: a PC2 point cache streamed from numpy one frame at a time (``pc2.PC2Writer``) and
  a Mesh Cache modifier that plays it; RAM stays at about one frame while baking and playing.
  The default for large meshes.
- ``'SHAPE_KEYS'``: one relative shape key per output frame, each driven 0 -> 1 -> 0 around its
  frame by a linear ``value`` F-curve, so frame ``f`` shows exactly key ``f``.  Everything lives
  in the .blend (RAM and file grow with frames x vertices), so keep it for small/short bakes.
- ``'MAPS'``: animated height and normal maps in the mesh's own UV map (``pipeline.maps``), one
  image pair per frame and a JSON sidecar in ``out``, sampled from the same fine frames as a PC2
  bake.  No object is made: the maps play on the object itself, with its own modifiers (a Cloth
  or an Armature keeps deforming it live), so the record is on it and it stays visible; its
  materials get them with Use Wrinkle Maps (``material_maps``, or ``use_maps`` right away).  The
  frames are staged in a hidden folder and swapped in whole by the install.

An object has one bake: a MAPS bake replaces a PC2 or shape-key bake (and its object) and the
other way round, once the new one is complete (a point cache beside maps would render the
wrinkles twice: the baked object shares the source's materials, maps included).

Timeline (``pipeline.timeline``): one coarse state per scene frame, the keyframes held outside
the solved span.  PC2 frame ``k`` shows at scene frame ``frame_start + k`` (Mesh Cache, FRAME
time mode, ``frame_start`` = the bake's first frame).

Kept modifiers (``deform.StackSplit.kept``): the source's modifiers from its first topology change
on that the CWF subdivision does not replace (all but Subdivision Surface and Multiresolution:
Mirror, Array, Solidify, ...) are copied onto the result above its Mesh Cache or shape keys
(``bake_writers.copy_modifiers``), so it shows what the source showed; what a copy cannot carry
(a vertex group the fine mesh lacks) is in ``BakeResult.info['warnings']``.  A MAPS bake makes no
object: its maps play on the source's own stack.

Every bake is recorded on both objects (``Object.cwf_bake``): the source knows its result
object, the result knows its source, mode, range and the files it wrote.  Re-baking replaces the
previous result; :func:`remove_bake` deletes the object, its mesh, shape-key action and files.
Writes are transactional: everything is validated first, the cache is written atomically, and
the previous bake is only removed once the new one is complete.

The array core is bpy-free (``pipeline.timeline``, ``pipeline.fine_positions``: upsample,
displace, stream to PC2); the datablock writers are ``bake_writers``; this module reads the
solved state from the coarse object, runs the core and installs and records the result.

Deforming base (``Object.cwf.deforming``, issue 7): the coarse object's evaluated shape is
sampled at every baked frame (``deform.sample_positions``) and each frame is upsampled on its own
base positions and normals, so the wrinkles ride on the moving surface; the cache holds the final
displaced positions.  With ``offset_only`` it holds ``rest + (displaced - fine base)`` instead:
the rest shape of the baked mesh plus only the wrinkle offset of that frame (object space, along
that frame's normals), and the Mesh Cache is set to INTEGRATE, so it stacks on a deformation
modifier placed above it on the baked object (e.g. a Surface Deform bound to the coarse cloth).
Blender's INTEGRATE adds the upstream shape's change from the rest (carried through the
cache's triangles) but does not turn the offsets with it: the stack is exact without upstream
motion and good for small upstream changes (shape keys), not for large motion (measured in
tests/blender/test_cloth.py: a 120 degree twist misplaces 0.03 wrinkles by up to 0.15); bake the full
positions (the default) for those.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import bpy
import numpy as np

from ..pipeline import cache_files, settings
from ..pipeline.bake_request import MODES, BakeRequest, build
from ..pipeline.cache_files import Owner
from ..pipeline.errors import (
    BakeCancelled,
    BakeError,
    BakeSettingError,
    CWFError,
    ProvisionalSolveError,
    user_errors,
)
from ..pipeline.fine_positions import BakeFrames, UpsamplerLike, bake_pc2, iter_fine_positions, tick
from ..pipeline.fine_positions import fine_rest as _fine_rest
from ..pipeline.maps import CornerFrames, MapInputs
from ..pipeline.timeline import Segment, SolvedSource, Timeline, guide_frames
from . import bake_files, bake_undo, bridge, state
from .bake_files import ensure_folder, resolve_output_dir
from .bake_writers import add_shape_keys, copy_modifiers, copy_surface, new_mesh

__all__ = ["MODES", "BakeResult", "BakeError", "BakeCancelled", "bake", "remove_bake", "find_result",
           "load_solved", "resolve_output_dir", "ensure_folder", "BakePlan", "BakeFrames", "plan_bake",
           "compute_frames", "cached_frames", "install_bake", "refuse_provisional", "ProvisionalSolveError",
           "bake_request", "base_positions", "BakeRequest"]
RESULT_SUFFIX = "_CWF"

log = logging.getLogger(__name__)


@dataclass
class BakeResult:
    """What :func:`bake` made: the result object, mode, frames and files, and timings (s)."""

    object: bpy.types.Object
    mode: str
    frame_start: int
    frame_end: int
    n_vertices: int
    files: list[str]
    seconds: float
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return self.frame_end - self.frame_start + 1


def _check_topology(obj: bpy.types.Object, fingerprint: str | None) -> None:
    if fingerprint and fingerprint != bridge.topology_fingerprint(obj.data):
        raise BakeError(
            f"The topology of '{obj.name}' changed since the solve (vertices, edges or faces were "
            "added, removed or reordered): the solve and the keyframes no longer fit the mesh. Undo the mesh "
            "edit, or remove the keyframes and generate new ones"
        )


def load_solved(obj: bpy.types.Object, *, allow_provisional: bool = False) -> SolvedSource:
    """The solved animation stored on ``obj`` by the solve step (``state.read_solution``).

    Raises :class:`BakeError` when there is none, or when the mesh topology or the keyframes
    changed since the solve, and :class:`ProvisionalSolveError` when it is a provisional result
    (a UI solve still refining, or one stopped before it finished: the file was saved meanwhile)
    unless ``allow_provisional``.
    """
    sol = state.read_solution(obj)
    if sol is None or sol.n_segments == 0:
        raise BakeError(f"No solved frames on '{obj.name}': add keyframes and run Solve before baking")
    refuse_provisional(obj, allow_provisional)
    _check_topology(obj, sol.fingerprint or "?")
    if sol.digest != state.keyframes_digest(obj):
        raise BakeError(f"The keyframes of '{obj.name}' changed since the solve: solve again before baking")
    try:
        snap = bridge.snapshot(obj)
    except ValueError as exc:
        raise BakeError(str(exc)) from exc
    kf = [int(f) for f in sol.key_frames]
    if len(kf) != sol.n_segments + 1:
        raise BakeError(f"Stored solve of '{obj.name}' is inconsistent: {len(kf)} keyframes, {sol.n_segments} segments")
    segments = [Segment(kf[i], kf[i + 1], guide_frames(sol.z[i], sol.omega[i])) for i in range(sol.n_segments)]
    deforming = bool(obj.data[state.SOLVE_KEY].get("deforming", 0))
    wanted = bool(getattr(obj.cwf, "deforming", False))
    if deforming != wanted:
        raise BakeError(
            f"'{obj.name}' was solved {'on' if deforming else 'without'} a deforming base, but Deforming Base is now "
            f"{'on' if wanted else 'off'}: solve again before baking"
        )
    return SolvedSource(snap.mesh.V, snap.mesh.F, segments, sol.fingerprint, deforming)


def refuse_provisional(obj: bpy.types.Object, allow_provisional: bool = False) -> None:
    """Raise :class:`ProvisionalSolveError` if the stored solve of ``obj`` is provisional and
    ``allow_provisional`` (a checked setting) is False.  Every bake path calls this first."""
    if not settings.check("allow_provisional", allow_provisional) and state.is_provisional(obj):
        raise ProvisionalSolveError(
            f"The solve of '{obj.name}' is provisional (still refining, or stopped before it finished): solve again, "
            "or bake it anyway with allow_provisional=True (API), --allow-provisional (command line) or 'Bake "
            "Provisional' (Bake panel)"
        )


def find_result(obj: bpy.types.Object) -> bpy.types.Object | None:
    """The baked object of ``obj`` (or ``obj`` itself when it is a bake result); None for a copied
    record (a duplicate of a baked object points at the original's result)."""
    rec = obj.cwf_bake
    if rec.is_result:
        return obj
    return rec.result if rec.result is not None and rec.result.cwf_bake.source == obj else None


def _source_of(obj: bpy.types.Object) -> bpy.types.Object:
    return obj.cwf_bake.source if obj.cwf_bake.is_result and obj.cwf_bake.source else obj


def remove_bake(
    obj: bpy.types.Object, *, keep_files: Iterable[str | os.PathLike[str]] = (), defer: list[Path] | None = None,
    delete_files: bool = False,
) -> list[str]:
    """Delete the bake of ``obj`` (a source or a result): object, mesh, action and the files it
    owns (``bake_files.owned_files``: never a file of another object or another .blend).

    Returns the files taken away.  They are kept aside for undo (``bake_undo``: an undo of this
    step puts them back) unless ``delete_files``, which deletes them and every kept generation
    for good.  Files in ``keep_files`` (absolute) are not deleted; with a list ``defer`` the files
    are added to it instead of deleted (a farm finish deletes them once the .blend is saved).
    Raises :class:`BakeError` if ``obj`` has no bake.
    """
    source = _source_of(obj)
    result = find_result(obj)
    files: list[str] = []
    for rec in {id(r): r for r in (source.cwf_bake, result.cwf_bake if result else None) if r}.values():
        if rec.baked_files:
            files.extend(json.loads(rec.baked_files))
    if result is None and not files:
        raise BakeError(f"'{obj.name}' has no bake to remove")
    others = [o for o in bpy.data.objects if o != source and o != result]
    owned = bake_files.owned_files(source, others, files, keep_files)  # only what this bake owns
    if source.cwf_bake.baked_mode == "MAPS" and bake_files.holds_record(source):
        from . import material_maps

        if material_maps.has_maps(source):  # its files go: the nodes playing them too
            material_maps.remove(source)
    if defer is not None:
        defer.extend(owned)
        removed = []
    elif delete_files:
        bake_undo.forget(owned)
        removed = bake_files.delete(owned)
    else:
        removed = [str(p) for p in owned if p.is_file()]
        bake_undo.keep(owned, move=True)
        bake_files.delete(owned)
    if result is not None and result != source:
        action_name = result.cwf_bake.baked_action
        me = result.data
        bpy.data.objects.remove(result, do_unlink=True)
        if me is not None and me.users == 0:
            bpy.data.meshes.remove(me)
        act = bpy.data.actions.get(action_name) if action_name else None
        if act is not None and act.users == 0:
            bpy.data.actions.remove(act)
    rec = source.cwf_bake
    if rec.source_hidden:  # back as it was before the bake (hidden from render by the artist stays so)
        source.hide_viewport, source.hide_render = bool(rec.hidden_before[0]), bool(rec.hidden_before[1])
        rec.source_hidden = False
    rec.result = None
    rec.baked_files = ""
    rec.baked_mode = ""
    rec.baked_action = ""
    rec.baked_maps = rec.baked_uv_map = ""
    rec.baked_resolution = 0
    rec.bake_id = ""
    return removed


def _remove_new(result: bpy.types.Object | None, me: bpy.types.Mesh | None, action: bpy.types.Action | None) -> None:
    if result is not None:
        bpy.data.objects.remove(result, do_unlink=True)
    if me is not None and me.users == 0:
        bpy.data.meshes.remove(me)
    if action is not None and action.users == 0:
        bpy.data.actions.remove(action)


def _check_source(obj: bpy.types.Object) -> None:
    if obj is None or obj.type != "MESH":
        raise BakeError("Bake needs a mesh object")
    if obj.cwf_bake.is_result:
        raise BakeError(f"'{obj.name}' is a bake result; bake its source '{_source_of(obj).name}' instead")


def bake_request(obj: bpy.types.Object, request: BakeRequest | None = None, **values: Any) -> BakeRequest:
    """The checked request of a bake of ``obj``: ``request`` itself, or one built from ``values``
    (the fields of :class:`~..pipeline.bake_request.BakeRequest`, their defaults from
    ``pipeline.settings``; ``offset_only`` left out or None: the object's Bake panel setting,
    ``obj.cwf_bake.offset_only``).  Raises :class:`BakeSettingError` naming a bad or unknown
    setting, or when both a request and values are given; :class:`MeshError` for a MAPS bake of a
    mesh without a UV map, or without the one named."""
    if request is not None:
        if values:
            raise BakeSettingError(
                f"give the bake settings as a request or as keywords, not both (a request and {', '.join(values)})"
            )
        if not isinstance(request, BakeRequest):
            raise BakeSettingError(f"the bake request must be a BakeRequest, got {request!r}")
        return request
    mode = values.get("mode", settings.default("mode"))
    if values.get("offset_only") is None and str(mode).upper() != "MAPS":
        values["offset_only"] = bool(obj.cwf_bake.offset_only)
    request = build(**values)
    if request.mode == "MAPS" and obj is not None and obj.type == "MESH":
        from . import maps

        maps.uv_map_name(obj.data, request.uv_map, obj.name)  # no UV map, or not that one: refused before any work
    return request


def base_positions(
    obj: bpy.types.Object, source: SolvedSource, timeline: Timeline, positions: np.ndarray | None = None
) -> np.ndarray | None:
    """``(n_frames, nV, 3)`` coarse base positions per baked frame of a deforming base (``positions``
    checked, or sampled from ``obj``'s evaluated shape when None), or None for a static base."""
    if source.deforming and positions is None:
        from . import deform

        try:
            positions = deform.sample_positions(obj, timeline.scene_frames.astype(np.float64))
        except ValueError as exc:
            raise BakeError(str(exc)) from exc
    if positions is None:
        return None
    positions = np.asarray(positions, dtype=np.float64)
    want = (timeline.n_frames, source.V.shape[0], 3)
    if positions.shape != want:
        raise BakeError(f"Base positions for the bake have shape {positions.shape}, expected {want}")
    return positions


def _add_mesh_cache(result: bpy.types.Object, stored: str, frame_start: int, offset_only: bool) -> None:
    mod = result.modifiers.new("CWF Cache", "MESH_CACHE")
    mod.cache_format = "PC2"
    mod.filepath = stored
    mod.time_mode = "FRAME"
    mod.play_mode = "SCENE"
    mod.frame_start = float(frame_start)
    mod.frame_scale = 1.0
    mod.interpolation = "LINEAR"
    mod.deform_mode = "INTEGRATE" if offset_only else "OVERWRITE"


def _link(obj: bpy.types.Object, result: bpy.types.Object, name: str) -> None:
    """Link ``result`` where ``obj`` is, with its parent, transform and materials."""
    result.name = name  # free again once the old result is gone
    result.data.name = name
    for coll in obj.users_collection or (bpy.context.scene.collection,):
        coll.objects.link(result)
    result.parent = obj.parent
    result.matrix_world = bridge.world_matrix(obj).copy()  # evaluated: a scripted move just before counts
    for mat in obj.data.materials:
        result.data.materials.append(mat)


def _record(
    obj: bpy.types.Object, result: bpy.types.Object | None, request: BakeRequest, owner: Owner, timeline: Timeline,
    n_fine: int, files: list[str], action: bpy.types.Action | None, uv_map: str = "",
) -> None:
    """The bake record on both objects (``Object.cwf_bake``; a MAPS bake, ``result`` None: on
    ``obj`` only, which plays the maps), and the source hidden if asked."""
    for rec in (result.cwf_bake, obj.cwf_bake) if result is not None else (obj.cwf_bake,):
        rec.baked_mode = request.mode
        rec.baked_files = json.dumps(files)
        rec.baked_frame_start = timeline.frame_start
        rec.baked_frame_end = timeline.frame_end
        rec.baked_levels = request.levels
        rec.baked_vertices = n_fine
        rec.baked_action = action.name if action is not None else ""
        rec.baked_object = obj.name
        rec.cache_id = owner.cache_id
        rec.bake_id = owner.bake_id
        maps = request.mode == "MAPS"
        rec.baked_resolution = request.resolution if maps else 0
        rec.baked_maps = ",".join(request.maps) if maps else ""
        rec.baked_uv_map = uv_map
    if result is None:
        obj.cwf_bake.result = None
        return
    result.cwf_bake.is_result = True
    result.cwf_bake.source = obj
    obj.cwf_bake.result = result
    if request.hide_source:
        if not obj.cwf_bake.source_hidden:  # a re-bake keeps what the first bake found
            obj.cwf_bake.hidden_before = (obj.hide_viewport, obj.hide_render)
        obj.hide_viewport = True
        obj.hide_render = True
        obj.cwf_bake.source_hidden = True


@dataclass
class BakePlan:
    """A planned bake (:func:`plan_bake`): the checked request and what the array core needs, no
    bpy objects.

    ``request.frames`` is resolved (the keyframe range when it was None).  ``needs_positions``: a
    deforming base whose per-frame coarse positions are still to be sampled (main thread,
    ``deform.sample_positions`` over ``timeline.scene_frames``) and set with
    :meth:`set_positions` before :func:`compute_frames`.  ``pc2_abs``/``pc2_stored``: the PC2
    cache (absolute; as stored in the .blend), None/'' for shape keys and maps.

    A MAPS bake: ``maps`` (the :class:`~..pipeline.maps.MapInputs` read from the mesh),
    ``maps_folder``, ``maps_sidecar`` (absolute; the sequence's owner record is the sidecar's),
    ``maps_staging`` (None: ``<folder>/.<object>_maps.staging``; a farm job's own) and, for a
    deforming base's normal map, ``map_frames`` (its tangent frames per baked frame, main thread:
    ``needs_map_frames``, :meth:`add_map_frames`).
    """

    obj_name: str
    request: BakeRequest
    owner: Owner
    timeline: Timeline
    source: SolvedSource
    positions: np.ndarray | None
    pc2_abs: Path | None
    pc2_stored: str
    upsampler: UpsamplerLike | None
    t0: float
    #: write the PC2 file beside its final path and move it there in :func:`install_bake` (the UI
    #: does, so a bake cancelled after its frames were computed never replaced the old cache)
    staged: bool = False
    #: this bake wrote the cache's owner record (no record was there): removed if it fails
    claimed: bool = False
    #: the owner record this bake wrote over (a re-bake's: the same owner, another bake id), put
    #: back if it fails
    previous: Owner | None = None
    maps: MapInputs | None = None
    maps_folder: Path | None = None
    maps_sidecar: Path | None = None
    maps_staging: Path | None = None
    map_frames: list[CornerFrames] | None = None

    @property
    def owned_file(self) -> Path | None:
        """The file whose owner record this bake writes: the PC2 cache or the maps' sidecar."""
        return self.pc2_abs if self.pc2_abs is not None else self.maps_sidecar

    def claim(self) -> None:
        """Record the owner beside the cache (or the maps' sidecar) before it reaches its final path."""
        held = self.owned_file
        if held is not None:
            if not self.claimed and self.previous is None:
                self.previous = cache_files.read_owner(held)
            self.claimed = cache_files.write_owner(held, self.owner) or self.claimed

    def release(self) -> None:
        """Undo :meth:`claim` of a bake that did not happen."""
        held = self.owned_file
        if held is None:
            return
        if self.claimed:
            cache_files.owner_path(held).unlink(missing_ok=True)
            self.claimed = False
        elif self.previous is not None:  # the cache there is still the previous bake's
            cache_files.write_owner(held, self.previous)
            self.previous = None

    @property
    def pc2_write_path(self) -> Path | None:
        if self.pc2_abs is None:
            return None
        return self.pc2_abs.with_name(self.pc2_abs.name + ".new") if self.staged else self.pc2_abs

    @property
    def map_staging(self) -> Path | None:
        """Where the maps' frames are staged until the install swaps them in."""
        if self.maps is None or self.maps_folder is None:
            return None
        from ..pipeline.maps.writers import staging_folder

        return self.maps_staging or staging_folder(self.maps_folder, self.maps.object_name)

    def discard(self) -> None:
        """Delete a staged file or map sequence (and a new owner record) left by a computed but not
        installed bake."""
        if self.staged and self.pc2_write_path is not None:
            self.pc2_write_path.unlink(missing_ok=True)
        if self.map_staging is not None and self.maps_staging is None:  # a farm job's staging is the job's
            shutil.rmtree(self.map_staging, ignore_errors=True)
        self.release()

    @property
    def needs_positions(self) -> bool:
        return self.source.deforming and self.positions is None

    def set_positions(self, obj: bpy.types.Object, positions: np.ndarray) -> None:
        self.positions = base_positions(obj, self.source, self.timeline, positions)

    @property
    def needs_map_frames(self) -> bool:
        """A deforming base's normal map whose per-frame tangent frames are not all read yet."""
        return (self.maps is not None and self.source.deforming and "normal" in self.maps.spec.maps
                and len(self.map_frames or []) < self.timeline.n_frames)

    def add_map_frames(self, obj: bpy.types.Object, count: int | None = None) -> None:
        """Read the tangent frames of the next ``count`` baked frames (all: None) of a deforming base
        at its sampled positions (main thread; after :meth:`set_positions`)."""
        from . import maps

        if self.positions is None:
            raise BakeError("The deforming base's positions were not sampled before its tangent frames")
        have = len(self.map_frames or [])
        stop = self.timeline.n_frames if count is None else min(self.timeline.n_frames, have + int(count))
        self.map_frames = [*(self.map_frames or []), *maps.frames_per_frame(obj, self.maps, self.positions,
                                                                            range(have, stop))]


def plan_bake(
    obj: bpy.types.Object,
    request: BakeRequest,
    *,
    source: SolvedSource | None = None,
    upsampler: UpsamplerLike | None = None,
    positions: np.ndarray | None = None,
    sample: bool = True,
    cache_id: str | None = None,
    target: Path | None = None,
    maps: MapInputs | None = None,
) -> BakePlan:
    """Check a bake of ``obj`` by ``request`` (main thread; see :func:`bake` for the arguments).

    ``sample=False`` leaves a deforming base's positions (and a MAPS bake's tangent frames per
    frame) to the caller (``plan.needs_positions``, ``plan.needs_map_frames``).  The PC2 cache is
    ``<out>/<name>-<owner key>.pc2`` (``bake_files.pc2_target``; ``cache_id`` and ``target``: a farm
    job's, fixed at its prepare) and must be free or this object's; so must a MAPS bake's sequence
    (``bake_files.maps_target``), whose inputs are read from the mesh (``maps``: a farm job's,
    read at its prepare).  Raises :class:`BakeError` (:class:`MeshError`: the UV map) on bad
    input; nothing is changed (the output folder may be created).
    """
    t0 = time.perf_counter()
    _check_source(obj)
    if source is None:
        source = load_solved(obj, allow_provisional=request.allow_provisional)
    else:
        _check_topology(obj, source.fingerprint)
    source.check(obj.name)
    request = request.with_frames(*(source.frame_range if request.frames is None else request.frames))
    timeline = Timeline(list(source.segments), *request.frames)
    # a bake on the mesh data must be of the shape shown; a maps bake keeps the object and its
    # live modifiers (its maps are in tangent space: they ride whatever the stack does)
    if not source.deforming and request.mode != "MAPS":
        from . import deform

        keys = {s.frame_a for s in source.segments} | {s.frame_b for s in source.segments}
        deform.check_shown_shape(obj, keys | set(request.frames), "bake")
    if positions is not None or sample:
        positions = base_positions(obj, source, timeline, positions)
    # a new bake id for every bake: it tells this bake's cache from an earlier one at the same path
    owner = replace(bake_files.cache_owner(obj, cache_id), bake_id=cache_files.new_cache_id())
    pc2_abs, pc2_stored = None, ""
    if request.mode == "PC2":
        pc2_abs, pc2_stored = bake_files.pc2_target(obj, request.out, owner)
        if target is not None:
            pc2_abs, pc2_stored = Path(target).resolve(), bake_files.stored_path(Path(target).resolve())
        bake_files.check_target(obj, pc2_abs, owner)
        cache_files.remove_orphans(pc2_abs.parent)  # what killed bakes left in the folder
    plan = BakePlan(obj.name, request, owner, timeline, source, positions, pc2_abs, pc2_stored, upsampler, t0)
    if request.mode == "MAPS":
        _plan_maps(obj, plan, maps, target)
        if sample and plan.needs_map_frames:
            plan.add_map_frames(obj)
    bake_undo.keep_recorded(obj)  # checked: the bake it replaces stays for undo (a hard link, no copy)
    return plan


def _plan_maps(obj: bpy.types.Object, plan: BakePlan, inputs: MapInputs | None, target: Path | None) -> None:
    """The MAPS part of :func:`plan_bake`: the UV map and tangent frames read (unless given), the UVs
    checked (inside 0..1), the sequence's folder and owner checked (``target``: a farm job's
    sidecar, fixed at its prepare)."""
    from ..pipeline.maps.uv import check_uv_range
    from . import maps

    request = plan.request
    if inputs is None:
        try:
            inputs = maps.map_inputs(obj, request.map_spec(), levels=request.levels, scale=request.scale,
                                     static_frames=not plan.source.deforming)
        except ValueError as exc:  # the mesh's own triangulation (bridge.snapshot)
            raise BakeError(str(exc)) from exc
    check_uv_range(inputs.base_corner_uv, f"UV map '{inputs.uv_name}' of '{obj.name}'",
                   resolution=request.resolution)
    plan.maps = inputs
    if target is not None:
        plan.maps_sidecar = Path(target).resolve()
        plan.maps_folder = plan.maps_sidecar.parent
        bake_files.check_target(obj, plan.maps_sidecar, plan.owner)
    else:
        plan.maps_folder, plan.maps_sidecar = bake_files.maps_target(obj, request.out, plan.owner)


def _upsampler(plan: BakePlan) -> UpsamplerLike:
    if plan.upsampler is None:
        from ..solver.upsample import Upsampler

        with user_errors(BakeError, f"Cannot bake '{plan.obj_name}' at {plan.request.levels} levels: "):
            plan.upsampler = Upsampler(plan.source.V, plan.source.F, plan.request.levels)  # e.g. its memory budget
    return plan.upsampler


def compute_frames(
    plan: BakePlan,
    progress: Callable[[int, int], None] | None = None,
    cancel: Callable[[], bool] | None = None,
) -> BakeFrames:
    """Upsample and displace every frame; write the PC2 file (atomically), keep the shape-key
    frames, or stage the maps (their install swaps them in).  Arrays and files only, no bpy: safe
    in a worker thread."""
    if plan.needs_positions:
        raise BakeError("The deforming base's positions were not sampled before the bake")
    up = _upsampler(plan)
    n_fine = int(up.n_vertices)
    t_setup = time.perf_counter()
    if plan.request.mode == "MAPS":
        report = _compute_maps(plan, up, progress, cancel)
        return BakeFrames(*_no_mesh(), n_fine, None, t_setup, time.perf_counter(), info=report)
    rest = _fine_rest(up, plan.timeline)
    fine = iter_fine_positions(
        up, plan.timeline, scale=plan.request.scale, workers=plan.request.workers, positions=plan.positions,
        offset_rest=rest if plan.request.offset_only else None,
    )
    kept: list[np.ndarray] | None = None
    if plan.request.mode == "PC2":
        if not plan.staged:
            plan.claim()  # the cache appears at its final path: its owner is recorded first
        try:
            bake_pc2(fine, n_fine, plan.pc2_write_path, n_frames=plan.timeline.n_frames,
                     start=float(plan.timeline.frame_start), progress=progress, cancel=cancel)
        except OSError as exc:
            plan.release()
            raise BakeError(str(exc)) from exc
        except BaseException:
            plan.release()
            raise
    elif plan.request.mode == "SHAPE_KEYS":
        kept = [np.array(P, dtype=np.float32) for P in tick(fine, plan.timeline.n_frames, progress, cancel)]
    else:  # a mode of pipeline.settings without a writer here yet
        raise BakeError(f"bake mode {plan.request.mode} has no writer in this version")
    return BakeFrames(rest, np.asarray(up.faces), n_fine, kept, t_setup, time.perf_counter())


def _compute_maps(plan: BakePlan, up: UpsamplerLike, progress: Callable[[int, int], None] | None,
                  cancel: Callable[[], bool] | None) -> dict:
    """Stage the maps of every frame (``pipeline.maps.bake.write_frames``); on failure or cancel
    nothing of them stays.  Returns the baker's report (coverage, overlaps)."""
    from ..pipeline.maps.bake import MapBaker, write_frames

    if plan.needs_map_frames:
        raise BakeError("The deforming base's tangent frames were not read before the map bake")
    baker = MapBaker(plan.maps, up.faces, plan.maps_folder, staging=plan.maps_staging)
    try:
        write_frames(baker, up, plan.timeline, plan.timeline.scene_frames, positions=plan.positions,
                     frames=plan.map_frames, workers=plan.request.workers, progress=progress, cancel=cancel)
    except BaseException:
        baker.discard()
        raise
    return dict(baker.report)


def _no_mesh() -> tuple[np.ndarray, np.ndarray]:
    """The (empty) fine mesh of a MAPS bake, which makes no object."""
    return np.zeros((0, 3), dtype=np.float32), np.zeros((0, 3), dtype=np.int64)


def cached_frames(plan: BakePlan) -> BakeFrames:
    """The fine mesh of a bake whose frames another process wrote into its cache or staged maps (a
    farm or cluster bake's chunks): what :func:`install_bake` needs besides the files."""
    t = time.perf_counter()
    if plan.request.mode == "MAPS":
        from ..pipeline.chunks import fine_vertex_count

        n_fine = fine_vertex_count(plan.source.V, plan.source.F, plan.request.levels)
        return BakeFrames(*_no_mesh(), n_fine, None, t, t)
    up = _upsampler(plan)
    return BakeFrames(_fine_rest(up, plan.timeline), np.asarray(up.faces), int(up.n_vertices), None, t, t)


def install_bake(
    obj: bpy.types.Object,
    plan: BakePlan,
    fine: BakeFrames,
    progress: Callable[[int, int], None] | None = None,
    cancel: Callable[[], bool] | None = None,
    *,
    commit: Callable[[], object] | None = None,
    defer: list[Path] | None = None,
) -> BakeResult:
    """Make the result object from computed frames and replace the previous bake (main thread):
    the one install of every bake (blocking, the UI's background bake, farm and cluster bakes).

    ``commit()`` puts the cache in place once the new object is built and before the previous bake
    is removed; by default a staged file (``plan.staged``) is renamed onto ``plan.pc2_abs``, and a
    farm bake passes its own (``chunks.finish_bake``).  If building or ``commit`` fails, the new
    datablocks are removed and the previous bake is untouched: the staged or new file of this bake
    is deleted (with the default ``commit``; a given ``commit``'s files are its caller's).
    ``defer``: see :func:`remove_bake` (the previous bake's files).  A MAPS bake makes no object
    (:func:`_install_maps`).
    """
    if plan.request.mode == "MAPS":
        return _install_maps(obj, plan, fine, commit=commit, defer=defer)
    name = f"{obj.name}{RESULT_SUFFIX}"
    result, action, t_frames, kept, warnings = _new_result(obj, plan, fine, name, commit, progress, cancel)
    # the new bake is complete: replace the old one
    if find_result(obj) is not None or obj.cwf_bake.baked_files:
        remove_bake(obj, keep_files=[plan.pc2_abs] if plan.pc2_abs else (), defer=defer)
    _link(obj, result, name)
    files = [plan.pc2_stored] if plan.pc2_abs is not None else []
    _record(obj, result, plan.request, plan.owner, plan.timeline, fine.n_fine, files, action)
    if plan.pc2_abs is not None:
        bake_undo.watch(plan.pc2_abs, plan.owner.bake_id)  # its undo puts the file away (kept), the redo back
    _drop_preview(obj)
    t1 = time.perf_counter()
    info = {"setup_s": fine.t_setup - plan.t0, "frames_s": t_frames - fine.t_setup, "total_s": t1 - plan.t0,
            "deforming": plan.positions is not None, "offset_only": plan.request.offset_only,
            "kept_modifiers": list(kept), "warnings": warnings}
    tl = plan.timeline
    return BakeResult(result, plan.request.mode, tl.frame_start, tl.frame_end, fine.n_fine, files, t1 - plan.t0, info)


def _install_maps(
    obj: bpy.types.Object, plan: BakePlan, fine: BakeFrames, *, commit: Callable[[], object] | None,
    defer: list[Path] | None,
) -> BakeResult:
    """Install a MAPS bake: the staged sequence swapped in (``commit()``, by default
    ``pipeline.maps.bake.finish``), the previous bake of ``obj`` replaced (its object and files,
    or its maps: the swap replaced those in the same folder already) and the maps recorded on
    ``obj`` itself.  Maps its materials had before are re-wired to the new files (with the same
    displacement), as are all when ``request.use_maps``.  On failure the staged sequence and a new
    owner record are removed (with the default ``commit``) and everything is as before."""
    from ..pipeline.maps.bake import finish
    from . import maps, material_maps

    inputs = plan.maps
    frames = [int(f) for f in plan.timeline.scene_frames]
    wired = material_maps.applied_displacement(obj)
    try:
        plan.claim()  # the sidecar's owner record, before the sequence reaches its folder
        if commit is not None:
            files = [Path(f) for f in commit()]
        else:
            files = finish(plan.maps_folder, inputs.object_name, inputs.spec.maps, frames, staging=plan.maps_staging)
    except BaseException:
        plan.release()
        if commit is None:
            plan.discard()
        raise
    if find_result(obj) is not None or obj.cwf_bake.baked_files:
        remove_bake(obj, keep_files=files, defer=defer)
    stored = [bake_files.stored_path(f) for f in files]
    _record(obj, None, plan.request, plan.owner, plan.timeline, fine.n_fine, stored, None, uv_map=inputs.uv_name)
    _drop_preview(obj)
    info = {"setup_s": fine.t_setup - plan.t0, "frames_s": fine.t_frames - fine.t_setup,
            "deforming": plan.positions is not None, "offset_only": False, "maps": dict(fine.info or {})}
    if wired or plan.request.use_maps:
        try:
            material_maps.apply(obj, maps.read_sidecar(stored[-1]), wired or settings.default("map_displacement"))
            info["use_maps"] = True
        except CWFError as exc:  # the bake is done and recorded: say why the material did not follow
            log.warning("The wrinkle maps of '%s' were baked but not wired into its materials: %s", obj.name, exc)
            info["use_maps"] = str(exc)
    t1 = time.perf_counter()
    info["total_s"] = t1 - plan.t0
    tl = plan.timeline
    return BakeResult(obj, "MAPS", tl.frame_start, tl.frame_end, fine.n_fine, stored, t1 - plan.t0, info)


def _new_result(
    obj: bpy.types.Object, plan: BakePlan, fine: BakeFrames, name: str, commit: Callable[[], object] | None,
    progress: Callable[[int, int], None] | None, cancel: Callable[[], bool] | None,
) -> tuple[bpy.types.Object, bpy.types.Action | None, float, tuple[str, ...], list[str]]:
    """The new result object (not linked yet; shape keys or Mesh Cache added, then the copies of
    the source's kept modifiers above them) with its cache committed, when its frames were done,
    the kept modifiers' names and the warnings about their copies (``copy_modifiers``); on any
    failure nothing of it is left (see :func:`install_bake`)."""
    from .deform import stack_split

    me: bpy.types.Mesh | None = None
    result: bpy.types.Object | None = None
    action: bpy.types.Action | None = None
    t_frames = fine.t_frames
    try:
        me = new_mesh(name, fine.rest, fine.faces)
        copy_surface(obj, me, plan.source.F, plan.request.levels)
        result = bpy.data.objects.new(name, me)
        if plan.request.mode == "SHAPE_KEYS":
            action = add_shape_keys(result, fine.frames or [], plan.timeline.scene_frames, progress=progress, cancel=cancel)
            t_frames = time.perf_counter()
        if plan.pc2_abs is not None:
            _add_mesh_cache(result, plan.pc2_stored, plan.timeline.frame_start, plan.request.offset_only)
        # what CWF does not replace of the source's stack (Mirror, Array, Solidify, ...) plays on
        # the baked object as on the source, after the cache (deform.StackSplit.kept)
        kept = stack_split(obj).kept
        warnings = copy_modifiers(obj, result, kept)
        if commit is not None or plan.staged:
            plan.claim()  # before the cache reaches its final path
        if commit is not None:
            commit()
        elif plan.staged and plan.pc2_abs is not None:
            os.replace(plan.pc2_write_path, plan.pc2_abs)
    except BaseException:
        _remove_new(result, me, action)
        plan.release()
        if commit is None:
            plan.discard()
            if plan.pc2_abs is not None and not plan.staged and not _is_recorded(obj, plan.pc2_stored):
                plan.pc2_abs.unlink(missing_ok=True)  # a new file of a bake that did not happen
        raise
    return result, action, t_frames, kept, warnings


def _is_recorded(obj: bpy.types.Object, stored: str) -> bool:
    return stored in json.loads(obj.cwf_bake.baked_files or "[]")


def _drop_preview(obj: bpy.types.Object) -> None:
    """The baked object shows the wrinkles now: delete the source's preview (it would be rebuilt
    on every frame change under a hidden source)."""
    prev = obj.cwf.preview_object if hasattr(obj, "cwf") else None
    if prev is None:
        return
    obj.cwf.preview_object = None
    me = prev.data
    bpy.data.objects.remove(prev, do_unlink=True)
    if me is not None and me.users == 0:
        bpy.data.meshes.remove(me)


def bake(
    obj: bpy.types.Object,
    request: BakeRequest,
    *,
    source: SolvedSource | None = None,
    upsampler: UpsamplerLike | None = None,
    positions: np.ndarray | None = None,
    progress: Callable[[int, int], None] | None = None,
    cancel: Callable[[], bool] | None = None,
) -> BakeResult:
    """Bake the solved wrinkle animation of the coarse object ``obj`` by ``request`` (blocking).

    ``request`` (:class:`~..pipeline.bake_request.BakeRequest`, e.g. from :func:`bake_request`):
    mode, levels, ``frames=(first, last)`` scene frames (None: first to last keyframe), the PC2
    folder ``out`` ('//' = next to the .blend), scale, workers, ``offset_only`` (see the module
    doc), ``allow_provisional`` (bake a provisional solve, see :func:`load_solved`, instead of
    refusing it), ``hide_source``.  ``source``/``upsampler`` default to the state stored on
    ``obj`` and ``solver.upsample.Upsampler(V, F, levels)``.  Replaces a previous bake of ``obj``
    and deletes the source's preview object.  Raises :class:`BakeError` (nothing changed, no file
    left) on bad input or I/O failure and :class:`BakeCancelled` when ``cancel()`` returns True.

    Deforming base (``source.deforming``): ``positions (n_frames, nV, 3)`` are the coarse base
    positions of every baked frame, sampled from ``obj``'s evaluated shape when not given.

    The three steps :func:`plan_bake` (main thread), :func:`compute_frames` (arrays only: the
    UI runs them in a worker process) and :func:`install_bake` (main thread) are this function.
    """
    plan = plan_bake(obj, request, source=source, upsampler=upsampler, positions=positions)
    fine = compute_frames(plan, progress, cancel)
    return install_bake(obj, plan, fine, progress, cancel)
