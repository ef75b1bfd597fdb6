"""solver.interpolate.reduced: the energy on the free vertices (value, gradient, Hessian and
pattern equal the full problem's there), its scaled unit weight, and unit pairs."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from solver.energy import to_real
from solver.interpolate import prepare
from solver.interpolate.reduced import Reduced, unit_pairs
from tests._procedural import patch_edit_grid


@pytest.fixture(scope="module")
def local_edit():
    return patch_edit_grid(12, wavelength=0.6, rotate_deg=60.0)


def test_reduced_problem_is_the_full_problem_on_its_free_vertices(local_edit) -> None:
    """Energy, gradient and Hessian of the reduced problem (free vertices, evaluated on them and
    their frozen neighbours) are the full problem's on the free unknowns."""
    mesh, key0, key1, flag = local_edit
    prob = prepare(mesh, key0, key1, 6, flag)
    assert prob.frozen.any() and (~prob.frozen).any()
    rng = np.random.default_rng(3)
    X = rng.normal(size=(4, mesh.nV)) + 1j * rng.normal(size=(4, mesh.nV))
    red = Reduced(prob, prob.frozen)
    assert red.sub_v.size < mesh.nV  # evaluated on part of the mesh only
    y = red.set_base(X)
    full = prob.energy()
    base = (np.arange(4) * 2 * mesh.nV)[:, None]
    free_idx = np.stack([base + 2 * red.free_v[None], base + 2 * red.free_v[None] + 1], axis=-1).ravel()
    f_full, g_full = full.value_and_gradient(to_real(X))
    f, g = red.fun(y)
    assert abs(f - f_full) <= 1e-12 * abs(f_full) and abs(red.value(y) - f_full) <= 1e-12 * abs(f_full)
    np.testing.assert_allclose(g, g_full[free_idx], rtol=1e-12, atol=1e-12 * np.abs(g_full).max())
    np.testing.assert_array_equal(red.full_X(y), X)
    for project in (False, True):
        Hr = sp.csc_matrix((red.hess_data(y, project), red.indices, red.indptr), shape=(red.n, red.n))
        Hf = full.hessian(X, project).tocsr()[free_idx][:, free_idx]
        np.testing.assert_allclose(Hr.toarray(), Hf.toarray(), rtol=1e-12, atol=1e-12 * abs(Hf).max())


def test_reduced_scale_unit_is_the_problem_with_a_scaled_unit_weight(local_edit) -> None:
    """``scale_unit(s)`` gives the energy, gradient and Hessian of the problem prepared with
    ``s * lam_u`` (frozen part included in the value), and ``scale_unit(1)`` restores the own."""
    mesh, key0, key1, flag = local_edit
    prob = prepare(mesh, key0, key1, 6, flag)
    rng = np.random.default_rng(5)
    X = rng.normal(size=(4, mesh.nV)) + 1j * rng.normal(size=(4, mesh.nV))
    red = Reduced(prob, prob.frozen)
    y = red.set_base(X)
    f1, g1 = red.fun(y)
    for s in (0.1, 3.0):
        red.scale_unit(s)
        other = Reduced(prepare(mesh, key0, key1, 6, flag, lam_u=prob.lam_u * s), prob.frozen)
        other.set_base(X)
        f, g = red.fun(y)
        fo, go = other.fun(y)
        assert abs(f - fo) <= 1e-12 * abs(fo) and abs(red.value(y) - fo) <= 1e-12 * abs(fo)
        np.testing.assert_allclose(g, go, rtol=1e-12, atol=1e-12 * np.abs(go).max())
        np.testing.assert_allclose(red.hess_data(y, False), other.hess_data(y, False), rtol=1e-12, atol=1e-9)
        assert f != f1  # the weight did change
    red.scale_unit(1.0)
    f, g = red.fun(y)
    assert f == f1 and np.array_equal(g, g1)


def testunit_pairs_are_unit_and_a_zero_pair_gets_phase_one() -> None:
    y = np.array([3.0, 4.0, 0.0, 0.0, -1e-3, 0.0])
    out = unit_pairs(y)
    np.testing.assert_allclose(out, [0.6, 0.8, 1.0, 0.0, -1.0, 0.0])


def test_same_vertex_blocks_are_the_chains_of_one_vertex(local_edit) -> None:
    mesh, key0, key1, flag = local_edit
    prob = prepare(mesh, key0, key1, 7, flag)
    red = Reduced(prob, prob.frozen)
    keep = red.same_vertex()
    cols = np.repeat(np.arange(red.n), np.diff(red.indptr))
    sub = red.sub_v[(red.idx % (2 * red.sub_v.size)) // 2]  # the mesh vertex of each unknown
    frame = red.idx // (2 * red.sub_v.size)
    np.testing.assert_array_equal(keep, sub[cols] == sub[red.indices])
    # what is kept: the 2x2 blocks (same frame) and the kinetic coupling of neighbouring frames
    kept_df = np.abs(frame[cols] - frame[red.indices])[keep]
    assert set(kept_df.tolist()) == {0, 1}
    # what is dropped couples two different vertices
    assert (sub[cols] != sub[red.indices])[~keep].all() and (~keep).any()
