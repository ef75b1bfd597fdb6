"""``solver.ordering``: geometric nested dissection of the space-time Newton systems: a permutation
whose separator comes last and cuts the graph, and less Cholesky fill than the natural order."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from _procedural import grid

from solver.ordering import nested_dissection, spacetime_nested_dissection


def _grid_graph(n: int) -> tuple[np.ndarray, sp.csr_matrix]:
    """An ``n x n`` 4-neighbour grid: coordinates (column, row) and its adjacency."""
    idx = np.arange(n * n).reshape(n, n)  # idx[row, col]
    a = np.r_[idx[:, :-1].ravel(), idx[:-1, :].ravel()]
    b = np.r_[idx[:, 1:].ravel(), idx[1:, :].ravel()]
    A = sp.coo_matrix((np.ones(a.size), (a, b)), shape=(n * n, n * n))
    coords = np.c_[np.tile(np.arange(n), n), np.repeat(np.arange(n), n)].astype(float)
    return coords, (A + A.T).tocsr()


def _cholesky_nnz(M: np.ndarray) -> int:
    return int(np.count_nonzero(np.abs(np.linalg.cholesky(M)) > 1e-12))


def test_one_split_orders_the_cut_column_last():
    """10 x 10 grid, halves within the leaf size: the left half, the right half, then the column
    that separates them (the smaller touching side), with no edge between the two halves."""
    coords, A = _grid_graph(10)
    p = nested_dissection(coords, A)
    assert p.dtype == np.int64 and np.array_equal(np.sort(p), np.arange(100))
    sep = p[-10:]
    assert set(coords[sep, 0]) == {4.0}  # the x-split (the first longest side) at the left half's last column
    rest = np.setdiff1d(np.arange(100), sep)
    left, right = rest[coords[rest, 0] < 4], rest[coords[rest, 0] > 4]
    assert A[left][:, right].nnz == 0  # the separator cuts the graph
    np.testing.assert_array_equal(np.sort(p[:40]), np.sort(left))  # the halves first, one after the other


def test_less_fill_than_the_natural_order():
    coords, A = _grid_graph(16)
    M = (sp.diags(np.asarray(A.sum(axis=1)).ravel() + 0.1) - A).toarray()  # SPD, the grid's pattern
    p = nested_dissection(coords, A, leaf=8)
    natural, dissected = _cholesky_nnz(M), _cholesky_nnz(M[np.ix_(p, p)])
    assert dissected < 0.75 * natural, (dissected, natural)


def test_spacetime_order_permutes_the_free_unknowns_in_component_pairs():
    m = grid(8)
    free = np.flatnonzero(m.V[:, 0] < 1.2)  # a local edit: only some vertices are unknowns
    M, k = 4, free.size
    p = spacetime_nested_dissection(m, free, M)
    assert np.array_equal(np.sort(p), np.arange(M * k * 2))
    np.testing.assert_array_equal(p[0::2] % 2, 0)  # (re, im) of one unknown stay side by side
    np.testing.assert_array_equal(p[1::2], p[0::2] + 1)
    # the reduced system's pattern (mesh edges among the free vertices within a frame, each
    # vertex to itself in the next frame): the order gives less fill than the natural one
    pos = np.full(m.nV, -1)
    pos[free] = np.arange(k)
    keep = (pos[m.E[:, 0]] >= 0) & (pos[m.E[:, 1]] >= 0)
    S = sp.coo_matrix((np.ones(keep.sum()), (pos[m.E[keep, 0]], pos[m.E[keep, 1]])), shape=(k, k))
    S = S + S.T
    T = sp.diags([np.ones(M - 1), np.ones(M - 1)], [1, -1], shape=(M, M))
    G = sp.kron(sp.identity(M), S) + sp.kron(T, sp.identity(k))
    Mat = (sp.diags(np.asarray(G.sum(axis=1)).ravel() + 0.1) - G).toarray()
    q = p[0::2] // 2  # the order of the nodes
    assert _cholesky_nnz(Mat[np.ix_(q, q)]) < _cholesky_nnz(Mat)
    assert np.array_equal(spacetime_nested_dissection(m, free, M), p)  # deterministic
