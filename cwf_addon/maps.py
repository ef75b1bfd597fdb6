"""Wrinkle maps on scene data: the UV map and tangent frames read from the mesh, and a map bake.

The array core is ``pipeline.maps`` (bpy-free); this module reads what it needs from Blender:

- the UV map (the active one unless named; a missing one is refused naming those there are) as
  UVs per solver triangle corner: CWF's triangles are the mesh's loop triangles
  (``bridge.snapshot``), each corner is a face corner (loop) of its polygon;
- the tangent frames Blender itself renders the normal map with: ``Mesh.calc_tangents`` (the
  MikkTSpace tangent and bitangent sign per loop) and the corner normals (``Mesh.corner_normals``),
  on the mesh as it is or, for a deforming base, on a copy moved to a frame's evaluated positions
  (a deform-only modifier stack keeps the topology and UVs, so that is the evaluated mesh);
- :func:`map_inputs` (what a MAPS bake plans with: ``bake_scene.plan_bake``) and
  :func:`frames_per_frame` (a deforming base's frames per baked frame); the bake itself is
  ``api.bake(obj, mode="MAPS")`` (``bake_scene``), which records the maps on the object
  (:func:`maps_record`), where ``api.apply_maps`` finds them.

``calc_tangents`` refuses n-gons; for those the frames are computed on a copy whose n-gons are
triangulated (each corner keeps its polygon and vertex, which identify the loop).
"""

from __future__ import annotations

import hashlib
import json
import logging
from pathlib import Path

import bpy
import numpy as np

from ..pipeline.cache_files import MAP_SIDECAR_SUFFIX
from ..pipeline.errors import BakeError, MeshError
from ..pipeline.maps import CornerFrames, MapInputs, MapSpec
from . import bridge, state

__all__ = ["uv_map_name", "corner_loops", "corner_uvs", "corner_frames", "map_inputs", "frames_per_frame",
           "solve_id", "maps_record", "read_sidecar"]

log = logging.getLogger(__name__)

def uv_map_name(me: bpy.types.Mesh, name: str | None = None, owner: str = "") -> str:
    """The UV map to bake into: ``name``, or the active one.  Raises :class:`MeshError` for a mesh
    without UV maps or an unknown name (listing the UV maps there are), naming the object
    ``owner`` too when its mesh has another name (the object is what the user picked)."""
    layers = me.uv_layers
    names = [u.name for u in layers]
    what = f"Mesh '{me.name}'" + (f" of '{owner}'" if owner and owner != me.name else "")
    if not names:
        raise MeshError(f"{what} has no UV map: unwrap it first (UV > Unwrap or Smart UV Project)")
    if name is None:
        active = layers.active
        return active.name if active is not None else names[0]
    if name not in names:
        raise MeshError(f"{what} has no UV map '{name}' (its UV maps: {', '.join(names)})")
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
    uv = uv_map_name(me, spec.uv_map, obj.name)
    snap = snap or bridge.snapshot(obj)
    loops = corner_loops(me, snap)
    frames = corner_frames(me, loops, uv) if "normal" in spec.maps and static_frames else None
    return MapInputs(obj.name, spec, uv, corner_uvs(me, loops, uv), int(levels), scale=float(scale),
                     unit_scale=_object_scale(obj), frames=frames,
                     meta={"source": obj.name, "solve_id": solve_id(obj), "blender": bpy.app.version_string})


def maps_record(obj: bpy.types.Object) -> dict | None:
    """The map bake recorded on ``obj`` (``sidecar``: its stored path, '//'-relative in a saved
    .blend), or None: a MAPS bake's record is on the object itself (``Object.cwf_bake``, mode
    ``MAPS``, the sequence and its sidecar in ``baked_files``)."""
    rec = obj.cwf_bake
    if rec.baked_mode != "MAPS":
        return None
    side = [f for f in json.loads(rec.baked_files or "[]") if f.endswith(MAP_SIDECAR_SUFFIX)]
    return {"sidecar": side[-1]} if side else None


def frames_per_frame(obj: bpy.types.Object, inputs: MapInputs, positions: np.ndarray,
                     indices: range | None = None, loops: np.ndarray | None = None) -> list[CornerFrames]:
    """The tangent frames of a deforming base at its sampled coarse ``positions (n, nV, 3)`` (the
    frames ``indices``, default all): the normal map of each frame is baked in that frame's
    frames (main thread; ``calc_tangents`` on a moved copy of the mesh)."""
    me = obj.data
    if loops is None:
        loops = corner_loops(me, bridge.snapshot(obj))
    idx = range(len(positions)) if indices is None else indices
    return [corner_frames(me, loops, inputs.uv_name, positions[i]) for i in idx]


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
