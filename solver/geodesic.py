"""Heat-method geodesic distance and the local-edit kinetic weight (the
authors' code's exponential distance weight, which the paper does not describe).

The recipe is libigl's ``heat_geodesics`` (Crane et al. 2013) step by step, because the
reference numbers depend on it (an edge-graph Dijkstra moves the kinetic energy by 0.34 at the
authors' frames) and libigl 2.6.3's Python ``heat_geodesics_precompute`` fails on closed meshes
such as the bunny ("Precomputation failed"), so the few solves are written here with scipy:

1. heat time ``t = (mean edge length)^2``;
2. ``(M - t L) u = delta_sources`` with the Voronoi mass ``M`` (libigl ``massmatrix`` VORONOI)
   and the cotan Laplacian ``L`` (libigl sign, negative semidefinite), Neumann boundary;
3. ``X_f = grad u / |grad u|`` per face (libigl ``grad``);
4. Poisson ``-1/2 L D = div X`` with ``div X = 1/2 G^T diag(A_f) X`` and the constraint
   ``sum_v M_v D_v = 0``;
5. shift ``D`` so that its mean over the sources is 0, flip it if its mean is negative.

The kinetic weight then sets ``D = 0`` on the sources.
"""

from __future__ import annotations

import igl
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

__all__ = ["HeatGeodesics", "heat_geodesic_distance", "kinetic_distance_weight", "KINETIC_WEIGHT_CAP"]

#: Upper bound of the exponential distance weight (the authors' cap).
KINETIC_WEIGHT_CAP = 1e10


class HeatGeodesics:
    """Prefactored heat-method distance on one mesh (reuse it for several source sets).

    Args:
        mesh: ``TriMesh``.  t: heat time; default ``mean_edge_length**2``.
    """

    def __init__(self, mesh, t: float | None = None) -> None:
        self.mesh = mesh
        V, F = mesh.V, mesh.F
        self.t = float(mesh.mean_edge_length**2 if t is None else t)
        if not np.isfinite(self.t) or self.t <= 0:
            raise ValueError(f"heat time t must be positive and finite, got {self.t}")
        L = mesh.cotmatrix.tocsc()
        Mv = igl.massmatrix(V, F, igl.MASSMATRIX_TYPE_VORONOI)
        self.mass = np.asarray(Mv.diagonal(), dtype=np.float64)
        self._heat = spla.splu((sp.diags(self.mass) - self.t * L).tocsc())
        self.G = sp.csr_matrix(igl.grad(V, F))  # (3 nF, nV): x block, y block, z block
        nF = F.shape[0]
        self._area3 = np.tile(mesh.face_area, 3)
        self.nF = nF
        # Poisson with a mass-weighted mean constraint: [[-L/2, m], [m^T, 0]]
        K = sp.bmat([[-0.5 * L, sp.csc_matrix(self.mass[:, None])], [sp.csr_matrix(self.mass[None, :]), None]])
        self._poisson = spla.splu(K.tocsc())

    def distance(self, sources: np.ndarray) -> np.ndarray:
        """``(nV,) float64`` approximate geodesic distance to the source vertices.

        Args:
            sources: vertex indices ``(k,) int`` or a ``(nV,) bool`` mask; must be non-empty.
        """
        nV = self.mesh.nV
        src = np.asarray(sources)
        if src.dtype == bool:
            if src.shape != (nV,):
                raise ValueError(f"source mask must have shape ({nV},), got {src.shape}")
            src = np.flatnonzero(src)
        src = np.unique(src.astype(np.int64))
        if src.size == 0:
            raise ValueError("heat geodesic distance needs at least one source vertex")
        if src[0] < 0 or src[-1] >= nV:
            raise ValueError(f"source vertex index out of range 0..{nV - 1} (got {src[0]}..{src[-1]})")
        delta = np.zeros(nV)
        delta[src] = 1.0
        u = self._heat.solve(delta)
        g = (self.G @ u).reshape(3, self.nF).T  # (nF, 3)
        nrm = np.linalg.norm(g, axis=1, keepdims=True)
        X = np.divide(g, nrm, out=np.zeros_like(g), where=nrm > 0)
        div = 0.5 * (self.G.T @ (self._area3 * X.T.ravel()))
        sol = self._poisson.solve(np.concatenate([div, [0.0]]))
        D = sol[:nV]
        D = D - D[src].mean()
        if D.mean() < 0:
            D = -D
        return D


def heat_geodesic_distance(mesh, sources: np.ndarray, t: float | None = None) -> np.ndarray:
    """One-shot :meth:`HeatGeodesics.distance` (``(nV,) float64``)."""
    return HeatGeodesics(mesh, t).distance(sources)


def kinetic_distance_weight(
    mesh, face_flag: np.ndarray | None, *, factor: float = 4.0, cap: float = KINETIC_WEIGHT_CAP
) -> np.ndarray:
    """Exponential distance weight ``w_v`` of the kinetic term for local edits (the authors' code; not in the paper).

    Sources are all vertices of selected (``face_flag == 1``) or interface (``-1``) faces;
    ``d`` is the heat-method distance with ``d = 0`` on the sources; ``sigma = max(d)/(2 factor)``;
    ``w = min(exp(d^2/sigma^2), cap)``.  Global edits (``face_flag`` None or all 0) and
    selections whose sources cover every vertex get ``w = 1``.

    Args:
        face_flag: ``(nF,) int`` (1 selected, -1 interface, 0 other) or None.
    Returns:
        ``(nV,) float64``.
    """
    nV = mesh.nV
    if face_flag is None:
        return np.ones(nV)
    ff = np.asarray(face_flag)
    if ff.shape != (mesh.nF,):
        raise ValueError(f"face_flag must have shape ({mesh.nF},), got {ff.shape}")
    active = ff != 0
    if not active.any():
        return np.ones(nV)
    src = np.zeros(nV, dtype=bool)
    src[mesh.F[active].ravel()] = True
    if src.all():
        return np.ones(nV)
    d = HeatGeodesics(mesh).distance(src)
    d[src] = 0.0
    dmax = float(d.max())
    if dmax <= 0:
        return np.ones(nV)
    sigma = dmax / (2.0 * factor)
    with np.errstate(over="ignore"):
        w = np.exp((d / sigma) ** 2)
    return np.minimum(w, cap)
