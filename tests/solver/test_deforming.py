"""CWF on a deforming base mesh (solver side, no bpy): per-frame energy, transport, invariance."""

from __future__ import annotations

import numpy as np
import pytest

from solver.deforming import (
    check_positions,
    corner_vectors_frames,
    frame_areas,
    interpolate_omega_frames,
    lerp_in_time,
    transport_corner_vectors,
)
from solver.design import plane_wave_keyframe
from solver.editing import Region, edit_keyframe
from solver.energy import CWFEnergy, to_complex
from solver.geodesic_path import interpolate_omega
from solver.interpolate import interpolate, prepare
from solver.upsample import Upsampler
from tests._fd import assert_gradient_and_hessian
from tests._procedural import grid


def _rotation(seed: int) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def bend(V: np.ndarray, angle: float, size: float = 2.0) -> np.ndarray:
    """Roll the plane z=0 onto a cylinder about an axis parallel to y (isometric), total ``angle``."""
    if angle == 0:
        return V.copy()
    R = size / angle
    th = (V[:, 0] - size / 2) / R
    return np.c_[size / 2 + (R + V[:, 2]) * np.sin(th), V[:, 1], R - (R + V[:, 2]) * np.cos(th) + 0.0]


@pytest.fixture(scope="module")
def keys():
    mesh = grid(n=12, size=2.0, jitter=0.1)
    key0 = plane_wave_keyframe(mesh, np.array([1.0, 0.0, 0.0]), wavelength=1.25, amplitude=0.05)
    key1 = edit_keyframe(mesh, key0, [Region(select_all=True, rotate_deg=90.0)]).key
    return mesh, key0, key1


# --------------------------------------------------------------------------- energy, per frame
def _per_frame_energy(seed: int = 1) -> CWFEnergy:
    rng = np.random.default_rng(seed)
    m = grid(n=6, jitter=0.15)
    M = 4
    return CWFEnergy(
        m.E,
        rng.normal(size=(M, m.nE)),
        rng.uniform(0.5, 2.0, (M + 1, m.nV)),
        rng.uniform(0.5, 2.0, (M, m.nV)) * m.vertex_area,
        rng.uniform(0.5, 2.0, (M, m.nE)) * m.edge_area,
        np.exp(1j * rng.normal(size=m.nV)),
        np.exp(1j * rng.normal(size=m.nV)),
        1.0 / (M + 1),
        lam_u=7.0,
        lam_c=5.0,
    )


def test_per_frame_energy_gradient_and_hessian_match_finite_differences() -> None:
    assert_gradient_and_hessian(_per_frame_energy())


def test_per_frame_energy_terms_use_each_frames_weights() -> None:
    en = _per_frame_energy()
    rng = np.random.default_rng(3)
    X = to_complex(rng.normal(size=en.n_unknowns), en.nV)
    t = en.terms(X)
    Xf = np.concatenate([en.x0[None], X, en.x1[None]])
    kin = [0.5 * np.sum(en.kappa[n] / en.dt * np.abs(Xf[n + 1] - Xf[n]) ** 2) for n in range(en.M + 1)]
    unit = [np.sum(en.lam_u * en.dt * en.vert_area[n] * (np.abs(X[n]) ** 2 - 1) ** 2) for n in range(en.M)]
    i, j = en.E[:, 0], en.E[:, 1]
    comp = [np.sum(0.5 * en.lam_c * en.dt * en.edge_area[n] * np.abs(X[n, i] * np.exp(1j * en.omega[n]) - X[n, j]) ** 2)
            for n in range(en.M)]
    assert np.allclose(t["kinetic"], kin, rtol=1e-13)
    assert np.allclose(t["unit"], unit, rtol=1e-13)
    assert np.allclose(t["compat"], comp, rtol=1e-13)


def test_broadcast_weights_equal_the_static_energy() -> None:
    rng = np.random.default_rng(4)
    m = grid(n=6, jitter=0.15)
    M = 3
    args = (m.E, rng.normal(size=(M, m.nE)))
    kappa = rng.uniform(0.5, 2.0, m.nV)
    rest = (np.exp(1j * rng.normal(size=m.nV)), np.exp(1j * rng.normal(size=m.nV)), 0.25)
    a = CWFEnergy(*args, kappa, m.vertex_area, m.edge_area, *rest)
    b = CWFEnergy(*args, np.tile(kappa, (M + 1, 1)), np.tile(m.vertex_area, (M, 1)), np.tile(m.edge_area, (M, 1)), *rest)
    x = rng.normal(size=a.n_unknowns)
    fa, ga = a.value_and_gradient(x)
    fb, gb = b.value_and_gradient(x)
    assert abs(fa - fb) <= 1e-12 * abs(fa) and np.abs(ga - gb).max() < 1e-12
    X = to_complex(x, m.nV)
    assert np.abs((a.hessian(X) - b.hessian(X)).toarray()).max() < 1e-12


def test_energy_rejects_wrong_weight_shapes() -> None:
    m = grid(n=4)
    with pytest.raises(ValueError, match="edge_area has shape"):
        CWFEnergy(m.E, np.zeros((2, m.nE)), np.ones(m.nV), m.vertex_area, np.ones((3, m.nE)),
                  np.ones(m.nV, complex), np.ones(m.nV, complex), 1 / 3)


# --------------------------------------------------------------------------- transport, omega(t)
def test_covector_transport_keeps_edge_values_and_is_the_per_frame_corner_vector(keys) -> None:
    mesh, key0, _ = keys
    u = mesh.corner_vectors(key0.omega)
    stretch = mesh.V * np.array([2.0, 1.0, 1.0])
    bent = bend(mesh.V, 1.2)
    for Vt in (stretch, bent):
        ut = transport_corner_vectors(mesh, mesh.V, Vt, u, "covector")
        assert np.abs(ut - corner_vectors_frames(mesh, Vt[None], key0.omega)[0]).max() < 1e-10
        oij, _ = mesh.corner_edge_omega(key0.omega)
        e1 = np.roll(Vt[mesh.F], -1, axis=1) - Vt[mesh.F]
        assert np.abs(np.einsum("fcd,fcd->fc", ut, e1) - oij).max() < 1e-10  # edge values unchanged
    # stretching x by 2 halves the wave number along x (crests move with the cloth) ...
    ut = transport_corner_vectors(mesh, mesh.V, stretch, u, "covector")
    assert np.allclose(ut[..., 0], u[..., 0] / 2.0, atol=1e-10)
    # ... while pushing u as a vector would double it; both agree on a rigid motion
    uv = transport_corner_vectors(mesh, mesh.V, stretch, u, "vector")
    assert np.allclose(uv[..., 0], u[..., 0] * 2.0, atol=1e-10)
    R = _rotation(3)
    Vr = mesh.V @ R.T + 1.0
    assert np.abs(transport_corner_vectors(mesh, mesh.V, Vr, u, "covector")
                  - transport_corner_vectors(mesh, mesh.V, Vr, u, "vector")).max() < 1e-10


def test_interpolated_omega_static_equivalence_and_exact_keyframes(keys) -> None:
    mesh, key0, key1 = keys
    prob = prepare(mesh, key0, key1, 9)
    t = np.linspace(0.0, 1.0, 9)
    P = np.broadcast_to(mesh.V, (9, mesh.nV, 3))
    a = interpolate_omega(mesh, prob.ends.o0, prob.ends.o1, prob.ends.a0, prob.ends.a1, t)
    b = interpolate_omega_frames(mesh, P, prob.ends.o0, prob.ends.o1, prob.ends.a0, prob.ends.a1, t)
    assert np.abs(a - b).max() < 1e-12
    Pb = np.stack([bend(mesh.V, 1.5 * s) for s in t])
    c = interpolate_omega_frames(mesh, Pb, prob.ends.o0, prob.ends.o1, prob.ends.a0, prob.ends.a1, t)
    assert np.abs(c[0] - prob.ends.o0).max() < 1e-10 and np.abs(c[-1] - prob.ends.o1).max() < 1e-10
    assert np.abs(c[4] - a[4]).max() > 1e-4  # the middle frames do depend on the geometry


def test_frame_areas_and_lerp() -> None:
    m = grid(n=5, jitter=0.1)
    P = np.stack([m.V, 2.0 * m.V])
    va, ea = frame_areas(m, P)
    assert np.allclose(va[0], m.vertex_area) and np.allclose(ea[1], 4.0 * m.edge_area)
    ts = np.array([0.0, 1.0])
    Q = lerp_in_time(ts, P, np.array([0.0, 0.25, 1.0]))
    assert np.array_equal(Q[0], P[0]) and np.array_equal(Q[2], P[1]) and np.allclose(Q[1], 1.25 * m.V)


# --------------------------------------------------------------------------- the solve
def test_rigid_motion_of_the_base_gives_the_static_result_moved_rigidly(keys) -> None:
    """Per-frame rotations and translations, with the coarse-to-fine levels (31 frames)."""
    mesh, key0, key1 = keys
    N = 31
    static = interpolate(mesh, key0, key1, N)
    Rs = [_rotation(i) for i in range(N)]
    bs = np.random.default_rng(7).normal(size=(N, 3)) * 3.0
    P = np.stack([mesh.V @ Rs[n].T + bs[n] for n in range(N)])
    moving = interpolate(mesh, key0, key1, N, positions=P)
    levels = [lv["frames"] for lv in moving.info["levels"]]
    assert moving.info["deforming"] and len(levels) >= 2 and levels[-1] == N  # coarse-to-fine ran
    assert np.abs(moving.z - static.z).max() < 1e-9
    assert np.abs(moving.omega - static.omega).max() < 1e-9
    up = Upsampler(mesh.V, mesh.F, 2)
    for n in (0, 11, N - 1):
        fs = up.frame(static.omega[n], static.z[n])
        fm = up.frame(moving.omega[n], moving.z[n], V=P[n])
        assert np.abs(fm.displaced(1.0) - (fs.displaced(1.0) @ Rs[n].T + bs[n])).max() < 1e-6
        assert np.abs(fm.normals - fs.normals @ Rs[n].T).max() < 1e-9


def test_bending_base_solves_and_differs_from_static(keys) -> None:
    mesh, key0, key1 = keys
    N = 11
    t = np.linspace(0.0, 1.0, N)
    P = np.stack([bend(mesh.V, 1.5 * s) for s in t])
    gf = interpolate(mesh, key0, key1, N, positions=P)
    static = interpolate(mesh, key0, key1, N)
    assert gf.info["converged"]
    assert np.abs(gf.omega[0] - key0.omega).max() < 1e-9 and np.abs(gf.omega[-1] - key1.omega).max() < 1e-9
    assert np.abs(gf.z[0] - key0.z).max() < 1e-15 and np.abs(gf.z[-1] - key1.z).max() < 1e-15
    assert np.abs(gf.z - static.z).max() > 1e-7  # the geometry enters the energy
    up = Upsampler(mesh.V, mesh.F, 1)
    for n in range(N):
        fr = up.frame(gf.omega[n], gf.z[n], V=P[n])
        off = fr.displaced(1.0) - fr.positions
        # the offset is along that frame's fine normals
        tang = off - np.sum(off * fr.normals, axis=1, keepdims=True) * fr.normals
        assert np.abs(tang).max() < 1e-12


# --------------------------------------------------------------------------- bad input
def test_bad_positions_are_refused_with_the_frame(keys) -> None:
    mesh, key0, key1 = keys
    P = np.stack([mesh.V] * 5)
    with pytest.raises(ValueError, match="shape"):
        interpolate(mesh, key0, key1, 5, positions=P[:, :-1])
    with pytest.raises(ValueError, match="4 frames, expected one per guide frame"):
        interpolate(mesh, key0, key1, 5, positions=P[:4])
    bad = P.copy()
    bad[2, 3, 0] = np.nan
    with pytest.raises(ValueError, match="frame 2"):
        interpolate(mesh, key0, key1, 5, positions=bad)
    flat = P.copy()
    flat[3, :, 1] = 0.0  # frame 3 squashed onto a line
    with pytest.raises(ValueError, match="frame 3 .* degenerate"):
        check_positions(mesh, flat)
    with pytest.raises(ValueError, match="Knoppel"):
        interpolate(mesh, key0, key1, 5, positions=P, method="knoppel")
