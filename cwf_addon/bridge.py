"""Blender mesh <-> solver arrays.

The solver works on triangles; the artist's mesh has quads and n-gons.  CWF triangulates inside
the add-on and never changes the mesh: the solver's faces are the mesh's loop triangles
(``Mesh.loop_triangles``: a triangle stays itself, a quad or n-gon is split by Blender's own
tessellation), each remembering its polygon (``MeshSnapshot.tri_poly``).  Blender's
tessellation of a non-planar quad or an n-gon depends on the vertex positions, so once CWF data
exists the triangulation it was made on is stored with it (``state.TRIS_KEY``) and reused while
the polygons are unchanged: moving vertices (sculpting, a deforming base) never reorders the
solver's edges.

Blender's edges (``MeshEdge.vertices``) have their own order and orientation; the solver's
``TriMesh.E`` is lexicographic with ``i < j`` and also holds the diagonals the triangulation
adds inside quads and n-gons, which are no Blender edges.  :class:`EdgeMap` converts 1-forms:
``omega_blender[b] = sign[b] * omega_solver[to_solver[b]]``, where ``sign[b]`` is +1 when
Blender's edge ``b`` runs low -> high, and ``omega_solver[inner]`` are the diagonals' values.

All reads use ``foreach_get`` (no Python loop over elements) except vertex-group weights, for
which Blender has no bulk accessor.  Positions, face corners and edges are read from the mesh's
attributes (``position``, ``.corner_vert``, ``.edge_verts``) when Blender has them, a plain copy
(0.01 ms for a 10,242-vertex mesh, against 0.5-10 ms through ``vertices``/``loops``/``edges``,
which convert item by item); in Edit Mode (no attributes there) through the element collections.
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
    """``to_solver (nEb,) int64``: solver edge of each Blender edge; ``sign (nEb,) float64`` +-1;
    ``inner (nI,) int64``: solver edges that are no Blender edge (diagonals of quads and n-gons,
    ascending; empty on a triangle mesh)."""

    to_solver: np.ndarray
    sign: np.ndarray
    inner: np.ndarray

    @property
    def n_solver(self) -> int:
        return int(self.to_solver.size + self.inner.size)

    def to_blender(self, omega_solver: np.ndarray) -> np.ndarray:
        """Solver-order 1-form ``(..., nE)`` -> Blender edge order and orientation ``(..., nEb)``."""
        return omega_solver[..., self.to_solver] * self.sign

    def from_blender(self, omega_blender: np.ndarray, omega_inner: np.ndarray | None = None) -> np.ndarray:
        """Blender-order 1-form ``(..., nEb)`` and the diagonals' ``(..., nI)`` -> solver order."""
        shape = omega_blender.shape[:-1] + (self.n_solver,)
        out = np.empty(shape, dtype=np.float64)
        out[..., self.to_solver] = omega_blender * self.sign
        if self.inner.size:
            if omega_inner is None or np.shape(omega_inner)[-1] != self.inner.size:
                raise ValueError(f"the triangulation has {self.inner.size} inner edges; got {np.shape(omega_inner)}")
            out[..., self.inner] = omega_inner
        return out


def mesh_counts(me: bpy.types.Mesh) -> tuple[int, int, int]:
    return len(me.vertices), len(me.edges), len(me.polygons)


def _read(me: bpy.types.Mesh, attribute: str, items: str, prop: str, width: int, dtype: type) -> np.ndarray:
    """A flat ``(n * width,)`` array of the mesh's ``items`` (``vertices``, ``loops``, ``edges``):
    attribute ``attribute`` (one copy) when the mesh has it with one value per item, else
    ``items.foreach_get(prop)`` (Edit Mode, where attributes live in the edit-mesh)."""
    coll = getattr(me, items)
    n = len(coll)
    out = np.empty(n * width, dtype=dtype)
    a = me.attributes.get(attribute)
    if a is not None and len(a.data) == n:
        a.data.foreach_get("vector" if a.data_type == "FLOAT_VECTOR" else "value", out)
    else:
        coll.foreach_get(prop, out)
    return out


def read_positions_f32(me: bpy.types.Mesh) -> np.ndarray:
    """``(nV * 3,) float32`` object-space vertex positions as Blender stores them (flat)."""
    return _read(me, "position", "vertices", "co", 3, np.float32)


def read_positions(me: bpy.types.Mesh) -> np.ndarray:
    """``(nV, 3) float64`` object-space vertex positions."""
    return read_positions_f32(me).astype(np.float64).reshape(-1, 3)


def read_corner_verts(me: bpy.types.Mesh) -> np.ndarray:
    """``(nLoops,) int32`` vertex of each face corner (``MeshLoop.vertex_index``)."""
    return _read(me, ".corner_vert", "loops", "vertex_index", 1, np.int32)


def read_edges_i32(me: bpy.types.Mesh) -> np.ndarray:
    """``(nE * 2,) int32`` Blender edges as stored (``MeshEdge.vertices``), flat."""
    return _read(me, ".edge_verts", "edges", "vertices", 2, np.int32)


def read_edges(me: bpy.types.Mesh) -> np.ndarray:
    """``(nE, 2) int64`` Blender edges as stored (``MeshEdge.vertices``)."""
    return read_edges_i32(me).astype(np.int64).reshape(-1, 2)


def non_triangle_count(me: bpy.types.Mesh) -> int:
    """Number of faces that are not triangles."""
    tot = np.empty(len(me.polygons), dtype=np.int64)
    me.polygons.foreach_get("loop_total", tot)
    return int(np.count_nonzero(tot != 3))


def read_faces(me: bpy.types.Mesh) -> np.ndarray:
    """``(nF, 3) int64`` polygon corners of an all-triangle mesh; raise :class:`MeshError` otherwise."""
    nF = len(me.polygons)
    if nF == 0:
        raise MeshError(f"Mesh '{me.name}' has no faces")
    bad = non_triangle_count(me)
    if bad:
        raise MeshError(f"Mesh '{me.name}' has {bad} faces that are not triangles")
    start = np.empty(nF, dtype=np.int32)
    me.polygons.foreach_get("loop_start", start)
    cv = read_corner_verts(me).astype(np.int64)
    return cv[start.astype(np.int64)[:, None] + np.arange(3)]


def triangulate(me: bpy.types.Mesh) -> tuple[np.ndarray, np.ndarray]:
    """``(F (nT, 3) int64, tri_poly (nT,) int64)``: the mesh's triangles and the polygon of each.

    An all-triangle mesh gives its polygons as they are (``tri_poly`` = identity); otherwise
    Blender's loop triangles (the tessellation the viewport draws).  ``me`` is not changed.
    """
    if len(me.polygons) == 0:
        raise MeshError(f"Mesh '{me.name}' has no faces")
    if non_triangle_count(me) == 0:
        return read_faces(me), np.arange(len(me.polygons), dtype=np.int64)
    me.calc_loop_triangles()
    nT = len(me.loop_triangles)
    F = np.empty(nT * 3, dtype=np.int64)
    me.loop_triangles.foreach_get("vertices", F)
    tp = np.empty(nT, dtype=np.int64)
    me.loop_triangles.foreach_get("polygon_index", tp)
    return F.reshape(-1, 3), tp


def world_matrix(obj: bpy.types.Object):
    """``obj.matrix_world`` as it is now: a script that moved, turned or scaled the object (or its
    parent) since the last depsgraph evaluation has not updated it yet, so the view layer is
    evaluated first (what ``bpy.context.evaluated_depsgraph_get`` does).  A ``mathutils.Matrix``."""
    bpy.context.view_layer.update()
    return obj.matrix_world


def topology_fingerprint(me: bpy.types.Mesh) -> str:
    """Hash of vertex count, polygon corners (and sizes) and Blender's edge list (order and
    orientation).

    Any edit that adds, removes or reorders vertices, edges or faces changes it; moving
    vertices does not (CWF data stays valid on a deformed mesh).
    """
    h = hashlib.sha1()
    nV, nE, nF = mesh_counts(me)
    h.update(np.array([nV, nE, nF], dtype=np.int64).tobytes())
    cv = read_corner_verts(me).astype(np.int64)  # hashed as int64, as always (stored fingerprints)
    h.update(cv.tobytes())
    if cv.size != 3 * nF:  # quads/n-gons: the polygon sizes too (a triangle mesh's hash is unchanged)
        tot = np.empty(nF, dtype=np.int64)
        me.polygons.foreach_get("loop_total", tot)
        h.update(tot.tobytes())
    h.update(read_edges(me).tobytes())
    return h.hexdigest()[:20]


def edge_map(E_blender: np.ndarray, E_solver: np.ndarray, nV: int) -> EdgeMap:
    """Match Blender's edges to the solver's lexicographic edges (the rest are ``inner``).

    Raises :class:`MeshError` if a Blender edge is no triangle edge (loose edges, or edges
    without faces) or two Blender edges join the same vertices.
    """
    lo = E_blender.min(axis=1)
    hi = E_blender.max(axis=1)
    key_b = lo * nV + hi
    key_s = E_solver[:, 0] * nV + E_solver[:, 1]  # sorted: E_solver is lexicographic
    idx = np.searchsorted(key_s, key_b)
    idx = np.clip(idx, 0, key_s.size - 1)
    ok = key_s[idx] == key_b
    used = np.zeros(key_s.size, dtype=bool)
    used[idx[ok]] = True
    if not ok.all() or int(used.sum()) != E_blender.shape[0]:
        n_loose = int(np.count_nonzero(~ok))
        raise MeshError(
            f"The mesh has {n_loose} loose edges (edges without faces) or duplicate edges "
            f"({E_blender.shape[0]} Blender edges, {int(used.sum())} of them on faces): "
            "delete loose geometry (Mesh > Clean Up > Delete Loose)"
        )
    sign = np.where(E_blender[:, 0] < E_blender[:, 1], 1.0, -1.0)
    return EdgeMap(to_solver=idx.astype(np.int64), sign=sign, inner=np.flatnonzero(~used).astype(np.int64))


@dataclass
class MeshSnapshot:
    """Everything CWF needs from a Blender mesh, as arrays (object space).

    ``mesh`` is the triangulated mesh the solver sees; ``tri_poly (nT,) int64`` the polygon of
    each of its triangles (identity on a triangle mesh).
    """

    mesh: TriMesh
    edges: EdgeMap
    fingerprint: str
    tri_poly: np.ndarray

    @property
    def is_triangulated(self) -> bool:
        """True when CWF split quads or n-gons (the solver's faces are not the mesh's)."""
        return self.tri_poly.size != int(self.tri_poly.max(initial=-1)) + 1 or self.edges.inner.size > 0

    def to_triangles(self, per_polygon: np.ndarray) -> np.ndarray:
        """A per-polygon array ``(nPoly, ...)`` -> per solver triangle ``(nT, ...)``."""
        return np.asarray(per_polygon)[self.tri_poly]


#: ID property of the mesh holding the triangulation CWF data was made on (see module doc)
TRIS_KEY = "_cwf_triangles"


def _stored_triangles(me: bpy.types.Mesh, fingerprint: str) -> tuple[np.ndarray, np.ndarray] | None:
    g = me.get(TRIS_KEY)
    if g is None or str(g.get("fingerprint", "")) != fingerprint:
        return None
    F = np.array(g["faces"], dtype=np.int64).reshape(-1, 3)
    tp = np.array(g["polygon"], dtype=np.int64)
    return F, tp


def store_triangles(me: bpy.types.Mesh, snap: MeshSnapshot) -> None:
    """Keep the snapshot's triangulation on the mesh (only when CWF triangulated it)."""
    if snap.is_triangulated:
        me[TRIS_KEY] = {
            "faces": np.ascontiguousarray(snap.mesh.F, dtype=np.int32).ravel(),
            "polygon": np.ascontiguousarray(snap.tri_poly, dtype=np.int32),
            "fingerprint": snap.fingerprint,
        }
    elif TRIS_KEY in me:
        del me[TRIS_KEY]


def snapshot(obj: bpy.types.Object) -> MeshSnapshot:
    """Read ``obj``'s mesh, triangulated; raise :class:`MeshError` with a clear message if CWF
    can't use it.  The mesh itself is never changed.

    Works in Edit Mode too (the edit-mesh is flushed first).
    """
    if obj is None or obj.type != "MESH":
        raise MeshError("The active object is not a mesh")
    if obj.mode == "EDIT":
        obj.update_from_editmode()
    me = obj.data
    fp = topology_fingerprint(me)
    tris = _stored_triangles(me, fp)
    F, tri_poly = tris if tris is not None else triangulate(me)
    V = read_positions(me)
    try:
        tm = TriMesh(V, F)
    except ValueError as exc:
        raise MeshError(f"Mesh '{me.name}' cannot be used: {exc}") from exc
    em = edge_map(read_edges(me), tm.E, tm.nV)
    return MeshSnapshot(mesh=tm, edges=em, fingerprint=fp, tri_poly=tri_poly)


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
