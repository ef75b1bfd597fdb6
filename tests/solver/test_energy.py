"""Finite-difference checks of the CWF energy terms, and the Hessian's structure."""

from __future__ import annotations

import numpy as np
import pytest

from solver.energy import CWFEnergy, full_from_lower, to_complex, to_real
from solver.mesh import TriMesh
from tests._fd import assert_gradient_and_hessian


def _grid(n: int = 6, jitter: float = 0.15, seed: int = 0) -> TriMesh:
    rng = np.random.default_rng(seed)
    xs, ys = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float))
    V = np.c_[xs.ravel(), ys.ravel(), np.zeros(n * n)]
    V[:, :2] += rng.uniform(-jitter, jitter, (n * n, 2))
    V[:, 2] = 0.3 * np.sin(V[:, 0]) * np.cos(V[:, 1])
    a = (np.arange(n - 1)[:, None] * n + np.arange(n - 1)[None, :]).ravel()
    F = np.concatenate([np.c_[a, a + 1, a + n + 1], np.c_[a, a + n + 1, a + n]])
    return TriMesh(V, F)


def _energy(which: str, seed: int = 1) -> CWFEnergy:
    rng = np.random.default_rng(seed)
    m = _grid()
    M = 4
    lam = {"kinetic": (0.0, 0.0), "unit": (7.0, 0.0), "compat": (0.0, 5.0), "all": (7.0, 5.0)}[which]
    kappa = rng.uniform(0.5, 2.0, m.nV) * (which in ("kinetic", "all"))
    return CWFEnergy(
        m.E,
        rng.normal(size=(M, m.nE)),
        kappa,
        m.vertex_area,
        m.edge_area,
        np.exp(1j * rng.normal(size=m.nV)),
        np.exp(1j * rng.normal(size=m.nV)),
        1.0 / (M + 1),
        lam_u=lam[0],
        lam_c=lam[1],
    )


@pytest.mark.parametrize("which", ["kinetic", "unit", "compat", "all"])
def test_gradient_and_hessian_match_finite_differences(which: str) -> None:
    assert_gradient_and_hessian(_energy(which))


def test_kinetic_and_compat_hessians_are_constant_and_psd() -> None:
    for which in ("kinetic", "compat"):
        en = _energy(which)
        rng = np.random.default_rng(3)
        X1 = to_complex(rng.normal(size=en.n_unknowns), en.nV)
        X2 = to_complex(rng.normal(size=en.n_unknowns), en.nV)
        H1 = full_from_lower(en.hessian(X1)).toarray()
        H2 = full_from_lower(en.hessian(X2)).toarray()
        assert np.abs(H1 - H2).max() == 0.0
        assert np.linalg.eigvalsh(H1).min() > -1e-10


def test_projected_unit_hessian_is_psd_and_exact_where_convex() -> None:
    en = _energy("unit")
    rng = np.random.default_rng(4)
    X = to_complex(rng.normal(scale=0.4, size=en.n_unknowns), en.nV)  # many |x| < 1: indefinite
    Hx = full_from_lower(en.hessian(X, project=False)).toarray()
    Hp = full_from_lower(en.hessian(X, project=True)).toarray()
    assert np.linalg.eigvalsh(Hx).min() < -1e-6
    assert np.linalg.eigvalsh(Hp).min() > -1e-10
    Xbig = X / np.abs(X) * 2.0  # |x| = 2: the unit term is locally convex, projection is a no-op
    assert np.allclose(en.hessian(Xbig, True).toarray(), en.hessian(Xbig, False).toarray())


def test_hessian_pattern_matches_the_authors_count() -> None:
    """Block-tridiagonal in time, mesh pattern in 2x2 blocks (the bunny's nnz as in the authors' code)."""
    en = _energy("all")
    M, nV, nE = en.M, en.nV, en.nE
    H = full_from_lower(en.hessian(to_complex(np.ones(en.n_unknowns), nV)))
    expected = M * (4 * nV + 8 * nE) + 2 * (M - 1) * 2 * nV
    assert H.nnz == expected
    assert 4 * 502 * 49 + 8 * 1500 * 49 + 4 * 48 * 502 == 782_776  # the bunny-local count


def test_real_complex_layout_roundtrip() -> None:
    rng = np.random.default_rng(5)
    X = rng.normal(size=(3, 7)) + 1j * rng.normal(size=(3, 7))
    x = to_real(X)
    assert x[2 * 7 + 2 * 3] == X[1, 3].real and x[2 * 7 + 2 * 3 + 1] == X[1, 3].imag
    assert np.array_equal(to_complex(x, 7), X)
