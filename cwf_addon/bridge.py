"""Blender mesh <-> solver arrays.

Blender's edges (``MeshEdge.vertices``) have their own order and orientation; the solver's
``TriMesh.E`` is lexicographic with ``i < j``.  :class:`EdgeMap` converts 1-forms both ways:
``omega_blender[b] = sign[b] * omega_solver[to_solver[b]]``, where ``sign[b]`` is +1 when
Blender's edge ``b`` runs low -> high.

All reads use ``foreach_get`` (no Python loop over elements) except vertex-group weights, for
which Blender has no bulk accessor.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import bpy
import numpy as np

from ..pipeline.errors import MeshError
from ..solver.mesh import TriMesh


@dataclass(frozen=True)
class EdgeMap:
    """``to_solver (nE,) int64``: solver edge of each Blender edge; ``sign (nE,) float64`` +-1."""

    to_solver: np.ndarray
    sign: np.ndarray

    def to_blender(self, omega_solver: np.ndarray) -> np.ndarray:
        """Solver-order 1-form ``(..., nE)`` -> Blender edge order and orientation."""
        return omega_solver[..., self.to_solver] * self.sign

    def from_blender(self, omega_blender: np.ndarray) -> np.ndarray:
        """Blender-order 1-form ``(..., nE)`` -> solver order (low -> high)."""
        out = np.empty_like(omega_blender, dtype=np.float64)
        out[..., self.to_solver] = omega_blender * self.sign
        return out


def mesh_counts(me: bpy.types.Mesh) -> tuple[int, int, int]:
    return len(me.vertices), len(me.edges), len(me.polygons)


def read_positions(me: bpy.types.Mesh) -> np.ndarray:
    """``(nV, 3) float64`` object-space vertex positions."""
    co = np.empty(len(me.vertices) * 3, dtype=np.float64)
    me.vertices.foreach_get("co", co)
    return co.reshape(-1, 3)


def read_edges(me: bpy.types.Mesh) -> np.ndarray:
    """``(nE, 2) int64`` Blender edges as stored (``MeshEdge.vertices``)."""
    ev = np.empty(len(me.edges) * 2, dtype=np.int64)
    me.edges.foreach_get("vertices", ev)
    return ev.reshape(-1, 2)


def non_triangle_count(me: bpy.types.Mesh) -> int:
    """Number of faces that are not triangles."""
    tot = np.empty(len(me.polygons), dtype=np.int64)
    me.polygons.foreach_get("loop_total", tot)
    return int(np.count_nonzero(tot != 3))


def read_faces(me: bpy.types.Mesh) -> np.ndarray:
    """``(nF, 3) int64`` triangles; raise :class:`MeshError` on n-gons (never triangulates)."""
    nF = len(me.polygons)
    if nF == 0:
        raise MeshError(f"Mesh '{me.name}' has no faces")
    bad = non_triangle_count(me)
    if bad:
        raise MeshError(
            f"Mesh '{me.name}' has {bad} faces that are not triangles. CWF needs a triangle mesh: "
            "use 'Make Triangulated Working Copy' (your mesh is left unchanged)"
        )
    start = np.empty(nF, dtype=np.int64)
    me.polygons.foreach_get("loop_start", start)
    cv = np.empty(len(me.loops), dtype=np.int64)
    me.loops.foreach_get("vertex_index", cv)
    return cv[start[:, None] + np.arange(3)]


def topology_fingerprint(me: bpy.types.Mesh) -> str:
    """Hash of vertex count, triangle corners and Blender's edge list (order and orientation).

    Any edit that adds, removes or reorders vertices, edges or faces changes it; moving
    vertices does not (CWF data stays valid on a deformed mesh).
    """
    h = hashlib.sha1()
    nV, nE, nF = mesh_counts(me)
    h.update(np.array([nV, nE, nF], dtype=np.int64).tobytes())
    cv = np.empty(len(me.loops), dtype=np.int64)
    me.loops.foreach_get("vertex_index", cv)
    h.update(cv.tobytes())
    h.update(read_edges(me).tobytes())
    return h.hexdigest()[:20]


def edge_map(E_blender: np.ndarray, E_solver: np.ndarray, nV: int) -> EdgeMap:
    """Match Blender's edges to the solver's lexicographic edges.

    Raises :class:`MeshError` if the sets differ (loose edges, or edges without faces).
    """
    lo = E_blender.min(axis=1)
    hi = E_blender.max(axis=1)
    key_b = lo * nV + hi
    key_s = E_solver[:, 0] * nV + E_solver[:, 1]  # sorted: E_solver is lexicographic
    idx = np.searchsorted(key_s, key_b)
    idx = np.clip(idx, 0, key_s.size - 1)
    ok = key_s[idx] == key_b
    if not ok.all() or E_blender.shape[0] != E_solver.shape[0]:
        n_loose = int(np.count_nonzero(~ok))
        raise MeshError(
            f"The mesh has {n_loose} loose edges (edges without faces) or duplicate edges "
            f"({E_blender.shape[0]} Blender edges vs {E_solver.shape[0]} face edges): "
            "delete loose geometry (Mesh > Clean Up > Delete Loose)"
        )
    sign = np.where(E_blender[:, 0] < E_blender[:, 1], 1.0, -1.0)
    return EdgeMap(to_solver=idx.astype(np.int64), sign=sign)


@dataclass
class MeshSnapshot:
    """Everything CWF needs from a Blender mesh, as arrays (object space)."""

    mesh: TriMesh
    edges: EdgeMap
    fingerprint: str


def snapshot(obj: bpy.types.Object) -> MeshSnapshot:
    """Read ``obj``'s mesh; raise :class:`MeshError` with a clear message if CWF can't use it.

    Works in Edit Mode too (the edit-mesh is flushed first).
    """
    if obj is None or obj.type != "MESH":
        raise MeshError("The active object is not a mesh")
    if obj.mode == "EDIT":
        obj.update_from_editmode()
    me = obj.data
    F = read_faces(me)
    V = read_positions(me)
    try:
        tm = TriMesh(V, F)
    except ValueError as exc:
        raise MeshError(f"Mesh '{me.name}' cannot be used: {exc}") from exc
    em = edge_map(read_edges(me), tm.E, tm.nV)
    return MeshSnapshot(mesh=tm, edges=em, fingerprint=topology_fingerprint(me))


def vertex_group_weights(obj: bpy.types.Object, name: str) -> np.ndarray:
    """``(nV,) float64`` weights of vertex group ``name`` (0 where unassigned).

    Blender has no bulk accessor for weights; this loops over the coarse mesh's vertices once.
    """
    vg = obj.vertex_groups.get(name)
    if vg is None:
        raise MeshError(f"Object '{obj.name}' has no vertex group '{name}'")
    gi = vg.index
    w = np.zeros(len(obj.data.vertices), dtype=np.float64)
    for v in obj.data.vertices:
        for g in v.groups:
            if g.group == gi:
                w[v.index] = g.weight
                break
    return w


def _selection(obj: bpy.types.Object, items: str) -> np.ndarray:
    if obj.mode == "EDIT":  # flush the Edit Mode selection first
        obj.update_from_editmode()
    coll = getattr(obj.data, items)
    sel = np.zeros(len(coll), dtype=bool)
    coll.foreach_get("select", sel)
    return sel


def selected_faces(obj: bpy.types.Object) -> np.ndarray:
    """``(nF,) bool`` face selection."""
    return _selection(obj, "polygons")


def selected_edges(obj: bpy.types.Object) -> np.ndarray:
    """``(nE,) bool`` edge selection (Blender's edge order, as :func:`read_edges`)."""
    return _selection(obj, "edges")


def selected_vertices(obj: bpy.types.Object) -> np.ndarray:
    """``(nV,) bool`` vertex selection."""
    return _selection(obj, "vertices")


def make_triangulated_copy(context: bpy.types.Context, obj: bpy.types.Object) -> bpy.types.Object:
    """A new object ``<name>_CWF`` with a triangulated copy of ``obj``'s mesh; ``obj`` untouched."""
    import bmesh

    if obj.mode == "EDIT":
        obj.update_from_editmode()
    me = obj.data.copy()
    me.name = f"{obj.data.name}_CWF"
    bm = bmesh.new()
    bm.from_mesh(me)
    bmesh.ops.triangulate(bm, faces=bm.faces[:], quad_method="BEAUTY", ngon_method="BEAUTY")
    bm.to_mesh(me)
    bm.free()
    new = obj.copy()
    new.data = me
    new.name = f"{obj.name}_CWF"
    new.modifiers.clear()  # the solver works on the base mesh; don't inherit a subdivision
    if hasattr(new, "cwf"):
        new.cwf.keyframes.clear()
        new.cwf.fingerprint = ""
        new.cwf.preview_object = None
    for coll in obj.users_collection:
        coll.objects.link(new)
    if not obj.users_collection:
        context.scene.collection.objects.link(new)
    return new
