"""Fill-reducing ordering for the space-time Newton systems.

The Hessian couples each vertex to its mesh neighbours within a frame and to itself in the
neighbouring frames: its graph is the mesh graph times a path.  The CHOLMOD shipped in the
cvxopt wheels has no METIS, and its AMD ordering gives about twice the fill of a nested
dissection on this graph (measured on bunny_localRotation: 2.3-2.6 s against 1.0 s per
numeric factorisation).  So we dissect geometrically: split the space-time box across its
longest side (time scaled by the mean edge length), take the cut's boundary nodes as the
separator, recurse, and order separators last.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .mesh import TriMesh

__all__ = ["nested_dissection", "spacetime_nested_dissection"]


def nested_dissection(coords: np.ndarray, A: sp.csr_matrix, leaf: int = 64) -> np.ndarray:
    """Geometric nested dissection.

    Args:
        coords: ``(n, d)`` node coordinates.  A: ``(n, n)`` symmetric adjacency.
        leaf: subsets of at most this many nodes are not split further.
    Returns:
        ``(n,) int64`` elimination order (a permutation of ``0..n-1``).
    """
    A = sp.csr_matrix(A)
    out: list[np.ndarray] = []
    stack: list[tuple[np.ndarray, bool]] = [(np.arange(coords.shape[0]), False)]
    # iterative post-order: a node is emitted after both halves (separator last)
    while stack:
        idx, emit = stack.pop()
        if emit:
            out.append(idx)
            continue
        if idx.size <= leaf:
            out.append(idx)
            continue
        c = coords[idx]
        d = int(np.argmax(np.ptp(c, axis=0)))
        order = np.argsort(c[:, d], kind="stable")
        left = np.zeros(idx.size, dtype=bool)
        left[order[: idx.size // 2]] = True
        L, R = idx[left], idx[~left]
        l_touch = np.asarray(A[L][:, R].sum(axis=1)).ravel() > 0
        r_touch = np.asarray(A[R][:, L].sum(axis=1)).ravel() > 0
        if l_touch.sum() <= r_touch.sum():
            S, L = L[l_touch], L[~l_touch]
        else:
            S, R = R[r_touch], R[~r_touch]
        stack.append((S, True))
        stack.append((R, False))
        stack.append((L, False))
    return np.concatenate(out).astype(np.int64)


def spacetime_nested_dissection(mesh: TriMesh, free_v: np.ndarray, n_frames: int, dofs: int = 2) -> np.ndarray:
    """Ordering of the unknowns ``(frame, free vertex, component)`` of a CWF Newton system.

    Args:
        mesh: base mesh (its rest positions drive the geometric split).
        free_v: ``(k,)`` vertices that are unknowns, in the order of the reduced layout.
        n_frames: number of unknown frames M.
    Returns:
        ``(M * k * dofs,) int64`` permutation of the reduced unknowns.
    """
    k = free_v.size
    pos = np.full(mesh.nV, -1, dtype=np.int64)
    pos[free_v] = np.arange(k)
    E = mesh.E
    keep = (pos[E[:, 0]] >= 0) & (pos[E[:, 1]] >= 0)
    ei, ej = pos[E[keep, 0]], pos[E[keep, 1]]
    S = sp.coo_matrix((np.ones(ei.size), (ei, ej)), shape=(k, k))
    S = S + S.T
    Tm = sp.diags([np.ones(n_frames - 1), np.ones(n_frames - 1)], [1, -1], shape=(n_frames, n_frames))
    A = (sp.kron(sp.identity(n_frames), S) + sp.kron(Tm, sp.identity(k))).tocsr()
    h = mesh.mean_edge_length
    coords = np.concatenate(
        [np.tile(mesh.V[free_v], (n_frames, 1)), (np.repeat(np.arange(n_frames), k) * h)[:, None]], axis=1
    )
    p = nested_dissection(coords, A)
    return (p[:, None] * dofs + np.arange(dofs)[None, :]).ravel()
