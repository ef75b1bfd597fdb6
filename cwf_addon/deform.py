"""The evaluated shape of an animated base mesh, sampled per frame into arrays (issue 7).

A "deforming" CWF object (``Object.cwf.deforming``) is solved and baked on its *evaluated*
geometry: shape keys, armature, cloth or soft body, Mesh Cache and deform modifiers, evaluated by
the depsgraph at every guide frame (``frame_set`` with a subframe for guide times between scene
frames) and at every baked frame.

Character stacks (issue 24): the stack is sampled *up to the first modifier that changes the
topology* (Subdivision, Multires, Mirror, ...) or a CWF bake modifier (a Mesh Cache named
``CWF...``), whichever comes first: that modifier and every one after it are switched off
(``show_viewport``) while sampling and switched back on in a ``finally``, as Blender's own
Alembic and USD exporters switch a trailing Subdivision off while they export.  Of those, only
Subdivision Surface and Multiresolution are *replaced* (CWF subdivides by itself); every other
one (Mirror, Array, Solidify, Bevel, Weld, Geometry Nodes, ...) is *kept*: the bake result
carries a copy of it above its cache (``bake_writers.copy_modifiers``), so the baked object is
mirrored, arrayed or thickened as the source was.  :func:`stack_split` says which modifiers are
sampled, which switched off and which of those the bake keeps.  A deforming modifier
after a topology change cannot be sampled on the coarse mesh: refused, naming both and the fix.
Switching a modifier makes Blender discard an unbaked cloth or soft-body cache (only a baked one
survives): that combination is refused too, asking for the cache to be baked first.

The sampled topology must stay that of ``obj.data`` (same vertex count and face corners); a
modifier that changes it at some frame is refused with the frame where it happened.  Positions
are object space, float64, in the solver's vertex order (Blender's, unchanged).

Every sampler restores the scene's frame and the modifiers' viewport switches, also on error, so
a refused request leaves the scene as it was.  While one samples, :func:`is_sampling` is True:
the preview's handlers then do nothing (they would otherwise rebuild the preview at every
sampled frame).  :class:`SliceSampler` samples a few frames per call, for the UI's background
jobs (a timer tick each), so a long cloth never blocks the UI.
"""

from __future__ import annotations

import contextlib
import math
import struct
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import bpy
import numpy as np

from ..pipeline import settings
from ..pipeline.errors import DeformError, SettingError
from . import bridge

#: modifier types that only move vertices (anything else may change the topology)
DEFORM_ONLY = frozenset({
    "ARMATURE", "CAST", "CLOTH", "COLLISION", "CORRECTIVE_SMOOTH", "CURVE", "DISPLACE", "HOOK",
    "LAPLACIANDEFORM", "LAPLACIANSMOOTH", "LATTICE", "MESH_CACHE", "MESH_DEFORM", "SHRINKWRAP",
    "SIMPLE_DEFORM", "SMOOTH", "SOFT_BODY", "SURFACE_DEFORM", "WARP", "WAVE",
})


#: modifier types that keep the topology but move no vertex (weights, UVs, normals): sampled
KEEPS_TOPOLOGY = frozenset({
    "DATA_TRANSFER", "NORMAL_EDIT", "PARTICLE_SYSTEM", "UV_PROJECT", "UV_WARP", "VERTEX_WEIGHT_EDIT",
    "VERTEX_WEIGHT_MIX", "VERTEX_WEIGHT_PROXIMITY", "WEIGHTED_NORMAL",
})
#: modifiers that move vertices and normally keep the topology (checked at every sampled frame)
DEFORMERS = DEFORM_ONLY | {"DYNAMIC_PAINT", "MESH_SEQUENCE_CACHE"}
#: physics whose point cache Blender discards (unless baked) when a modifier of the object changes
POINT_CACHED = frozenset({"CLOTH", "SOFT_BODY"})
#: topology changes the CWF subdivision replaces (every other one after the cut is kept on the bake)
SUBDIVIDERS = frozenset({"SUBSURF", "MULTIRES"})


def is_cwf_bake_modifier(mod: bpy.types.Modifier) -> bool:
    return mod.type == "MESH_CACHE" and mod.name.startswith("CWF")


def _label(mod: bpy.types.Modifier) -> str:
    """``'Name' (Type)`` with the type as Blender's UI names it (e.g. Subdivision Surface)."""
    item = bpy.types.Modifier.bl_rna.properties["type"].enum_items.get(mod.type)
    return f"'{mod.name}' ({item.name if item is not None else mod.type.replace('_', ' ').title()})"


@dataclass(frozen=True)
class StackSplit:
    """Which modifiers of an object CWF samples and which it replaces (names, stack order).

    ``sampled``: the enabled modifiers evaluated on the coarse mesh (its deformation);
    ``replaced``: the enabled modifiers from the first topology change (or CWF bake modifier)
    on, switched off while sampling (the bake result plays in their place); ``cut``: the first
    of those (None: nothing replaced); ``problem``: why the stack cannot be sampled ('' if it
    can).  Modifiers switched off in the viewport are in neither list.  ``kept``: the modifiers
    from ``cut`` on (in stack order, whatever their switches, up to a CWF bake modifier) that
    the bake result carries as copies: all but Subdivision Surface and Multiresolution, which
    the CWF subdivision replaces.
    """

    object_name: str
    sampled: tuple[str, ...]
    replaced: tuple[str, ...]
    cut: str | None
    problem: str = ""
    kept: tuple[str, ...] = ()

    def check(self) -> None:
        """Raise :class:`DeformError` with :attr:`problem` if there is one."""
        if self.problem:
            raise DeformError(self.problem)

    def describe(self) -> str:
        """One line for the panel and the reports."""
        if self.problem:
            return self.problem
        sampled = ", ".join(self.sampled) if self.sampled else "none (shape keys only)"
        if not self.replaced:
            return f"CWF samples the whole stack: {sampled}"
        kept = set(self.kept)
        gone = [n for n in self.replaced if n not in kept]
        if not self.kept:
            return (f"CWF samples {sampled}; {', '.join(gone)} (from '{self.cut}' on) is replaced by the "
                    "CWF subdivision and the bake")
        keep = f"{', '.join(self.kept)} {'is' if len(self.kept) == 1 else 'are'} kept on the baked object"
        if not gone:
            return f"CWF samples {sampled}; {keep} (from '{self.cut}' on), above the bake"
        return (f"CWF samples {sampled}; from '{self.cut}' on, {', '.join(gone)} {'is' if len(gone) == 1 else 'are'} "
                f"replaced by the CWF subdivision and {keep}")


    def describe_kept(self) -> str:
        """One line for the panel without Deforming Base (the mesh data is baked): what the baked
        object keeps of the stack, or '' when nothing."""
        if not self.kept:
            return ""
        return (f"{', '.join(self.kept)} {'is' if len(self.kept) == 1 else 'are'} kept on the baked object (copied "
                "above the bake)")


def _enabled_stack(obj: bpy.types.Object) -> tuple[list[bpy.types.Modifier], list[bpy.types.Modifier]]:
    """``(before, cwf)``: the enabled modifiers before the first CWF bake modifier, and the enabled
    ones from it on."""
    before, cwf, cut = [], [], False
    for mod in obj.modifiers:
        cut = cut or is_cwf_bake_modifier(mod)
        if mod.show_viewport:
            (cwf if cut else before).append(mod)
    return before, cwf


def _cut_index(obj: bpy.types.Object, mods: list[bpy.types.Modifier]) -> int:
    """Index in ``mods`` of the first modifier that changes the topology (``len(mods)``: none).
    A Geometry Nodes modifier followed by a deformer is evaluated once to see whether it does."""
    for i, mod in enumerate(mods):
        if mod.type in DEFORMERS or mod.type in KEEPS_TOPOLOGY:
            continue
        later_deform = any(m.type in DEFORMERS for m in mods[i + 1:])
        if mod.type == "NODES" and later_deform and _keeps_topology(obj, mods, i):
            continue
        return i
    return len(mods)


def _keeps_topology(obj: bpy.types.Object, mods: list[bpy.types.Modifier], i: int) -> bool:
    """Whether the stack through ``mods[i]`` keeps ``obj.data``'s topology at the current frame
    (the modifiers after it switched off for the look; not tried over an unbaked point cache,
    which the switch would discard)."""
    if any(m.type in POINT_CACHED and not m.point_cache.is_baked for m in mods[:i]):
        return False
    base = _topology(obj.data)
    with _switched_off(obj, [m for m in obj.modifiers[obj.modifiers.find(mods[i].name) + 1:] if m.show_viewport]):
        dg = bpy.context.evaluated_depsgraph_get()
        ev = obj.evaluated_get(dg)
        me = ev.to_mesh()
        try:
            n, cv = _topology(me)
        finally:
            ev.to_mesh_clear()
    return n == base[0] and np.array_equal(cv, base[1])


def stack_split(obj: bpy.types.Object) -> StackSplit:
    """Which enabled modifiers of ``obj`` CWF samples and which it replaces (see the module doc).

    Never raises for a stack it cannot use: :attr:`StackSplit.problem` says why and what to do
    (a deforming modifier after the topology change; an unbaked cloth or soft-body cache that
    switching the replaced modifiers would discard).
    """
    mods, cwf = _enabled_stack(obj)
    k = _cut_index(obj, mods)
    sampled, replaced = mods[:k], mods[k:] + cwf
    cut = replaced[0] if replaced else None
    problem = ""
    late = [m for m in mods[k + 1:] if m.type in DEFORMERS]
    if late and cut is not None:
        moved = ", ".join(_label(m) for m in late)
        problem = (
            f"On '{obj.name}', {moved} deforms the mesh after {_label(cut)} changed its topology. CWF samples the "
            f"modifier stack up to the first modifier that changes the topology and subdivides by itself, so every "
            f"deformation must come before it: move '{cut.name}' below '{late[-1].name}' in the modifier stack "
            f"(or apply '{cut.name}'), then solve again"
        )
    elif replaced:
        unbaked = [m for m in sampled if m.type in POINT_CACHED and not m.point_cache.is_baked]
        if unbaked:
            m = unbaked[0]
            kind = "cloth" if m.type == "CLOTH" else "soft body"
            problem = (
                f"The {kind} cache of '{m.name}' on '{obj.name}' is not baked: CWF switches {_label(cut)} and the "
                f"modifiers after it off while it samples the stack up to it, and Blender discards an unbaked cache "
                f"when a modifier changes. Bake the cache first (Physics properties > {kind.title()} > Cache > Bake), "
                "then solve or bake the wrinkles again"
            )
    return StackSplit(obj.name, tuple(m.name for m in sampled), tuple(m.name for m in replaced),
                      cut.name if cut is not None else None, problem, _kept(obj, cut))


def _kept(obj: bpy.types.Object, cut: bpy.types.Modifier | None) -> tuple[str, ...]:
    """The names of the modifiers from ``cut`` on that the bake result keeps (see :class:`StackSplit`).
    Switched-off ones count too: the copies carry the switches as they are (a modifier shown only
    in renders still renders on the baked object)."""
    if cut is None or is_cwf_bake_modifier(cut):
        return ()
    out = []
    for mod in obj.modifiers[obj.modifiers.find(cut.name):]:
        if is_cwf_bake_modifier(mod):
            break  # what plays on a CWF bake cache is that bake's, not this one's
        if mod.type not in SUBDIVIDERS:
            out.append(mod.name)
    return tuple(out)


# --------------------------------------------------------------------------- sampling state
_SAMPLING = 0


def is_sampling() -> bool:
    """True while a sampler evaluates an object's stack (frames and modifier switches move):
    handlers that follow frame changes or depsgraph updates skip their work then."""
    return _SAMPLING > 0


@contextlib.contextmanager
def sampling() -> Iterator[None]:
    """Mark a block that moves frames or switches modifiers for sampling (see :func:`is_sampling`)."""
    global _SAMPLING
    _SAMPLING += 1
    try:
        yield
    finally:
        _SAMPLING -= 1


@contextlib.contextmanager
def _switched_off(obj: bpy.types.Object, mods: list[bpy.types.Modifier]) -> Iterator[None]:
    """Switch ``mods`` off in the viewport for the block; on again afterwards, also on error.
    Only switches that change are written (a write tags the object for re-evaluation)."""
    changed = [m for m in mods if m.show_viewport]
    try:
        with sampling():
            for m in changed:
                m.show_viewport = False
            yield
    finally:
        with sampling():
            for m in changed:
                m.show_viewport = True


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


def check_cache_ranges(obj: bpy.types.Object, first: float, last: float, split: StackSplit | None = None) -> None:
    """Refuse caches of the evaluated stack that do not cover scene frames ``first..last``.

    Mesh Cache modifiers (PC2/MDD in FRAME time mode, played by the scene) cover
    ``frame_start .. frame_start + (frames - 1) / frame_scale``; cloth and soft-body caches
    their ``point_cache`` range.  Outside, Blender holds the last cached shape, so the solve
    would see a frozen base: that is an error, not a silent freeze.
    """
    names = set((split or stack_split(obj)).sampled)
    for mod in (m for m in obj.modifiers if m.name in names):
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
    return [m for m in (obj.modifiers[n] for n in stack_split(obj).sampled) if m.type in SIMULATIONS]


def simulation_range(obj: bpy.types.Object) -> tuple[int, int] | None:
    """The scene frames ``(first, last)`` the first cloth or soft-body cache of the evaluated stack
    covers, or None without one."""
    sims = _simulations(obj)
    if not sims:
        return None
    pc = sims[0].point_cache
    return int(pc.frame_start), int(pc.frame_end)


def keyframe_frames(obj: bpy.types.Object, frames: tuple[int, int] | None, every: int) -> list[int]:
    """The frames of a Keyframes from Cloth run: ``first, first + every, ...`` and ``last`` of
    ``frames`` (None: :func:`simulation_range`, else the scene's range); ``every`` already checked.
    A range that gives a single frame raises :class:`SettingError`."""
    if frames is None:
        sc = bpy.context.scene
        first, last = simulation_range(obj) or (sc.frame_start, sc.frame_end)
    else:
        first, last = settings.frame_range(frames)
    out = list(range(first, last + 1, every))
    if out[-1] != last:
        out.append(last)
    if len(out) < 2:
        raise SettingError(f"frames {first}..{last} give one keyframe: the keyframes from the deformation need a range "
                           "of at least two frames (frames=(first, last))")
    return out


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


def _suspects(obj: bpy.types.Object, split: StackSplit) -> str:
    names = [_label(obj.modifiers[n]) for n in split.sampled if obj.modifiers[n].type not in DEFORM_ONLY]
    return f" (modifiers that can change it: {', '.join(names)})" if names else ""


def _check_topology(obj: bpy.types.Object, me: bpy.types.Mesh, base: tuple[int, np.ndarray], t: float,
                    split: StackSplit) -> None:
    n, cv = _topology(me)
    if n != base[0] or cv.shape != base[1].shape or not np.array_equal(cv, base[1]):
        raise DeformError(
            f"The evaluated mesh of '{obj.name}' at frame {t:g} has {n} vertices and {len(me.polygons)} "
            f"faces but its mesh has {base[0]} vertices and {len(obj.data.polygons)} faces (or the faces differ): "
            f"the topology must stay fixed over the animation{_suspects(obj, split)}"
        )


@contextlib.contextmanager
def sampled_stack(obj: bpy.types.Object, split: StackSplit | None = None) -> Iterator[StackSplit]:
    """The block sees ``obj`` evaluated up to its first topology change (``split``, default
    :func:`stack_split`): the replaced modifiers switched off, the object shown (a bake may have
    hidden it); both put back afterwards, also on error.  Raises :class:`DeformError` for a stack
    it cannot sample."""
    split = split or stack_split(obj)
    split.check()
    names = set(split.replaced)
    hidden = obj.hide_viewport  # a disabled object is not evaluated (e.g. hidden by a previous bake)
    with sampling():
        try:
            if hidden:
                obj.hide_viewport = False
            with _switched_off(obj, [m for m in obj.modifiers if m.name in names]):
                yield split
        finally:
            if hidden:
                obj.hide_viewport = True


def _depsgraph(scene: bpy.types.Scene) -> bpy.types.Depsgraph:
    return bpy.context.evaluated_depsgraph_get() if scene == bpy.context.scene else scene.view_layers[0].depsgraph


def sample_positions(
    obj: bpy.types.Object,
    times: Iterable[float],
    scene: bpy.types.Scene | None = None,
    *,
    require_motion: bool = True,
) -> np.ndarray:
    """``(T, nV, 3) float64`` object-space positions of ``obj``'s sampled stack at scene ``times``.

    ``times`` may be fractional (subframes).  Raises :class:`DeformError` when the stack cannot
    be sampled (:func:`stack_split`), when the evaluated topology differs from ``obj.data`` at
    some frame (naming it), when a cache is shorter than the range, or (``require_motion``) when
    the shape does not change over the samples.  The scene's current frame and every modifier
    switch are restored, also on error; the preview's handlers are idle meanwhile.
    """
    scene = scene or bpy.context.scene
    if obj is None or obj.type != "MESH":
        raise DeformError("The deforming base must be a mesh object")
    if obj.mode == "EDIT":
        obj.update_from_editmode()
    times = np.asarray(list(times), dtype=np.float64)
    if times.size == 0:
        raise DeformError("No frames to sample")
    split = stack_split(obj)
    split.check()
    check_cache_ranges(obj, float(times.min()), float(times.max()), split)
    base = _topology(obj.data)
    nV = base[0]
    frame0, sub0 = scene.frame_current, scene.frame_subframe
    out = np.empty((times.size, nV, 3), dtype=np.float64)
    co = np.empty(nV * 3, dtype=np.float64)
    with sampling():
        try:
            with sampled_stack(obj, split):
                for i, t in enumerate(times):
                    f = math.floor(t + 1e-9)
                    scene.frame_set(int(f), subframe=float(max(t - f, 0.0)))
                    ev = obj.evaluated_get(_depsgraph(scene))
                    me = ev.to_mesh()
                    try:
                        _check_topology(obj, me, base, float(t), split)
                        me.vertices.foreach_get("co", co)
                        out[i] = co.reshape(-1, 3)
                    finally:
                        ev.to_mesh_clear()
        finally:
            scene.frame_set(frame0, subframe=sub0)
    if not np.isfinite(out).all():
        i = int(np.flatnonzero(~np.isfinite(out).all(axis=(1, 2)))[0])
        raise DeformError(f"The evaluated mesh of '{obj.name}' at frame {times[i]:g} has NaN or infinite positions")
    if require_motion:
        check_motion(obj, times, out)
    return out


def evaluated_base(obj: bpy.types.Object, depsgraph: bpy.types.Depsgraph | None = None) -> np.ndarray:
    """``(nV, 3) float64`` positions of ``obj``'s sampled stack at the current frame (the preview's
    moving base).  Without replaced modifiers it is the evaluated mesh as it stands (no
    re-evaluation); otherwise they are switched off for one evaluation and back on.  Raises
    :class:`DeformError` like :func:`sample_positions` (no frame change, no motion check)."""
    split = stack_split(obj)
    split.check()
    base = _topology(obj.data)
    frame = float(bpy.context.scene.frame_current) if bpy.context.scene else 0.0

    def read(dg: bpy.types.Depsgraph) -> np.ndarray:
        ev = obj.evaluated_get(dg)
        me = ev.to_mesh()
        try:
            _check_topology(obj, me, base, frame, split)
            return bridge.read_positions(me)
        finally:
            ev.to_mesh_clear()

    if not split.replaced and not obj.hide_viewport:
        return read(depsgraph or bpy.context.evaluated_depsgraph_get())
    with sampled_stack(obj, split):
        return read(bpy.context.evaluated_depsgraph_get())


def check_motion(obj: bpy.types.Object, times: np.ndarray, positions: np.ndarray) -> None:
    """Raise :class:`DeformError` when ``positions (T, nV, 3)`` sampled at ``times`` do not move and
    are the mesh data's (Deforming Base changes nothing then).  A still shape that differs from the
    mesh data (a static shape key, a Cast modifier) needs Deforming Base: it is sampled."""
    if times.size < 2:
        return
    size = float(np.ptp(positions[0], axis=0).max()) or 1.0
    still = float(np.abs(positions - positions[:1]).max()) <= 1e-7 * size
    if still and _differs(obj, positions[:1]) is None:
        raise DeformError(
            f"'{obj.name}' is set to Deforming Base, but its evaluated shape does not change over frames "
            f"{times.min():g}..{times.max():g}: animate it (shape keys, armature, cloth, Mesh Cache or deform "
            "modifiers) or turn Deforming Base off"
        )


#: a shown shape differing from the mesh data by more than this share of the mesh's size is not
#: the mesh data (float32 storage of either is far finer)
SHAPE_TOL = 1e-6


def _differs(obj: bpy.types.Object, positions: np.ndarray) -> tuple[int, float] | None:
    """``(sample, distance)`` of the first of ``positions (T, nV, 3)`` that is not ``obj``'s mesh
    data (by more than :data:`SHAPE_TOL` of its size), or None."""
    V = bridge.read_positions(obj.data)
    size = float(np.ptp(V, axis=0).max()) or 1.0
    dist = np.abs(positions - V[None]).max(axis=(1, 2))
    bad = np.flatnonzero(dist > SHAPE_TOL * size)
    return None if not bad.size else (int(bad[0]), float(dist[bad[0]]))


def check_shown_shape(obj: bpy.types.Object, frames: Iterable[float], what: str) -> None:
    """Without Deforming Base, CWF works on the mesh data: refuse (:class:`DeformError`, saying to
    turn on Deforming Base) when the shape shown at one of ``frames`` is another one (shape keys,
    a Cast or another deforming modifier, static or animated), so that what is baked is what is
    shown.  ``what``: the step (``'bake'``).  Evaluates only objects with shape keys or a sampled
    modifier that can move vertices; the scene's frame is restored."""
    keys = obj.data.shape_keys
    split = stack_split(obj)
    movers = [m for m in obj.modifiers if m.name in split.sampled and (m.type in DEFORMERS or m.type == "NODES")]
    if split.problem or not (movers or (keys is not None and len(keys.key_blocks) > 1)):
        return  # nothing moves a vertex (or the stack cannot be sampled: Deforming Base's own check says so)
    frames = sorted({float(f) for f in frames})
    found = _differs(obj, sample_positions(obj, frames, require_motion=False))
    if found is None:
        return
    i, dist = found
    causes = ([f"shape keys ('{keys.key_blocks[0].name}' and {len(keys.key_blocks) - 1} more)"] if keys is not None
              and len(keys.key_blocks) > 1 else []) + [_label(m) for m in movers]
    raise DeformError(
        f"'{obj.name}' is shown at frame {frames[i]:g} with another shape than its mesh data (up to {dist:.3g} apart: "
        f"{', '.join(causes)}), and without Deforming Base the {what} uses the mesh data, so it would not match what "
        "you see. Turn on Deforming Base (Solve panel; --deforming on the command line) and solve again, or apply "
        "the shape keys and modifiers"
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


class SliceSampler:
    """The evaluated positions of a deforming base at scene ``times``, sampled on the main thread
    a few frames per timer tick (:func:`sample_positions` restores the frame after each call),
    so a long cloth or armature never blocks the UI.  ``positions (T, nV, 3)`` once :meth:`step`
    returned True."""

    SLICE_S = 0.05  # main-thread time per tick

    def __init__(self, obj_name: str, times: np.ndarray) -> None:
        self.obj_name = obj_name
        self.times = np.asarray(times, dtype=np.float64)
        self.chunks: list[np.ndarray] = []
        self.n = 0
        self.positions: np.ndarray | None = None

    @property
    def fraction(self) -> float:
        return self.n / max(self.times.size, 1)

    def step(self) -> bool:
        obj = bpy.data.objects.get(self.obj_name)
        if obj is None:
            raise DeformError(f"Object '{self.obj_name}' was removed while its frames were sampled")
        t_end = time.perf_counter() + self.SLICE_S
        first = True
        while self.n < self.times.size and (first or time.perf_counter() < t_end):  # at least one chunk
            first = False
            k = min(self.n + 4, self.times.size)
            self.chunks.append(sample_positions(obj, self.times[self.n:k], require_motion=False))
            self.n = k
        if self.n == self.times.size and self.positions is None:
            self.positions = np.concatenate(self.chunks)
            self.chunks = []
        return self.positions is not None
