"""solver.interpolate.diagnostics: face singularity indices and per-frame energy terms."""

from __future__ import annotations

import numpy as np

from solver.interpolate import frame_diagnostics, interpolate, prepare, singularity_count
from tests._procedural import grid, rotated_wave_grid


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


def test_frame_diagnostics_sum_to_the_energy() -> None:
    mesh, key0, key1 = rotated_wave_grid(12, wavelength=0.8)
    out = interpolate(mesh, key0, key1, 5)
    d = out.info["diagnostics"]
    assert d["kinetic"].shape == (4,) and d["unit"].shape == (3,) and d["singularities"].shape == (5,)
    total = d["kinetic"].sum() + d["unit"].sum() + d["compat"].sum()
    assert abs(total - out.info["energy"]) <= 1e-9 * out.info["energy"]
    prob = prepare(mesh, key0, key1, 5)
    again = frame_diagnostics(prob, out.z / prob.amp)
    np.testing.assert_allclose(again["z_step"], np.linalg.norm(np.diff(out.z, axis=0), axis=1))
