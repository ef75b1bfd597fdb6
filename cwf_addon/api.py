"""The scripting API over the whole CWF workflow: what the operators, ``cwf_cli.py`` and a TD call.

Inside Blender (extension installed)::

    from bl_ext.user_default.complex_wrinkle_fields.cwf_addon import api as cwf
    cwf.generate("Shirt", wavelength=0.25, amplitude=0.02, axis=(0, 0, 1), frame=1)
    cwf.add_patch("Shirt", faces=near_elbow, rotate_deg=90)       # (nF,) bool, or the selection
    cwf.edit("Shirt", frame=49)                                   # the edited keyframe
    cwf.solve("Shirt", guide_frames=9, progress=print)            # blocking
    res = cwf.bake("Shirt", mode="PC2", levels=3, frames=(1, 200), out="//cwf_cache")
    cwf.render(frames=range(1, 201, 20), out="//frames", engine="AUTO")

Every function takes the object by name or as ``bpy.types.Object`` (never the active object) and
needs it in Object Mode.  Settings default to ``pipeline.settings`` (the same defaults as the
panels) and are validated there: a value outside its domain raises :class:`SettingError` naming
the setting, the value and the range, and nothing changes.  Every refusal is a :class:`CWFError`
(a ``ValueError``) subclass with a message saying what and where; the scene and files are left
as they were.  Any other exception is a bug.
"""

from __future__ import annotations

import functools
import os
import subprocess
import sys
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import bpy
import numpy as np

from ..pipeline import settings, solve_cost
from ..pipeline.bake_request import BakeRequest
from ..pipeline.errors import (
    BakeCancelled,
    BakeError,
    CWFError,
    DeformError,
    JobBusyError,
    KeyframeError,
    MeshError,
    ProvisionalSolveError,
    RenderError,
    SelectionError,
    SettingError,
    SolveError,
    StaleDataError,
)
from ..pipeline.mesh_checks import check_mesh
from ..pipeline.pair_pool import worker_count
from ..pipeline.settings import default
from ..pipeline.solve_cost import SolveCost
from ..pipeline.solve_jobs import RUNNER, Progress
from ..solver.keyframe import Keyframe
from . import bake_scene, bake_undo, bridge, jobs, state, workflow
from .bake_scene import BakeResult
from .jobs import JobKind

__all__ = [
    "generate",
    "keyframes_from_deformation",
    "rest_choice",
    "add_patch",
    "remove_patch",
    "edit",
    "add_keyframe",
    "remove_keyframe",
    "clear",
    "solve",
    "bake",
    "plan_bake",
    "bake_request",
    "BakeRequest",
    "solve_on_cluster",
    "solve_estimate",
    "remove_bake",
    "missing_cache_files",
    "render",
    "egl_available",
    "pick_engine",
    "add_camera_and_light",
    # the errors a script catches (pipeline.errors)
    "CWFError", "MeshError", "DeformError", "StaleDataError", "SettingError", "SelectionError", "KeyframeError",
    "SolveError", "JobBusyError", "BakeError", "ProvisionalSolveError", "RenderError", "BakeCancelled",
    "BakeResult",
    "Progress",
]

ENGINES = {"CYCLES": "CYCLES", "WORKBENCH": "BLENDER_WORKBENCH", "EEVEE": "BLENDER_EEVEE"}
# EEVEE's id in Blender 4.2-4.5 (back to BLENDER_EEVEE in 5.0); see _engine_id
EEVEE_NEXT = "BLENDER_EEVEE_NEXT"
DIRECTIONS = workflow.GENERATE_DIRECTIONS

# progress-bar scale for one pair: Newton iterations summed over the solver's time levels (135 on
# the bunny local edit, 146-256 on the global examples); the bar never passes 99% before the end
EXPECTED_ITERS = 150


# --- objects and keyframes --------------------------------------------------------------------
def _object(obj: bpy.types.Object | str) -> bpy.types.Object:
    """The object given by name or reference, a mesh in Object Mode and not a bake result."""
    if isinstance(obj, str):
        found = bpy.data.objects.get(obj)
        if found is None:
            names = ", ".join(sorted(o.name for o in bpy.data.objects if o.type == "MESH" and not o.cwf_bake.is_result)[:20]) or "none"
            raise CWFError(f"No object named '{obj}' in this .blend (mesh objects: {names})")
        obj = found
    if obj is None:
        raise CWFError("No object given")
    if obj.type != "MESH":
        raise MeshError(f"'{obj.name}' is {'an' if obj.type[0] in 'AEIOU' else 'a'} {obj.type.lower()}, not a mesh")
    if obj.mode != "OBJECT":
        raise CWFError(
            f"'{obj.name}' is in {obj.mode.replace('_', ' ').title()} Mode: switch it to Object Mode first "
            "(changes made in Edit Mode are not in the mesh data yet)"
        )
    return obj


def _editable(obj: bpy.types.Object | str) -> bpy.types.Object:
    """:func:`_object`, refusing bake results and linked data (whose keyframes and solve cannot
    be written)."""
    obj = _object(obj)
    if obj.cwf_bake.is_result:
        raise CWFError(f"'{obj.name}' is a bake result: work on its source '{obj.cwf_bake.source.name}'")
    if obj.library is not None or obj.data.library is not None:
        raise CWFError(f"'{obj.name}' or its mesh is linked from a library: make it local first")
    others = sorted(o.name for o in bpy.data.objects if o.data == obj.data and o != obj)
    if others:  # the keyframes' data and the solve are stored in the mesh, under each object's own ids
        listed = ", ".join(f"'{n}'" for n in others[:5]) + (f" and {len(others) - 5} more" if len(others) > 5 else "")
        raise MeshError(
            f"'{obj.name}' shares its mesh '{obj.data.name}' with {listed} (a linked duplicate): the wrinkles are "
            "stored in the mesh, so one object's keyframes and solve would overwrite the other's. Give it its own "
            "mesh first (Object > Relations > Make Single User > Object & Data, or the user count in the Object "
            "Data properties)"
        )
    return obj


def _authorable(obj: bpy.types.Object | str, action: str) -> bpy.types.Object:
    """:func:`_editable`, refusing ``action`` (``'add a patch'``) with :class:`JobBusyError`
    while a solve or bake runs (``jobs``: it reads the keyframes a step would change)."""
    obj = _editable(obj)
    jobs.require_idle(f"{action} on '{obj.name}'")
    return obj


def _registered_job(kind: JobKind, action: str):
    """Make a blocking step on an object (its first argument, resolved by :func:`_object`) the
    registered job ``kind`` (``jobs.running``): refused with :class:`JobBusyError` while a job
    runs, and refusing every other job and authoring step until it returns or raises."""

    def wrap(step):
        @functools.wraps(step)
        def run(obj, *args, **kwargs):
            obj = _object(obj)
            with jobs.running(kind, obj.name, f"{action} '{obj.name}'"):
                return step(obj, *args, **kwargs)

        return run

    return wrap


def _keyframe(obj: bpy.types.Object, keyframe: int | None):
    """Keyframe ``keyframe`` (an index into ``obj.cwf.keyframes``; None: the active one)."""
    cwf = obj.cwf
    i = cwf.active_keyframe if keyframe is None else keyframe
    if not len(cwf.keyframes):
        raise KeyframeError(f"'{obj.name}' has no keyframes: generate wrinkles first")
    if not isinstance(i, (int, np.integer)) or not 0 <= i < len(cwf.keyframes):
        raise KeyframeError(f"Keyframe index {i!r} is out of range: '{obj.name}' has {len(cwf.keyframes)} keyframes")
    return cwf.keyframes[int(i)]


def _free_frame(obj: bpy.types.Object, frame: object, what: str = "") -> int:
    """``frame`` checked (an integer in Blender's frame range: a keyframe beyond it could not be
    baked, one beyond 32 bits not even stored) and free on ``obj``; ``what``: how it was made."""
    try:
        frame = settings.check("frame", frame)
    except SettingError as exc:
        raise SettingError(f"{exc}{what}") from None
    if any(k.frame == frame for k in obj.cwf.keyframes):
        raise KeyframeError(f"There is already a keyframe at frame {frame} on '{obj.name}': remove it or pick another frame")
    return int(frame)


def _snapshot(obj: bpy.types.Object) -> bridge.MeshSnapshot:
    snap = bridge.snapshot(obj)
    state.check_fingerprint(obj, snap)
    return snap


def _object_scale(obj: bpy.types.Object) -> float:
    """Mean scale of the object: scene-unit lengths / this = object-space lengths."""
    s = np.abs(np.array(bridge.world_matrix(obj).to_scale()))
    return float(s.mean()) if s.mean() > 0 else 1.0


def _world_axis(world: Sequence[float]) -> np.ndarray:
    """``world`` as a direction ``(3,)``; refuses a zero or non-finite one."""
    w = np.asarray(world, dtype=np.float64)
    if w.shape != (3,) or not np.isfinite(w).all() or not np.linalg.norm(w) > 0:
        raise SettingError(f"The direction axis must be a finite non-zero 3-vector, got {tuple(np.ravel(w))}")
    return w


def _object_axis(obj: bpy.types.Object, world: Sequence[float]) -> np.ndarray:
    """A world direction ``(3,)`` in ``obj``'s object space; refuses a zero or non-finite one."""
    M = np.array(bridge.world_matrix(obj).to_3x3().inverted_safe())
    return M @ _world_axis(world)


def _linear_part(obj: bpy.types.Object, direction: str) -> np.ndarray:
    """``(3, 3)`` linear part of ``obj``'s world matrix (evaluated now: a scripted move counts);
    refuses a non-uniform scale for the directions found in the mesh's own space."""
    M = np.array(bridge.world_matrix(obj).to_3x3(), dtype=np.float64)
    if not abs(np.linalg.det(M)) > 0:
        raise SettingError(f"'{obj.name}' has a zero scale: give it a scale before generating wrinkles")
    if direction not in ("AXIS", "VIEW") and not workflow.is_uniform(M):
        scale = ", ".join(f"{c:g}" for c in bridge.world_matrix(obj).to_scale())
        raise SettingError(
            f"'{obj.name}' has a non-uniform scale ({scale}): a {direction.title()} direction is found in the mesh's "
            "own space, where a wavelength in scene units would stretch differently along each axis. Apply the "
            "scale first (Object > Apply > Scale), or use an Axis or View direction"
        )
    return M


# --- generate ---------------------------------------------------------------------------------
def generate(
    obj: bpy.types.Object | str,
    *,
    direction: str = "AXIS",
    axis: Sequence[float] = (0.0, 0.0, 1.0),
    wavelength: float = default("wavelength"),
    amplitude: float = default("amplitude"),
    auto_size: bool = False,
    mask_group: str = "",
    frame: int | None = None,
    replace: bool = False,
    info: dict | None = None,
    rest: str | int | bpy.types.Object = "MESH",
    threshold: float = default("compression_threshold"),
    gain: float = default("compression_gain"),
    smoothing: float = default("compression_smoothing"),
):
    """Generate the first keyframe: waves of ``wavelength`` and ``amplitude`` (scene units).

    ``direction``: ``AXIS`` (wave vector along the world ``axis``), ``VIEW`` (``axis`` is then
    the view's horizontal in world space, as the operator passes it), ``CURVATURE`` (maximal
    principal curvature), ``PICKED`` (smooth field through the mesh's selected edges) or
    ``COMPRESSION`` (``solver.compression``: across the direction in which the evaluated mesh at
    ``frame`` is most compressed against ``rest``, ``"MESH"`` the mesh before modifiers, a scene
    frame or a mesh object with the same vertices; amplitude ramped by the compression from
    ``threshold`` over ``1/gain``; the direction smoothed over ``smoothing`` wavelengths; the
    wavelength and amplitude measured on the evaluated surface; a simulation must be baked; a
    frame with no compression is refused; turns on Deforming Base: the keyframe is made for that
    frame's shape).
    ``auto_size``: wavelength and amplitude from the mesh's size (``workflow.auto_size``: a few
    median edges) instead of the values given.  ``mask_group``: a vertex group whose weights
    scale the amplitude.  ``frame``: the scene frame (default: the current one).  ``replace``
    (Regenerate): a generated keyframe already on ``frame`` gets the new wrinkles (its patches
    are kept).  An axis perpendicular to the surface everywhere (no wrinkles) is refused.  The
    mesh is checked here for everything a later step would refuse (non-manifold edges, loose
    vertices, near-degenerate faces; quads and n-gons are triangulated internally).  ``info``,
    if given, receives ``wavelength`` (scene units), ``edges_per_wave``, ``flat_share`` (0..1 of
    the area without wrinkles), ``replaced`` and for COMPRESSION ``max_compression`` (0..1) and
    ``deforming_set`` (Deforming Base was turned on).  The keyframe's ``generated`` records how it
    was made (direction, frame, sizes, rest, compression settings).  Returns the keyframe
    (``obj.cwf.keyframes`` item), which becomes the active one.
    """
    obj = _authorable(obj, "generate wrinkles")
    wavelength = settings.check("wavelength", wavelength)
    amplitude = settings.check("amplitude", amplitude)
    if direction not in DIRECTIONS:
        raise SettingError(f"Direction (direction) must be one of {', '.join(DIRECTIONS)}, got {direction!r}")
    frame = bpy.context.scene.frame_current if frame is None else frame
    old = _replaced(obj, frame, replace)
    if old is None:
        frame = _free_frame(obj, frame)
    g = _generate_inputs(obj, direction, wavelength, amplitude, auto_size, mask_group)
    snap, scale, wavelength, amplitude, mask = g.snap, g.scale, g.wavelength, g.amplitude, g.mask
    local_axis = _object_axis(obj, axis) if direction in ("AXIS", "VIEW") else None
    flat = _check_direction(obj, snap, direction, axis, local_axis, None if g.uniform else g.M)
    record = dict(direction=direction, frame=int(frame), wavelength=float(wavelength), amplitude=float(amplitude),
                  auto_size=bool(auto_size), axis=tuple(float(c) for c in axis) if local_axis is not None else (0, 0, 0))
    extra: dict = {}
    if direction == "COMPRESSION":
        key, more = _compression_key(obj, snap, int(frame), rest, wavelength / scale, amplitude / scale, mask,
                                     _compression_settings(threshold, gain, smoothing))
        record.update(more)
        extra = dict(max_compression=record["max_compression"], deforming_set=not obj.cwf.deforming)
        obj.cwf.deforming = True  # the keyframe is made for the evaluated shape of its frame
    elif g.uniform:
        key = _direction_key(obj, snap, direction, wavelength / scale, amplitude / scale, local_axis, mask)
    else:  # the asked wavelength and height in world units along the world axis (workflow.world_plane_wave)
        key = workflow.world_plane_wave(snap.mesh, g.M, _world_axis(axis), wavelength, amplitude, mask)
    workflow.check_storable(key, f"Generate on '{obj.name}' (amplitude {amplitude:g})")
    if info is not None:
        info.update(wavelength=wavelength, edges_per_wave=g.edges, flat_share=flat, replaced=old is not None, **extra)
    uid = _write_generated(obj, snap, key, frame, None if old is None else old.uid, record, f"Wrinkles @{frame}")
    return obj.cwf.keyframes[_index(obj, uid)]


def rest_choice(kind: str, frame: int = 1, object_name: str = "") -> str | int:
    """The ``rest`` argument of :func:`generate` / :func:`keyframes_from_deformation` from the
    panel's choice (``properties.REST_ITEMS``): ``"MESH"``, the frame, or the object's name."""
    if kind == "MESH":
        return "MESH"
    if kind == "FRAME":
        return int(frame)
    if kind == "OBJECT":
        if not object_name:
            raise SettingError("Rest: Object needs a Rest Object (a mesh with the same vertices and faces)")
        return object_name
    raise SettingError(f"Rest (rest) must be one of MESH, FRAME, OBJECT, got {kind!r}")


def _neighbour_omega(obj: bpy.types.Object, snap: bridge.MeshSnapshot, frame: int) -> np.ndarray | None:
    """The 1-form of the keyframe nearest before ``frame`` (else after it), or None: a new
    Compression keyframe's wave vectors agree with it in sign."""
    others = [k for k in obj.cwf.keyframes if k.frame != frame]
    if not others:
        return None
    near = min(others, key=lambda k: (k.frame > frame, abs(k.frame - frame)))
    return state.read_keyframe(obj, snap, near.uid).omega


@dataclass(frozen=True)
class _GenerateInputs:
    """What a generate step starts from: the checked snapshot, the object's mean scale, its world
    matrix's linear part ``M (3, 3)`` and whether it is uniform, the sizes in scene units (from the
    mesh with ``auto_size``), the edges per wave, the mask weights (or None)."""

    snap: bridge.MeshSnapshot
    scale: float
    M: np.ndarray
    uniform: bool
    wavelength: float
    amplitude: float
    edges: float
    mask: np.ndarray | None


def _generate_inputs(obj: bpy.types.Object, direction: str, wavelength: float, amplitude: float, auto_size: bool,
                     mask_group: str) -> _GenerateInputs:
    """The checked inputs of a generate step (:class:`_GenerateInputs`); refuses a mesh a later step
    would refuse, a non-uniform scale for a direction found in the mesh's space, and a wavelength
    the mesh cannot show (``workflow.check_wavelength``)."""
    snap = _snapshot(obj)
    check_mesh(snap.mesh.V, snap.mesh.F, obj.name)  # the object the user picked, not its mesh data
    M = _linear_part(obj, direction)
    uniform = workflow.is_uniform(M)
    scale = _object_scale(obj)
    if settings.check("auto_size", auto_size):
        wavelength, amplitude = workflow.auto_size(snap.mesh, scale, None if uniform else M)
    edges = workflow.check_wavelength(snap.mesh, wavelength, M, obj.name)
    mask = bridge.vertex_group_weights(obj, mask_group) if mask_group else None
    return _GenerateInputs(snap, scale, M, uniform, wavelength, amplitude, edges, mask)


def _direction_key(obj: bpy.types.Object, snap: bridge.MeshSnapshot, direction: str, wavelength: float,
                   amplitude: float, local_axis, mask):
    """Generate's keyframe for the AXIS, VIEW, CURVATURE and PICKED directions (object units)."""
    picks = None
    if direction == "PICKED":
        picked = bridge.read_edges(obj.data)[bridge.selected_edges(obj)]
        picks = workflow.picked_directions(snap.mesh.V, picked)
    return workflow.generate_keyframe(snap.mesh, direction, wavelength, amplitude, axis=local_axis, mask=mask, picks=picks)


def _compression_key(obj: bpy.types.Object, snap: bridge.MeshSnapshot, frame: int, rest, wavelength: float,
                     amplitude: float, mask, comp: dict):
    """Generate's COMPRESSION keyframe (object units) and what its record adds; refuses a frame
    without compression.  Its wave vectors agree in sign with the nearest keyframe's."""
    rest_arg = _rest(obj, rest)
    res = workflow.compression_keyframes(obj, snap, [frame], rest_arg, wavelength, amplitude, mask=mask,
                                         reference=_neighbour_omega(obj, snap, frame), **comp)[0]
    if isinstance(res, Exception):
        raise DeformError(f"'{obj.name}' is not compressed at frame {frame}: {res}: no wrinkles to generate. Pick a "
                          "frame where it bunches up, lower the Compression Threshold (compression_threshold), or "
                          "check its rest shape (rest)") from res
    return res.key, dict(_rest_record(rest_arg), **comp, max_compression=float(res.compression.compression.max()))


def _compression_settings(threshold: float, gain: float, smoothing: float) -> dict:
    return dict(threshold=settings.check("compression_threshold", threshold),
                gain=settings.check("compression_gain", gain),
                smoothing=settings.check("compression_smoothing", smoothing))


def _rest(obj: bpy.types.Object, rest: object):
    """The Compression rest as ``workflow.compression_rest`` takes it: ``"MESH"``, a frame, an object."""
    if isinstance(rest, str) and rest != "MESH":
        found = bpy.data.objects.get(rest)
        if found is None:
            raise SettingError(f"Rest (rest) must be 'MESH', a scene frame or a mesh object: there is no object named "
                               f"{rest!r}")
        rest = found
    if isinstance(rest, bpy.types.Object) and rest == obj:
        return "MESH"  # its own mesh before modifiers
    return rest


def _rest_record(rest) -> dict:
    if isinstance(rest, str):
        return dict(rest="MESH")
    if isinstance(rest, (int, np.integer)):
        return dict(rest="FRAME", rest_frame=int(rest))
    return dict(rest="OBJECT", rest_object=rest.name)


def _record(kf, record: dict) -> None:
    """Store how keyframe ``kf`` was generated (``CWF_PG_generated``: saved, undone with it)."""
    g = kf.generated
    g.rest, g.rest_frame, g.rest_object, g.empty, g.direction_frame = "", 0, "", False, 0
    g.threshold = g.gain = g.smoothing = g.max_compression = 0.0
    for k, v in record.items():
        setattr(g, k, v)


def keyframes_from_deformation(
    obj: bpy.types.Object | str,
    frames: tuple[int, int] | None = None,
    every: int = default("keyframe_every"),
    *,
    rest: str | int | bpy.types.Object = "MESH",
    wavelength: float = default("wavelength"),
    amplitude: float = default("amplitude"),
    auto_size: bool = False,
    threshold: float = default("compression_threshold"),
    gain: float = default("compression_gain"),
    smoothing: float = default("compression_smoothing"),
    mask_group: str = "",
    replace: bool = False,
    solve: bool = True,
    guide_frames: int | None = None,
    workers: int = default("solve_workers"),
    progress: Callable[[Progress], None] | None = None,
    cancel: Callable[[], bool] | None = None,
    info: dict | None = None,
) -> list:
    """Compression keyframes (:func:`generate`'s COMPRESSION) every ``every`` frames of the shot,
    then (``solve``) one solve over all of them (:func:`solve` with ``guide_frames``, ``workers``,
    ``progress`` and ``cancel``).

    ``frames``: ``(first, last)`` scene frames (default: the cloth or soft-body cache's range, else
    the scene's); the keyframes go on ``first, first + every, ...`` and on ``last``.  Evenly spaced
    keyframes, not the frames where the compression changes most: the artist knows where they are,
    every pair costs about the same (the pairs solve in parallel), and the solve interpolates the
    wrinkles between them whether the compression moves or not.  A frame where nothing is
    compressed (the rest frame of a falling sheet) gets a keyframe without wrinkles (amplitude 0)
    and the wave direction of the nearest frame with some, so the wrinkles fade in or out; of a run
    of such frames only one gets a keyframe (the last of a run at the start, else the first: two
    keyframes without wrinkles are no pair to solve); if no frame has any compression the step is
    refused.  Keyframes already on those frames are refused
    unless ``replace`` (generated ones only; their patches are kept).  Each keyframe is an ordinary
    one afterwards and records how it was made (``keyframe.generated``).  ``info``, if given,
    receives ``frames`` (those with a keyframe), ``empty`` (those of them without compression),
    ``skipped`` (frames without compression and without a keyframe), ``max_compression`` per
    keyframe and ``wavelength`` (scene units).  Returns the keyframes in frame order; turns on
    Deforming Base.  The keyframes are written before the solve starts: a failed or cancelled solve
    leaves them (and the previous solve), as a solve after :func:`generate` would.
    """
    obj = _authorable(obj, "generate keyframes from the deformation")
    wavelength = settings.check("wavelength", wavelength)
    amplitude = settings.check("amplitude", amplitude)
    every = settings.check("keyframe_every", every)
    comp = _compression_settings(threshold, gain, smoothing)
    workers = settings.check("solve_workers", workers)
    from . import deform

    key_frames = deform.keyframe_frames(obj, frames, every)
    guide = _guide_frames(obj, guide_frames) if solve else None
    old = _replaced_many(obj, key_frames, replace)
    g = _generate_inputs(obj, "COMPRESSION", wavelength, amplitude, auto_size, mask_group)
    snap, scale, wavelength, amplitude, mask = g.snap, g.scale, g.wavelength, g.amplitude, g.mask
    rest_arg = _rest(obj, rest)
    res = workflow.compression_keyframes(obj, snap, key_frames, rest_arg, wavelength / scale, amplitude / scale,
                                         mask=mask, **comp)
    _check_compressed(obj, key_frames, every, amplitude, res)
    base = dict(direction="COMPRESSION", wavelength=float(wavelength), amplitude=float(amplitude),
                auto_size=bool(auto_size), **_rest_record(rest_arg), **comp)
    skipped = _lone_empties(key_frames, [isinstance(r, Exception) for r in res], old)
    uids = [_write_generated(obj, snap, key, f, old.get(f), dict(base, **rec), f"Cloth @{f}")
            for f, key, rec in _cloth_keys(snap, key_frames, res) if f not in skipped]
    obj.cwf.deforming = True  # the keyframes are made for the evaluated shapes of their frames
    state.refresh_flags(obj)
    if info is not None:
        info.update(frames=[f for f in key_frames if f not in skipped], skipped=sorted(skipped),
                    empty=[f for f, r in zip(key_frames, res, strict=True) if isinstance(r, Exception) and f not in skipped],
                    max_compression=[obj.cwf.keyframes[_index(obj, u)].generated.max_compression for u in uids],
                    wavelength=wavelength)
    if solve:
        _solve_after(obj, guide_frames=guide, progress=progress, cancel=cancel, workers=workers)
    return [obj.cwf.keyframes[_index(obj, u)] for u in uids]


def _check_compressed(obj: bpy.types.Object, key_frames: list[int], every: int, amplitude: float, res: list) -> None:
    """:func:`keyframes_from_deformation`'s refusals of its results ``res`` (a keyframe or the
    exception of a frame without compression, per frame): no compression on any frame, or a
    keyframe whose amplitudes would not fit the mesh's storage."""
    if all(isinstance(r, Exception) for r in res):
        raise DeformError(f"'{obj.name}' is not compressed on any of the frames {key_frames[0]}..{key_frames[-1]} "
                          f"(every {every}): {res[0]}. No wrinkles to generate: check the rest shape (rest) or "
                          "lower the Compression Threshold (compression_threshold)") from res[0]
    for r in res:
        if not isinstance(r, Exception):
            workflow.check_storable(r.key, f"Keyframes from the deformation of '{obj.name}' (amplitude {amplitude:g})")


def _cloth_keys(snap: bridge.MeshSnapshot, frames: list[int], res: list):
    """``(frame, Keyframe, record)`` per frame of :func:`keyframes_from_deformation`: a frame
    without compression gets no wrinkles and the wave direction of the nearest frame with some."""
    made = [i for i, r in enumerate(res) if not isinstance(r, Exception)]
    for f, r in zip(frames, res, strict=True):
        if isinstance(r, Exception):
            j = min(made, key=lambda m: (abs(frames[m] - f), -frames[m]))
            key = Keyframe(omega=res[j].key.omega.copy(), amp=np.zeros(snap.mesh.nV), z=np.zeros(snap.mesh.nV, complex))
            yield f, key, dict(frame=f, empty=True, direction_frame=frames[j], max_compression=float(r.largest))
        else:
            yield f, r.key, dict(frame=f, max_compression=float(r.compression.compression.max()))


def _lone_empties(frames: list[int], empty: list[bool], existing: dict) -> set[int]:
    """The frames without compression that get no keyframe: all but one of each run of them (two
    keyframes without wrinkles side by side are no pair to solve).  A run at the start keeps its
    last frame (the wrinkles fade in just before the compression), any other its first (they fade
    out just after it).  A frame that has a keyframe to replace is kept."""
    out: set[int] = set()
    i = 0
    while i < len(frames):
        if not empty[i]:
            i += 1
            continue
        j = i
        while j + 1 < len(frames) and empty[j + 1]:
            j += 1
        keep = frames[j] if i == 0 else frames[i]
        out.update(f for f in frames[i:j + 1] if f != keep and f not in existing)
        i = j + 1
    return out


def _keyframes_at(frames: list[int]) -> tuple[str, str, str, str]:
    """``(article, 'keyframe at frame 21', 'it', 'is')`` for one frame, ``('', 'keyframes at frames
    1, 11', 'them', 'are')`` for more: the words of a refusal that names them."""
    listed = ", ".join(map(str, frames))
    if len(frames) == 1:
        return "a ", f"keyframe at frame {listed}", "it", "is"
    return "", f"keyframes at frames {listed}", "them", "are"


def _replaced_many(obj: bpy.types.Object, frames: list[int], replace: bool) -> dict[int, int]:
    """``{frame: uid}`` of the generated keyframes on ``frames`` that ``replace`` lets be replaced."""
    there = {k.frame: k for k in obj.cwf.keyframes if k.frame in frames}
    if there and not replace:
        a, what, it, _ = _keyframes_at(sorted(there))
        raise KeyframeError(f"'{obj.name}' already has {a}{what}: remove {it}, replace {it} (replace=True: generated "
                            "keyframes only), or pick other frames")
    edited = sorted(f for f, k in there.items() if k.source_uid >= 0)
    if edited:
        _, what, it, verb = _keyframes_at(edited)
        raise KeyframeError(f"'{obj.name}': the {what} {verb} edited (Create Edited Keyframe): remove {it} first "
                            "(replace=True replaces generated keyframes only)")
    return {f: k.uid for f, k in there.items()}


def _index(obj: bpy.types.Object, uid: int) -> int:
    return next(i for i, k in enumerate(obj.cwf.keyframes) if k.uid == uid)


def _write_generated(obj: bpy.types.Object, snap: bridge.MeshSnapshot, key, frame: int, uid: int | None,
                     record: dict, name: str) -> int:
    """Write a generated keyframe (new, named ``name``, or over keyframe ``uid``: Regenerate) with
    its record; returns its uid."""
    if uid is not None:
        state.write_keyframe_data(obj, snap, uid, key)
        kf = obj.cwf.keyframes[_index(obj, uid)]
        state.refresh_flags(obj)
    else:
        kf = state.add_keyframe(obj, snap, key, frame=frame, name=name)
    _record(kf, record)
    return kf.uid


def _replaced(obj: bpy.types.Object, frame: object, replace: bool):
    """The generated keyframe on ``frame`` that Regenerate replaces, or None (no keyframe there)."""
    kf = next((k for k in obj.cwf.keyframes if k.frame == frame), None)
    if kf is not None and kf.source_uid >= 0:  # first: Regenerate is not offered on it
        raise KeyframeError(
            f"Frame {frame} of '{obj.name}' holds the edited keyframe '{kf.name}', which Generate cannot replace: "
            "generate on another frame, or remove that keyframe first"
        )
    if kf is not None and not replace:
        raise KeyframeError(
            f"There is already a keyframe at frame {frame} on '{obj.name}': Regenerate replaces it, or pick another frame"
        )
    return kf


def _check_direction(obj, snap, direction: str, axis: Sequence[float], local_axis: np.ndarray | None,
                     matrix: np.ndarray | None = None) -> float:
    """Share of the surface without wrinkles; refuse a direction that gives none anywhere
    (``matrix``: a non-uniform object transform, the share then found in world space)."""
    if local_axis is None:
        return 0.0
    share = (workflow.no_wrinkle_share(snap.mesh, local_axis) if matrix is None
             else workflow.no_wrinkle_share(snap.mesh, _world_axis(axis), matrix))
    if share > 0.999:
        what = "the view direction" if direction == "VIEW" else f"the axis ({', '.join(f'{c:g}' for c in axis)})"
        raise SettingError(
            f"Direction: {what} is perpendicular to the surface of '{obj.name}' everywhere, so it would make no "
            "wrinkles: pick an axis along the surface (for a flat XY grid: X or Y)"
        )
    return share


# --- patches ----------------------------------------------------------------------------------
def _face_mask(obj: bpy.types.Object, faces: np.ndarray | Sequence[int] | None) -> np.ndarray:
    nF = len(obj.data.polygons)
    if faces is None:
        return bridge.selected_faces(obj)
    f = np.asarray(faces)
    if f.size == 0:
        return np.zeros(nF, dtype=bool)
    if f.dtype == bool:
        if f.shape != (nF,):
            raise SelectionError(f"faces must be a ({nF},) bool mask (one per face of '{obj.name}'), got shape {f.shape}")
        return f.copy()
    if f.ndim != 1 or not np.issubdtype(f.dtype, np.integer):
        raise SelectionError(f"faces must be face indices or a ({nF},) bool mask, got {f.dtype} of shape {f.shape}")
    if f.min() < 0 or f.max() >= nF:
        raise SelectionError(f"face index out of range 0..{nF - 1}: {int(f.min() if f.min() < 0 else f.max())}")
    m = np.zeros(nF, dtype=bool)
    m[f] = True
    return m


def add_patch(
    obj: bpy.types.Object | str,
    *,
    faces: np.ndarray | Sequence[int] | None = None,
    vertex_group: str | None = None,
    rotate_deg: float = default("rotate_deg"),
    freq_scale: float = default("freq_scale"),
    amp_scale: float = default("amp_scale"),
    radius: int = default("radius"),
    interface: int = default("interface"),
    keep_amp_freq: bool = False,
    keyframe: int | None = None,
):
    """Add a patch with its edit operation to a keyframe (default: the active one).

    The patch is ``faces`` (a ``(nF,)`` bool mask or face indices; default: the mesh's selected
    faces) grown by ``radius`` edge rings, or the vertex group ``vertex_group`` (its weights are
    the falloff).  ``interface`` rings blend the edit into the surroundings.  Returns the patch
    (``keyframe.patches`` item), which becomes the active one.
    """
    obj = _authorable(obj, "add a patch")
    ops = {
        "rotate_deg": settings.check("rotate_deg", rotate_deg),
        "freq_scale": settings.check("freq_scale", freq_scale),
        "amp_scale": settings.check("amp_scale", amp_scale),
        "radius": settings.check("radius", radius),
        "interface": settings.check("interface", interface),
        "keep_amp_freq": settings.check("keep_amp_freq", keep_amp_freq),
    }
    kf = _keyframe(obj, keyframe)
    if vertex_group is not None and faces is not None:
        raise SelectionError("Give faces or vertex_group for a patch, not both")
    if vertex_group is not None:
        w = bridge.vertex_group_weights(obj, vertex_group)
        workflow.check_patch_weights(w, f"Vertex group '{vertex_group}'")
        return state.add_patch(obj, kf, vertex_group=vertex_group, n_seed=int(np.count_nonzero(w)), **ops)
    snap = _snapshot(obj)
    mask = _face_mask(obj, faces)
    workflow.check_patch_faces(snap, mask, ops["radius"])
    return state.add_patch(obj, kf, faces=mask, n_seed=int(mask.sum()), **ops)


def remove_patch(obj: bpy.types.Object | str, index: int | None = None, *, keyframe: int | None = None) -> None:
    """Remove patch ``index`` (default: the active one) of a keyframe (default: the active one)."""
    obj = _authorable(obj, "remove a patch")
    kf = _keyframe(obj, keyframe)
    i = kf.active_patch if index is None else index
    if not len(kf.patches):
        raise SelectionError(f"Keyframe '{kf.name}' of '{obj.name}' has no patches")
    if not isinstance(i, (int, np.integer)) or not 0 <= i < len(kf.patches):
        raise SelectionError(f"Patch index {i!r} is out of range: keyframe '{kf.name}' has {len(kf.patches)} patches")
    state.remove_patch(obj, kf, int(i))


# --- edit and keyframes -----------------------------------------------------------------------
def edit(
    obj: bpy.types.Object | str,
    *,
    frame: int | None = None,
    keyframe: int | None = None,
    rotate_deg: float | None = None,
    freq_scale: float | None = None,
    amp_scale: float | None = None,
):
    """Create the edited keyframe of a keyframe (default: the active one) at ``frame`` (default: its
    frame + ``obj.cwf.edit_frame_offset``): its patches' operations applied, or with no patches the
    global edit stored on the source keyframe (``edit_rotate_deg``/``edit_freq_scale``/``edit_amp_scale``,
    which ``rotate_deg``/``freq_scale``/``amp_scale`` set first: an edit's settings belong to its keyframe).
    Returns the new keyframe, which becomes the active one.
    """
    obj = _authorable(obj, "create an edited keyframe")
    src = _keyframe(obj, keyframe)
    overrides = {k: v for k, v in (("rotate_deg", rotate_deg), ("freq_scale", freq_scale), ("amp_scale", amp_scale))
                 if v is not None}
    if overrides and len(src.patches):
        raise SettingError(
            f"Keyframe '{src.name}' has patches, whose own settings apply: rotate_deg/freq_scale/amp_scale are "
            "for a global edit (a keyframe without patches)"
        )
    checked = {k: settings.check("global_rotate_deg" if k == "rotate_deg" else k, v) for k, v in overrides.items()}
    frame = (_free_frame(obj, frame) if frame is not None else
             _free_frame(obj, src.frame + obj.cwf.edit_frame_offset,
                         f" (the source keyframe's frame {src.frame} + Frame Offset {obj.cwf.edit_frame_offset})"))
    snap = _snapshot(obj)
    before = {k: getattr(src, f"edit_{k}") for k in checked}
    for k, v in checked.items():
        setattr(src, f"edit_{k}", v)
    try:
        res = workflow.compute_edit(obj, snap, src)
        workflow.check_storable(res.key, f"Edit of '{src.name}' on '{obj.name}'")
    except BaseException:  # refused: the source keyframe's settings as they were
        for k, v in before.items():
            setattr(src, f"edit_{k}", v)
        raise
    return state.add_keyframe(
        obj, snap, res.key, frame=frame, name=f"Edit @{frame}", source_uid=src.uid,
        face_flag=None if res.is_global else res.face_flag, is_global=bool(res.is_global),
    )


def add_keyframe(obj: bpy.types.Object | str, frame: int | None = None, *, keyframe: int | None = None):
    """A copy of a keyframe (default: the active one) at ``frame`` (default: the current frame),
    to edit afterwards.  Returns the new keyframe, which becomes the active one."""
    obj = _authorable(obj, "add a keyframe")
    src = _keyframe(obj, keyframe)
    frame = _free_frame(obj, bpy.context.scene.frame_current if frame is None else frame)
    snap = _snapshot(obj)
    key = state.read_keyframe(obj, snap, src.uid)
    return state.add_keyframe(obj, snap, key, frame=frame, name=f"Copy @{frame}", source_uid=src.uid)


def clear(obj: bpy.types.Object | str) -> None:
    """Remove all keyframes, patches and the solve of ``obj`` (a bake is kept: :func:`remove_bake`)."""
    state.clear_object(_authorable(obj, "clear the wrinkles"))


def remove_keyframe(obj: bpy.types.Object | str, keyframe: int | None = None) -> None:
    """Remove a keyframe (default: the active one) with its patches and data."""
    obj = _authorable(obj, "remove a keyframe")
    kf = _keyframe(obj, keyframe)
    state.remove_keyframe(obj, list(obj.cwf.keyframes).index(kf))


# --- solve ------------------------------------------------------------------------------------
@_registered_job(JobKind.SOLVE, "solve")
def solve(
    obj: bpy.types.Object | str,
    *,
    guide_frames: int | None = None,
    progress: Callable[[Progress], None] | None = None,
    cancel: Callable[[], bool] | None = None,
    workers: int = default("solve_workers"),
) -> state.Solution:
    """Solve the wrinkle evolution between every consecutive keyframe pair, blocking.

    ``guide_frames`` per pair (default: ``obj.cwf.frames_per_segment``).  ``progress(p)`` gets a
    :class:`Progress` (pair, iteration, energy, gradient norm, fraction) after each Newton
    iteration (with several pairs: after each poll of their worker processes, the fraction their
    mean); ``cancel()`` returning True stops the solve with ``solver.SolveCancelled`` and
    leaves the previous solve in place.  Several pairs are solved at once in ``workers`` worker
    processes (``pipeline.pair_pool``; 0: one per CPU core; the result is the same bit for bit
    with any number).  Returns the stored solution.  A registered job (``jobs``): refused with
    :class:`JobBusyError` while a solve or bake runs, and refusing them (and every authoring step)
    until it returns, also from ``progress`` and ``cancel``.
    """
    obj = _editable(obj)
    workers = settings.check("solve_workers", workers)
    job = prepare_solve(obj, guide_frames)
    result = RUNNER.run_blocking(job.payload, on_progress=progress, expected_iters=EXPECTED_ITERS, cancel=cancel,
                                 workers=workers)
    return workflow.apply_result(obj, job.snap, job.keyframes, result, deforming=job.deforming)


def _solve_after(obj: bpy.types.Object, **kw) -> state.Solution:
    """:func:`solve` (for a step whose ``solve`` argument hides it)."""
    return solve(obj, **kw)


@dataclass
class SolveInput:
    """What a solve of an object needs, read on the main thread: the mesh snapshot, the worker
    payload (``solver.worker.solve_segments``) and the keyframes in timeline order."""

    snap: bridge.MeshSnapshot
    payload: dict
    keyframes: list
    n_frames: int

    @property
    def deforming(self) -> bool:
        return "positions" in self.payload


def prepare_solve(obj: bpy.types.Object | str, guide_frames: int | None = None, *,
                  sampled: np.ndarray | None = None) -> SolveInput:
    """Validate and snapshot a solve of ``obj`` (blocking :func:`solve` and the modal operator).

    ``sampled (T, nV, 3)``: a deforming base's positions at :func:`solve_sample_times`, when the
    caller sampled them already (the UI samples a few frames per timer tick); else sampled here.
    It only reads, so a running job does not refuse it: the UI's solve prepares from inside its
    own job (``solve_session.SolveTask``, after sampling); :func:`solve` is refused instead.
    """
    obj = _editable(obj)
    n = _guide_frames(obj, guide_frames)
    snap = _snapshot(obj)
    if not obj.cwf.deforming:  # the solve on the mesh data must be of the shape shown
        from . import deform

        deform.check_shown_shape(obj, [k.frame for k in workflow.solve_keyframes(obj)], "solve")
    payload, kfs = workflow.build_payload(obj, snap, n, sampled=sampled)
    return SolveInput(snap, payload, kfs, n)


def solve_sample_times(obj: bpy.types.Object | str, guide_frames: int | None = None) -> tuple[int, np.ndarray]:
    """The checked guide frame count and the distinct scene times ``(T,)`` at which a deforming
    base is sampled for a solve of ``obj`` (for :func:`prepare_solve`'s ``sampled``).  Only
    reads, as :func:`prepare_solve`."""
    from . import deform

    obj = _editable(obj)
    n = _guide_frames(obj, guide_frames)
    return n, deform.guide_sample_times([k.frame for k in workflow.solve_keyframes(obj)], n)


def solve_estimate(obj: bpy.types.Object | str, guide_frames: int | None = None, *,
                   workers: int = default("solve_workers")) -> SolveCost:
    """What a :func:`solve` of ``obj`` will cost on this machine, before it starts
    (``pipeline.solve_cost``: an order of magnitude from the vertex count, the guide frames, each
    pair's kind and the pairs solved at once).  Only reads; refuses what :func:`solve` refuses
    of its settings and keyframes (fewer than two: :class:`SolveError`)."""
    obj = _object(obj)
    n = _guide_frames(obj, guide_frames)
    workers = settings.check("solve_workers", workers)
    workflow.solve_keyframes(obj)  # at least two
    local = workflow.local_pairs(obj)
    return solve_cost.estimate(len(obj.data.vertices), n, local, worker_count(workers, len(local)))


def _guide_frames(obj: bpy.types.Object, guide_frames: int | None) -> int:
    return settings.check("guide_frames", obj.cwf.frames_per_segment if guide_frames is None else guide_frames)


# --- bake -------------------------------------------------------------------------------------
@_registered_job(JobKind.BAKE, "bake")
def bake(
    obj: bpy.types.Object | str,
    request: BakeRequest | None = None,
    *,
    progress: Callable[[int, int], None] | None = None,
    cancel: Callable[[], bool] | None = None,
    scheduler: str | None = None,
    worker_wait: float | None = None,
    **values,
) -> BakeResult:
    """Bake the solved wrinkle animation of ``obj`` (see :func:`cwf_addon.bake_scene.bake`).

    The settings are keywords (``values``; the fields of
    :class:`~..pipeline.bake_request.BakeRequest`, their defaults from ``pipeline.settings``) or
    one ``request`` (:func:`bake_request`), checked once before anything is done:
    ``mode``: ``'PC2'`` (point cache + Mesh Cache modifier, default), ``'SHAPE_KEYS'`` or
    ``'MAPS'`` (animated height and normal maps in the mesh's UV map, on ``obj`` itself: no new
    object; ``resolution=2048``, ``maps=("height", "normal")``, ``uv_map=None`` (the active one),
    ``margin=16``, ``normal_convention="OPENGL"`` (``"DIRECTX"``: Unreal), ``normal_depth=8``,
    ``height_precision="HALF"``, ``use_maps=False`` (wire them into the materials now, as
    :func:`apply_maps`)); ``levels``: CWF upsampling levels; ``frames``: ``(first, last)``
    integer scene frames (default the keyframe range); ``out``: the PC2 or maps folder
    (``//cwf_cache``, ``//cwf_maps``; ``//`` = next to the .blend); ``scale``: wrinkle
    displacement multiplier; ``workers``: upsampling processes (headless only); ``offset_only``
    (default ``obj.cwf_bake.offset_only``): the PC2 holds only the wrinkle offset, for a Mesh
    Cache in Integrate mode; ``hide_source``; ``chunk_frames``: frames per Dask task;
    ``allow_provisional``: a provisional solve (the best result so far of a UI solve still
    refining, or stopped before it finished and saved so) is refused with
    :class:`ProvisionalSolveError` unless True.  ``progress(done, n)`` after each frame;
    ``cancel()`` returning True raises :class:`BakeCancelled`.  ``scheduler``: a Dask scheduler
    (``tcp://HOST:PORT``, a ``Client`` or a cluster) whose workers bake ``chunk_frames`` frames a
    task into the (shared) PC2 folder (:mod:`cwf_addon.farm`); ``worker_wait``: seconds it waits
    while the cluster has no worker before it stops (default: the setting, 60).  A registered job
    (``jobs``), as :func:`solve`.
    """
    obj = _object(obj)
    request = bake_scene.bake_request(obj, request, **values)
    if scheduler is not None:
        from . import farm

        return farm.bake_on_cluster(obj, scheduler, request, progress=progress, worker_wait=worker_wait, cancel=cancel)
    if worker_wait is not None:
        raise SettingError("worker_wait is for a bake on a Dask cluster (scheduler=...): leave it out")
    return bake_scene.bake(obj, request, progress=progress, cancel=cancel)


def plan_bake(obj: bpy.types.Object | str, request: BakeRequest | None = None, **values) -> bake_scene.BakePlan:
    """The first step of a bake that runs in steps (the UI's background bake): the settings
    (as :func:`bake` takes them) checked as :func:`bake` checks them, a
    :class:`cwf_addon.bake_scene.BakePlan` back, nothing changed.  Then
    ``bake_scene.compute_frames`` (any thread) and ``bake_scene.install_bake`` (main thread); a
    deforming base's positions are the caller's (``plan.needs_positions``)."""
    obj = _object(obj)
    return bake_scene.plan_bake(obj, bake_scene.bake_request(obj, request, **values), sample=False)


def bake_request(obj: bpy.types.Object | str, request: BakeRequest | None = None, **values) -> BakeRequest:
    """The checked :class:`~..pipeline.bake_request.BakeRequest` of a bake of ``obj`` from the
    settings :func:`bake` takes (what the operators and the command line build once and hand on);
    a bad or unknown setting raises :class:`SettingError` (a ``BakeSettingError``) naming it."""
    return bake_scene.bake_request(_object(obj), request, **values)


@_registered_job(JobKind.SOLVE, "solve")
def solve_on_cluster(obj: bpy.types.Object | str, scheduler, *, n_frames: int | None = None,
                     progress: Callable[[int, int], None] | None = None, worker_wait: float | None = None,
                     cancel: Callable[[], bool] | None = None):
    """Solve every keyframe pair of ``obj`` as one task each on a Dask cluster (``scheduler``:
    ``tcp://HOST:PORT``, a ``Client`` or a cluster) and store the solve (:mod:`cwf_addon.farm`);
    ``worker_wait`` and ``cancel`` as :func:`bake`'s."""
    from . import farm

    return farm.solve_on_cluster(_object(obj), scheduler, n_frames=n_frames, progress=progress, worker_wait=worker_wait,
                                 cancel=cancel)


def remove_bake(obj: bpy.types.Object | str, *, delete_files: bool = False) -> list[str]:
    """Delete ``obj``'s bake (object, mesh, modifier, action, files); returns the files taken
    away.  They are kept aside until no undo step can bring the bake back (another file opened,
    Blender quit: ``bake_undo``), so an undo restores a working bake; ``delete_files=True``
    deletes them for good (an undo then brings back a bake whose cache is missing:
    :func:`missing_cache_files`)."""
    return bake_scene.remove_bake(_object(obj), delete_files=delete_files)


def missing_cache_files(obj: bpy.types.Object | str) -> list[str]:
    """The cache files ``obj``'s bake record names that are missing or hold another bake (deleted
    for good, or by hand): re-bake it.  Empty when the bake is whole (or there is none)."""
    return bake_undo.missing_files(_object(obj))


# --- rendering --------------------------------------------------------------------------------

_EGL_CACHE: dict[str, bool] = {}

_PROBE = r"""
import sys
try:
    import bpy
except ImportError:
    sys.exit(3)
sc = bpy.context.scene
sc.render.engine = "BLENDER_WORKBENCH"
sc.render.resolution_x = sc.render.resolution_y = 8
sc.render.filepath = sys.argv[-1]
cam = bpy.data.objects.new("c", bpy.data.cameras.new("c"))
sc.collection.objects.link(cam)
sc.camera = cam
bpy.ops.render.render(write_still=True)
"""


def egl_available(timeout: float = 120.0) -> bool:
    """Whether GPU engines (Workbench, EEVEE) can render here.

    Without a usable EGL/GL context they abort the whole process (not a Python exception), so the
    probe renders an 8x8 Workbench image in a child process and checks it exited cleanly.
    """
    if "ok" in _EGL_CACHE:
        return _EGL_CACHE["ok"]
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "probe.png")
        if _is_blender_binary():
            cmd = [bpy.app.binary_path, "-b", "--factory-startup", "--python-exit-code", "1",
                   "--python-expr", _PROBE, "--", out]
        else:
            cmd = [sys.executable, "-c", _PROBE, out]
        try:
            proc = subprocess.run(cmd, capture_output=True, timeout=timeout, check=False)
            ok = proc.returncode == 0 and os.path.isfile(out)
        except (OSError, subprocess.TimeoutExpired):
            ok = False
    _EGL_CACHE["ok"] = ok
    return ok


def _is_blender_binary() -> bool:
    # In Blender itself ``sys.executable`` is the bundled Python, ``binary_path`` Blender;
    # under the bpy module ``binary_path`` is empty.
    return bool(bpy.app.binary_path) and Path(bpy.app.binary_path).name.lower().startswith("blender")


def pick_engine(engine: str = "AUTO") -> str:
    """Blender engine id for ``engine`` in AUTO/CYCLES/WORKBENCH/EEVEE.

    AUTO is Workbench when EGL works here, else Cycles (CPU).  Asking for Workbench or EEVEE
    without EGL raises :class:`RenderError` instead of letting Blender abort.
    """
    engine = engine.upper()
    if engine == "AUTO":
        return ENGINES["WORKBENCH"] if egl_available() else ENGINES["CYCLES"]
    if engine not in ENGINES:
        raise RenderError(f"Unknown render engine '{engine}': use AUTO, CYCLES, WORKBENCH or EEVEE")
    if engine in ("WORKBENCH", "EEVEE") and not egl_available():
        raise RenderError(
            f"{engine.title()} needs an OpenGL/EGL context, which this machine does not provide "
            "(headless without Mesa EGL): use --engine CYCLES (or AUTO)"
        )
    return _engine_id(engine)


def _engine_id(engine: str, listed: Iterable[str] | None = None) -> str:
    """Blender's id for ``engine`` (a key of ENGINES). EEVEE is a feature test on ``listed``
    (default: the ids of ``RenderSettings.engine``'s enum): ``BLENDER_EEVEE`` where Blender lists
    it (5.0+), else ``BLENDER_EEVEE_NEXT`` (4.2-4.5)."""
    ident = ENGINES[engine]
    if engine != "EEVEE":
        return ident
    if listed is None:
        listed = bpy.types.RenderSettings.bl_rna.properties["engine"].enum_items.keys()
    return ident if ident in listed else EEVEE_NEXT


def render(
    frames: Iterable[int] | None = None,
    out: str = "//frames",
    *,
    engine: str = "AUTO",
    scene: bpy.types.Scene | None = None,
    resolution: tuple[int, int] | None = None,
    samples: int = 16,
    prefix: str = "frame_",
) -> list[Path]:
    """Render ``frames`` (default: the scene range) to ``out/<prefix>NNNN.png``; return the files.

    Cycles renders on the CPU with ``samples`` samples and the denoiser off (it may be missing in
    minimal builds).  Raises :class:`RenderError` on a missing camera or engine or a bad folder.
    """
    samples = settings.check("samples", samples)
    scene = scene or bpy.context.scene
    if scene.camera is None:
        raise RenderError(f"Scene '{scene.name}' has no camera: add one (or set scene.camera) before rendering")
    frames = list(frames) if frames is not None else list(range(scene.frame_start, scene.frame_end + 1))
    if not frames:
        raise RenderError("No frames to render")
    frames = [settings.check("frame", f) for f in frames]  # integers (1.5 is refused, never truncated)
    if resolution is not None:
        if not isinstance(resolution, (tuple, list)) or len(resolution) != 2:
            raise SettingError(f"Resolution (resolution) must be (width, height), got {resolution!r}")
        resolution = tuple(settings.check("resolution", v) for v in resolution)
    try:
        folder, _ = bake_scene.resolve_output_dir(out)
        bake_scene.ensure_folder(folder)
    except BakeError as exc:  # the same folder rules as a bake's, reported as a render error
        raise RenderError(str(exc)) from exc
    r = scene.render
    r.engine = pick_engine(engine)
    if r.engine == "CYCLES":
        scene.cycles.device = "CPU"
        scene.cycles.samples = int(samples)
        scene.cycles.use_denoising = False
    if resolution is not None:
        r.resolution_x, r.resolution_y = (int(v) for v in resolution)
        r.resolution_percentage = 100
    r.image_settings.file_format = "PNG"
    written = []
    old_path, old_frame = r.filepath, scene.frame_current
    try:
        for f in frames:
            scene.frame_set(int(f))
            path = folder / f"{prefix}{int(f):04d}.png"
            r.filepath = str(path)
            try:
                bpy.ops.render.render(write_still=True, scene=scene.name)
            except RuntimeError as exc:  # Blender reports a failed render as an operator error
                raise RenderError(f"Rendering frame {f} failed: {str(exc).removeprefix('Error: ').strip()}") from exc
            if not path.is_file():
                raise RenderError(f"Rendering frame {f} wrote no image at {path}")
            written.append(path)
    finally:
        r.filepath = old_path
        scene.frame_set(old_frame)
    return written


def add_camera_and_light(target: bpy.types.Object, scene: bpy.types.Scene | None = None) -> bpy.types.Object:
    """A camera aimed at ``target`` from above-front (fitting its bounds) plus a sun; returns the camera.

    For headless renders of files that have none; the objects are named ``CWF Camera``/``CWF Sun``.
    """
    from mathutils import Vector

    scene = scene or bpy.context.scene
    corners = [target.matrix_world @ Vector(c) for c in target.bound_box]
    center = sum(corners, Vector()) / 8.0
    radius = max((c - center).length for c in corners) or 1.0
    cam = bpy.data.objects.new("CWF Camera", bpy.data.cameras.new("CWF Camera"))
    cam.data.lens = 50.0
    cam.location = center + Vector((0.0, -2.2, 1.6)).normalized() * radius * 3.2
    cam.rotation_euler = (center - cam.location).to_track_quat("-Z", "Y").to_euler()
    sun = bpy.data.objects.new("CWF Sun", bpy.data.lights.new("CWF Sun", "SUN"))
    sun.data.energy = 3.0
    sun.rotation_euler = (0.7, 0.2, 0.6)
    for ob in (cam, sun):
        scene.collection.objects.link(ob)
    scene.camera = cam
    return cam


# --- wrinkle maps and export (issue 20) -------------------------------------------------------
def apply_maps(obj: bpy.types.Object | str, sidecar: str | None = None, *,
               displacement: str = settings.default("map_displacement")) -> list[bpy.types.Material]:
    """Use Wrinkle Maps: wire the object's baked wrinkle maps into its material(s).

    ``sidecar``: the maps' JSON sidecar (default: the last map bake recorded on ``obj``).  Adds per
    map an image-sequence texture (frame offset, auto refresh, Non-Color), a Normal Map node into
    the shader's Normal input and a Displacement node into the Material Output; ``displacement``
    is the materials' displacement method meanwhile: ``BOTH`` (default: Displacement and Bump,
    Cycles on a smooth-shaded base), ``BUMP`` (Bump Only: a flat-shaded base, whose faces true
    displacement would pull apart), ``NONE`` (the node not linked: EEVEE, whose bump adds to the
    normal map) or ``DISPLACEMENT``.  The rest of each node tree is left as it was; an object without a
    material, and every empty slot, gets the wrinkle material ``<object> Wrinkles``.  Re-applying
    replaces the previous wrinkle-map nodes.  Returns the materials changed.
    Raises :class:`BakeError`, before anything changes, when there are no maps, a file of the
    sequence is missing, the UV map they were baked in is gone, or a material (or, for an empty
    slot, the mesh) is used by another object too (``material_maps.check``).
    """
    from . import maps, material_maps

    obj = _object(obj)
    if sidecar is None:
        rec = maps.maps_record(obj)
        if rec is None:
            raise BakeError(f"'{obj.name}' has no wrinkle maps: bake them first (mode MAPS)")
        sidecar = rec["sidecar"]
    return material_maps.apply(obj, maps.read_sidecar(sidecar), displacement)


def remove_maps(obj: bpy.types.Object | str) -> list[bpy.types.Material]:
    """Remove Wrinkle Maps: take exactly the nodes :func:`apply_maps` added out of the object's
    materials and restore the links and displacement method they replaced (a material made for
    the maps leaves the slots it filled or added, and is removed).  The map files stay.  Raises :class:`CWFError` when there are none."""
    from . import material_maps

    obj = _object(obj)
    if not material_maps.has_maps(obj):
        raise CWFError(f"'{obj.name}' has no wrinkle maps in its materials")
    return material_maps.remove(obj)


def export(obj: bpy.types.Object | str, path: str) -> Path:
    """Write the bake of ``obj`` as USD (``.usd``/``.usda``/``.usdc``) or Alembic (``.abc``) with
    Blender's own exporters: time-sampled points over the bake's frames (the PC2 or shape-key
    object; a MAPS bake: the object itself, its own modifiers evaluated, its maps' files referenced
    as user properties and, in USD, its materials).  Returns the absolute path; a failed export
    keeps a previous file."""
    from . import export as export_mod

    return export_mod.export(_object(obj), path)


__all__ += ["apply_maps", "remove_maps", "export"]
