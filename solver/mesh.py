"""Triangle-mesh topology and geometry for CWF (supplement §3 for the corner vectors).

Everything here is vectorised numpy; no bpy.

Conventions (shared by every module of ``solver``):

- ``V``: ``(nV, 3) float64`` positions; ``F``: ``(nF, 3) int64`` CCW triangles.
- ``E``: ``(nE, 2) int64`` unique edges, each stored once as ``(i, j)`` with ``i < j``,
  oriented low -> high, in lexicographic order of ``(i, j)``.  This is the order of the
  authors' ``omega.txt`` files.
- ``FE[f, k]``: the edge opposite corner ``k`` of face ``f``, i.e. between ``F[f, k+1]`` and
  ``F[f, k+2]``; ``FE_sign[f, k]`` is +1 when that edge, traversed CCW in ``f``
  (``F[f, k+1] -> F[f, k+2]``), runs low -> high, else -1.
- ``EF``: ``(nE, 2) int64`` the faces on either side of each edge, ``-1`` on the boundary.
  ``EF[e, 0]`` is the face in which the edge runs low -> high CCW (if any).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import scipy.sparse as sp

__all__ = ["TriMesh", "validate_mesh", "corner_vectors", "gram_solve", "rotate_about", "icosahedron"]


def validate_mesh(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Check and normalise a triangle mesh; raise ``ValueError`` naming what and where.

    Returns ``V`` as ``(nV, 3) float64`` and ``F`` as ``(nF, 3) int64`` (copies only when
    the dtype changes).
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F)
    if V.ndim != 2 or V.shape[1] != 3:
        raise ValueError(f"vertex array must have shape (nV, 3), got {V.shape}")
    if F.ndim != 2 or F.shape[1] != 3:
        raise ValueError(
            f"faces must be triangles: face array has shape {F.shape}, expected (nF, 3)"
        )
    if F.shape[0] == 0:
        raise ValueError("mesh has no faces")
    if not np.issubdtype(F.dtype, np.integer):
        raise ValueError(f"face indices must be integers, got dtype {F.dtype}")
    F = F.astype(np.int64, copy=False)
    bad_v = ~np.isfinite(V).all(axis=1)
    if bad_v.any():
        idx = np.flatnonzero(bad_v)
        raise ValueError(
            f"{idx.size} vertices have NaN or infinite coordinates (first: vertex {idx[0]})"
        )
    if F.min() < 0 or F.max() >= V.shape[0]:
        bad = np.flatnonzero((F < 0).any(1) | (F >= V.shape[0]).any(1))
        raise ValueError(
            f"{bad.size} faces index vertices outside 0..{V.shape[0] - 1} (first: face {bad[0]})"
        )
    rep = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 2] == F[:, 0])
    if rep.any():
        idx = np.flatnonzero(rep)
        raise ValueError(
            f"{idx.size} faces repeat a vertex (first: face {idx[0]} = {F[idx[0]].tolist()})"
        )
    dbl = np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    scale = max(float(np.ptp(V, axis=0).max()), 1e-300)
    degen = dbl <= 1e-14 * scale * scale
    if degen.any():
        idx = np.flatnonzero(degen)
        raise ValueError(
            f"{idx.size} degenerate (zero-area) faces (first: face {idx[0]}, area {dbl[idx[0]] / 2:.3g})"
        )
    # Directed half-edges: each must appear at most once (manifold, consistently oriented).
    he = np.stack([F, np.roll(F, -1, axis=1)], axis=2).reshape(-1, 2)
    nV = V.shape[0]
    key = he[:, 0] * nV + he[:, 1]
    uniq, counts = np.unique(key, return_counts=True)
    if (counts > 1).any():
        k = uniq[np.flatnonzero(counts > 1)]
        a, b = divmod(int(k[0]), nV)
        raise ValueError(
            f"{k.size} half-edges are used twice: the mesh is non-manifold or inconsistently "
            f"oriented (first: edge {a}->{b})"
        )
    und = np.sort(he, axis=1)
    ukey, ucount = np.unique(und[:, 0] * nV + und[:, 1], return_counts=True)
    if (ucount > 2).any():
        k = ukey[np.flatnonzero(ucount > 2)]
        a, b = divmod(int(k[0]), nV)
        raise ValueError(f"{k.size} non-manifold edges with more than two faces (first: {a}-{b})")
    return V, F


def icosahedron() -> tuple[np.ndarray, np.ndarray]:
    """The regular icosahedron (the base of icospheres): ``V (12, 3) float64`` (not on the unit
    sphere: coordinates 0, +-1, +-golden ratio), ``F (20, 3) int64`` counter-clockwise seen from
    outside."""
    p = (1 + 5**0.5) / 2
    V = np.array(
        [[-1, p, 0], [1, p, 0], [-1, -p, 0], [1, -p, 0], [0, -1, p], [0, 1, p],
         [0, -1, -p], [0, 1, -p], [p, 0, -1], [p, 0, 1], [-p, 0, -1], [-p, 0, 1]], float
    )
    F = np.array(
        [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
         [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
         [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]]
    )
    return V, F


def rotate_about(vec: np.ndarray, axis: np.ndarray, angle: np.ndarray | float) -> np.ndarray:
    """Rodrigues rotation of ``vec (..., 3)`` about unit ``axis (..., 3)`` by ``angle`` (radians)."""
    angle = np.asarray(angle, dtype=np.float64)[..., None]
    c, s = np.cos(angle), np.sin(angle)
    kdotv = np.sum(axis * vec, axis=-1, keepdims=True)
    return vec * c + np.cross(axis, vec) * s + axis * kdotv * (1.0 - c)


def corner_vectors(
    V: np.ndarray, F: np.ndarray, omega_ij: np.ndarray, omega_ik: np.ndarray
) -> np.ndarray:
    """Corner (cotangent) vectors of a 1-form (supplement eqs. 50-52).

    For each corner ``(f, c)`` with ``i = F[f, c]``, ``j = F[f, c+1]``, ``k = F[f, c+2]``
    returns the in-plane vector ``u`` with ``u.(x_j - x_i) = omega_ij[f, c]`` and
    ``u.(x_k - x_i) = omega_ik[f, c]``.

    Args:
        V: ``(nV, 3)`` positions.  F: ``(nF, 3)`` faces.
        omega_ij, omega_ik: ``(nF, 3)`` 1-form values on the two corner edges, directed
            away from the corner.
    Returns:
        ``(nF, 3, 3)``: ``u[f, c]`` in world coordinates.
    """
    x = V[F]  # (nF, 3, 3)
    return gram_solve(np.roll(x, -1, axis=1) - x, np.roll(x, -2, axis=1) - x, omega_ij, omega_ik)


def gram_solve(e1: np.ndarray, e2: np.ndarray, oij: np.ndarray, oik: np.ndarray) -> np.ndarray:
    """``(..., 3)`` the in-plane ``u`` with ``u.e1 = oij`` and ``u.e2 = oik`` (supplement eqs.
    50-52), batched over the leading axes of ``e1, e2 (..., 3)`` and ``oij, oik (...)``."""
    g11 = np.einsum("...d,...d->...", e1, e1)
    g12 = np.einsum("...d,...d->...", e1, e2)
    g22 = np.einsum("...d,...d->...", e2, e2)
    det = g11 * g22 - g12 * g12
    alpha = (g22 * oij - g12 * oik) / det
    beta = (g11 * oik - g12 * oij) / det
    return alpha[..., None] * e1 + beta[..., None] * e2


@dataclass(eq=False)
class TriMesh:
    """A validated triangle mesh with the CWF topology and geometry.

    Build with ``TriMesh(V, F)``; geometry is computed lazily and cached.  ``with_positions``
    gives a mesh with the same topology and new positions (deforming meshes), sharing the
    topology arrays.
    """

    V: np.ndarray
    F: np.ndarray
    _topo: dict = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        if not self._topo:
            self.V, self.F = validate_mesh(self.V, self.F)
            self._topo.update(_build_topology(self.F, self.V.shape[0]))
        else:
            self.V = np.asarray(self.V, dtype=np.float64)
            if self.V.shape != (self._topo["nV"], 3) or not np.isfinite(self.V).all():
                raise ValueError(
                    f"positions must be finite with shape ({self._topo['nV']}, 3), got {self.V.shape}"
                )

    def with_positions(self, V: np.ndarray) -> TriMesh:
        """Same topology, new ``(nV, 3)`` positions."""
        return TriMesh(V, self.F, self._topo)

    # --- topology ---------------------------------------------------------------
    @property
    def nV(self) -> int:
        return self._topo["nV"]

    @property
    def nF(self) -> int:
        return self.F.shape[0]

    @property
    def nE(self) -> int:
        return self._topo["E"].shape[0]

    @property
    def E(self) -> np.ndarray:
        """``(nE, 2) int64`` edges, ``i < j``, lexicographic."""
        return self._topo["E"]

    @property
    def FE(self) -> np.ndarray:
        """``(nF, 3) int64`` edge opposite each corner."""
        return self._topo["FE"]

    @property
    def FE_sign(self) -> np.ndarray:
        """``(nF, 3) float64`` +1 if the CCW traversal of ``FE`` runs low -> high."""
        return self._topo["FE_sign"]

    @property
    def EF(self) -> np.ndarray:
        """``(nE, 2) int64`` adjacent faces (``-1`` on the boundary)."""
        return self._topo["EF"]

    @property
    def boundary_edges(self) -> np.ndarray:
        """``(nE,) bool``."""
        return self._topo["EF"][:, 1] < 0

    @property
    def boundary_vertices(self) -> np.ndarray:
        """``(nV,) bool``."""
        return self._topo["bnd_v"]

    @property
    def edge_face_count(self) -> np.ndarray:
        """``(nE,) int64`` number of faces at each edge (1 or 2)."""
        return 2 - self.boundary_edges.astype(np.int64)

    @property
    def vertex_face_count(self) -> np.ndarray:
        """``(nV,) int64`` number of faces at each vertex."""
        return self._topo["v_nf"]

    @property
    def d0(self) -> sp.csr_matrix:
        """``(nE, nV)`` exterior derivative on 0-forms: ``(d0 f)_e = f_j - f_i``."""
        return self._topo["d0"]

    @property
    def d1(self) -> sp.csr_matrix:
        """``(nF, nE)`` CCW circulation of a 1-form around each face."""
        return self._topo["d1"]

    def corner_edge_omega(self, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """1-form values on the two edges at each corner, directed away from the corner.

        Args:
            omega: ``(nE,)`` or ``(nE, ...)`` edge values (low -> high).
        Returns:
            ``(omega_ij, omega_ik)``, each ``(nF, 3, ...)``: ``i = F[f,c]``, ``j = F[f,c+1]``,
            ``k = F[f,c+2]``.
        """
        s = self.FE_sign
        w = omega[self.FE]  # w[f, c] on edge opposite c, CCW direction sign s[f, c]
        ext = (slice(None), slice(None)) + (None,) * (np.ndim(omega) - 1)
        sw = w * s[ext]  # CCW-directed values: edge opposite c runs F[c+1] -> F[c+2]
        # i->j is the edge opposite k = c+2 (CCW direction), i->k is opposite j = c+1 reversed.
        omega_ij = np.roll(sw, -2, axis=1)
        omega_ik = -np.roll(sw, -1, axis=1)
        return omega_ij, omega_ik

    # --- geometry ---------------------------------------------------------------
    @cached_property
    def face_normals_unnormalised(self) -> np.ndarray:
        """``(nF, 3)`` cross products, length = twice the face area."""
        x = self.V[self.F]
        return np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0])

    @cached_property
    def face_area(self) -> np.ndarray:
        """``(nF,)``."""
        return 0.5 * np.linalg.norm(self.face_normals_unnormalised, axis=1)

    @cached_property
    def face_normals(self) -> np.ndarray:
        """``(nF, 3)`` unit normals (right-hand rule on the CCW order)."""
        return self.face_normals_unnormalised / (2.0 * self.face_area[:, None])

    @cached_property
    def vertex_area(self) -> np.ndarray:
        """``(nV,)`` barycentric vertex areas, ``A_v = sum_{f ni v} A_f / 3``."""
        return np.bincount(
            self.F.ravel(), weights=np.repeat(self.face_area / 3.0, 3), minlength=self.nV
        )

    @cached_property
    def edge_area(self) -> np.ndarray:
        """``(nE,)`` ``(A_f0 + A_f1)/2`` inside, ``A_f/2`` on the boundary."""
        return np.bincount(
            self.FE.ravel(), weights=np.repeat(self.face_area / 2.0, 3), minlength=self.nE
        )

    @cached_property
    def vertex_normals(self) -> np.ndarray:
        """``(nV, 3)`` area-weighted unit vertex normals (libigl's default weighting)."""
        n = self.face_normals_unnormalised
        acc = np.zeros((self.nV, 3))
        for c in range(3):  # 3 corners, not a per-element loop
            np.add.at(acc, self.F[:, c], n)
        return acc / np.linalg.norm(acc, axis=1, keepdims=True)

    @cached_property
    def cot_corner(self) -> np.ndarray:
        """``(nF, 3)`` cotangent of the angle at each corner."""
        x = self.V[self.F]
        e1 = np.roll(x, -1, axis=1) - x
        e2 = np.roll(x, -2, axis=1) - x
        dot = np.einsum("fcd,fcd->fc", e1, e2)
        return dot / (2.0 * self.face_area[:, None])

    @cached_property
    def cotan_weights(self) -> np.ndarray:
        """``(nE,)`` ``w_e = (cot a + cot b)/2`` (one term on the boundary)."""
        return np.bincount(
            self.FE.ravel(), weights=0.5 * self.cot_corner.ravel(), minlength=self.nE
        )

    @cached_property
    def cotmatrix(self) -> sp.csr_matrix:
        """``(nV, nV)`` cotangent Laplacian, libigl's sign (negative semidefinite)."""
        E, w = self.E, self.cotan_weights
        n = self.nV
        L = sp.coo_matrix(
            (np.concatenate([w, w]), (np.concatenate([E[:, 0], E[:, 1]]), np.concatenate([E[:, 1], E[:, 0]]))),
            shape=(n, n),
        ).tocsr()
        return (L - sp.diags(np.asarray(L.sum(axis=1)).ravel())).tocsr()

    def corner_vectors(self, omega: np.ndarray) -> np.ndarray:
        """``(nF, 3, 3)`` corner vectors of the 1-form ``omega (nE,)`` (see module doc)."""
        oij, oik = self.corner_edge_omega(omega)
        return corner_vectors(self.V, self.F, oij, oik)

    @cached_property
    def mean_edge_length(self) -> float:
        return float(np.linalg.norm(self.V[self.E[:, 1]] - self.V[self.E[:, 0]], axis=1).mean())


def _build_topology(F: np.ndarray, nV: int) -> dict:
    nF = F.shape[0]
    # half-edge opposite corner c: F[c+1] -> F[c+2]
    a = np.roll(F, -1, axis=1)
    b = np.roll(F, -2, axis=1)
    lo = np.minimum(a, b).ravel()
    hi = np.maximum(a, b).ravel()
    key = lo * nV + hi
    ukey, inv = np.unique(key, return_inverse=True)
    E = np.stack([ukey // nV, ukey % nV], axis=1).astype(np.int64)
    FE = inv.reshape(nF, 3).astype(np.int64)
    FE_sign = np.where(a < b, 1.0, -1.0)
    nE = E.shape[0]
    fid = np.repeat(np.arange(nF, dtype=np.int64), 3)
    pos = FE_sign.ravel() > 0
    EF = -np.ones((nE, 2), dtype=np.int64)
    # An interior edge runs low->high in exactly one of its faces (consistent orientation).
    EF[FE.ravel()[pos], 0] = fid[pos]
    EF[FE.ravel()[~pos], 1] = fid[~pos]
    # Boundary edges whose only face runs high->low: move that face to slot 0.
    only1 = EF[:, 0] < 0
    EF[only1, 0] = EF[only1, 1]
    EF[only1, 1] = -1
    bnd_e = EF[:, 1] < 0
    bnd_v = np.zeros(nV, dtype=bool)
    bnd_v[E[bnd_e].ravel()] = True
    v_nf = np.bincount(F.ravel(), minlength=nV)
    d0 = sp.csr_matrix(
        (np.r_[-np.ones(nE), np.ones(nE)], (np.r_[np.arange(nE), np.arange(nE)], np.r_[E[:, 0], E[:, 1]])),
        shape=(nE, nV),
    )
    d1 = sp.csr_matrix((FE_sign.ravel(), (fid, FE.ravel())), shape=(nF, nE))
    return {"nV": nV, "E": E, "FE": FE, "FE_sign": FE_sign, "EF": EF, "bnd_v": bnd_v, "v_nf": v_nf, "d0": d0, "d1": d1}
