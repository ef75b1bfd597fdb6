"""``solver.loop_stencils``: Loop subdivision's vertex (S0) and edge (S1) stencils (supplement §2),
the fine faces and edge order, vertex rings, against libigl's Loop."""

from __future__ import annotations

import numpy as np
import pytest
from _loop_meshes import MESHES, torus

from solver.loop_stencils import fine_edge_keys, fine_faces, loop_S0, loop_S1, vertex_rings
from solver.mesh import TriMesh


@pytest.mark.parametrize("boundary", ["free", "fixed"])
@pytest.mark.parametrize("name", list(MESHES))
def test_commutation_d0S0_eq_S1d0(name: str, boundary: str) -> None:
    """d0_fine S0 = S1 d0_coarse (the required commutation test), over 3 levels."""
    mesh = TriMesh(*MESHES[name]())
    rng = np.random.default_rng(1)
    worst = 0.0
    for _level in range(3 if mesh.nF < 200 else 2):
        S0 = loop_S0(mesh, boundary)
        S1 = loop_S1(mesh, boundary)
        fine = TriMesh(S0 @ mesh.V, fine_faces(mesh))
        assert S0.shape == (mesh.nV + mesh.nE, mesh.nV)
        assert S1.shape == (fine.nE, mesh.nE)
        # S0 is affine (rows sum to 1); our fine edge numbering is TriMesh's lexicographic one.
        np.testing.assert_allclose(np.asarray(S0.sum(axis=1)).ravel(), 1.0, atol=1e-15)
        np.testing.assert_array_equal(fine_edge_keys(mesh), fine.E[:, 0] * fine.nV + fine.E[:, 1])
        theta = rng.standard_normal((mesh.nV, 4))
        res = np.abs(fine.d0 @ (S0 @ theta) - S1 @ (mesh.d0 @ theta)).max()
        worst = max(worst, res)
        mesh = fine
    print(f"{name} {boundary}: max |d0 S0 - S1 d0| = {worst:.2e}")
    assert worst < 1e-12


def test_fine_counts_and_order() -> None:
    V, F = torus()
    m = TriMesh(V, F)
    S0 = loop_S0(m)
    Ff = fine_faces(m)
    assert S0.shape[0] == m.nV + m.nE and Ff.shape == (4 * m.nF, 3)
    fine = TriMesh(S0 @ V, Ff)  # validates: manifold, consistently oriented, no degenerate faces
    # old vertices keep their index; m_e = nV + e sits between the endpoints of coarse edge e
    np.testing.assert_array_equal(Ff[0], [F[0, 0], m.nV + m.FE[0, 2], m.nV + m.FE[0, 1]])
    assert fine.nE == 2 * m.nE + 3 * m.nF
    # fine normals point the same way as the coarse ones
    assert (np.einsum("fd,fd->f", fine.face_normals[::4], m.face_normals) > 0).all()


@pytest.mark.parametrize("name", ["grid", "torus", "boundary_fan3", "interior_fan5"])
def test_free_mode_S0_equals_libigl_loop(name: str) -> None:
    """libigl's Loop has our 'free' boundary rule but numbers edge vertices by first appearance,
    so S0 is built by us (solver/loop_stencils.py); the point sets must agree."""
    igl = pytest.importorskip("igl")
    from scipy.spatial import cKDTree

    V, F = MESHES[name]()
    m = TriMesh(V, F)
    X = loop_S0(m, "free") @ m.V
    NV, NF = igl.loop(m.V, m.F, 1)
    d, idx = cKDTree(X).query(NV)
    assert d.max() < 1e-14 and np.unique(idx).size == X.shape[0]
    ours = {tuple(sorted(f)) for f in fine_faces(m).tolist()}
    theirs = {tuple(sorted(f)) for f in idx[NF].tolist()}
    assert ours == theirs


def test_rings_reject_nonmanifold_vertex() -> None:
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0.0]])
    F = np.array([[0, 1, 2], [0, 3, 4]])  # two triangles touching at vertex 0 only
    with pytest.raises(ValueError, match="non-manifold"):
        vertex_rings(TriMesh(V, F))
