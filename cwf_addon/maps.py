"""Wrinkle maps on scene data: the UV map and tangent frames read from the mesh, and a map bake.

The array core is ``pipeline.maps`` (bpy-free); this module reads what it needs from Blender:

- the UV map (the active one unless named; a missing one is refused naming those there are) as
  UVs per solver triangle corner: CWF's triangles are the mesh's loop triangles
  (``bridge.snapshot``), each corner is a face corner (loop) of its polygon;
- the tangent frames Blender itself renders the normal map with: ``Mesh.calc_tangents`` (the
  MikkTSpace tangent and bitangent sign per loop) and the corner normals (``Mesh.corner_normals``),
  on the mesh as it is or, for a deforming base, on a copy moved to a frame's evaluated positions
  (a deform-only modifier stack keeps the topology and UVs, so that is the evaluated mesh);
- :func:`bake_maps`: the whole map bake of a solved object through the per-frame hook
  (``MapBaker.write_frame``), the same frames as a PC2 bake of the same levels.  Round 2 of issue
  20 calls this from ``api.bake(mode="MAPS")``; it records the maps on the object
  (:data:`MAPS_KEY`), where ``api.apply_maps`` finds them.

``calc_tangents`` refuses n-gons; for those the frames are computed on a copy whose n-gons are
triangulated (each corner keeps its polygon and vertex, which identify the loop).
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import bpy
import numpy as np

from ..pipeline.errors import BakeCancelled, BakeError, MeshError
from ..pipeline.maps import CornerFrames, MapBaker, MapInputs, MapSpec
from ..pipeline.timeline import Timeline
from . import bridge, state

__all__ = ["MAPS_KEY", "MapsResult", "uv_map_name", "corner_loops", "corner_uvs", "corner_frames", "map_inputs",
           "bake_maps", "solve_id", "maps_record"]

log = logging.getLogger(__name__)

#: ID property of the source object recording its last map bake (the sidecar, stored path)
MAPS_KEY = "_cwf_maps"


def uv_map_name(me: bpy.types.Mesh, name: str | None = None) -> str:
    """The UV map to bake into: ``name``, or the active one.  Raises :class:`MeshError` for a mesh
    without UV maps or an unknown name (listing the UV maps there are)."""
    layers = me.uv_layers
    names = [u.name for u in layers]
    if not names:
        raise MeshError(f"Mesh '{me.name}' has no UV map: unwrap it first (UV > Unwrap or Smart UV Project)")
    if name is None:
        active = layers.active
        return active.name if active is not None else names[0]
    if name not in names:
        raise MeshError(f"Mesh '{me.name}' has no UV map '{name}' (its UV maps: {', '.join(names)})")
    return name


def _loop_arrays(me: bpy.types.Mesh) -> tuple[np.ndarray, np.ndarray]:
    """``(polygon of each loop (nL,), vertex of each loop (nL,))`` int64."""
    nP = len(me.polygons)
    total = np.empty(nP, dtype=np.int64)
    me.polygons.foreach_get("loop_total", total)
    start = np.empty(nP, dtype=np.int64)
    me.polygons.foreach_get("loop_start", start)
    poly = np.empty(len(me.loops), dtype=np.int64)
    poly[np.repeat(start, total) + _ranks(total)] = np.repeat(np.arange(nP), total)
    vert = np.empty(len(me.loops), dtype=np.int64)
    me.loops.foreach_get("vertex_index", vert)
    return poly, vert


def _ranks(total: np.ndarray) -> np.ndarray:
    """``0..total[p]-1`` for every polygon, concatenated."""
    return np.arange(int(total.sum())) - np.repeat(np.cumsum(total) - total, total)


def corner_loops(me: bpy.types.Mesh, snap: bridge.MeshSnapshot) -> np.ndarray:
    """``(nF, 3) int64`` the loop (face corner) of every corner of the solver's triangles: the loop
    of the triangle's polygon at the corner's vertex."""
    poly, vert = _loop_arrays(me)
    nV = max(len(me.vertices), 1)
    key = poly * nV + vert
    order = np.argsort(key, kind="stable")
    want = snap.tri_poly[:, None] * nV + snap.mesh.F
    pos = np.searchsorted(key[order], want)
    loops = order[np.minimum(pos, order.size - 1)]
    if not np.array_equal(key[loops], want):
        raise MeshError(f"Mesh '{me.name}': the stored triangulation does not match its polygons; solve again")
    return loops


def corner_uvs(me: bpy.types.Mesh, loops: np.ndarray, uv_name: str) -> np.ndarray:
    """``(nF, 3, 2) float64`` UVs of UV map ``uv_name`` at the corners ``loops (nF, 3)``."""
    uv = np.empty(len(me.loops) * 2, dtype=np.float64)
    me.uv_layers[uv_name].data.foreach_get("uv", uv)
    return uv.reshape(-1, 2)[loops]


def _tangent_mesh(me: bpy.types.Mesh) -> tuple[bpy.types.Mesh, np.ndarray | None]:
    """A mesh ``calc_tangents`` accepts (``me`` itself, or a copy with its n-gons triangulated)
    and, for a copy, the original loop of each of the copy's loops."""
    total = np.empty(len(me.polygons), dtype=np.int64)
    me.polygons.foreach_get("loop_total", total)
    if total.max(initial=3) <= 4:
        return me, None
    import bmesh

    poly, vert = _loop_arrays(me)
    tmp = me.copy()
    bm = bmesh.new()
    try:
        bm.from_mesh(tmp)
        layer = bm.faces.layers.int.new("_cwf_poly")
        for f in bm.faces:
            f[layer] = f.index
        bmesh.ops.triangulate(bm, faces=[f for f in bm.faces if len(f.verts) > 4])
        bm.to_mesh(tmp)
    finally:
        bm.free()
    src = np.empty(len(tmp.polygons), dtype=np.int64)
    tmp.attributes["_cwf_poly"].data.foreach_get("value", src)
    tpoly, tvert = _loop_arrays(tmp)
    nV = max(len(me.vertices), 1)
    key = poly * nV + vert
    order = np.argsort(key, kind="stable")
    back = order[np.searchsorted(key[order], src[tpoly] * nV + tvert)]
    return tmp, back


def corner_frames(me: bpy.types.Mesh, loops: np.ndarray, uv_name: str, positions: np.ndarray | None = None
                  ) -> CornerFrames:
    """The MikkTSpace frames Blender renders ``uv_name``'s normal maps with, at ``loops (nF, 3)``.

    ``positions (nV, 3)``: the frame's evaluated positions of a deforming base (the frames are
    computed on a moved copy of ``me``); default the mesh as it is.  ``me`` is not changed.
    """
    work = me.copy() if positions is not None else me
    made = [work] if positions is not None else []
    try:
        if positions is not None:
            work.vertices.foreach_set("co", np.ascontiguousarray(positions, dtype=np.float32).ravel())
            work.update()
        tm, back = _tangent_mesh(work)
        if tm is not work:
            made.append(tm)
        try:
            tm.calc_tangents(uvmap=uv_name)
        except RuntimeError as exc:
            raise MeshError(f"Blender cannot compute tangents of '{me.name}' for UV map '{uv_name}': {exc}") from exc
        nL = len(tm.loops)
        T = np.empty(nL * 3, dtype=np.float64)
        tm.loops.foreach_get("tangent", T)
        S = np.empty(nL, dtype=np.float64)
        tm.loops.foreach_get("bitangent_sign", S)
        N = np.empty(nL * 3, dtype=np.float64)
        if hasattr(tm, "corner_normals"):  # Blender 4.1+
            tm.corner_normals.foreach_get("vector", N)
        else:  # pragma: no cover - before 4.1 (the manifests start at 4.2)
            tm.loops.foreach_get("normal", N)
        T, N = T.reshape(-1, 3), N.reshape(-1, 3)
        if back is not None:  # per original loop: the last copy loop that came from it
            T0, S0, N0 = np.zeros((len(me.loops), 3)), np.ones(len(me.loops)), np.zeros((len(me.loops), 3))
            T0[back], S0[back], N0[back] = T, S, N
            T, S, N = T0, S0, N0
        tm.free_tangents()
    finally:
        for m in made:
            bpy.data.meshes.remove(m)
    return CornerFrames(T[loops], S[loops], N[loops])


def solve_id(obj: bpy.types.Object) -> str:
    """A short hash of the stored solve (its keyframes digest, topology and guide frames)."""
    sol = state.read_solution(obj)
    if sol is None:
        return ""
    h = hashlib.sha1(f"{sol.digest}:{sol.fingerprint}".encode())
    h.update(np.ascontiguousarray(sol.z).tobytes())
    h.update(np.ascontiguousarray(sol.omega).tobytes())
    return h.hexdigest()[:16]


def _object_scale(obj: bpy.types.Object) -> float:
    s = np.abs(np.array(obj.matrix_world.to_scale()))
    return float(s.mean()) if s.mean() > 0 else 1.0


def map_inputs(obj: bpy.types.Object, spec: MapSpec, *, levels: int, scale: float = 1.0,
               snap: bridge.MeshSnapshot | None = None, static_frames: bool = True) -> MapInputs:
    """Read everything a map bake of ``obj`` needs (:class:`MapInputs`); checks the UV map.

    ``static_frames=False`` (a deforming base) leaves the tangent frames to each frame.
    """
    me = obj.data
    uv = uv_map_name(me, spec.uv_map)
    snap = snap or bridge.snapshot(obj)
    loops = corner_loops(me, snap)
    frames = corner_frames(me, loops, uv) if "normal" in spec.maps and static_frames else None
    return MapInputs(obj.name, spec, uv, corner_uvs(me, loops, uv), int(levels), scale=float(scale),
                     unit_scale=_object_scale(obj), frames=frames,
                     meta={"source": obj.name, "solve_id": solve_id(obj), "blender": bpy.app.version_string})


@dataclass
class MapsResult:
    """What :func:`bake_maps` wrote: the sidecar, the files, the frames, the baker's report."""

    sidecar: Path
    files: list[Path]
    frame_start: int
    frame_end: int
    report: dict
    seconds: float


def maps_record(obj: bpy.types.Object) -> dict | None:
    """The last map bake recorded on ``obj`` (``sidecar``: the stored path, '//'-relative when the
    .blend is saved), or None."""
    g = obj.get(MAPS_KEY)
    return None if g is None else {"sidecar": str(g["sidecar"])}


def bake_maps(
    obj: bpy.types.Object,
    spec: MapSpec,
    *,
    levels: int,
    frames: tuple[int, int] | None = None,
    out: str = "//cwf_maps",
    scale: float = 1.0,
    allow_provisional: bool = False,
    progress: Callable[[int, int], None] | None = None,
    cancel: Callable[[], bool] | None = None,
) -> MapsResult:
    """Bake the wrinkle maps of the solved object ``obj`` (blocking, main thread).

    The same frames, levels and scale as a PC2 bake (``bake_scene``); files and sidecar in
    ``out`` ('//' = next to the .blend).  Nothing is written before every check passed; a failure,
    a full disk or ``cancel()`` leaves the previous maps and no new file (:class:`BakeError`,
    :class:`BakeCancelled`).  Records the sidecar on ``obj`` (:func:`maps_record`).
    """
    from ..pipeline import settings
    from ..solver.upsample import Upsampler
    from . import bake_scene, deform

    t0 = time.perf_counter()
    levels, scale = settings.check("levels", levels), settings.check("scale", scale)
    source = bake_scene.load_solved(obj, allow_provisional=allow_provisional)
    first, last = source.frame_range if frames is None else frames
    timeline = Timeline(list(source.segments), int(first), int(last))
    snap = bridge.snapshot(obj)
    inputs = map_inputs(obj, spec, levels=levels, scale=scale, snap=snap, static_frames=not source.deforming)
    folder, _ = bake_scene.resolve_output_dir(out)
    bake_scene.ensure_folder(folder)
    positions = None
    if source.deforming:
        positions = deform.sample_positions(obj, timeline.scene_frames.astype(np.float64))
    up = Upsampler(source.V, source.F, levels)
    baker = MapBaker(inputs, up.faces, folder)
    scene_frames = [int(f) for f in timeline.scene_frames]
    loops = corner_loops(obj.data, snap) if source.deforming and "normal" in spec.maps else None
    try:
        for i, (omega, z) in enumerate(timeline):
            if cancel is not None and cancel():
                raise BakeCancelled(f"map bake cancelled at frame {i}/{len(scene_frames)}")
            Vf = positions[i] if positions is not None else None
            fr = up.frame(omega, z, Vf)
            fr_frames = corner_frames(obj.data, loops, inputs.uv_name, Vf) if loops is not None else None
            baker.write_frame(scene_frames[i], fr, fr_frames)
            if progress is not None:
                progress(i + 1, len(scene_frames))
        files = baker.commit(scene_frames)
    except BaseException:
        baker.discard()
        raise
    sidecar = files[-1]
    obj[MAPS_KEY] = {"sidecar": bake_scene.resolve_output_dir(str(sidecar))[1]}  # '//'-relative when saved
    rep = dict(baker.report)
    log.info("maps of '%s': %d frames at %d x %d into %s", obj.name, len(scene_frames), spec.resolution,
             spec.resolution, folder)
    return MapsResult(sidecar, files, scene_frames[0], scene_frames[-1], rep, time.perf_counter() - t0)


def read_sidecar(path: str | Path) -> dict:
    """The sidecar at ``path`` ('//'-relative allowed); :class:`BakeError` when it is missing or bad."""
    p = Path(bpy.path.abspath(str(path))) if str(path).startswith("//") else Path(path)
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise BakeError(f"Cannot read the wrinkle-map sidecar {p}: {exc}") from exc
    if doc.get("format") != "cwf-wrinkle-maps":
        raise BakeError(f"{p} is not a wrinkle-map sidecar")
    doc["_folder"] = str(p.parent)
    return doc
