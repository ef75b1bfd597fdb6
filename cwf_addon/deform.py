"""The evaluated shape of an animated base mesh, sampled per frame into arrays (issue 7).

A "deforming" CWF object (``Object.cwf.deforming``) is solved and baked on its *evaluated*
geometry: shape keys, armature, cloth or soft body, Mesh Cache and deform modifiers, evaluated by
the depsgraph at every guide frame (``frame_set`` with a subframe for guide times between scene
frames) and at every baked frame.  The modifier stack is used up to, not including, a CWF bake
modifier (a Mesh Cache named ``CWF...``): it and the modifiers after it are switched off while
sampling.

The topology must stay that of ``obj.data`` (same vertex count and face corners); a modifier
that changes it (subdivision, decimate, remesh, ...) is refused with the frame where it happened.
Positions are object space, float64, in the solver's vertex order (Blender's, unchanged).

Every sampler restores the scene's frame and the modifiers' viewport switches, also on error, so
a refused request leaves the scene as it was.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable
from pathlib import Path

import bpy
import numpy as np

from ..pipeline.errors import DeformError
from . import bridge

#: modifier types that only move vertices (anything else may change the topology)
DEFORM_ONLY = frozenset({
    "ARMATURE", "CAST", "CLOTH", "COLLISION", "CORRECTIVE_SMOOTH", "CURVE", "DISPLACE", "HOOK",
    "LAPLACIANDEFORM", "LAPLACIANSMOOTH", "LATTICE", "MESH_CACHE", "MESH_DEFORM", "SHRINKWRAP",
    "SIMPLE_DEFORM", "SMOOTH", "SOFT_BODY", "SURFACE_DEFORM", "WARP", "WAVE",
})


def is_cwf_bake_modifier(mod: bpy.types.Modifier) -> bool:
    return mod.type == "MESH_CACHE" and mod.name.startswith("CWF")


def active_stack(obj: bpy.types.Object) -> list[bpy.types.Modifier]:
    """The modifiers evaluated for CWF: those before the first CWF bake modifier."""
    out = []
    for mod in obj.modifiers:
        if is_cwf_bake_modifier(mod):
            break
        out.append(mod)
    return out


def guide_scene_times(key_frames: Iterable[int], n_frames: int) -> np.ndarray:
    """``(K-1, n_frames)`` scene times of the guide frames between consecutive keyframes."""
    kf = np.asarray(list(key_frames), dtype=np.float64)
    t = np.linspace(0.0, 1.0, n_frames)
    return kf[:-1, None] + t[None, :] * (kf[1:] - kf[:-1])[:, None]


# --------------------------------------------------------------------------- cache ranges
def _mdd_frames(path: Path) -> int:
    with open(path, "rb") as fh:
        head = fh.read(8)
    if len(head) < 8:
        raise DeformError(f"Mesh cache file {path} is too short to be an MDD file")
    return struct.unpack(">ii", head)[0]


def _cache_frames(mod: bpy.types.Modifier) -> int:
    from ..pipeline import pc2

    path = Path(bpy.path.abspath(mod.filepath))
    if not path.is_file():
        raise DeformError(f"The Mesh Cache modifier '{mod.name}' reads {path}, which does not exist")
    try:
        if mod.cache_format == "PC2":
            return int(pc2.read_pc2_header(path).n_frames)
        return _mdd_frames(path)
    except (OSError, ValueError) as exc:
        raise DeformError(f"The Mesh Cache modifier '{mod.name}' cannot read {path}: {exc}") from exc


def check_cache_ranges(obj: bpy.types.Object, first: float, last: float) -> None:
    """Refuse caches of the evaluated stack that do not cover scene frames ``first..last``.

    Mesh Cache modifiers (PC2/MDD in FRAME time mode, played by the scene) cover
    ``frame_start .. frame_start + (frames - 1) / frame_scale``; cloth and soft-body caches
    their ``point_cache`` range.  Outside, Blender holds the last cached shape, so the solve
    would see a frozen base: that is an error, not a silent freeze.
    """
    for mod in active_stack(obj):
        if not mod.show_viewport:
            continue
        cover = None
        if mod.type == "MESH_CACHE" and mod.time_mode == "FRAME" and mod.play_mode == "SCENE":
            n = _cache_frames(mod)
            scale = float(mod.frame_scale) or 1.0
            cover = (float(mod.frame_start), float(mod.frame_start) + (n - 1) / scale)
            what = f"The Mesh Cache modifier '{mod.name}' ({n} frames)"
        elif mod.type in ("CLOTH", "SOFT_BODY"):
            pcache = mod.point_cache
            cover = (float(pcache.frame_start), float(pcache.frame_end))
            what = f"The {mod.type.replace('_', ' ').lower()} cache of '{mod.name}'"
        if cover is not None and (first < cover[0] - 1e-6 or last > cover[1] + 1e-6):
            raise DeformError(
                f"{what} on '{obj.name}' covers scene frames {cover[0]:g}..{cover[1]:g}, shorter than the frame "
                f"range {first:g}..{last:g} the wrinkles need: extend the cache, or move the CWF keyframes / bake "
                "range inside it"
            )


SIMULATIONS = {"CLOTH": "cloth", "SOFT_BODY": "soft body"}


def _simulations(obj: bpy.types.Object) -> list[bpy.types.Modifier]:
    return [m for m in active_stack(obj) if m.show_viewport and m.type in SIMULATIONS]


def simulation_range(obj: bpy.types.Object) -> tuple[int, int] | None:
    """The scene frames ``(first, last)`` the first cloth or soft-body cache of the evaluated stack
    covers, or None without one."""
    sims = _simulations(obj)
    if not sims:
        return None
    pc = sims[0].point_cache
    return int(pc.frame_start), int(pc.frame_end)


def check_simulations_baked(obj: bpy.types.Object, times: Iterable[float]) -> None:
    """Refuse a cloth or soft-body simulation of the evaluated stack whose cache is not baked.

    Blender simulates a cloth frame after frame from its cache's first frame; reading a frame that
    is not in the cache (a jump, as sampling a keyframe's frame does) runs one step from wherever
    the simulation is and gives a wrong shape, so the frames read must come from a baked cache (or
    an external one).  The message says how to bake it.
    """
    times = sorted(float(t) for t in times)
    for mod in _simulations(obj):
        pc = mod.point_cache
        if pc.is_baked or pc.use_external:
            continue
        what = SIMULATIONS[mod.type]
        panel = "Cloth" if mod.type == "CLOTH" else "Soft Body"
        raise DeformError(
            f"The {what} simulation '{mod.name}' of '{obj.name}' is not baked: reading frame {times[0]:g}"
            f"{f'..{times[-1]:g}' if len(times) > 1 else ''} would need a re-simulation from frame "
            f"{pc.frame_start} (a frame that is not cached gives a wrong shape). Bake it first: Physics Properties > "
            f"{panel} > Cache > Bake (frames {pc.frame_start}..{pc.frame_end}), or in Python: with "
            f"bpy.context.temp_override(point_cache=bpy.data.objects['{obj.name}'].modifiers['{mod.name}'].point_cache): "
            "bpy.ops.ptcache.bake(bake=True)"
        )


def same_topology(obj: bpy.types.Object, me: bpy.types.Mesh) -> str:
    """Why mesh ``me`` cannot stand for ``obj``'s vertices (another count, or its faces use them in
    another order: the first polygon that differs), or '' when it can."""
    n0, c0 = _topology(obj.data)
    n1, c1 = _topology(me)
    if n1 != n0:
        return f"it has {n1} vertices, '{obj.name}' has {n0}"
    if c1.shape != c0.shape or len(me.polygons) != len(obj.data.polygons):
        return f"its faces differ ({len(me.polygons)} faces, {c1.size} corners; '{obj.name}': {len(obj.data.polygons)}, {c0.size})"
    diff = np.flatnonzero(c1 != c0)
    if diff.size:
        start = np.empty(len(me.polygons), dtype=np.int64)
        me.polygons.foreach_get("loop_start", start)
        p = int(np.searchsorted(start, diff[0], side="right") - 1)
        return f"its faces use the vertices in another order (first difference: face {p})"
    return ""


# --------------------------------------------------------------------------- sampling
def _topology(me: bpy.types.Mesh) -> tuple[int, np.ndarray]:
    cv = np.empty(len(me.loops), dtype=np.int64)
    me.loops.foreach_get("vertex_index", cv)
    return len(me.vertices), cv


def _suspects(obj: bpy.types.Object) -> str:
    names = [f"'{m.name}' ({m.type.replace('_', ' ').title()})" for m in active_stack(obj)
             if m.show_viewport and m.type not in DEFORM_ONLY]
    return f" (modifiers that can change it: {', '.join(names)})" if names else ""


def sample_positions(
    obj: bpy.types.Object,
    times: Iterable[float],
    scene: bpy.types.Scene | None = None,
    *,
    require_motion: bool = True,
) -> np.ndarray:
    """``(T, nV, 3) float64`` object-space evaluated positions of ``obj`` at scene ``times``.

    ``times`` may be fractional (subframes).  Raises :class:`DeformError` when the evaluated
    topology differs from ``obj.data`` at some frame (naming it), when a cache is shorter than
    the range, or (``require_motion``) when the shape does not change over the samples.  The
    scene's current frame and every modifier switch are restored, also on error.
    """
    scene = scene or bpy.context.scene
    if obj is None or obj.type != "MESH":
        raise DeformError("The deforming base must be a mesh object")
    if obj.mode == "EDIT":
        obj.update_from_editmode()
    times = np.asarray(list(times), dtype=np.float64)
    if times.size == 0:
        raise DeformError("No frames to sample")
    check_cache_ranges(obj, float(times.min()), float(times.max()))
    base = obj.data
    nV, corners = _topology(base)
    after = []
    cut = False
    for mod in obj.modifiers:
        cut = cut or is_cwf_bake_modifier(mod)
        if cut and mod.show_viewport:
            after.append(mod)
    frame0, sub0 = scene.frame_current, scene.frame_subframe
    hidden = obj.hide_viewport  # a disabled object is not evaluated (e.g. hidden by a previous bake)
    out = np.empty((times.size, nV, 3), dtype=np.float64)
    co = np.empty(nV * 3, dtype=np.float64)
    try:
        for mod in after:
            mod.show_viewport = False
        obj.hide_viewport = False
        for i, t in enumerate(times):
            f = math.floor(t + 1e-9)
            scene.frame_set(int(f), subframe=float(max(t - f, 0.0)))
            dg = bpy.context.evaluated_depsgraph_get() if scene == bpy.context.scene else scene.view_layers[0].depsgraph
            ev = obj.evaluated_get(dg)
            me = ev.to_mesh()
            try:
                n, cv = _topology(me)
                if n != nV or cv.shape != corners.shape or not np.array_equal(cv, corners):
                    raise DeformError(
                        f"The evaluated mesh of '{obj.name}' at frame {t:g} has {n} vertices and {len(me.polygons)} "
                        f"faces but its mesh has {nV} vertices and {len(base.polygons)} faces (or the faces differ): "
                        f"the topology must stay fixed over the animation{_suspects(obj)}"
                    )
                me.vertices.foreach_get("co", co)
                out[i] = co.reshape(-1, 3)
            finally:
                ev.to_mesh_clear()
    finally:
        for mod in after:
            mod.show_viewport = True
        obj.hide_viewport = hidden
        scene.frame_set(frame0, subframe=sub0)
    if not np.isfinite(out).all():
        i = int(np.flatnonzero(~np.isfinite(out).all(axis=(1, 2)))[0])
        raise DeformError(f"The evaluated mesh of '{obj.name}' at frame {times[i]:g} has NaN or infinite positions")
    if require_motion:
        check_motion(obj, times, out)
    return out


def check_motion(obj: bpy.types.Object, times: np.ndarray, positions: np.ndarray) -> None:
    """Raise :class:`DeformError` when ``positions (T, nV, 3)`` sampled at ``times`` do not move."""
    if times.size < 2:
        return
    size = float(np.ptp(positions[0], axis=0).max()) or 1.0
    if float(np.abs(positions - positions[:1]).max()) <= 1e-7 * size:
        raise DeformError(
            f"'{obj.name}' is set to Deforming Base, but its evaluated shape does not change over frames "
            f"{times.min():g}..{times.max():g}: animate it (shape keys, armature, cloth, Mesh Cache or deform "
            "modifiers) or turn Deforming Base off"
        )


def guide_sample_times(key_frames: list[int], n_frames: int) -> np.ndarray:
    """The distinct scene times ``(T,)`` to sample for :func:`sample_guide_positions` (ascending)."""
    return np.unique(np.round(guide_scene_times(key_frames, n_frames).ravel(), 9))  # pairs share their keyframe


def sample_guide_positions(
    obj: bpy.types.Object, key_frames: list[int], n_frames: int, scene: bpy.types.Scene | None = None,
    sampled: np.ndarray | None = None,
) -> np.ndarray:
    """``(K-1, n_frames, nV, 3)`` evaluated positions at every guide frame of every keyframe pair.

    ``sampled (T, nV, 3)``: the positions at :func:`guide_sample_times`, already sampled (the UI
    samples them a few frames per timer tick); else they are sampled here.  Checks that the base
    moves and each frame's triangles (no degenerate face), naming the scene frame when one is.
    """
    from ..solver.deforming import check_positions
    from ..solver.mesh import TriMesh

    times = guide_scene_times(key_frames, n_frames)
    uniq, inv = np.unique(np.round(times.ravel(), 9), return_inverse=True)
    if sampled is None:
        P = sample_positions(obj, uniq, scene)
    else:
        P = np.asarray(sampled, dtype=np.float64)
        if P.shape[0] != uniq.size:
            raise DeformError(f"{P.shape[0]} sampled frames given for {uniq.size} guide times")
        check_motion(obj, uniq, P)
    try:
        tm = TriMesh(P[0], bridge.snapshot(obj).mesh.F)  # the triangulation the keyframes use
    except ValueError as exc:
        raise DeformError(f"The evaluated mesh of '{obj.name}' at frame {uniq[0]:g} cannot be used: {exc}") from exc
    try:
        check_positions(tm, P)
    except ValueError as exc:
        msg = str(exc)
        if msg.startswith("frame "):
            k = int(msg.split()[1])
            msg = f"at scene frame {uniq[k]:g}" + msg[len(f"frame {k}"):]
        raise DeformError(f"The evaluated mesh of '{obj.name}' {msg}") from exc
    return P[inv].reshape(times.shape + P.shape[1:])
