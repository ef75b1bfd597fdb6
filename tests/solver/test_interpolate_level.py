"""solver.interpolate.level: one time level's Newton solve: the compatible start (minimiser of
K + C), the per-frame eigenvector start of a global edit, the continuation in the unit weight
and the polish of the frozen vertices by their chains through the frames."""

from __future__ import annotations

import importlib

import numpy as np
import pytest
import scipy.sparse as sp

from solver.energy import to_complex
from solver.interpolate import ScheduleOptions, SolveOptions, interpolate, prepare
from solver.interpolate.level import compatible_guess, eigen_start_of, solve_level
from solver.interpolate.reduced import Reduced
from solver.knoppel import knoppel_hermitian
from solver.linsolve import SPDSolver, SubpatternSolver
from solver.newton import NewtonOptions
from tests._procedural import patch_edit_grid, rotated_wave_grid

level_mod = importlib.import_module("solver.interpolate.level")


@pytest.fixture(scope="module")
def local_edit():
    return patch_edit_grid(12, wavelength=0.6, rotate_deg=60.0)


@pytest.fixture(scope="module")
def global_edit():
    return rotated_wave_grid(12, wavelength=0.8)


def test_compatible_start_minimises_kinetic_plus_compatibility(local_edit) -> None:
    """Before renormalisation the start is the stationary point of K + C with the keyframes and
    the frozen vertices held: the gradient of E - U vanishes there (checked both with the exact
    factor and with the block preconditioner + CG)."""
    mesh, key0, key1, flag = local_edit
    prob = prepare(mesh, key0, key1, 7, flag)
    X0 = np.repeat(prob.x0[None], 5, axis=0)
    for frame_blocks in (False, True):
        red = Reduced(prob, prob.frozen)
        red.set_base(X0)
        if frame_blocks:
            solver = SubpatternSolver(red.indptr, red.indices, red.n, red.within_frame())
        else:
            solver = SPDSolver(red.indptr, red.indices, red.n)
        y = compatible_guess(red, solver)
        x = to_complex(y, 1)[:, 0]
        np.testing.assert_allclose(np.abs(x), 1.0, atol=1e-12)
        # undo the renormalisation: the K + C minimiser is y_raw = -H0^-1 g0; check with a dense solve
        zero = np.zeros(red.n)
        g0 = red.fun(zero)[1]
        Lh = sp.csc_matrix((red.hess_data(zero, True), red.indices, red.indptr), shape=(red.n, red.n))
        H0 = (Lh + sp.tril(Lh, -1).T).toarray()
        raw = to_complex(np.linalg.solve(H0, -g0), 1)[:, 0]
        np.testing.assert_allclose(x, raw / np.abs(raw), atol=1e-7)


def testeigen_start_of_is_unit_compatible_and_aligned(global_edit) -> None:
    mesh, key0, key1 = global_edit
    prob = prepare(mesh, key0, key1, 7)
    X = eigen_start_of(prob)
    assert X.shape == (5, mesh.nV)
    np.testing.assert_allclose(np.abs(X), 1.0, atol=1e-12)
    assert np.array_equal(X, eigen_start_of(prob))  # deterministic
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


def test_unit_continuation_ends_at_a_minimum_of_the_own_energy(local_edit, monkeypatch) -> None:
    """With the continuation (the default for a local edit) the result is a stationary point of
    the problem's own energy (not the stage's), every stage's work is counted, and the run is
    deterministic; without it the solve still converges (the stage is an option, not a fix)."""
    mesh, key0, key1, flag = local_edit
    stages_default = ScheduleOptions().unit_stages
    assert stages_default  # on by default
    calls = []
    orig = level_mod.continue_unit

    def spy(red, solver, y, opts, stages, *a):
        y, done = orig(red, solver, y, opts, stages, *a)
        calls.append((stages, [r.iterations for r in done], red.energy.lam_u))
        return y, done

    monkeypatch.setattr(level_mod, "continue_unit", spy)
    a = interpolate(mesh, key0, key1, 7, flag)
    assert len(calls) == 1 and calls[0][0] == stages_default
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
    c = interpolate(mesh, key0, key1, 7, flag, options=SolveOptions(schedule=ScheduleOptions(unit_stages=())))
    assert c.info["converged"] and len(calls) == 2  # a and b; none for c (no stage)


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
    opts = NewtonOptions(max_iter=5, start_exact=True, grad_tol=1e-6, exact_try_unshifted=False)
    out = {}
    for blocks in (None, "vertex"):
        Xs, res = solve_level(prob, Xp, opts, "auto", ~prob.frozen, None, None, blocks=blocks)
        out[blocks] = (Xs, res)
    (Xa, ra), (Xb, rb) = out[None], out["vertex"]
    assert rb.iterations > 0 and rb.energy < prob.energy().value(Xp)
    assert abs(ra.energy - rb.energy) <= 1e-10 * abs(ra.energy)
    np.testing.assert_allclose(Xb, Xa, atol=1e-6)
    np.testing.assert_array_equal(Xb[:, ~prob.frozen], Xp[:, ~prob.frozen])  # the free ones are held


def test_provisional_results_of_a_stage_are_unit_phases(local_edit, monkeypatch) -> None:
    """What the preview shows during the unit-weight stage is its iterate as unit phases (the
    stage's own |z| is faded by the weaker unit term)."""
    mesh, key0, key1, flag = local_edit
    stage_its = []
    orig = level_mod.continue_unit

    def spy(*a):
        y, done = orig(*a)
        stage_its.append(sum(r.iterations for r in done))
        return y, done

    monkeypatch.setattr(level_mod, "continue_unit", spy)
    seen, reported = [], {}
    interpolate(mesh, key0, key1, 9, flag, options=SolveOptions(provisional_interval=0.0),
                on_provisional=lambda frames, info: seen.append((info, frames.z / frames.amp)),
                progress=lambda it, f, g: reported.setdefault(it, f))
    during = [(info["iteration"], X) for info, X in seen if info["stage"] == "iterate"]
    level_energy = {info["iteration"]: info["level_energy"] for info, _ in seen if info["stage"] == "iterate"}
    in_stage = [(it, X) for it, X in during if it <= stage_its[0]]
    assert stage_its[0] > 0 and 0 < len(in_stage) <= stage_its[0]  # (those not better than the last are not sent)
    energy = prepare(mesh, key0, key1, 9, flag).energy()
    for it, X in in_stage:
        np.testing.assert_allclose(np.abs(X), 1.0, atol=1e-12)
        # the progress (and the provisional info) give the own weight's energy of what is shown
        e = energy.value(X[1:-1])
        assert abs(reported[it] - e) <= 1e-9 * e and abs(level_energy[it] - e) <= 1e-9 * e
    # after the stage: the own weight's iterates, not renormalised
    assert any(np.abs(np.abs(X) - 1).max() > 1e-6 for it, X in during if it > stage_its[0])
