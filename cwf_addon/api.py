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

from ..pipeline import settings
from ..pipeline.bake_request import BakeRequest
from ..pipeline.errors import (
    BakeCancelled,
    BakeError,
    CWFError,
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
from ..pipeline.settings import default
from ..pipeline.solve_jobs import RUNNER, Progress
from . import bake_scene, bridge, jobs, state, workflow
from .bake_scene import BakeResult
from .jobs import JobKind

__all__ = [
    "generate",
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
    "remove_bake",
    "render",
    "egl_available",
    "pick_engine",
    "add_camera_and_light",
    "CWFError",
    "MeshError",
    "StaleDataError",
    "SettingError",
    "SelectionError",
    "KeyframeError",
    "SolveError",
    "JobBusyError",
    "BakeError",
    "ProvisionalSolveError",
    "RenderError",
    "BakeCancelled",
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
            names = ", ".join(sorted(o.name for o in bpy.data.objects if o.type == "MESH")[:20]) or "none"
            raise CWFError(f"No object named '{obj}' in this .blend (mesh objects: {names})")
        obj = found
    if obj is None:
        raise CWFError("No object given")
    if obj.type != "MESH":
        raise MeshError(f"'{obj.name}' is a {obj.type.lower()}, not a mesh")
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


def _free_frame(obj: bpy.types.Object, frame: object) -> int:
    if isinstance(frame, bool) or not isinstance(frame, (int, np.integer)):
        raise SettingError(f"Frame must be an integer scene frame, got {frame!r}")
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
):
    """Generate the first keyframe: waves of ``wavelength`` and ``amplitude`` (scene units).

    ``direction``: ``AXIS`` (wave vector along the world ``axis``), ``VIEW`` (``axis`` is then
    the view's horizontal in world space, as the operator passes it), ``CURVATURE`` (maximal
    principal curvature) or ``PICKED`` (smooth field through the mesh's selected edges).
    ``auto_size``: wavelength and amplitude from the mesh's size (``workflow.auto_size``: a few
    median edges) instead of the values given.  ``mask_group``: a vertex group whose weights
    scale the amplitude.  ``frame``: the scene frame (default: the current one).  ``replace``
    (Regenerate): a generated keyframe already on ``frame`` gets the new wrinkles (its patches
    are kept).  An axis perpendicular to the surface everywhere (no wrinkles) is refused.  The
    mesh is checked here for everything a later step would refuse (non-manifold edges, loose
    vertices, near-degenerate faces; quads and n-gons are triangulated internally).  ``info``,
    if given, receives ``wavelength`` (scene units), ``edges_per_wave``, ``flat_share`` (0..1 of
    the area without wrinkles) and ``replaced``.  Returns the keyframe (``obj.cwf.keyframes``
    item), which becomes the active one.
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
    snap = _snapshot(obj)
    check_mesh(snap.mesh.V, snap.mesh.F, obj.data.name)
    M = _linear_part(obj, direction)
    uniform = workflow.is_uniform(M)
    scale = _object_scale(obj)
    if auto_size:
        wavelength, amplitude = workflow.auto_size(snap.mesh, scale, None if uniform else M)
    edges = workflow.check_wavelength(snap.mesh, wavelength, M, obj.name)
    mask = bridge.vertex_group_weights(obj, mask_group) if mask_group else None
    local_axis = _object_axis(obj, axis) if direction in ("AXIS", "VIEW") else None
    flat = _check_direction(obj, snap, direction, axis, local_axis, None if uniform else M)
    picks = None
    if direction == "PICKED":
        picked = bridge.read_edges(obj.data)[bridge.selected_edges(obj)]
        picks = workflow.picked_directions(snap.mesh.V, picked)
    if uniform:
        key = workflow.generate_keyframe(
            snap.mesh, direction, wavelength / scale, amplitude / scale, axis=local_axis, mask=mask, picks=picks
        )
    else:  # the asked wavelength and height in world units along the world axis (workflow.world_plane_wave)
        key = workflow.world_plane_wave(snap.mesh, M, _world_axis(axis), wavelength, amplitude, mask)
    workflow.check_storable(key, f"Generate on '{obj.name}' (amplitude {amplitude:g})")
    if info is not None:
        info.update(wavelength=wavelength, edges_per_wave=edges, flat_share=flat, replaced=old is not None)
    if old is not None:
        state.write_keyframe_data(obj, snap, old.uid, key)
        state.refresh_flags(obj)
        return old
    return state.add_keyframe(obj, snap, key, frame=frame, name=f"Wrinkles @{frame}")


def _replaced(obj: bpy.types.Object, frame: object, replace: bool):
    """The generated keyframe on ``frame`` that Regenerate replaces, or None (no keyframe there)."""
    kf = next((k for k in obj.cwf.keyframes if k.frame == frame), None)
    if kf is not None and not replace:
        raise KeyframeError(
            f"There is already a keyframe at frame {frame} on '{obj.name}': Regenerate replaces it, or pick another frame"
        )
    if kf is not None and kf.source_uid >= 0:
        raise KeyframeError(
            f"The keyframe at frame {frame} ('{kf.name}') is an edited keyframe: remove it first, or go to a generated one"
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
        "keep_amp_freq": bool(keep_amp_freq),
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
    frame = _free_frame(obj, src.frame + obj.cwf.edit_frame_offset if frame is None else frame)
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
) -> state.Solution:
    """Solve the wrinkle evolution between every consecutive keyframe pair, blocking.

    ``guide_frames`` per pair (default: ``obj.cwf.frames_per_segment``).  ``progress(p)`` gets a
    :class:`Progress` (pair, iteration, energy, gradient norm, fraction) after each Newton
    iteration; ``cancel()`` returning True stops the solve with ``solver.SolveCancelled`` and
    leaves the previous solve in place.  Returns the stored solution.  A registered job
    (``jobs``): refused with :class:`JobBusyError` while a solve or bake runs, and refusing them
    (and every authoring step) until it returns, also from ``progress`` and ``cancel``.
    """
    obj = _editable(obj)
    job = prepare_solve(obj, guide_frames)
    result = RUNNER.run_blocking(job.payload, on_progress=progress, expected_iters=EXPECTED_ITERS, cancel=cancel)
    return workflow.apply_result(obj, job.snap, job.keyframes, result, deforming=job.deforming)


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
    ``mode``: ``'PC2'`` (point cache + Mesh Cache modifier, default) or ``'SHAPE_KEYS'``;
    ``levels``: CWF upsampling levels; ``frames``: ``(first, last)`` integer scene frames (default
    the keyframe range); ``out``: PC2 folder, ``//`` = next to the .blend; ``scale``: wrinkle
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


def remove_bake(obj: bpy.types.Object | str) -> list[str]:
    """Delete ``obj``'s bake (object, mesh, modifier, action, files); returns deleted files."""
    return bake_scene.remove_bake(_object(obj))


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
