"""The fast path's pieces of issue 13: the within-frame-block preconditioner, the compatible
start (minimiser of K + C) and the per-frame eigenvector start of a global edit."""

from __future__ import annotations

import importlib

import numpy as np
import pytest
import scipy.sparse as sp

from solver.design import plane_wave_keyframe
from solver.editing import Region, edit_keyframe
from solver.energy import to_complex, to_real
from solver.interpolate import _compatible_guess, _eigen_start, _Reduced, _unit_pairs, interpolate, prepare
from solver.knoppel import knoppel_hermitian
from solver.linsolve import SPDSolver, SubpatternSolver
from tests._procedural import grid, rotated_wave_grid

# the module (``solver.interpolate`` the attribute is the function of that name)
interpolate_mod = importlib.import_module("solver.interpolate")


@pytest.fixture(scope="module")
def local_edit():
    mesh = grid(n=12, size=2.0)
    key0 = plane_wave_keyframe(mesh, np.array([1.0, 0.0, 0.0]), wavelength=0.6, amplitude=1.0)
    centres = mesh.V[mesh.F].mean(axis=1)
    patch = np.linalg.norm(centres[:, :2] - 1.0, axis=1) < 0.5
    edit = edit_keyframe(mesh, key0, [Region(faces=patch, dilation=1, rotate_deg=60.0)])
    return mesh, key0, edit.key, edit.face_flag


@pytest.fixture(scope="module")
def global_edit():
    return rotated_wave_grid(12, wavelength=0.8)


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


def test_compatible_start_minimises_kinetic_plus_compatibility(local_edit) -> None:
    """Before renormalisation the start is the stationary point of K + C with the keyframes and
    the frozen vertices held: the gradient of E - U vanishes there (checked both with the exact
    factor and with the block preconditioner + CG)."""
    mesh, key0, key1, flag = local_edit
    prob = prepare(mesh, key0, key1, 7, flag)
    X0 = np.repeat(prob.x0[None], 5, axis=0)
    for frame_blocks in (False, True):
        red = _Reduced(prob, prob.frozen)
        red.set_base(X0)
        if frame_blocks:
            solver = SubpatternSolver(red.indptr, red.indices, red.n, red.within_frame())
        else:
            solver = SPDSolver(red.indptr, red.indices, red.n)
        y = _compatible_guess(red, solver)
        x = to_complex(y, 1)[:, 0]
        np.testing.assert_allclose(np.abs(x), 1.0, atol=1e-12)
        # undo the renormalisation: the K + C minimiser is y_raw = -H0^-1 g0; check with a dense solve
        zero = np.zeros(red.n)
        g0 = red.fun(zero)[1]
        Lh = sp.csc_matrix((red.hess_data(zero, True), red.indices, red.indptr), shape=(red.n, red.n))
        H0 = (Lh + sp.tril(Lh, -1).T).toarray()
        raw = to_complex(np.linalg.solve(H0, -g0), 1)[:, 0]
        np.testing.assert_allclose(x, raw / np.abs(raw), atol=1e-7)


def test_eigen_start_is_unit_compatible_and_aligned(global_edit) -> None:
    mesh, key0, key1 = global_edit
    prob = prepare(mesh, key0, key1, 7)
    X = _eigen_start(prob)
    assert X.shape == (5, mesh.nV)
    np.testing.assert_allclose(np.abs(X), 1.0, atol=1e-12)
    assert np.array_equal(X, _eigen_start(prob))  # deterministic
    for n in range(5):
        H = knoppel_hermitian(mesh, prob.omega_hat[n + 1])
        q = X[n]
        # far more compatible with its own frame's 1-form than the linear blend of the keyframes
        blend = (1 - prob.times[n + 1]) * prob.x0 + prob.times[n + 1] * prob.x1
        blend = blend / np.abs(blend)
        assert np.real(np.vdot(q, H @ q)) < 0.5 * np.real(np.vdot(blend, H @ blend))
    # the kinetic-weighted overlap of consecutive frames is real and positive (up to the linear
    # spread of the last mismatch), so no frame turns against the one before
    for a, b in zip([prob.x0, *X[:-1]], X):
        overlap = np.sum(prob.kappa * np.conj(a) * b)
        assert overlap.real > 0 and abs(np.angle(overlap)) < 0.5


def test_global_single_level_and_local_solves_converge_below_the_authors_schedule(local_edit, global_edit) -> None:
    """Both starts reach a minimum no higher than the authors' schedule from theirs here (to the
    fast path's stopping tolerance)."""
    mesh, key0, key1, flag = local_edit
    fast = interpolate(mesh, key0, key1, 7, flag)
    authors = interpolate(mesh, key0, key1, 7, flag, method="authors")
    assert fast.info["converged"] and fast.info["energy"] <= authors.info["energy"] * (1 + 1e-6)
    mesh, key0, key1 = global_edit
    fast = interpolate(mesh, key0, key1, 7)
    authors = interpolate(mesh, key0, key1, 7, method="authors")
    assert fast.info["converged"] and fast.info["energy"] <= authors.info["energy"] * (1 + 1e-6)


def test_reduced_problem_is_the_full_problem_on_its_free_vertices(local_edit) -> None:
    """Energy, gradient and Hessian of the reduced problem (free vertices, evaluated on them and
    their frozen neighbours) are the full problem's on the free unknowns."""
    mesh, key0, key1, flag = local_edit
    prob = prepare(mesh, key0, key1, 6, flag)
    assert prob.frozen.any() and (~prob.frozen).any()
    rng = np.random.default_rng(3)
    X = rng.normal(size=(4, mesh.nV)) + 1j * rng.normal(size=(4, mesh.nV))
    red = _Reduced(prob, prob.frozen)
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
    red = _Reduced(prob, prob.frozen)
    y = red.set_base(X)
    f1, g1 = red.fun(y)
    for s in (0.1, 3.0):
        red.scale_unit(s)
        other = _Reduced(prepare(mesh, key0, key1, 6, flag, lam_u=prob.lam_u * s), prob.frozen)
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


def test_unit_pairs_are_unit_and_a_zero_pair_gets_phase_one() -> None:
    y = np.array([3.0, 4.0, 0.0, 0.0, -1e-3, 0.0])
    out = _unit_pairs(y)
    np.testing.assert_allclose(out, [0.6, 0.8, 1.0, 0.0, -1.0, 0.0])


def test_unit_continuation_ends_at_a_minimum_of_the_own_energy(local_edit, monkeypatch) -> None:
    """With the continuation (the default for a local edit) the result is a stationary point of
    the problem's own energy (not the stage's), every stage's work is counted, and the run is
    deterministic; without it the solve still converges (the stage is an option, not a fix)."""
    mesh, key0, key1, flag = local_edit
    assert interpolate_mod.UNIT_STAGES  # on by default
    calls = []
    orig = interpolate_mod._continue_unit

    def spy(red, solver, y, opts, stages, *a):
        y, done = orig(red, solver, y, opts, stages, *a)
        calls.append((stages, [r.iterations for r in done], red.energy.lam_u))
        return y, done

    monkeypatch.setattr(interpolate_mod, "_continue_unit", spy)
    a = interpolate(mesh, key0, key1, 7, flag)
    assert len(calls) == 1 and calls[0][0] == interpolate_mod.UNIT_STAGES
    stages, stage_its, lam_after = calls[0]
    assert lam_after == 1000.0 and all(i > 0 for i in stage_its)
    level = a.info["levels"][0]  # the free vertices' solve: its gradient is the own energy's
    assert level["converged"] and level["grad_norm"] < 1e-4
    assert level["iterations"] > sum(stage_its)  # the final solve's come on top
    prob = prepare(mesh, key0, key1, 7, flag)
    X = a.z / np.where(prob.amp > 0, prob.amp, 1.0)
    assert abs(prob.energy().value(X[1:-1]) - a.info["energy"]) <= 1e-9 * a.info["energy"]
    b = interpolate(mesh, key0, key1, 7, flag)
    assert np.array_equal(a.z, b.z)
    monkeypatch.setattr(interpolate_mod, "UNIT_STAGES", ())
    c = interpolate(mesh, key0, key1, 7, flag)
    assert c.info["converged"] and len(calls) == 2  # a and b; none for c (no stage)


def test_same_vertex_blocks_are_the_chains_of_one_vertex(local_edit) -> None:
    mesh, key0, key1, flag = local_edit
    prob = prepare(mesh, key0, key1, 7, flag)
    red = _Reduced(prob, prob.frozen)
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


def test_polish_with_vertex_chain_blocks_matches_the_exact_polish(local_edit) -> None:
    """The frozen vertices' polish by CG on their chains through the frames lands where the
    polish with a factorisation of the whole system does."""
    mesh, key0, key1, flag = local_edit
    prob = prepare(mesh, key0, key1, 9, flag)
    assert prob.frozen.any()
    fast = interpolate(mesh, key0, key1, 9, flag)
    X = fast.z / np.where(prob.amp > 0, prob.amp, 1.0)
    # move the frozen vertices off their optimum so that the polish has work to do
    rng = np.random.default_rng(2)
    Xp = X[1:-1].copy()
    Xp[:, prob.frozen] *= np.exp(1j * 1e-3 * rng.normal(size=(7, int(prob.frozen.sum()))))
    opts = interpolate_mod.NewtonOptions(max_iter=5, start_exact=True, grad_tol=1e-6, exact_try_unshifted=False)
    out = {}
    for blocks in (None, "vertex"):
        Xs, res = interpolate_mod._solve_level(prob, Xp, opts, "auto", ~prob.frozen, None, None, blocks=blocks)
        out[blocks] = (Xs, res)
    (Xa, ra), (Xb, rb) = out[None], out["vertex"]
    assert rb.iterations > 0 and rb.energy < prob.energy().value(Xp)
    assert abs(ra.energy - rb.energy) <= 1e-10 * abs(ra.energy)
    np.testing.assert_allclose(Xb, Xa, atol=1e-6)
    np.testing.assert_array_equal(Xb[:, ~prob.frozen], Xp[:, ~prob.frozen])  # the free ones are held


@pytest.mark.parametrize("max_iter", [1, 2, 5])
def test_unit_continuation_keeps_to_the_iteration_limit(local_edit, max_iter) -> None:
    """The stages and the final solve share ``max_iter`` (at least one iteration is left for the
    own weight, so the result is never the stage's)."""
    mesh, key0, key1, flag = local_edit
    with pytest.warns(RuntimeWarning, match="iteration limit"):
        out = interpolate(mesh, key0, key1, 9, flag, max_iter=max_iter)
    first = out.info["levels"][0]
    assert first["iterations"] == max_iter and out.info["stop_reason"] == "max_iter"


def test_provisional_results_of_a_stage_are_unit_phases(local_edit, monkeypatch) -> None:
    """What the preview shows during the unit-weight stage is its iterate as unit phases (the
    stage's own |z| is faded by the weaker unit term)."""
    mesh, key0, key1, flag = local_edit
    stage_its = []
    orig = interpolate_mod._continue_unit

    def spy(*a):
        y, done = orig(*a)
        stage_its.append(sum(r.iterations for r in done))
        return y, done

    monkeypatch.setattr(interpolate_mod, "_continue_unit", spy)
    seen, reported = [], {}
    interpolate(mesh, key0, key1, 9, flag, provisional_interval=0.0,
                on_provisional=lambda frames, info: seen.append((info, frames.z / frames.amp)),
                progress=lambda it, f, g: reported.setdefault(it, f))
    during = [(info["iteration"], X) for info, X in seen if info["stage"] == "iterate"]
    level_energy = {info["iteration"]: info["level_energy"] for info, _ in seen if info["stage"] == "iterate"}
    in_stage = [(it, X) for it, X in during if it <= stage_its[0]]
    assert stage_its[0] > 0 and len(in_stage) == stage_its[0]
    energy = prepare(mesh, key0, key1, 9, flag).energy()
    for it, X in in_stage:
        np.testing.assert_allclose(np.abs(X), 1.0, atol=1e-12)
        # the progress (and the provisional info) give the own weight's energy of what is shown
        e = energy.value(X[1:-1])
        assert abs(reported[it] - e) <= 1e-9 * e and abs(level_energy[it] - e) <= 1e-9 * e
    # after the stage: the own weight's iterates, not renormalised
    assert any(np.abs(np.abs(X) - 1).max() > 1e-6 for it, X in during if it > stage_its[0])
