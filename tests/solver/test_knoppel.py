"""Knöppel energy, its real form, the eigen-solves and the per-frame baseline (supplement §6)."""

from __future__ import annotations

import numpy as np
import pytest
from _procedural import cylinder, grid, plane_wave

from solver.knoppel import (
    knoppel_baseline_phase,
    knoppel_energy,
    knoppel_hermitian,
    park_miller_start,
    real_form,
    round_phase_global,
    round_phase_local,
    smallest_eigvec_hermitian,
)


@pytest.fixture(scope="module")
def mesh():
    return grid(9, jitter=0.3)


def test_energy_matches_definition_and_fd(mesh):
    rng = np.random.default_rng(3)
    omega = rng.normal(size=mesh.nE) * 2
    amp = rng.uniform(0.5, 2, mesh.nV)
    z = rng.normal(size=mesh.nV) + 1j * rng.normal(size=mesh.nV)
    H = knoppel_hermitian(mesh, omega, amp)
    assert abs(H - H.conj().T).max() < 1e-15
    i, j = mesh.E.T
    direct = np.sum(0.5 * mesh.edge_area * np.abs(amp[j] * z[i] * np.exp(1j * omega) - amp[i] * z[j]) ** 2)
    assert knoppel_energy(H, z) == pytest.approx(direct, rel=1e-13)
    S = real_form(H)
    x = np.stack([z.real, z.imag], axis=1).ravel()
    assert x @ (S @ x) == pytest.approx(direct, rel=1e-13)
    # gradient 2 S x and Hessian 2 S against central differences
    g = 2 * S @ x
    h = 1e-6
    for k in rng.choice(x.size, 12, replace=False):
        e = np.zeros_like(x)
        e[k] = h
        fd = ((x + e) @ S @ (x + e) - (x - e) @ S @ (x - e)) / (2 * h)
        assert fd == pytest.approx(g[k], rel=1e-7, abs=1e-9)
        fdg = (2 * S @ (x + e) - 2 * S @ (x - e)) / (2 * h)
        assert np.allclose(fdg, 2 * S[:, k].toarray().ravel(), atol=1e-8)


def test_park_miller_sequence():
    v = park_miller_start(5)
    states = np.array([16807, 282475249, 1622650073, 984943658, 1144108930])
    assert np.array_equal(v, states / (2**31 - 1) - 0.5)
    assert park_miller_start(3000).shape == (3000,)
    assert np.array_equal(park_miller_start(3000)[:5], v)


def test_smallest_eigvec_matches_dense(mesh):
    rng = np.random.default_rng(5)
    omega = rng.normal(size=mesh.nE)
    H = knoppel_hermitian(mesh, omega, np.ones(mesh.nV))
    m = mesh.vertex_area
    lam, q = smallest_eigvec_hermitian(H, m)
    Hd = H.toarray()
    Minv = np.diag(1 / np.sqrt(m))
    w, U = np.linalg.eigh(Minv @ Hd @ Minv)
    assert lam == pytest.approx(w[0], rel=1e-9)
    u = Minv @ U[:, 0]
    c = np.vdot(u * m, q)  # q = c u up to round-off
    assert np.abs(q - c * u).max() < 1e-7 and abs(abs(c) - 1) < 1e-9


def test_global_rounding_recovers_plane_wave_and_conventions():
    m = grid(14, jitter=0.25)
    omega, z = plane_wave(m, [5.0, -3.0, 0.0], amp=0.2)
    zr = round_phase_global(m, omega, np.abs(z), phase_convention="authors")
    q = zr / z
    assert np.abs(q / q[0] - 1).max() < 1e-8 and np.allclose(np.abs(zr), 0.2)
    za = round_phase_global(m, omega, np.abs(z), reference=z)  # aligned with the reference
    assert np.abs(za - z).max() < 1e-8
    with pytest.raises(ValueError, match="phase_convention"):
        round_phase_global(m, omega, np.abs(z), phase_convention="x")
    zero = round_phase_global(m, omega, np.zeros(m.nV))  # no wrinkles: z = 0 whatever the phase
    assert zero.shape == (m.nV,) and zero.dtype == np.complex128 and not zero.any()


def test_global_rounding_zero_amplitude_and_pieces():
    m = grid(14)
    omega, z = plane_wave(m, [5.0, 1.0, 0.0])
    x = m.V[:, 0]
    amp = np.where((x < 0.6) | (x > 1.4), 1.0, 0.0)  # two separate strips
    zr = round_phase_global(m, omega, amp)
    assert (zr[amp == 0] == 0).all()
    for piece in (x < 0.6, x > 1.4):
        q = zr[piece] / z[piece]
        assert np.abs(q / q[0] - 1).max() < 1e-8


def test_local_rounding_keeps_fixed_and_fits_compatible_field():
    m = grid(14, jitter=0.25)
    omega, z = plane_wave(m, [4.0, 2.0, 0.0], amp=0.3)
    fixed = m.V[:, 0] > 1.0
    start = np.where(fixed, z, 0)
    zl = round_phase_local(m, omega, np.abs(z), start, fixed)
    assert np.array_equal(zl[fixed], z[fixed])
    assert np.abs(zl - z).max() < 1e-8  # exact field is the minimiser: the free part recovers it
    with pytest.raises(ValueError, match="at least one fixed vertex"):
        round_phase_local(m, omega, np.abs(z), z, np.zeros(m.nV, bool))


def test_knoppel_baseline_plane_wave():
    m = grid(12, jitter=0.2)
    omega, z = plane_wave(m, [3.0, 4.0, 0.0])
    zb = knoppel_baseline_phase(m, omega)
    assert np.allclose(np.abs(zb), 1)
    q = zb / z
    assert np.abs(q / q[0] - 1).max() < 1e-7
    c = cylinder()
    zc = knoppel_baseline_phase(c, np.zeros(c.nE))
    assert np.abs(zc / zc[0] - 1).max() < 1e-7  # constant field for omega = 0
