"""CWF interpolation (``solver.interpolate``, its ``methods``): analytic plane waves, baselines,
progress and cancel, bad input, and the results pinned bit for bit (``tests/_regression_cases.py``)."""

from __future__ import annotations

import importlib
import json
import subprocess
import sys

import numpy as np
import pytest

from solver.interpolate import SolveCancelled, SolveOptions, interpolate, prepare, solve
from solver.mesh import TriMesh
from tests import _regression_cases
from tests._procedural import rotated_wave_grid

methods_mod = importlib.import_module("solver.interpolate.methods")

#: ``tests/_regression_cases.py`` on the tree before ``solver/interpolate.py`` became a package
#: (7b81803), one BLAS thread, this repository's pinned wheels (cvxopt's CHOLMOD and OpenBLAS):
#: the energy as ``float.hex``, the Newton work and a hash of the guide frames
PINNED = {
    'grid-local': {'energy': '0x1.12a3506720d60p+6', 'iterations': 18, 'factorizations': 7, 'singular_faces': 10, 'z_sha': 'a4d610302f4ef29c'},
    'grid-global': {'energy': '0x1.abda69d335761p+6', 'iterations': 53, 'factorizations': 23, 'singular_faces': 0, 'z_sha': '7c7031ee2c7c196b'},
    'grid-deforming': {'energy': '0x1.0d5422b628b2dp+6', 'iterations': 19, 'factorizations': 8, 'singular_faces': 8, 'z_sha': '67f0c4bef7d1ba56'},
    'ico642-local': {'energy': '0x1.1ce4cec3cf7a8p+8', 'iterations': 31, 'factorizations': 10, 'singular_faces': 80, 'z_sha': '328cc62688c5c40f'},
    'ico642-global': {'energy': '0x1.9879d0d9595a4p+10', 'iterations': 44, 'factorizations': 10, 'singular_faces': 220, 'z_sha': '24f82df26f827273'},
    'ico642-global-authors': {'energy': '0x1.c9a41b43db89ep+10', 'iterations': 204, 'factorizations': 204, 'singular_faces': 206, 'z_sha': '2bae062df9b5d589'},
    'bunny_localRotation': {'energy': '0x1.f61dcb0f2a3f8p+8', 'iterations': 179, 'factorizations': 41, 'singular_faces': 5266, 'z_sha': '8f54c2ee6ae9b90a'},
    'bunny_globalRotation': {'energy': '0x1.8bf135ab97d7ap+11', 'iterations': 312, 'factorizations': 67, 'singular_faces': 4837, 'z_sha': 'b775de7e3a90b93f'},
    'torus_globalRotation': {'energy': '0x1.b11dab37aeaacp+11', 'iterations': 201, 'factorizations': 42, 'singular_faces': 908, 'z_sha': '02a41fc9be058655'},
}


@pytest.fixture(scope="module")
def rotated_plane_wave():
    # 1.6 wavelengths across: a 90 degree rotation far from the pivot moves the phase too fast
    # for a vortex-free path to be cheapest on much finer waves (then CWF creates vortices).
    return rotated_wave_grid(16, wavelength=1.25)


def _interior(mesh: TriMesh, margin: float) -> np.ndarray:
    x, y = mesh.V[:, 0], mesh.V[:, 1]
    lo, hi = margin, 2.0 - margin
    return (x > lo) & (x < hi) & (y > lo) & (y < hi)


def test_global_rotation_keeps_unit_amplitude_where_linear_collapses(rotated_plane_wave) -> None:
    mesh, key0, key1 = rotated_plane_wave
    n_frames = 11
    cwf = interpolate(mesh, key0, key1, n_frames, method="fast")
    lin = interpolate(mesh, key0, key1, n_frames, method="linear")
    inner = _interior(mesh, 0.3)
    dev_cwf = np.abs(np.abs(cwf.z[:, inner]) / cwf.amp[:, inner] - 1.0).max(axis=1)
    min_lin = np.abs(lin.z[:, inner]).min(axis=1) / lin.amp[:, inner].min(axis=1)
    print("max | |z~| - 1 | per frame (CWF):", np.round(dev_cwf, 4).tolist())
    print("min |z~| per frame (linear):", np.round(min_lin, 4).tolist())
    assert dev_cwf.max() < 0.05
    assert min_lin[n_frames // 2] < 0.2  # the linear blend's amplitude artefact
    assert (cwf.info["diagnostics"]["singularities"] == 0).all()
    assert cwf.info["converged"]
    assert cwf.info["energy"] < cwf.info["initial_energy"]
    # keyframes are reproduced exactly, including the user's 1-form
    assert np.allclose(cwf.z[0], key0.z) and np.allclose(cwf.z[-1], key1.z)
    assert np.allclose(cwf.omega[0], key0.omega) and np.allclose(cwf.omega[-1], key1.omega)


def test_methods_agree_on_a_small_problem(rotated_plane_wave) -> None:
    """The authors' schedule and the exact Hessian find the same minimum from the same start;
    the fast path starts elsewhere (a global edit in one level: one compatibility eigenvector
    per frame) and here finds a neighbouring minimum 0.6% higher (in a sweep of 16 such global
    edits it was lower in 9, equal in 5, higher in 2: solver.interpolate's notes on starts)."""
    mesh, key0, key1 = rotated_plane_wave
    runs = {m: interpolate(mesh, key0, key1, 5, method=m).info for m in ("fast", "authors", "exact")}
    e = {m: r["energy"] for m, r in runs.items()}
    assert abs(e["authors"] - e["exact"]) < 1e-9 * e["authors"]
    # converged: |grad| < 1e-6, or a relative decrease below 1e-9 with |grad| < 1e-4 (its last level)
    assert runs["fast"]["converged"] and runs["fast"]["grad_norm"] < 1e-4
    assert abs(e["fast"] - e["authors"]) < 0.01 * e["authors"]


def test_progress_and_cancel(rotated_plane_wave) -> None:
    mesh, key0, key1 = rotated_plane_wave
    seen = []
    interpolate(mesh, key0, key1, 5, method="authors", progress=lambda it, f, g: seen.append((it, f, g)))
    assert seen and seen[0][0] == 1
    assert all(b[1] <= a[1] for a, b in zip(seen, seen[1:], strict=False))  # monotone energy
    calls = []

    def cancel() -> bool:
        calls.append(1)
        return len(calls) > 2

    with pytest.raises(SolveCancelled):
        interpolate(mesh, key0, key1, 5, method="authors", cancel=cancel)


def test_bad_input(rotated_plane_wave) -> None:
    mesh, key0, key1 = rotated_plane_wave
    with pytest.raises(ValueError, match="at least 2"):
        interpolate(mesh, key0, key1, 1)
    with pytest.raises(ValueError, match="method"):
        interpolate(mesh, key0, key1, 5, method="nope")
    with pytest.raises(ValueError, match="face_flag"):
        interpolate(mesh, key0, key1, 5, np.zeros(3, np.int8))


def test_iteration_limit_is_reported(rotated_plane_wave) -> None:
    mesh, key0, key1 = rotated_plane_wave
    for method in ("fast", "authors"):
        with pytest.warns(RuntimeWarning, match="iteration limit"):
            out = interpolate(mesh, key0, key1, 9, method=method, options=SolveOptions(max_iter=3))
        assert out.info["stop_reason"] == "max_iter" and not out.info["converged"]
        assert out.info["iterations"] <= 3 + 5  # + the frozen-vertex polish (none here)
        assert out.z.shape == (9, mesh.nV) and np.isfinite(out.z).all()


def test_knoppel_baseline_runs_through_the_same_api(rotated_plane_wave) -> None:
    mesh, key0, key1 = rotated_plane_wave
    out = interpolate(mesh, key0, key1, 5, method="knoppel")
    assert out.z.shape == (5, mesh.nV) and np.isfinite(out.z).all()
    assert np.allclose(np.abs(out.z), out.amp)  # per-frame phases, interpolated amplitude
    assert np.allclose(out.z[0], key0.z) and np.allclose(out.z[-1], key1.z)
    d = out.info["diagnostics"]
    assert d["unit"].shape == (3,) and d["singularities"].shape == (5,)


def test_non_finite_solver_results_are_refused(rotated_plane_wave, monkeypatch) -> None:
    mesh, key0, key1 = rotated_plane_wave
    real = methods_mod.solve_fast

    def poisoned(*a, **k):
        X, stats = real(*a, **k)
        X = X.copy()
        X[2, 5] = np.nan
        return X, stats

    monkeypatch.setattr(methods_mod, "solve_fast", poisoned)
    with pytest.raises(ValueError, match="non-finite results"):
        interpolate(mesh, key0, key1, 5)
    with pytest.raises(ValueError, match="lam_u"):
        interpolate(mesh, key0, key1, 5, options=SolveOptions(lam_u=float("nan")))


def test_resample_refuses_a_frame_count_that_is_not_a_whole_number() -> None:
    """``resample(frames, 10.0)`` ended in numpy's TypeError; 10.0 output frames are refused by name."""
    from solver.interpolate import GuideFrames, resample

    n = np.linspace(0.0, 1.0, 3)
    frames = GuideFrames(n, np.ones((3, 4), complex), np.zeros((3, 5)), np.ones((3, 4)), {})
    assert resample(frames, 10).z.shape == (10, 4) and resample(frames, np.int64(4)).z.shape == (4, 4)
    for bad in (10.0, 1, True, "10"):
        with pytest.raises(ValueError, match=r"n_out must be an integer >= 2 \(output frames\), got "):
            resample(frames, bad)


def _pinned(names: list[str]) -> dict:
    proc = subprocess.run([sys.executable, "-m", "tests._regression_cases", *names], cwd=_regression_cases.ROOT,
                          env=_regression_cases.child_env(), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout)


def test_synthetic_results_are_the_same_bit_for_bit() -> None:
    """Same energies, Newton work and guide frames, bit for bit, as before the package split
    (one BLAS thread, in a child process: the thread count changes the factorisations' round-off)."""
    got = _pinned(_regression_cases.SYNTHETIC)
    assert got == {k: PINNED[k] for k in _regression_cases.SYNTHETIC}


@pytest.mark.shared
@pytest.mark.slow
def test_shared_examples_are_the_same_bit_for_bit(shared_dir) -> None:
    got = _pinned(_regression_cases.SHARED)
    assert got == {k: PINNED[k] for k in _regression_cases.SHARED}


def test_solve_of_a_prepared_problem_is_interpolate(rotated_plane_wave) -> None:
    mesh, key0, key1 = rotated_plane_wave
    opts = SolveOptions(lam_u=500.0)
    a = interpolate(mesh, key0, key1, 7, options=opts)
    b = solve(prepare(mesh, key0, key1, 7, lam_u=500.0), options=opts)
    assert np.array_equal(a.z, b.z) and a.info["energy"] == b.info["energy"]
