"""Loop subdivision stencils for 0-forms (S0) and 1-forms (S1), and the z-sample layout.

supplement §2-3.  Topology only: everything here depends on ``F`` and never on
positions, so it is computed once per base mesh and reused for every frame.

Fine mesh of one level (supplement §2): the old vertices keep their index, then one edge vertex per coarse
edge ``e`` at index ``nV + e`` (``e`` in :class:`~solver.mesh.TriMesh`'s lexicographic edge order).
Coarse face ``f = (i0, i1, i2)`` with ``m0 = m(i0 i1)``, ``m1 = m(i1 i2)``, ``m2 = m(i2 i0)`` becomes
fine faces ``4f .. 4f+3`` = ``(i0, m0, m2), (i1, m1, m0), (i2, m2, m1), (m0, m1, m2)``.  Fine edges
are lexicographic again (the fine mesh is just another :class:`TriMesh`).

Why S0 is built here and not with ``igl.loop_matrix``: libigl's Loop uses the same weights as our
"free" boundary mode (Warren interior weights, boundary 3/4-1/8-1/8 and midpoints; checked in
``tests/solver/test_upsample.py``), but numbers its edge vertices by first appearance in ``F``, not in
our lexicographic edge order, and has no "fixed" mode.  Building S0 from COO arrays is a few lines
and gives the supplement §2 order directly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .mesh import TriMesh

__all__ = [
    "BOUNDARY_MODES",
    "Rings",
    "vertex_rings",
    "edge_face_corners",
    "fine_faces",
    "fine_edge_keys",
    "loop_S0",
    "loop_S1",
    "z_samples",
    "loop_alpha",
    "loop_beta",
]

BOUNDARY_MODES = ("free", "fixed")


def _check_mode(boundary: str) -> bool:
    if boundary not in BOUNDARY_MODES:
        raise ValueError(f"boundary mode must be one of {BOUNDARY_MODES}, got {boundary!r}")
    return boundary == "fixed"


def loop_alpha(n: np.ndarray) -> np.ndarray:
    """Warren's Loop weight alpha_n = 3/(8n), 3/16 for n = 3 (supplement §2)."""
    n = np.asarray(n, dtype=np.float64)
    return np.where(n == 3, 3.0 / 16.0, 3.0 / (8.0 * np.maximum(n, 1.0)))


def loop_beta(n: int) -> float:
    """The 1-form stencil's beta_n (supplement §2)."""
    if n >= 6:
        return 0.25
    if n == 5:
        return 0.25 - np.sin(2.0 * np.pi / 5.0) ** 2 / 16.0
    if n == 4:
        return 0.125
    if n == 3:
        return 1.0 / 12.0
    raise ValueError(f"interior vertex valence {n} < 3")


@dataclass
class Rings:
    """CCW one-rings (supplement §2 notation).

    For vertex ``v`` with ``nf[v]`` faces: ``nbr[v, k]`` = a_k and ``face[v, k]`` = F_k =
    ``(v, a_k, a_{k+1})`` (CCW), ``corner[v, k]`` = the corner of ``v`` in F_k, ``edge[v, k]`` =
    index of edge {v, a_k}, ``sign[v, k]`` = +1 if v < a_k (so W(v->a_k) = sign * omega[edge]).
    Interior vertices have ``nf`` neighbours (k mod nf); boundary vertices have ``nf + 1``, with
    {v, a_0} and {v, a_nf} the boundary edges.  Padding is ``-1`` / 0.
    Arrays are ``(nV, W)`` int64 / float64 with ``W = max(nf) + 1``.
    """

    nbr: np.ndarray
    face: np.ndarray
    corner: np.ndarray
    edge: np.ndarray
    sign: np.ndarray
    nf: np.ndarray
    boundary: np.ndarray


def _edge_index(mesh: TriMesh, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    nV = mesh.nV
    keys = mesh.E[:, 0] * nV + mesh.E[:, 1]
    k = np.minimum(a, b) * nV + np.maximum(a, b)
    pos = np.searchsorted(keys, k)
    pos = np.minimum(pos, keys.size - 1)
    if not (keys[pos] == k).all():
        raise ValueError("internal error: edge lookup of a non-edge")
    return pos


class _HalfEdges:
    """The half-edges of ``F`` (``3 nF``: ``src -> dst``, ``third`` the face's other vertex, its
    face and corner), sorted by ``src * nV + dst`` for :meth:`find`."""

    def __init__(self, F: np.ndarray, nV: int) -> None:
        nF = F.shape[0]
        self.nV = nV
        self.src = F.ravel()
        self.dst = np.roll(F, -1, axis=1).ravel()
        self.third = np.roll(F, -2, axis=1).ravel()
        self.face = np.repeat(np.arange(nF, dtype=np.int64), 3)
        self.corner = np.tile(np.arange(3, dtype=np.int64), nF)
        key = self.src * nV + self.dst
        self.order = np.argsort(key, kind="stable")
        self.skey = key[self.order]

    def find(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """The half-edge ``a -> b`` of each pair, -1 where there is none."""
        k = a * self.nV + b
        pos = np.minimum(np.searchsorted(self.skey, k), self.skey.size - 1)
        return np.where(self.skey[pos] == k, self.order[pos], -1)


def vertex_rings(mesh: TriMesh) -> Rings:
    """Ordered CCW one-rings of every vertex (vectorised over vertices, a loop over ring slots).

    Raises ``ValueError`` for unused vertices and non-manifold vertices (two fans at one vertex).
    """
    nV, nf = mesh.nV, mesh.vertex_face_count
    if (nf == 0).any():
        v = int(np.flatnonzero(nf == 0)[0])
        raise ValueError(
            f"{int((nf == 0).sum())} vertices are not used by any face (first: vertex {v}); "
            "remove loose vertices before upsampling"
        )
    he = _HalfEdges(mesh.F, nV)
    start, boundary = _ring_starts(he, nV)
    nbr, face, corner = _walk_rings(he, start, nf)
    _check_rings(nbr, face, nf, boundary, mesh.nF)
    valid = nbr >= 0
    vcol = np.broadcast_to(np.arange(nV, dtype=np.int64)[:, None], nbr.shape)
    edge = np.full(nbr.shape, -1, dtype=np.int64)
    edge[valid] = _edge_index(mesh, vcol[valid], nbr[valid])
    sign = np.zeros(nbr.shape)
    sign[valid] = np.where(vcol[valid] < nbr[valid], 1.0, -1.0)
    return Rings(nbr, face, corner, edge, sign, nf, boundary)


def _ring_starts(he: _HalfEdges, nV: int) -> tuple[np.ndarray, np.ndarray]:
    """``(nV,)`` each ring's first half-edge and ``(nV,) bool`` the boundary vertices.  A boundary
    vertex starts at its outgoing boundary half-edge (``a_0``), an interior one at its first
    outgoing half-edge in key order (interior rings are rotation invariant)."""
    bnd_he = he.find(he.dst, he.src) < 0  # half-edge whose twin is missing: a boundary edge
    n_bout = np.bincount(he.src[bnd_he], minlength=nV)
    if (n_bout > 1).any():
        v = int(np.flatnonzero(n_bout > 1)[0])
        raise ValueError(
            f"{int((n_bout > 1).sum())} non-manifold vertices where several boundary loops or fans "
            f"meet (first: vertex {v}); Loop subdivision needs a manifold mesh"
        )
    start = he.order[np.searchsorted(he.skey, np.arange(nV, dtype=np.int64) * nV)]
    hb = np.flatnonzero(bnd_he)
    start[he.src[hb]] = hb
    return start, n_bout > 0


def _walk_rings(he: _HalfEdges, start: np.ndarray, nf: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(nV, W)`` the ring neighbours, faces and corners of every vertex (-1 past its ring), by
    a loop over ring slots vectorised over vertices."""
    nV, W = start.size, int(nf.max()) + 1
    nbr = -np.ones((nV, W), dtype=np.int64)
    face = -np.ones((nV, W), dtype=np.int64)
    corner = -np.ones((nV, W), dtype=np.int64)
    cur = start.copy()
    nbr[:, 0] = he.dst[cur]
    act = np.arange(nV, dtype=np.int64)
    for k in range(W - 1):
        act = act[nf[act] > k]
        h = cur[act]
        face[act, k] = he.face[h]
        corner[act, k] = he.corner[h]
        nxt = he.third[h]
        nbr[act, k + 1] = nxt
        more = nf[act] > k + 1
        a2 = act[more]
        h2 = he.find(a2, nxt[more])
        if (h2 < 0).any():
            v = int(a2[np.flatnonzero(h2 < 0)[0]])
            raise ValueError(f"non-manifold vertex {v}: its faces do not form one fan")
        cur[a2] = h2
    return nbr, face, corner


def _check_rings(nbr: np.ndarray, face: np.ndarray, nf: np.ndarray, boundary: np.ndarray, nF: int) -> None:
    """Each vertex visited each of its faces exactly once, interior rings close, valence >= 3."""
    nV, W = nbr.shape
    vv = np.repeat(np.arange(nV, dtype=np.int64), W)
    ff = face.ravel()
    ok = ff >= 0
    if np.unique(vv[ok] * nF + ff[ok]).size != int(nf.sum()):
        raise ValueError("non-manifold vertex: a vertex's faces form more than one fan")
    inner = np.flatnonzero(~boundary)
    if (nbr[inner, nf[inner]] != nbr[inner, 0]).any():
        v = int(inner[np.flatnonzero(nbr[inner, nf[inner]] != nbr[inner, 0])[0]])
        raise ValueError(f"non-manifold vertex {v}: its one-ring does not close")
    if (nf[inner] < 3).any():
        v = int(inner[np.flatnonzero(nf[inner] < 3)[0]])
        raise ValueError(f"interior vertex {v} has valence {int(nf[v])} < 3")


def edge_face_corners(mesh: TriMesh) -> np.ndarray:
    """``(nE, 2) int64``: the corner opposite edge ``e`` in face ``EF[e, s]`` (-1 if none)."""
    FE, EF = mesh.FE, mesh.EF
    nF = mesh.nF
    out = -np.ones((mesh.nE, 2), dtype=np.int64)
    f = np.repeat(np.arange(nF, dtype=np.int64), 3)
    c = np.tile(np.arange(3, dtype=np.int64), nF)
    e = FE.ravel()
    slot = np.where(EF[e, 0] == f, 0, 1)
    out[e, slot] = c
    return out


def fine_faces(mesh: TriMesh) -> np.ndarray:
    """``(4 nF, 3) int64`` faces of the subdivided mesh (supplement §2 order, 4 children per face)."""
    nV, F, FE = mesh.nV, mesh.F, mesh.FE
    m0 = nV + FE[:, 2]  # edge (i0 i1) is opposite corner 2
    m1 = nV + FE[:, 0]
    m2 = nV + FE[:, 1]
    i0, i1, i2 = F[:, 0], F[:, 1], F[:, 2]
    out = np.stack(
        [
            np.stack([i0, m0, m2], 1),
            np.stack([i1, m1, m0], 1),
            np.stack([i2, m2, m1], 1),
            np.stack([m0, m1, m2], 1),
        ],
        axis=1,
    )
    return out.reshape(-1, 3)


def fine_edge_keys(mesh: TriMesh) -> np.ndarray:
    """Sorted keys ``lo * nV' + hi`` of the fine edges (their index = lexicographic fine order)."""
    nV, nE = mesh.nV, mesh.nE
    nVf = nV + nE
    E, FE = mesh.E, mesh.FE
    m = nV + np.arange(nE, dtype=np.int64)
    even = np.concatenate([E[:, 0] * nVf + m, E[:, 1] * nVf + m])
    a = nV + FE  # (nF, 3) edge vertices of each face
    b = np.roll(a, -1, axis=1)
    odd = (np.minimum(a, b) * nVf + np.maximum(a, b)).ravel()
    return np.sort(np.concatenate([even, odd]))


def _fine_edge(keys: np.ndarray, nVf: int, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fine edge index of {a, b} and +1 if the direction a->b runs low->high, else -1."""
    k = np.minimum(a, b) * nVf + np.maximum(a, b)
    idx = np.searchsorted(keys, k)
    return idx, np.where(a < b, 1.0, -1.0)


def loop_S0(mesh: TriMesh, boundary: str = "free") -> sp.csr_matrix:
    """``(nV + nE, nV)`` Loop subdivision of vertex values (supplement §2), rows in the fine vertex order."""
    fixed = _check_mode(boundary)
    nV, nE, E, F = mesh.nV, mesh.nE, mesh.E, mesh.F
    bv, be = mesh.boundary_vertices, mesh.boundary_edges
    n = mesh.vertex_face_count  # = valence for interior vertices
    alpha = loop_alpha(n)
    rows, cols, vals = [], [], []
    # Interior vertices: (1 - n alpha) x_v + alpha sum(neighbours); every edge at an interior
    # vertex is interior, so the neighbours come straight from E.
    iv = np.flatnonzero(~bv)
    rows.append(iv)
    cols.append(iv)
    vals.append(1.0 - n[iv] * alpha[iv])
    for s, t in ((0, 1), (1, 0)):
        sel = ~bv[E[:, s]]
        rows.append(E[sel, s])
        cols.append(E[sel, t])
        vals.append(alpha[E[sel, s]])
    bvi = np.flatnonzero(bv)
    if fixed:
        rows.append(bvi)
        cols.append(bvi)
        vals.append(np.ones(bvi.size))
    else:
        rows.append(bvi)
        cols.append(bvi)
        vals.append(np.full(bvi.size, 0.75))
        Eb = E[be]
        rows += [Eb[:, 0], Eb[:, 1]]
        cols += [Eb[:, 1], Eb[:, 0]]
        vals += [np.full(Eb.shape[0], 0.125)] * 2
    # Edge vertices: 3/8, 3/8 + 1/8, 1/8 across interior edges; midpoints on the boundary.
    er = nV + np.arange(nE, dtype=np.int64)
    w_end = np.where(be, 0.5, 0.375)
    rows += [er, er]
    cols += [E[:, 0], E[:, 1]]
    vals += [w_end, w_end]
    EFc = edge_face_corners(mesh)
    ie = np.flatnonzero(~be)
    for s in (0, 1):
        opp = F[mesh.EF[ie, s], EFc[ie, s]]
        rows.append(nV + ie)
        cols.append(opp)
        vals.append(np.full(ie.size, 0.125))
    return sp.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(nV + nE, nV)
    )


def _boundary_even_table(m: int, j: int, fixed: bool) -> tuple[np.ndarray, np.ndarray]:
    """E (m+1) and Phi (m) coefficients of supplement §2's table for a boundary vertex with m faces,
    even child along interior ring edge j (1 <= j <= m-1).  First matching row wins."""
    Ec = np.zeros(m + 1)
    Ph = np.zeros(m)
    A = (0.53125 if fixed else 0.15625) / 3.0

    def mirror(Ec: np.ndarray, Ph: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return Ec[::-1].copy(), -Ph[::-1].copy()

    if m == 2:
        Ec[0] = Ec[2] = A
        Ec[1] = 0.8125 / 3.0
        Ph[0], Ph[1] = 0.15625 / 3.0, -0.15625 / 3.0
        return Ec, Ph
    if m == 3:
        Ec[0] = A
        Ec[1], Ec[2] = 0.3125, 0.09375
        Ec[3] = 0.125 / 3.0 if fixed else -0.25 / 3.0
        Ph[:] = (0.15625 / 3.0, -0.03125 / 3.0, -0.125 / 3.0)
        return (Ec, Ph) if j == 1 else mirror(Ec, Ph)
    if m == 4 and j == 2:
        Ec[0] = Ec[4] = 0.03125 if fixed else -0.09375
        Ec[1] = Ec[3] = 0.125
        Ec[2] = 0.3125
        Ph[:] = (0.03125, 0.03125, -0.03125, -0.03125)
        return Ec, Ph
    if j == 1 or j == m - 1:
        Ec[0] = A
        Ec[1], Ec[2], Ec[3] = 0.3125, 0.09375, 0.125 / 3.0
        if not fixed:
            Ec[m] -= 0.125
        Ph[0], Ph[1], Ph[2] = 0.15625 / 3.0, -0.03125 / 3.0, -0.125 / 3.0
        return (Ec, Ph) if j == 1 else mirror(Ec, Ph)
    if j == 2 or j == m - 2:  # m >= 5 here
        Ec[0] = 0.03125 if fixed else -0.09375
        Ec[1], Ec[2], Ec[3], Ec[4] = 0.125, 0.3125, 0.125, 0.03125
        if not fixed:
            Ec[m] -= 0.125
        Ph[0] = Ph[1] = 0.03125
        Ph[2] = Ph[3] = -0.03125
        return (Ec, Ph) if j == 2 else mirror(Ec, Ph)
    Ec[j - 2] = Ec[j + 2] = 0.03125
    Ec[j - 1] = Ec[j + 1] = 0.125
    Ec[j] = 0.3125
    if not fixed:
        Ec[0] -= 0.125
        Ec[m] -= 0.125
    Ph[j - 2] = Ph[j - 1] = 0.03125
    Ph[j] = Ph[j + 1] = -0.03125
    return Ec, Ph


class _Coo:
    """Triplets of a sparse matrix gathered in pieces (``add`` broadcasts its three arrays)."""

    def __init__(self) -> None:
        self.rows: list[np.ndarray] = []
        self.cols: list[np.ndarray] = []
        self.vals: list[np.ndarray] = []

    def add(self, r: np.ndarray, c: np.ndarray, v: np.ndarray) -> None:
        r, c, v = np.broadcast_arrays(r, c, v)
        self.rows.append(r.ravel())
        self.cols.append(c.ravel())
        self.vals.append(v.ravel())

    def csr(self, shape: tuple[int, int]) -> sp.csr_matrix:
        rows, cols = np.concatenate(self.rows), np.concatenate(self.cols)
        return sp.csr_matrix((np.concatenate(self.vals), (rows, cols)), shape=shape)


def loop_S1(mesh: TriMesh, boundary: str = "free", rings: Rings | None = None) -> sp.csr_matrix:
    """``(nE', nE)`` Loop subdivision of 1-forms (supplement §2), so that ``d0' S0 = S1 d0``.

    Rows are fine edges in lexicographic order (those of ``TriMesh(V', fine_faces(mesh))``),
    values low->high.  Built per valence class (vectorised over the vertices of a class).
    """
    fixed = _check_mode(boundary)
    if rings is None:
        rings = vertex_rings(mesh)
    keys = fine_edge_keys(mesh)
    coo = _Coo()
    _s1_interior_even(mesh, rings, keys, coo.add)
    _s1_boundary_even(mesh, rings, keys, fixed, coo.add)
    _s1_odd(mesh, keys, coo.add)
    return coo.csr((keys.size, mesh.nE))


def _s1_interior_even(mesh: TriMesh, R: Rings, keys: np.ndarray, add) -> None:
    """The rows of the fine edges (v, m_e) at interior vertices ``v``, per valence ``n``.  The
    opposite edge of ring face F_k is {a_k, a_{k+1}}, W_k^opp = W(a_k -> a_{k+1})."""
    nV, nb = mesh.nV, R.nbr
    nVf = nV + mesh.nE
    for n in np.unique(R.nf[~R.boundary]):
        n = int(n)
        vs = np.flatnonzero((~R.boundary) & (R.nf == n))
        a = nb[vs, :n]
        eid = R.edge[vs, :n]
        sgn = R.sign[vs, :n]
        a_next = np.roll(a, -1, axis=1)
        oe = _edge_index(mesh, a.ravel(), a_next.ravel()).reshape(a.shape)
        os_ = np.where(a < a_next, 1.0, -1.0)
        al = float(loop_alpha(n))
        be_ = loop_beta(n)
        # Fine row of child (v, m_{eid[j0]}): v < nV + e, so v->m runs low->high (sign +1).
        frow, _ = _fine_edge(keys, nVf, vs[:, None], nV + eid)
        # c_i: -alpha on every ring edge plus additive bumps at offsets 0, +-1, +-2 (the n = 3, 4
        # tables of supplement §2 are exactly these bumps summed where offsets coincide).
        for i in range(n):
            add(frow, np.roll(eid, -i, axis=1), -al * np.roll(sgn, -i, axis=1))
        for d, w in ((0, 3.0 / 8.0 - be_ / 4.0), (1, 0.125), (-1, 0.125), (2, be_ / 8.0), (-2, be_ / 8.0)):
            add(frow, np.roll(eid, -d, axis=1), w * np.roll(sgn, -d, axis=1))
        for d, w in ((0, -be_ / 8.0), (1, -be_ / 8.0), (-1, be_ / 8.0), (-2, be_ / 8.0)):
            add(frow, np.roll(oe, -d, axis=1), w * np.roll(os_, -d, axis=1))


def _s1_boundary_even(mesh: TriMesh, R: Rings, keys: np.ndarray, fixed: bool, add) -> None:
    """The rows of the fine edges (v, m_e) at boundary vertices ``v``, per face count ``m``."""
    nV, nb = mesh.nV, R.nbr
    nVf = nV + mesh.nE
    for m in np.unique(R.nf[R.boundary]):
        m = int(m)
        vs = np.flatnonzero(R.boundary & (R.nf == m))
        a = nb[vs, : m + 1]
        eid = R.edge[vs, : m + 1]
        sgn = R.sign[vs, : m + 1]
        oe = _edge_index(mesh, a[:, :m].ravel(), a[:, 1:].ravel()).reshape(vs.size, m)
        os_ = np.where(a[:, :m] < a[:, 1:], 1.0, -1.0)
        for j in range(1, m):
            Ec, Ph = _boundary_even_table(m, j, fixed)
            frow, _ = _fine_edge(keys, nVf, vs, nV + eid[:, j])
            for k in np.flatnonzero(Ec):
                add(frow, eid[:, k], Ec[k] * sgn[:, k])
            for k in np.flatnonzero(Ph):
                add(frow, oe[:, k], Ph[k] * os_[:, k])
        # boundary edges j = 0 (p = a_0, q = a_m) and j = m (p = a_m, q = a_0)
        for jp, jq in ((0, m), (m, 0)):
            frow, _ = _fine_edge(keys, nVf, vs, nV + eid[:, jp])
            if fixed:
                add(frow, eid[:, jp], 0.5 * sgn[:, jp])
            else:
                add(frow, eid[:, jp], 0.375 * sgn[:, jp])
                add(frow, eid[:, jq], -0.125 * sgn[:, jq])


def _s1_odd(mesh: TriMesh, keys: np.ndarray, add) -> None:
    """The rows of the odd children: one per corner c ("vert" f_b = F[f, c])."""
    nV = mesh.nV
    nVf = nV + mesh.nE
    FE, FS, EF = mesh.FE, mesh.FE_sign, mesh.EF
    be = mesh.boundary_edges
    nF = mesh.nF
    EFc = edge_face_corners(mesh)
    fidx = np.arange(nF, dtype=np.int64)
    for c in range(3):
        e_ca, e_ab, e_bc = FE[:, c], FE[:, (c + 1) % 3], FE[:, (c + 2) % 3]
        s_ca, s_ab, s_bc = FS[:, c], FS[:, (c + 1) % 3], FS[:, (c + 2) % 3]
        Mp, Mn = nV + e_ab, nV + e_bc
        frow, fsg = _fine_edge(keys, nVf, Mn, Mp)  # value is computed in direction Mn -> Mp
        bab, bbc = be[e_ab], be[e_bc]
        k_ca = np.select([bab & bbc, bbc, bab], [0.25, 7 / 32, 7 / 32], 3 / 16)
        k_ab = np.select([bab & bbc, bbc, bab], [-0.25, -6 / 32, -5 / 32], -3 / 32)
        k_bc = np.select([bab & bbc, bbc, bab], [-0.25, -5 / 32, -6 / 32], -3 / 32)
        add(frow, e_ca, fsg * k_ca * s_ca)
        add(frow, e_ab, fsg * k_ab * s_ab)
        add(frow, e_bc, fsg * k_bc * s_bc)
        # Flap across (f_a f_b): in g the edge opposite cg+2 touches f_b, opposite cg+1 does not.
        # Flap across (f_b f_c): in h the edge opposite ch+1 touches f_b, opposite ch+2 does not.
        for e_sh, touch_off in ((e_ab, 2), (e_bc, 1)):
            ii = np.flatnonzero(~be[e_sh])
            es = e_sh[ii]
            other = np.where(EF[es, 0] == fidx[ii], 1, 0)
            g = EF[es, other]
            cg = EFc[es, other]
            ct = (cg + touch_off) % 3
            cn = (cg + 3 - touch_off) % 3  # the other one of cg+1, cg+2
            add(frow[ii], FE[g, ct], fsg[ii] * (-3 / 32) * FS[g, ct])
            add(frow[ii], FE[g, cn], fsg[ii] * (1 / 32) * FS[g, cn])


def z_samples(
    mesh: TriMesh, boundary: str = "free", rings: Rings | None = None, *, ordered: bool = True
) -> dict[str, np.ndarray]:
    """The supplement §3 sample layout of one level, sorted by target fine vertex.

    Returns a dict of arrays over samples ``s`` (``nS`` of them):
    ``face (nS,) int64``: the coarse face holding the sample; ``bary (nS, 3) float64``:
    barycentrics over that face's corners 0, 1, 2; ``target (nS,) int64``: the fine vertex it
    contributes to (non-decreasing); ``slot (nS,) int64``: the corner of the face at the sample's
    old vertex (0-2), or 3 + the corner opposite its edge (3-5); ``rank (nS,) int64``: its place
    among its fine vertex's samples (an interior vertex's: the one-ring position k of its face
    F_k = (v, a_k, a_{k+1}); a boundary vertex's: 0 in F_0, 1 in F_{m-1}; an edge vertex's: the
    side s of ``EF[e, s]``); ``count (nV + nE,) int64``: K per fine vertex; ``start (nV + nE,)
    int64``: first sample of each fine vertex.
    ``ordered=False`` skips the sort by target (``target`` is then in no particular order and
    ``start`` is not returned): for callers that only scatter by target.
    """
    fixed = _check_mode(boundary)
    if rings is None:
        rings = vertex_rings(mesh)
    nV, nE = mesh.nV, mesh.nE
    put = _Samples()
    _old_vertex_samples(rings, fixed, put)
    _edge_vertex_samples(mesh, put)
    face, bary, target, slot, rank = put.arrays()
    count = np.bincount(target, minlength=nV + nE)
    if not ordered:
        return {"face": face, "bary": bary, "target": target, "slot": slot, "rank": rank, "count": count}
    order = np.argsort(target, kind="stable")
    start = np.concatenate([[0], np.cumsum(count)[:-1]])
    return {
        "face": face[order],
        "bary": bary[order],
        "target": target[order],
        "slot": slot[order],
        "rank": rank[order],
        "count": count,
        "start": start,
    }


class _Samples:
    """The samples of :func:`z_samples` gathered in pieces (one call per kind of fine vertex)."""

    def __init__(self) -> None:
        self.parts: list[tuple[np.ndarray, ...]] = []

    def __call__(self, t: np.ndarray, f: np.ndarray, corner: np.ndarray, w: np.ndarray, slot: np.ndarray,
                 rank: np.ndarray | int) -> None:
        """Samples for fine vertices ``t`` in faces ``f``; ``w (n, 3)`` barycentrics relative to
        the corners (corner, +1, +2)."""
        b = np.zeros((f.size, 3))
        r = np.arange(f.size)
        for o in range(3):
            b[r, (corner + o) % 3] = w[:, o]
        self.parts.append((f, b, t, slot, np.broadcast_to(rank, t.shape)))

    def arrays(self) -> tuple[np.ndarray, ...]:
        """``face, bary, target, slot, rank`` over all samples, in the order they were put."""
        face, bary, target, slot, rank = (np.concatenate(a) for a in zip(*self.parts, strict=True))
        return face, bary, target, slot, rank.astype(np.int64)


def _old_vertex_samples(R: Rings, fixed: bool, put: _Samples) -> None:
    """The samples of the fine vertices at old vertices: an interior vertex one per incident face,
    1-2b* at v and b* = n alpha_n / 2; a boundary vertex one (fixed) or two (free)."""
    iv = np.flatnonzero(~R.boundary)
    W = R.face.shape[1]
    kk = np.arange(W)
    sel = kk[None, :] < R.nf[iv, None]
    vv = np.broadcast_to(iv[:, None], sel.shape)[sel]
    bs = (R.nf[vv] * loop_alpha(R.nf[vv]) / 2.0)[:, None]
    cv = R.corner[iv][sel]
    put(vv, R.face[iv][sel], cv, np.hstack([1 - 2 * bs, bs, bs]), cv, np.broadcast_to(kk, sel.shape)[sel])
    bvi = np.flatnonzero(R.boundary)
    f0, c0 = R.face[bvi, 0], R.corner[bvi, 0]  # F_0 = (v, a_0, a_1): boundary edge v-a_0
    if fixed:
        put(bvi, f0, c0, np.tile([1.0, 0.0, 0.0], (bvi.size, 1)), c0, 0)
    else:
        put(bvi, f0, c0, np.tile([0.75, 0.25, 0.0], (bvi.size, 1)), c0, 0)
        last = R.nf[bvi] - 1  # F_{m-1} = (v, a_{m-1}, a_m): boundary edge v-a_m
        cl = R.corner[bvi, last]
        put(bvi, R.face[bvi, last], cl, np.tile([0.75, 0.0, 0.25], (bvi.size, 1)), cl, 1)


def _edge_vertex_samples(mesh: TriMesh, put: _Samples) -> None:
    """The samples of the edge vertices: 3/8, 3/8, 1/4 in both faces; boundary edges their midpoint."""
    nV, nE = mesh.nV, mesh.nE
    EFc = edge_face_corners(mesh)
    be = mesh.boundary_edges
    eidx = np.arange(nE, dtype=np.int64)
    for s in (0, 1):
        es = eidx if s == 0 else eidx[~be]
        w = np.where(be[es, None], [[0.0, 0.5, 0.5]], [[0.25, 0.375, 0.375]])
        put(nV + es, mesh.EF[es, s], EFc[es, s], w, 3 + EFc[es, s], s)
