"""solver.linsolve: the sub-pattern preconditioner and the full-pattern solver it hands out."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from solver.linsolve import SPDSolver, SubpatternSolver


def _spd_lower(n: int, seed: int) -> sp.csc_matrix:
    rng = np.random.default_rng(seed)
    A = sp.random(n, n, density=0.2, random_state=rng)
    A = A + A.T + sp.identity(n) * n
    L = sp.tril(A).tocsc()
    L.sort_indices()
    return L


def test_subpattern_solver_factors_only_the_kept_entries() -> None:
    L = _spd_lower(30, 1)
    cols = np.repeat(np.arange(30), np.diff(L.indptr))
    keep = (cols // 10) == (L.indices // 10)  # three 10x10 diagonal blocks
    sub = SubpatternSolver(L.indptr, L.indices, 30, keep)
    assert not sub.exact and SPDSolver.exact
    sub.factor(L.data)
    b = np.arange(30.0)
    block = sp.csc_matrix((np.where(keep, L.data, 0.0), L.indices, L.indptr), shape=(30, 30))
    B = (block + sp.tril(block, -1).T).toarray()
    np.testing.assert_allclose(sub.solve(b), np.linalg.solve(B, b), rtol=1e-10)
    full = sub.exact_solver()
    full.factor(L.data)
    A = (L + sp.tril(L, -1).T).toarray()
    np.testing.assert_allclose(full.solve(b), np.linalg.solve(A, b), rtol=1e-10)
    assert sub.n_factorizations == 2 and sub.n_solves == 2
    with pytest.raises(ValueError, match="diagonal"):
        SubpatternSolver(L.indptr, L.indices, 30, np.zeros_like(keep))
