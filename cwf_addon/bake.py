"""Bake solved wrinkle animations into Blender animation data.

Two modes, both on a *generated* object whose mesh is the CWF upsampler's fine topology (not
Blender's Catmull-Clark subdivision, whose vertex order and scheme differ):

- ``'PC2'``: a PC2 point cache streamed from numpy one frame at a time (``pc2.PC2Writer``) and
  a Mesh Cache modifier that plays it; RAM stays at about one frame while baking and playing.
  The default for large meshes.
- ``'SHAPE_KEYS'``: one relative shape key per output frame, each driven 0 -> 1 -> 0 around its
  frame by a linear ``value`` F-curve, so frame ``f`` shows exactly key ``f``.  Everything lives
  in the .blend (RAM and file grow with frames x vertices), so keep it for small/short bakes.

Timeline: CWF keyframes sit on their scene frames; between consecutive keyframes the solved
guide frames are resampled to one output frame per scene frame (``solver.interpolate.resample``);
the bake covers ``frame_start..frame_end`` and holds the first/last keyframe outside the solved
span.  PC2 frame ``k`` shows at scene frame ``frame_start + k`` (Mesh Cache, FRAME time mode,
``frame_start`` = the bake's first frame).

Every bake is recorded on both objects (``Object.cwf_bake``): the source knows its result
object, the result knows its source, mode, range and the files it wrote.  Re-baking replaces the
previous result; :func:`remove_bake` deletes the object, its mesh, shape-key action and files.
Writes are transactional: everything is validated first, the cache is written atomically, and
the previous bake is only removed once the new one is complete.

The core functions (``iter_*``, :func:`bake_pc2`, :func:`add_shape_keys`) take plain arrays;
the scene glue (:func:`bake`) reads the solved state from the coarse object.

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
tests/test_cloth.py: a 120 degree twist misplaces 0.03 wrinkles by up to 0.15); bake the full
positions (the default) for those.
"""

from __future__ import annotations

import itertools
import json
import os
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, PointerProperty, StringProperty

from . import bake_pool, pc2

MODES = ("PC2", "SHAPE_KEYS")
RESULT_SUFFIX = "_CWF"


class BakeError(ValueError):
    """A bake cannot run or failed; the message says what, where and what to do."""


class BakeCancelled(Exception):  # noqa: N818 (as solver.SolveCancelled)
    """The caller's ``cancel()`` returned True; nothing of the new bake is left behind."""


# ---------------------------------------------------------------------------------------------
# Core: plain arrays in, frames out (no scene access)


class UpsamplerLike(Protocol):
    """What :mod:`solver.upsample`'s ``Upsampler`` offers (and test stand-ins implement)."""

    faces: np.ndarray
    n_vertices: int

    def frame(self, omega: np.ndarray, z: np.ndarray, V: np.ndarray | None = None) -> Any: ...


@dataclass
class Segment:
    """Guide frames solved between two CWF keyframes at scene frames ``frame_a < frame_b``.

    ``frames`` is a ``solver.interpolate.GuideFrames`` (``omega (n, nE)``, ``z (n, nV)``,
    ``times (n,)``) whose first/last frames are the keyframes themselves.
    """

    frame_a: int
    frame_b: int
    frames: Any


@dataclass
class Timeline:
    """One coarse ``(omega (nE,), z (nV,))`` per scene frame of ``frame_start..frame_end``.

    Built from solved segments; each segment is resampled once, lazily, to one output frame per
    scene frame (coarse arrays only: a few MB per segment).
    """

    segments: list[Segment]
    frame_start: int
    frame_end: int
    _cache: dict[int, Any] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        if not self.segments:
            raise BakeError("No solved frames: solve the wrinkle animation before baking")
        self.segments = sorted(self.segments, key=lambda s: s.frame_a)
        for s in self.segments:
            if s.frame_b <= s.frame_a:
                raise BakeError(f"Solved segment has frame range {s.frame_a}..{s.frame_b}: keyframes must be on increasing frames")
            n = int(np.asarray(s.frames.z).shape[0])
            if n < 2:
                raise BakeError(f"Solved segment {s.frame_a}..{s.frame_b} has {n} guide frames (need >= 2)")
        if self.frame_end < self.frame_start:
            raise BakeError(f"Bake frame range {self.frame_start}..{self.frame_end} is empty")

    @property
    def n_frames(self) -> int:
        return self.frame_end - self.frame_start + 1

    @property
    def scene_frames(self) -> np.ndarray:
        return np.arange(self.frame_start, self.frame_end + 1)

    def _resampled(self, i: int) -> Any:
        if i not in self._cache:
            s = self.segments[i]
            n_out = s.frame_b - s.frame_a + 1
            if np.asarray(s.frames.z).shape[0] == n_out:
                r = s.frames  # already one guide frame per scene frame
            else:
                from ..solver.interpolate import resample

                r = resample(s.frames, n_out)
            self._cache = {i: r}  # keep one segment's coarse frames
        return self._cache[i]

    def coarse_frame(self, scene_frame: int) -> tuple[np.ndarray, np.ndarray]:
        """``(omega (nE,), z (nV,))`` shown at ``scene_frame`` (held outside the solved span)."""
        segs = self.segments
        if scene_frame <= segs[0].frame_a:
            i, k = 0, 0
        elif scene_frame >= segs[-1].frame_b:
            i, k = len(segs) - 1, segs[-1].frame_b - segs[-1].frame_a
        else:
            i = next(j for j, s in enumerate(segs) if s.frame_a <= scene_frame <= s.frame_b)
            k = scene_frame - segs[i].frame_a
        r = self._resampled(i)
        return np.asarray(r.omega[k]), np.asarray(r.z[k])

    def __iter__(self) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        for f in range(self.frame_start, self.frame_end + 1):
            yield self.coarse_frame(f)


def iter_fine_positions(
    upsampler: UpsamplerLike,
    coarse_frames: Iterable[tuple[np.ndarray, np.ndarray]],
    *,
    scale: float = 1.0,
    V: np.ndarray | None = None,
    workers: int = 1,
    positions: Iterable[np.ndarray] | None = None,
    offset_rest: np.ndarray | None = None,
) -> Iterator[np.ndarray]:
    """Upsample and displace each coarse ``(omega, z)``; yield ``(nV', 3) float32`` positions.

    ``positions``: per-frame coarse base positions ``(nV, 3)`` of a deforming base, one per coarse
    frame (each frame is upsampled on its own geometry; ``V`` is then ignored).  ``offset_rest``
    ``(nV', 3)``: yield ``offset_rest + (displaced - fine base)``, only the wrinkle offset on that
    shape, instead of the displaced positions.

    One frame at a time.  ``workers > 1`` uses a process pool: on a static base
    ``bake_pool.iter_positions`` (workers send back float32 ``Re(z)`` only, the parent adds it
    along the fine normals), else the upsampler's own pool (``Upsampler.iter_frames``); frames
    come back in order.  Threads do not help here (measured: 2 threads were 2.4x slower than one,
    the per-frame work holds the GIL), and forking is unsafe inside an interactive Blender, so
    keep ``workers=1`` there.
    """
    if workers > 1 and V is None and positions is None and bake_pool.supports(upsampler):
        yield from bake_pool.iter_positions(
            upsampler, coarse_frames, scale=scale, processes=int(workers), base=offset_rest
        )
        return
    displace = _Displacer(scale)
    if offset_rest is not None:
        rest32 = np.asarray(offset_rest, dtype=np.float32)

        def out(fr: Any) -> np.ndarray:
            return rest32 + (displace(fr) - np.asarray(fr.positions, dtype=np.float32))
    else:
        out = displace
    if workers > 1 and hasattr(upsampler, "iter_frames") and (V is None or positions is not None):
        a, b = itertools.tee(coarse_frames)
        for fr in upsampler.iter_frames((x[0] for x in a), (x[1] for x in b), positions, processes=int(workers)):
            yield out(fr)
        return
    if positions is not None:
        for (omega, z), Vf in zip(coarse_frames, positions, strict=True):
            yield out(upsampler.frame(omega, z, Vf))
        return
    for omega, z in coarse_frames:
        yield out(upsampler.frame(omega, z, V))


class _Displacer:
    """``fr -> (nV', 3) float32`` wrinkled positions ``x + scale * Re(z) * n`` of a frame.

    A static base mesh gives every frame the same read-only fine ``positions``/``normals``;
    they are converted to float32 once and a frame costs one float32 multiply-add (measured at
    508K fine vertices: 3 ms against 7 ms for ``displaced()`` in float64 plus the cast).
    Per-frame geometry (a deforming base mesh) or frames without ``z`` go through
    ``fr.displaced``.  The result differs from rounding the float64 value by at most one
    float32 ulp.
    """

    def __init__(self, scale: float) -> None:
        self.scale = float(scale)
        self._static: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None

    def __call__(self, fr: Any) -> np.ndarray:
        P, N, z = getattr(fr, "positions", None), getattr(fr, "normals", None), getattr(fr, "z", None)
        static = (
            isinstance(P, np.ndarray) and isinstance(N, np.ndarray) and isinstance(z, np.ndarray)
            and not P.flags.writeable and not N.flags.writeable
        )
        if not static:
            return np.asarray(fr.displaced(self.scale), dtype=np.float32)
        if self._static is None or self._static[0] is not P or self._static[1] is not N:
            self._static = (P, N, np.asarray(P, dtype=np.float32), np.asarray(N, dtype=np.float32))
        P32, N32 = self._static[2], self._static[3]
        out = np.multiply(N32, (self.scale * z.real).astype(np.float32)[:, None])
        out += P32
        return out


def _tick(
    frames: Iterable[np.ndarray],
    n: int,
    progress: Callable[[int, int], None] | None,
    cancel: Callable[[], bool] | None,
) -> Iterator[np.ndarray]:
    for i, P in enumerate(frames):
        if cancel is not None and cancel():
            raise BakeCancelled(f"bake cancelled at frame {i}/{n}")
        yield P
        if progress is not None:
            progress(i + 1, n)


def bake_pc2(
    frames: Iterable[np.ndarray],
    n_verts: int,
    path: str | os.PathLike[str],
    *,
    n_frames: int | None = None,
    start: float = 0.0,
    progress: Callable[[int, int], None] | None = None,
    cancel: Callable[[], bool] | None = None,
) -> pc2.PC2Header:
    """Stream ``(n_verts, 3)`` frames into a PC2 file at ``path`` (atomically).

    On any error or cancellation no file (temporary or partial) is left and a previous file at
    ``path`` is untouched.  ``n_frames`` (if given) must match the number written.
    """
    with pc2.PC2Writer(path, n_verts, start=start, expected_frames=n_frames) as w:
        for P in _tick(frames, n_frames or 0, progress, cancel):
            w.write_frame(P)
    return pc2.read_pc2_header(path)


# ---------------------------------------------------------------------------------------------
# bpy data: fine object, shape keys, F-curves


def new_mesh(name: str, positions: np.ndarray, faces: np.ndarray) -> bpy.types.Mesh:
    """A mesh datablock from ``positions (nV, 3)`` and triangles ``faces (nF, 3)`` via
    ``foreach_set`` (about 1 s at 1M vertices; ``from_pydata`` goes through Python lists)."""
    P = np.ascontiguousarray(positions, dtype=np.float32)
    Fc = np.ascontiguousarray(faces, dtype=np.int32)
    nV, nF = P.shape[0], Fc.shape[0]
    me = bpy.data.meshes.new(name)
    me.vertices.add(nV)
    me.loops.add(3 * nF)
    me.polygons.add(nF)
    me.vertices.foreach_set("co", P.ravel())
    me.loops.foreach_set("vertex_index", Fc.ravel())
    me.polygons.foreach_set("loop_start", np.arange(0, 3 * nF, 3, dtype=np.int32))
    me.update(calc_edges=True)
    if hasattr(me, "shade_smooth"):
        me.shade_smooth()
    else:  # Blender < 4.1
        me.polygons.foreach_set("use_smooth", np.ones(nF, dtype=bool))
    return me


def read_evaluated_positions(obj: bpy.types.Object, depsgraph: bpy.types.Depsgraph | None = None) -> np.ndarray:
    """``(nV, 3) float32`` object-space positions of ``obj`` after modifiers/shape keys."""
    depsgraph = depsgraph or bpy.context.evaluated_depsgraph_get()
    ev = obj.evaluated_get(depsgraph)
    me = ev.to_mesh()
    try:
        co = np.empty(len(me.vertices) * 3, dtype=np.float32)
        me.vertices.foreach_get("co", co)
    finally:
        ev.to_mesh_clear()
    return co.reshape(-1, 3)


def _fcurves_for(id_data: bpy.types.ID, action: bpy.types.Action) -> Any:
    """The F-curve collection of ``action`` for ``id_data``: a slot's channelbag (Blender 4.4+
    slotted actions; ``Action.fcurves`` is gone in 5.0) or ``action.fcurves`` (4.2-4.3)."""
    adt = id_data.animation_data
    slots = getattr(action, "slots", None)
    if slots is None:
        return action.fcurves
    from bpy_extras import anim_utils

    slot = adt.action_slot
    if slot is None:
        slot = slots.new(id_type=id_data.id_type, name=id_data.name)
        adt.action_slot = slot
    return anim_utils.action_ensure_channelbag_for_slot(action, slot).fcurves


def _key_value_points(frames: np.ndarray, k: int) -> np.ndarray:
    """Flat ``(t, value)`` keyframe coordinates making key ``k`` 1 at ``frames[k]`` and 0 at its
    neighbours; the first/last key stay at 1 before/after the range (constant extrapolation)."""
    f = float(frames[k])
    pts = []
    if k > 0:
        pts.append((float(frames[k - 1]), 0.0))
    pts.append((f, 1.0))
    if k < len(frames) - 1:
        pts.append((float(frames[k + 1]), 0.0))
    return np.asarray(pts, dtype=np.float32).ravel()


def add_shape_keys(
    obj: bpy.types.Object,
    frames: Iterable[np.ndarray],
    scene_frames: Sequence[int],
    *,
    prefix: str = "cwf_",
    progress: Callable[[int, int], None] | None = None,
    cancel: Callable[[], bool] | None = None,
) -> bpy.types.Action:
    """Add one relative shape key per frame (``(nV, 3)`` positions) and animate playback.

    Key ``k`` has value 1 at ``scene_frames[k]`` and 0 at the neighbouring frames (linear
    F-curves built in bulk), so each scene frame shows exactly its key and subframes blend two.
    Returns the action on the mesh's ``Key``.  ``obj`` must have no shape keys yet.
    """
    me = obj.data
    if me.shape_keys is not None:
        raise BakeError(f"Object '{obj.name}' already has shape keys")
    scene_frames = np.asarray(scene_frames, dtype=np.int64)
    n = len(scene_frames)
    obj.shape_key_add(name="Basis", from_mix=False)
    names = []
    for k, P in enumerate(_tick(frames, n, progress, cancel)):
        if k >= n:
            raise BakeError(f"more frames than scene frames ({n}) given to add_shape_keys")
        kb = obj.shape_key_add(name=f"{prefix}{int(scene_frames[k]):05d}", from_mix=False)
        kb.points.foreach_set("co", np.ascontiguousarray(P, dtype=np.float32).ravel())
        kb.value = 0.0  # the default differs between versions (0.0 in 4.1, 1.0 in 5.0)
        kb.slider_max = 1.0
        names.append(kb.name)
    if len(names) != n:
        raise BakeError(f"{len(names)} frames given for {n} scene frames")
    key = me.shape_keys
    key.use_relative = True
    adt = key.animation_data_create()
    action = bpy.data.actions.new(f"{obj.name}_cwf_keys")
    adt.action = action
    fcurves = _fcurves_for(key, action)
    linear = bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items["LINEAR"].value
    for k, name in enumerate(names):
        fc = fcurves.new(f'key_blocks["{name}"].value')
        co = _key_value_points(scene_frames, k)
        m = co.size // 2
        fc.keyframe_points.add(m)
        fc.keyframe_points.foreach_set("co", co)
        fc.keyframe_points.foreach_set("interpolation", np.full(m, linear, dtype=np.int32))
        fc.update()
    return action


# ---------------------------------------------------------------------------------------------
# Settings and bake records (``Object.cwf_bake``)


def _default_levels() -> int:
    return 2


class CWF_PG_bake(bpy.types.PropertyGroup):
    """Bake settings (on the coarse object) and the bake record (on both objects)."""

    mode: EnumProperty(  # type: ignore[valid-type]
        name="Bake To",
        items=[
            ("PC2", "Point Cache (PC2)", "Stream frames to a .pc2 file played by a Mesh Cache modifier (large meshes)"),
            ("SHAPE_KEYS", "Shape Keys", "One shape key per frame, stored in the .blend (small meshes, short clips)"),
        ],
        default="PC2",
    )
    levels: IntProperty(  # type: ignore[valid-type]
        name="Levels", description="CWF (Loop) upsampling levels of the baked mesh (x4 faces per level)",
        default=2, min=0, max=6,
    )
    use_keyframe_range: BoolProperty(  # type: ignore[valid-type]
        name="Keyframe Range", description="Bake from the first to the last CWF keyframe", default=True
    )
    frame_start: IntProperty(name="Start", description="First baked scene frame", default=1)  # type: ignore[valid-type]
    frame_end: IntProperty(name="End", description="Last baked scene frame", default=100)  # type: ignore[valid-type]
    output_dir: StringProperty(  # type: ignore[valid-type]
        name="Cache Folder", description="Folder of the point cache ('//' = next to the .blend)",
        default="//cwf_cache", subtype="DIR_PATH",
    )
    scale: FloatProperty(  # type: ignore[valid-type]
        name="Wrinkle Scale", description="Multiplier of the wrinkle displacement", default=1.0, min=0.0, soft_max=5.0
    )
    hide_source: BoolProperty(  # type: ignore[valid-type]
        name="Hide Source", description="Hide the coarse object while the baked object exists", default=True
    )
    offset_only: BoolProperty(  # type: ignore[valid-type]
        name="Wrinkle Offset Only",
        description=(
            "Store only the wrinkle offset on the rest shape (Mesh Cache in Integrate mode), to stack on a "
            "deformation modifier above it instead of the full moving surface"
        ),
        default=False,
    )
    # --- record
    is_result: BoolProperty(name="Is Bake Result", default=False)  # type: ignore[valid-type]
    result: PointerProperty(type=bpy.types.Object, name="Baked Object")  # type: ignore[valid-type]
    source: PointerProperty(type=bpy.types.Object, name="Source Object")  # type: ignore[valid-type]
    baked_mode: StringProperty(name="Baked Mode")  # type: ignore[valid-type]
    baked_files: StringProperty(name="Baked Files", description="JSON list of files written ('//' relative)")  # type: ignore[valid-type]
    baked_frame_start: IntProperty(name="Baked Start")  # type: ignore[valid-type]
    baked_frame_end: IntProperty(name="Baked End")  # type: ignore[valid-type]
    baked_levels: IntProperty(name="Baked Levels")  # type: ignore[valid-type]
    baked_vertices: IntProperty(name="Baked Vertices")  # type: ignore[valid-type]
    baked_action: StringProperty(name="Baked Action")  # type: ignore[valid-type]
    source_hidden: BoolProperty(name="Source Hidden By Bake", default=False)  # type: ignore[valid-type]


CLASSES = (CWF_PG_bake,)


def register() -> None:
    bpy.types.Object.cwf_bake = PointerProperty(type=CWF_PG_bake)


def unregister() -> None:
    if hasattr(bpy.types.Object, "cwf_bake"):
        del bpy.types.Object.cwf_bake


# ---------------------------------------------------------------------------------------------
# Scene glue


@dataclass
class SolvedSource:
    """The solved animation of a coarse object as arrays (object space).

    ``V (nV, 3) float64``, ``F (nF, 3) int64`` the coarse mesh in solver order, ``segments`` the
    solved keyframe pairs, ``fingerprint`` the topology fingerprint recorded at solve time (or
    ``None`` to skip the check).
    """

    V: np.ndarray
    F: np.ndarray
    segments: list[Segment]
    fingerprint: str | None = None
    #: solved on the per-frame evaluated geometry (``Object.cwf.deforming`` at solve time)
    deforming: bool = False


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


@dataclass
class _Guide:
    """Minimal guide frames (the fields ``resample`` reads) when ``solver.interpolate`` lacks a
    public constructor for stored results."""

    z: np.ndarray
    omega: np.ndarray
    amp: np.ndarray
    times: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)


def guide_frames(z: np.ndarray, omega: np.ndarray, times: np.ndarray | None = None) -> Any:
    """Stored guide frames ``z (n, nV) complex``, ``omega (n, nE)`` as a ``GuideFrames``."""
    z = np.asarray(z, dtype=np.complex128)
    omega = np.asarray(omega, dtype=np.float64)
    times = np.linspace(0.0, 1.0, z.shape[0]) if times is None else np.asarray(times, dtype=np.float64)
    try:
        from ..solver.interpolate import GuideFrames

        return GuideFrames(z=z, omega=omega, amp=np.abs(z), times=times, info={})
    except (ImportError, TypeError):
        return _Guide(z=z, omega=omega, amp=np.abs(z), times=times)


def load_solved(obj: bpy.types.Object) -> SolvedSource:
    """The solved animation stored on ``obj`` by the solve step (``state.read_solution``).

    Raises :class:`BakeError` when there is none, or when the mesh topology or the keyframes
    changed since the solve.
    """
    from . import bridge, state

    sol = state.read_solution(obj)
    if sol is None or sol.n_segments == 0:
        raise BakeError(f"No solved frames on '{obj.name}': add keyframes and run Solve before baking")
    if sol.fingerprint != bridge.topology_fingerprint(obj.data):
        raise BakeError(
            f"The topology of '{obj.name}' changed since the solve (vertices, edges or faces were "
            "added, removed or reordered): solve again before baking"
        )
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


def resolve_output_dir(out: str) -> tuple[Path, str]:
    """``(absolute folder, path to store)`` for ``out``; '//' means next to the .blend.

    The stored path is '//'-relative when the .blend is saved (so a moved project keeps working).
    Raises :class:`BakeError` for a relative path in a never-saved .blend.
    """
    if not out:
        raise BakeError("No output folder given")
    blend = bpy.data.filepath
    if out.startswith("//") and not blend:
        raise BakeError(
            f"Output folder '{out}' is relative to the .blend, but this .blend has never been saved: "
            "save it first or give an absolute folder"
        )
    absolute = Path(bpy.path.abspath(out)).resolve() if out.startswith("//") else Path(out).expanduser().resolve()
    return absolute, _stored_path(absolute)


def _stored_path(path: Path) -> str:
    if bpy.data.filepath:
        try:
            return bpy.path.relpath(str(path))
        except ValueError:  # another drive (Windows)
            pass
    return str(path)


def _ensure_folder(folder: Path) -> None:
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BakeError(f"Cannot create the output folder {folder}: {exc.strerror or exc}") from exc
    if not os.access(folder, os.W_OK):
        raise BakeError(f"The output folder {folder} is not writable")


def find_result(obj: bpy.types.Object) -> bpy.types.Object | None:
    """The baked object of ``obj`` (or ``obj`` itself when it is a bake result)."""
    rec = obj.cwf_bake
    if rec.is_result:
        return obj
    return rec.result


def _source_of(obj: bpy.types.Object) -> bpy.types.Object:
    return obj.cwf_bake.source if obj.cwf_bake.is_result and obj.cwf_bake.source else obj


def remove_bake(obj: bpy.types.Object, *, keep_files: Iterable[str | os.PathLike[str]] = ()) -> list[str]:
    """Delete the bake of ``obj`` (a source or a result): object, mesh, action and files.

    Returns the files deleted.  Files in ``keep_files`` (absolute) are not deleted.  Raises
    :class:`BakeError` if ``obj`` has no bake.
    """
    source = _source_of(obj)
    result = find_result(obj)
    files: list[str] = []
    for rec in {id(r): r for r in (source.cwf_bake, result.cwf_bake if result else None) if r}.values():
        if rec.baked_files:
            files.extend(json.loads(rec.baked_files))
    if result is None and not files:
        raise BakeError(f"'{obj.name}' has no bake to remove")
    keep = {os.path.normcase(str(Path(p).resolve())) for p in keep_files}
    removed = []
    for f in dict.fromkeys(files):
        p = Path(bpy.path.abspath(f)) if f.startswith("//") else Path(f)
        if os.path.normcase(str(p.resolve())) in keep:
            continue
        try:
            p.unlink()
            removed.append(str(p))
        except FileNotFoundError:
            pass
        except OSError as exc:
            raise BakeError(f"Cannot delete baked file {p}: {exc.strerror or exc}") from exc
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
    if rec.source_hidden:
        source.hide_viewport = False
        source.hide_render = False
        rec.source_hidden = False
    rec.result = None
    rec.baked_files = ""
    rec.baked_mode = ""
    rec.baked_action = ""
    return removed


def _safe_name(name: str) -> str:
    return bpy.path.clean_name(name) or "object"


def _remove_new(result: bpy.types.Object | None, me: bpy.types.Mesh | None, action: bpy.types.Action | None) -> None:
    if result is not None:
        bpy.data.objects.remove(result, do_unlink=True)
    if me is not None and me.users == 0:
        bpy.data.meshes.remove(me)
    if action is not None and action.users == 0:
        bpy.data.actions.remove(action)


def bake(
    obj: bpy.types.Object,
    *,
    mode: str = "PC2",
    levels: int = 2,
    frames: tuple[int, int] | None = None,
    out: str = "//cwf_cache",
    scale: float = 1.0,
    hide_source: bool = True,
    workers: int = 1,
    source: SolvedSource | None = None,
    upsampler: UpsamplerLike | None = None,
    progress: Callable[[int, int], None] | None = None,
    cancel: Callable[[], bool] | None = None,
    offset_only: bool | None = None,
    positions: np.ndarray | None = None,
) -> BakeResult:
    """Bake the solved wrinkle animation of the coarse object ``obj``.

    ``frames=(first, last)`` scene frames (default: first to last keyframe).  ``out`` is the PC2
    folder ('//' = next to the .blend; unused for shape keys).  ``source``/``upsampler`` default
    to the state stored on ``obj`` and ``solver.upsample.Upsampler(V, F, levels)``.  Replaces a
    previous bake of ``obj``.  Raises :class:`BakeError` (nothing changed, no file left) on bad
    input or I/O failure and :class:`BakeCancelled` when ``cancel()`` returns True.

    Deforming base (``source.deforming``): ``positions (n_frames, nV, 3)`` are the coarse base
    positions of every baked frame, sampled from ``obj``'s evaluated shape when not given.
    ``offset_only`` (default ``obj.cwf_bake.offset_only``): see the module doc.
    """
    t0 = time.perf_counter()
    if obj is None or obj.type != "MESH":
        raise BakeError("Bake needs a mesh object")
    if obj.cwf_bake.is_result:
        raise BakeError(f"'{obj.name}' is a bake result; bake its source '{_source_of(obj).name}' instead")
    mode = mode.upper()
    if mode not in MODES:
        raise BakeError(f"Unknown bake mode '{mode}': use one of {', '.join(MODES)}")
    if not 0 <= int(levels) <= 6:
        raise BakeError(f"Upsampling levels must be 0..6, got {levels}")
    if source is None:
        source = load_solved(obj)
    if source.fingerprint:
        from .bridge import topology_fingerprint

        now = topology_fingerprint(obj.data)
        if now != source.fingerprint:
            raise BakeError(
                f"The topology of '{obj.name}' changed since the solve (vertices, edges or faces were "
                "added, removed or reordered): solve again before baking"
            )
    if not source.segments:
        raise BakeError(f"No solved frames for '{obj.name}': solve the wrinkle animation before baking")
    nV = source.V.shape[0]
    for s in source.segments:
        if np.asarray(s.frames.z).shape[-1] != nV:
            raise BakeError(
                f"Solved frames of '{obj.name}' have {np.asarray(s.frames.z).shape[-1]} vertices but the mesh "
                f"has {nV}: the topology changed since the solve, solve again"
            )
    if frames is None:
        frames = (min(s.frame_a for s in source.segments), max(s.frame_b for s in source.segments))
    timeline = Timeline(list(source.segments), int(frames[0]), int(frames[1]))
    if offset_only is None:
        offset_only = bool(obj.cwf_bake.offset_only)
    if source.deforming and positions is None:
        from . import deform

        try:
            positions = deform.sample_positions(obj, timeline.scene_frames.astype(np.float64))
        except ValueError as exc:
            raise BakeError(str(exc)) from exc
    if positions is not None:
        positions = np.asarray(positions, dtype=np.float64)
        if positions.shape != (timeline.n_frames, nV, 3):
            raise BakeError(
                f"Base positions for the bake have shape {positions.shape}, expected ({timeline.n_frames}, {nV}, 3)"
            )
    pc2_abs: Path | None = None
    pc2_stored = ""
    if mode == "PC2":
        folder, stored_folder = resolve_output_dir(out)
        _ensure_folder(folder)
        pc2_abs = folder / f"{_safe_name(obj.name)}.pc2"
        pc2_stored = _stored_path(pc2_abs)
    if upsampler is None:
        from ..solver.upsample import Upsampler

        upsampler = Upsampler(source.V, source.F, int(levels))
    n_fine = int(upsampler.n_vertices)
    t_setup = time.perf_counter()
    rest = getattr(upsampler, "positions", None)  # static fine rest positions: no extra frame
    if rest is None or np.shape(rest) != (n_fine, 3):
        omega0, z0 = timeline.coarse_frame(timeline.frame_start)
        rest = upsampler.frame(omega0, z0).positions
    rest = np.asarray(rest, dtype=np.float32)
    fine_frames = iter_fine_positions(
        upsampler, timeline, scale=scale, workers=workers, positions=positions,
        offset_rest=rest if offset_only else None,
    )

    me: bpy.types.Mesh | None = None
    result: bpy.types.Object | None = None
    action: bpy.types.Action | None = None
    files: list[str] = []
    try:
        if mode == "PC2":
            try:
                bake_pc2(
                    fine_frames, n_fine, pc2_abs, n_frames=timeline.n_frames, start=float(timeline.frame_start),
                    progress=progress, cancel=cancel,
                )
            except OSError as exc:
                raise BakeError(str(exc)) from exc
            files = [pc2_stored]
        t_frames = time.perf_counter()
        name = f"{obj.name}{RESULT_SUFFIX}"
        me = new_mesh(name, rest, upsampler.faces)
        result = bpy.data.objects.new(name, me)
        if mode == "SHAPE_KEYS":
            action = add_shape_keys(result, fine_frames, timeline.scene_frames, progress=progress, cancel=cancel)
            t_frames = time.perf_counter()
    except BaseException:
        _remove_new(result, me, action)
        raise
    # the new bake is complete: replace the old one
    if find_result(obj) is not None or obj.cwf_bake.baked_files:
        remove_bake(obj, keep_files=[pc2_abs] if pc2_abs else ())
    result.name = name  # free again once the old result is gone
    me.name = name
    for coll in obj.users_collection or (bpy.context.scene.collection,):
        coll.objects.link(result)
    result.parent = obj.parent
    result.matrix_world = obj.matrix_world.copy()
    for mat in obj.data.materials:
        me.materials.append(mat)
    if mode == "PC2":
        mod = result.modifiers.new("CWF Cache", "MESH_CACHE")
        mod.cache_format = "PC2"
        mod.filepath = pc2_stored
        mod.time_mode = "FRAME"
        mod.play_mode = "SCENE"
        mod.frame_start = float(timeline.frame_start)
        mod.frame_scale = 1.0
        mod.interpolation = "LINEAR"
        mod.deform_mode = "INTEGRATE" if offset_only else "OVERWRITE"
    for rec in (result.cwf_bake, obj.cwf_bake):
        rec.baked_mode = mode
        rec.baked_files = json.dumps(files)
        rec.baked_frame_start = timeline.frame_start
        rec.baked_frame_end = timeline.frame_end
        rec.baked_levels = int(levels)
        rec.baked_vertices = n_fine
        rec.baked_action = action.name if action is not None else ""
    result.cwf_bake.is_result = True
    result.cwf_bake.source = obj
    obj.cwf_bake.result = result
    if hide_source:
        obj.hide_viewport = True
        obj.hide_render = True
        obj.cwf_bake.source_hidden = True
    t1 = time.perf_counter()
    info = {"setup_s": t_setup - t0, "frames_s": t_frames - t_setup, "total_s": t1 - t0,
            "deforming": positions is not None, "offset_only": bool(offset_only)}
    return BakeResult(result, mode, timeline.frame_start, timeline.frame_end, n_fine, files, t1 - t0, info)
