"""CWF interpolation: analytic plane waves, baselines, resampling, progress and cancel."""

from __future__ import annotations

import numpy as np
import pytest

from solver.design import plane_wave_keyframe
from solver.editing import Region, edit_keyframe
from solver.interpolate import (
    GuideFrames,
    SolveCancelled,
    interpolate,
    prepare,
    resample,
    singularity_count,
)
from solver.mesh import TriMesh
from tests._procedural import grid, rotated_wave_grid


@pytest.fixture(scope="module")
def rotated_plane_wave():
    # 1.6 wavelengths across: a 90 degree rotation far from the pivot moves the phase too fast
    # for a vortex-free path to be cheapest on much finer waves (then CWF creates vortices).
    return rotated_wave_grid(16, wavelength=1.25)


def _interior(mesh: TriMesh, margin: float) -> np.ndarray:
    x, y = mesh.V[:, 0], mesh.V[:, 1]
    lo, hi = margin, 2.0 - margin
    return (x > lo) & (x < hi) & (y > lo) & (y < hi)


def test_plane_wave_keyframe_is_compatible(rotated_plane_wave) -> None:
    mesh, key0, key1 = rotated_plane_wave
    prob = prepare(mesh, key0, key1, 3)
    # C = 0 at both keyframes, with the adjusted 1-forms the energy uses
    for om, x in ((prob.omega_hat[0], prob.x0), (prob.omega_hat[-1], prob.x1)):
        r = x[mesh.E[:, 0]] * np.exp(1j * om) - x[mesh.E[:, 1]]
        assert np.abs(r).max() < 1e-9
    assert np.abs(prob.delta[0]).max() < 1e-9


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


def test_resample_hits_guide_frames_and_blends_between(rotated_plane_wave) -> None:
    mesh, key0, key1 = rotated_plane_wave
    g = interpolate(mesh, key0, key1, 5, method="linear")
    r = resample(g, 9)  # every other output frame is a guide frame
    assert np.allclose(r.z[::2], g.z) and np.allclose(r.omega[::2], g.omega)
    assert np.allclose(r.z[1], 0.5 * (g.z[0] + g.z[1]))
    with pytest.raises(ValueError):
        resample(g, 1)


def test_singularity_count_of_a_vortex() -> None:
    mesh = grid(n=11, size=2.0)
    c = mesh.V[:, :2] - 1.0 - 1e-3  # vortex centre inside one face, off the vertices
    z = (c[:, 0] + 1j * c[:, 1]) / np.abs(c[:, 0] + 1j * c[:, 1])
    th = np.angle(z)
    d = th[mesh.E[:, 1]] - th[mesh.E[:, 0]]
    omega = np.angle(np.exp(1j * d))  # the vortex's own wrapped phase differences
    idx = singularity_count(mesh, omega, z)
    assert (idx != 0).sum() == 1 and idx.sum() == 1


def test_singularity_count_without_omega_is_the_phase_winding() -> None:
    """omega=None (the preview's fine mesh): the winding of arg z around each CCW face, i.e. the
    sum of wrapped phase steps F[c] -> F[c+1] over 2 pi; a vortex gives one +1 face, and on
    random z the (T, nV) batch matches that formula face by face."""
    mesh = grid(n=11, size=2.0)
    c = mesh.V[:, :2] - 1.0 - 1e-3
    vortex = (c[:, 0] + 1j * c[:, 1]) / np.abs(c[:, 0] + 1j * c[:, 1])
    idx = singularity_count(mesh, None, vortex)
    assert idx.shape == (mesh.nF,) and (idx != 0).sum() == 1 and idx.sum() == 1
    rng = np.random.default_rng(3)
    z = rng.standard_normal((2, mesh.nV)) + 1j * rng.standard_normal((2, mesh.nV))
    F = mesh.F
    steps = np.angle(z[:, np.roll(F, -1, axis=1)] * np.conj(z[:, F]))  # (T, nF, 3)
    expected = np.rint(steps.sum(axis=2) / (2 * np.pi)).astype(np.int64)
    got = singularity_count(mesh, None, z)
    assert np.count_nonzero(expected) > 0 and np.array_equal(got, expected)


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
            out = interpolate(mesh, key0, key1, 9, method=method, max_iter=3)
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


def test_mismatched_keyframes_are_refused(rotated_plane_wave) -> None:
    from solver.keyframe import Keyframe

    mesh, key0, key1 = rotated_plane_wave
    short = Keyframe(omega=key1.omega[:-1], amp=key1.amp, z=key1.z)
    with pytest.raises(ValueError, match="omega|edges|nE"):
        interpolate(mesh, key0, short, 5)


@pytest.mark.parametrize("n_frames", [25, 5])
def test_fast_path_reports_progress_from_its_first_time_level(rotated_plane_wave, n_frames: int) -> None:
    mesh, key0, key1 = rotated_plane_wave
    seen = []
    out = interpolate(mesh, key0, key1, n_frames, progress=lambda it, f, g: seen.append(it))
    levels = out.info["levels"]
    if n_frames == 25:
        assert len(levels) >= 2  # coarse-to-fine ran
    assert seen[0] == 1 and all(b == a + 1 for a, b in zip(seen, seen[1:], strict=False))
    assert len(seen) == sum(lv["iterations"] for lv in levels if not lv.get("polish_frozen"))


def test_newton_escapes_a_saddle_and_counts_iterations_on() -> None:
    """f(x, y) = x^2 - y^2 + y^4 from near its saddle (0, 0): the run stops there (zero
    gradient), the escape steps along -y/+y and the second run finds a minimum at y = +-1/sqrt2;
    progress numbers iterations across both runs."""
    from solver.linsolve import SPDSolver
    from solver.newton import NewtonOptions, newton

    def fun(v):
        x, y = v
        return x * x - y * y + y**4, np.array([2 * x, -2 * y + 4 * y**3])

    def hess_data(v, project):  # lower triangle of diag(2, -2 + 12 y^2), CSC order (0,0), (1,0), (1,1)
        h11 = -2 + 12 * v[1] ** 2
        return np.array([2.0, 0.0, max(h11, 1e-3) if project else h11])

    solver = SPDSolver(np.array([0, 2, 3]), np.array([0, 1, 1]), 2, backend="scipy")
    seen = []
    res = newton(fun, hess_data, solver, np.array([0.3, 0.0]), NewtonOptions(escape_saddles=2, start_exact=True),
                 progress=lambda it, f, g: seen.append(it))
    assert res.saddle_escapes == 1
    assert res.converged and abs(abs(res.x[1]) - 2**-0.5) < 1e-6 and abs(res.x[0]) < 1e-8
    assert res.energy == pytest.approx(-0.25, abs=1e-10)
    assert seen == list(range(1, res.iterations + 1))


@pytest.mark.parametrize("method", ["fast", "authors"])
def test_provisional_results_arrive_early_and_leave_the_result_unchanged(rotated_plane_wave, method: str) -> None:
    mesh, key0, key1 = rotated_plane_wave
    n = 25 if method == "fast" else 9  # fast: coarse levels 7 -> 13 -> 25
    seen: list[tuple[dict, GuideFrames, int]] = []
    iters: list[int] = []

    def on_prov(frames: GuideFrames, info: dict) -> None:
        seen.append((dict(info), frames, len(iters)))

    with_cb = interpolate(mesh, key0, key1, n, method=method, progress=lambda it, f, g: iters.append(it),
                          on_provisional=on_prov, provisional_interval=0.0)
    plain = interpolate(mesh, key0, key1, n, method=method)
    assert np.array_equal(with_cb.z, plain.z) and np.array_equal(with_cb.omega, plain.omega)
    assert with_cb.info["energy"] == plain.info["energy"]
    stages = [info["stage"] for info, _, _ in seen]
    assert stages[0] == "initial_guess" and seen[0][2] == 0  # before the first Newton iteration
    assert "iterate" in stages and ("level" in stages) == (method == "fast")
    assert with_cb.info["provisional_results"] == len(seen) and [i["index"] for i, _, _ in seen] == list(range(1, len(seen) + 1))
    for info, frames, _ in seen:
        assert info["provisional"] and frames.info is not None and frames.info["provisional"]
        assert frames.z.shape == (n, mesh.nV) and frames.omega.shape == (n, mesh.nE) and np.isfinite(frames.z).all()
        assert np.array_equal(frames.z[0], with_cb.z[0]) and np.array_equal(frames.z[-1], with_cb.z[-1])
    # the callback's arrays are its own: later iterations do not overwrite them
    assert not np.array_equal(seen[0][1].z, with_cb.z)


def test_provisional_callback_errors_end_the_solve_and_bad_intervals_are_refused(rotated_plane_wave) -> None:
    mesh, key0, key1 = rotated_plane_wave

    def boom(frames, info):
        raise KeyError("stop here")

    with pytest.raises(KeyError, match="stop here"):
        interpolate(mesh, key0, key1, 5, on_provisional=boom)
    for bad in (-1.0, float("nan"), "1"):
        with pytest.raises(ValueError, match="provisional_interval"):
            interpolate(mesh, key0, key1, 5, on_provisional=boom, provisional_interval=bad)


def test_worker_ships_provisional_results(tmp_path, capsys) -> None:
    import json

    from solver.worker import load_payload, main

    mesh = grid(n=10, size=2.0)
    key0 = plane_wave_keyframe(mesh, np.array([1.0, 0.0, 0.0]), wavelength=1.25, amplitude=1.0)
    key1 = edit_keyframe(mesh, key0, [Region(select_all=True, rotate_deg=90.0)]).key
    payload = dict(
        V=mesh.V, F=mesh.F, omega=np.stack([key0.omega, key1.omega]), amp=np.stack([key0.amp, key1.amp]),
        z=np.stack([key0.z, key1.z]), face_flag=np.zeros((1, mesh.nF), np.int8), has_flag=np.zeros(1, bool),
        n_frames=np.array(25), task=np.array("interpolate"),
    )
    outs = {}
    for prov in (False, True):
        src, out = tmp_path / f"in{prov}.npz", tmp_path / f"out{prov}.npz"
        np.savez(src, **payload, provisional=np.array(prov), provisional_interval=np.array(0.0))
        assert main([str(src), str(out)]) == 0
        msgs = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
        outs[prov] = (load_payload(str(out)), [m for m in msgs if m["type"] == "provisional"], msgs[-1])
    assert not outs[False][1] and outs[True][2]["type"] == "done"
    provs = outs[True][1]
    assert provs[0]["stage"] == "initial_guess" and {"level", "iterate"} <= {m["stage"] for m in provs}
    last = load_payload(provs[-1]["path"])
    assert last["z"].shape == (25, mesh.nV) and np.isfinite(last["z"]).all()
    assert np.array_equal(outs[True][0]["z"], outs[False][0]["z"])


@pytest.mark.parametrize("part, value", [("omega", np.nan), ("amp", np.inf), ("z", complex(np.nan, 0.0))])
def test_non_finite_values_written_after_construction_are_refused(rotated_plane_wave, part: str, value) -> None:
    import warnings

    mesh, key0, key1 = rotated_plane_wave
    bad = key1.copy()
    getattr(bad, part)[3] = value  # a caller writes into the arrays after building the Keyframe
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a ValueError, not NaN frames with a RuntimeWarning
        with pytest.raises(ValueError, match=f"key1 {part} has 1 NaN or infinite values"):
            interpolate(mesh, key0, bad, 5)
        with pytest.raises(ValueError, match=f"key {part} has 1 NaN or infinite values"):
            edit_keyframe(mesh, bad, [Region(select_all=True, rotate_deg=30.0)])


@pytest.mark.parametrize("n_frames", [9.0, 9.5, "9", True, 1])
def test_n_frames_must_be_an_integer_of_at_least_two(rotated_plane_wave, n_frames) -> None:
    mesh, key0, key1 = rotated_plane_wave
    with pytest.raises(ValueError, match="n_frames"):
        interpolate(mesh, key0, key1, n_frames)


def test_non_finite_solver_results_are_refused(rotated_plane_wave, monkeypatch) -> None:
    import sys

    itp = sys.modules["solver.interpolate"]  # (solver.interpolate the attribute is the function)

    mesh, key0, key1 = rotated_plane_wave
    real = itp._solve_fast

    def poisoned(*a, **k):
        X, stats = real(*a, **k)
        X = X.copy()
        X[2, 5] = np.nan
        return X, stats

    monkeypatch.setattr(itp, "_solve_fast", poisoned)
    with pytest.raises(ValueError, match="non-finite results"):
        interpolate(mesh, key0, key1, 5)
    with pytest.raises(ValueError, match="lam_u"):
        interpolate(mesh, key0, key1, 5, lam_u=float("nan"))


def test_default_path_is_deterministic_and_local_edits_take_the_cg_path() -> None:
    """Same input, same bits (twice in one process); a local edit's solve reuses factorisations
    for CG (fewer factorisations than Newton iterations)."""
    mesh = grid(n=14, size=2.0)
    key0 = plane_wave_keyframe(mesh, np.array([1.0, 0.0, 0.0]), wavelength=0.6, amplitude=1.0)
    centres = mesh.V[mesh.F].mean(axis=1)
    patch = np.linalg.norm(centres[:, :2] - 1.0, axis=1) < 0.5
    edit = edit_keyframe(mesh, key0, [Region(faces=patch, dilation=1, rotate_deg=60.0)])
    runs = [interpolate(mesh, key0, edit.key, 9, edit.face_flag) for _ in range(2)]
    assert np.array_equal(runs[0].z, runs[1].z) and runs[0].info["energy"] == runs[1].info["energy"]
    info = runs[0].info
    assert info["cg_iterations"] > 0 and info["factorizations"] < info["iterations"]


def test_resample_refuses_a_frame_count_that_is_not_a_whole_number() -> None:
    """``resample(frames, 10.0)`` ended in numpy's TypeError; 10.0 output frames are refused by name."""
    from solver.interpolate import GuideFrames, resample

    n = np.linspace(0.0, 1.0, 3)
    frames = GuideFrames(n, np.ones((3, 4), complex), np.zeros((3, 5)), np.ones((3, 4)), {})
    assert resample(frames, 10).z.shape == (10, 4) and resample(frames, np.int64(4)).z.shape == (4, 4)
    for bad in (10.0, 1, True, "10"):
        with pytest.raises(ValueError, match=r"n_out must be an integer >= 2 \(output frames\), got "):
            resample(frames, bad)
