"""``solver.mesh``: the mesh checks (each refusal names what and where), the topology conventions
(edge order, opposite edges and their signs, faces per edge, boundary), the exterior derivatives,
the geometry (areas, normals, cotangent Laplacian against libigl) and the corner vectors."""

from __future__ import annotations

import numpy as np
import pytest
from _procedural import cylinder, grid

from solver.mesh import TriMesh, corner_vectors, icosahedron, rotate_about, validate_mesh

SQUARE_V = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
SQUARE_F = np.array([[0, 1, 2], [0, 2, 3]])


@pytest.mark.parametrize(("V", "F", "message"), [
    (np.zeros((3, 2)), [[0, 1, 2]], r"vertex array must have shape \(nV, 3\), got \(3, 2\)"),
    (SQUARE_V, [[0, 1, 2, 3]], r"faces must be triangles: face array has shape \(1, 4\)"),
    (SQUARE_V, np.zeros((0, 3), int), "mesh has no faces"),
    (SQUARE_V, [[0.0, 1.0, 2.0]], "face indices must be integers, got dtype float64"),
    (np.r_[SQUARE_V[:3], [[np.nan, 0, 0]]], SQUARE_F, r"1 vertices have NaN or infinite coordinates \(first: vertex 3\)"),
    (SQUARE_V, [[0, 1, 2], [0, 2, 4]], r"1 faces index vertices outside 0..3 \(first: face 1\)"),
    (SQUARE_V, [[0, 1, 2], [0, 2, 2]], r"1 faces repeat a vertex \(first: face 1 = \[0, 2, 2\]\)"),
    (np.r_[SQUARE_V, [[2.0, 0, 0]]], [[0, 1, 2], [0, 1, 4]], r"1 degenerate \(zero-area\) faces \(first: face 1"),
    (SQUARE_V, [[0, 1, 2], [0, 3, 2]], "half-edges are used twice: .*inconsistently oriented"),
    # a third face on an edge must repeat one of its two directions: refused as a half-edge used twice
    (np.r_[SQUARE_V, [[0.5, 0.5, 1.0]]], [[0, 1, 2], [0, 2, 3], [2, 0, 4]], r"1 half-edges are used twice: the mesh is non-manifold.*\(first: edge 2->0\)"),
])
def test_bad_meshes_are_refused_naming_what_and_where(V, F, message):
    with pytest.raises(ValueError, match=message):
        validate_mesh(np.asarray(V), np.asarray(F))


def test_topology_conventions_on_two_triangles():
    m = TriMesh(SQUARE_V, SQUARE_F)
    assert m.F.dtype == np.int64 and m.V.dtype == np.float64
    np.testing.assert_array_equal(m.E, [[0, 1], [0, 2], [0, 3], [1, 2], [2, 3]])  # i < j, lexicographic
    # FE[f, k]: the edge between F[f, k+1] and F[f, k+2]; +1 when that CCW run goes low -> high
    np.testing.assert_array_equal(m.FE, [[3, 1, 0], [4, 2, 1]])
    np.testing.assert_array_equal(m.FE_sign, [[1, -1, 1], [1, -1, 1]])
    for f in range(2):
        for k in range(3):
            a, b = m.F[f, (k + 1) % 3], m.F[f, (k + 2) % 3]
            assert sorted(m.E[m.FE[f, k]]) == sorted([a, b]) and m.FE_sign[f, k] == (1 if a < b else -1)
    # the diagonal 0-2 runs 2 -> 0 in face 0 (CCW 0, 1, 2) and 0 -> 2 (low -> high) in face 1: face 1 in slot 0
    np.testing.assert_array_equal(m.EF, [[0, -1], [1, 0], [1, -1], [0, -1], [1, -1]])
    np.testing.assert_array_equal(m.boundary_edges, [True, False, True, True, True])
    assert m.boundary_vertices.all() and m.edge_face_count.tolist() == [1, 2, 1, 1, 1]
    assert m.vertex_face_count.tolist() == [2, 1, 2, 1]


def test_d1_d0_is_zero_and_d0_differences_endpoints():
    m = grid(6, jitter=0.3)
    f = np.random.default_rng(0).standard_normal(m.nV)
    np.testing.assert_allclose(m.d0 @ f, f[m.E[:, 1]] - f[m.E[:, 0]])
    assert abs(m.d1 @ (m.d0 @ f)).max() < 1e-12
    # the CCW circulation of a 1-form that is not a gradient is not zero
    assert abs(m.d1 @ np.ones(m.nE)).max() > 0.5


def test_areas_sum_to_the_surface_and_the_normals_are_libigls():
    igl = pytest.importorskip("igl")
    m = cylinder(16, 6)
    total = m.face_area.sum()
    # each face gives a third of its area to each corner, half to each of its three edges
    assert m.vertex_area.sum() == pytest.approx(total) and m.edge_area.sum() == pytest.approx(1.5 * total)
    assert total == pytest.approx(2 * np.pi * 2.0, rel=0.03)  # the inscribed polygon's side is a bit less
    np.testing.assert_allclose(np.linalg.norm(m.face_normals, axis=1), 1.0)
    radial = m.V[m.F].mean(axis=1) * [1, 1, 0]
    out = np.sign(np.einsum("fd,fd->f", m.face_normals, radial))
    assert abs(out.sum()) == m.nF  # consistently oriented: all in or all out
    np.testing.assert_allclose(m.vertex_normals, igl.per_vertex_normals(m.V, m.F, igl.PER_VERTEX_NORMALS_WEIGHTING_TYPE_AREA), atol=1e-12)


def test_cotangent_laplacian_is_libigls_and_kills_linear_functions_inside():
    igl = pytest.importorskip("igl")
    m = grid(7, jitter=0.3)
    L = m.cotmatrix
    np.testing.assert_allclose(L.toarray(), igl.cotmatrix(m.V, m.F).toarray(), atol=1e-12)
    assert abs(L @ np.ones(m.nV)).max() < 1e-12
    lin = m.V @ np.array([0.3, -1.2, 0.0])
    inside = ~m.boundary_vertices
    assert abs((L @ lin)[inside]).max() < 1e-12


def test_corner_vectors_of_a_gradient_are_the_gradient():
    """For ``omega = d0 (a . x)`` every corner vector is ``a`` projected into the face's plane,
    and it reproduces the 1-form on both corner edges."""
    m = cylinder(12, 5)
    a = np.array([0.4, -0.7, 1.1])
    omega = m.d0 @ (m.V @ a)
    u = m.corner_vectors(omega)  # (nF, 3, 3)
    n = m.face_normals
    proj = a[None] - np.einsum("fd,d->f", n, a)[:, None] * n
    np.testing.assert_allclose(u, np.broadcast_to(proj[:, None], u.shape), atol=1e-12)
    oij, oik = m.corner_edge_omega(omega)
    x = m.V[m.F]
    np.testing.assert_allclose(np.einsum("fcd,fcd->fc", u, np.roll(x, -1, axis=1) - x), oij, atol=1e-12)
    np.testing.assert_allclose(np.einsum("fcd,fcd->fc", u, np.roll(x, -2, axis=1) - x), oik, atol=1e-12)
    np.testing.assert_allclose(corner_vectors(m.V, m.F, oij, oik), u)
    # several 1-forms at once: (nE, T) -> (nF, 3, T)
    both, _ = m.corner_edge_omega(np.stack([omega, 2 * omega], axis=1))
    np.testing.assert_allclose(both[..., 1], 2 * oij)


def test_with_positions_shares_the_topology_and_checks_the_positions():
    m = grid(4)
    moved = m.with_positions(m.V * 2.0)
    assert moved.E is m.E and moved.face_area.sum() == pytest.approx(4 * m.face_area.sum())
    assert m.face_area.sum() == pytest.approx(4.0)  # the original's cached geometry is its own
    with pytest.raises(ValueError, match=r"positions must be finite with shape \(16, 3\), got \(15, 3\)"):
        m.with_positions(m.V[:-1])
    bad = m.V.copy()
    bad[3, 0] = np.inf
    with pytest.raises(ValueError, match="positions must be finite"):
        m.with_positions(bad)


def test_rotation_and_the_icosahedron():
    z = np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(rotate_about(np.array([1.0, 0, 0]), z, np.pi / 2), [0, 1, 0], atol=1e-15)
    v = np.random.default_rng(1).standard_normal((5, 3))
    r = rotate_about(v, z, np.linspace(0, 3, 5))
    np.testing.assert_allclose(np.linalg.norm(r, axis=1), np.linalg.norm(v, axis=1))
    np.testing.assert_allclose(r[:, 2], v[:, 2])
    m = TriMesh(*icosahedron())
    assert (m.nV, m.nE, m.nF) == (12, 30, 20) and not m.boundary_edges.any()
    assert (np.einsum("fd,fd->f", m.face_normals, m.V[m.F].mean(axis=1)) > 0).all()  # outward
    assert m.mean_edge_length == pytest.approx(2.0)
