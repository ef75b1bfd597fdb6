"""Editing (the authors' editing tools): region selection, raw edit, interface blends, edited keyframe phase."""

from __future__ import annotations

import numpy as np
import pytest
from _procedural import compat_residual, grid, plane_wave

from solver.editing import (
    Region,
    edit_keyframe,
    interface_amp_hessian,
    interface_omega_hessian,
    resolve_patch,
)
from solver.io import load_example
from solver.keyframe import Keyframe


def _rot(deg):
    c, s = np.cos(np.deg2rad(deg)), np.sin(np.deg2rad(deg))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


@pytest.fixture(scope="module")
def wave():
    m = grid(16, jitter=0.2)
    k = np.array([7.0, 2.0, 0.0])
    omega, z = plane_wave(m, k, amp=0.05)
    return m, k, Keyframe.from_z(omega, z)


def test_global_rotation_of_plane_wave_is_exact(wave):
    m, k, key = wave
    r = edit_keyframe(m, key, Region(select_all=True, rotate_deg=90.0))
    assert r.is_global and (r.face_flag == 0).all()
    k2 = _rot(90) @ k
    omega_expected = (m.V[m.E[:, 1]] - m.V[m.E[:, 0]]) @ k2
    assert np.abs(r.key.omega - omega_expected).max() < 1e-12
    assert np.abs(np.abs(r.key.z) - 0.05).max() < 1e-15
    assert compat_residual(m, r.key.omega, r.key.z).max() < 1e-9 * 0.05 * 1e3
    # "align": the edited phase is aligned with the first keyframe's (max of Re <z0, zN>_A)
    A = m.vertex_area
    u0, u1 = key.unit_z, r.key.unit_z
    best = np.real(np.sum(A * np.conj(u0) * u1))
    for phi in (-0.05, 0.05):
        assert best >= np.real(np.sum(A * np.conj(u0) * u1 * np.exp(1j * phi)))
    # "authors" gives the same field up to a global phase
    ra = edit_keyframe(m, key, Region(select_all=True, rotate_deg=90.0), phase_convention="authors")
    q = ra.key.z / r.key.z
    assert np.abs(q / q[0] - 1).max() < 1e-8


def test_enlarge_coupling_and_amp_scale(wave):
    m, k, key = wave
    r = edit_keyframe(m, key, Region(select_all=True, freq_scale=2.0, couple_amp_freq=True))
    assert np.abs(r.key.omega - 2 * key.omega).max() < 1e-12
    assert np.allclose(r.key.amp, key.amp / 2) and np.allclose(np.abs(r.key.z), key.amp / 2)
    r = edit_keyframe(m, key, Region(select_all=True, amp_scale=0.3))
    assert np.abs(r.key.omega - key.omega).max() < 1e-12 and np.allclose(r.key.amp, 0.3 * key.amp)


def test_local_region_sets_and_fixed_part(wave):
    m, k, key = wave
    reg = Region(face_id=230, radius=3, dilation=5, rotate_deg=90.0)
    r = edit_keyframe(m, key, reg)
    ff = r.face_flag
    assert ff.dtype == np.int8 and not r.is_global
    assert (ff == 1).sum() > 10 and (ff == -1).sum() > 10
    # the three vertex classes partition the mesh, edges likewise
    assert np.array_equal(r.selected_vertices ^ r.interface_vertices ^ r.unselected_vertices, np.ones(m.nV, bool))
    assert np.array_equal(r.selected_edges ^ r.interface_edges ^ r.unselected_edges, np.ones(m.nE, bool))
    # far from the edit nothing changes: z (amplitude included) and omega
    assert np.array_equal(r.key.z[r.unselected_vertices], key.z[r.unselected_vertices])
    assert np.array_equal(r.key.omega[r.unselected_edges], key.omega[r.unselected_edges])
    # inside, the raw edit is the rotated plane wave exactly (edges with both ends edited)
    inner = r.selected_edges & (r.strength[m.E] > 0).all(axis=1)
    exp = (m.V[m.E[:, 1]] - m.V[m.E[:, 0]]) @ (_rot(90) @ k)
    assert np.abs(r.raw_omega[inner] - exp[inner]).max() < 1e-12
    assert np.abs(r.key.omega[r.selected_edges] - r.raw_omega[r.selected_edges]).max() == 0
    assert np.allclose(np.abs(r.key.z), r.key.amp)
    # the local eigenproblem follows the rotated wave, not the old one (a rotated patch inside a
    # fixed surrounding cannot be exactly compatible: it needs singularities at the interface)
    sel = r.selected_edges
    fit_new = compat_residual(m, r.key.omega, r.key.z)[sel].mean()
    fit_old = compat_residual(m, key.omega, r.key.z)[sel].mean()
    assert fit_new < 0.6 * fit_old  # measured 0.47 on this grid


def test_interface_solves_are_minimisers(wave):
    """FD check of the two interface-blend quadratic energies: gradient zero on the free set at the
    solution, and Hessian-vector products equal finite differences of the gradient."""
    m, k, key = wave
    reg = 1e-3
    r = edit_keyframe(m, key, Region(face_id=230, radius=3, dilation=5, rotate_deg=60.0), reg=reg)
    iface_f = r.face_flag == -1
    d1 = m.d1[np.flatnonzero(iface_f)]
    verts = np.unique(m.F[iface_f])
    G = m.d0.T.tocsr()[verts] @ np.diag(m.cotan_weights)
    free = r.interface_edges

    def e_omega(w):
        return 0.5 * np.sum((d1 @ w) ** 2) + 0.5 * np.sum((G @ w) ** 2) + 0.5 * reg * np.sum((w - key.omega)[free] ** 2)

    H = interface_omega_hessian(m, iface_f).toarray() + reg * np.diag(free.astype(float))
    w = r.key.omega
    h = 1e-6
    rng = np.random.default_rng(0)
    grad_fd = np.array([(e_omega(w + h * ei) - e_omega(w - h * ei)) / (2 * h) for ei in np.eye(m.nE)[free][:40]])
    assert np.abs(grad_fd).max() < 1e-6
    g_exact = H @ w - reg * np.where(free, key.omega, 0)
    assert np.abs(g_exact[free]).max() < 1e-9
    x = rng.normal(size=m.nE)
    fd = np.array([(e_omega(x + h * ei) - e_omega(x - h * ei)) / (2 * h) for ei in np.eye(m.nE)[:60]])
    assert np.allclose(fd, (H @ x - reg * np.where(free, key.omega, 0))[:60], atol=1e-5, rtol=1e-6)

    curl = m.d1 @ w
    L = m.cotmatrix.toarray()
    afree = r.interface_vertices
    assert afree.any()

    def e_amp(a):
        cf = np.where(iface_f, curl**2, 0.0)
        t = np.sum(cf[:, None] * a[m.F] ** 2 / 6.0 * 0.5)
        return 0.5 * a @ (-L) @ a + 0.5 * reg * np.sum((a - key.amp)[afree] ** 2) + t

    Ha = interface_amp_hessian(m, iface_f, w).toarray()
    a = r.key.amp
    ga = Ha @ a + reg * np.where(afree, a - key.amp, 0)
    assert np.abs(ga[afree]).max() < 1e-12
    for ei in np.eye(m.nV)[afree]:
        assert abs((e_amp(a + h * ei) - e_amp(a - h * ei)) / (2 * h)) < 1e-7
    y = rng.normal(size=m.nV)
    fd = np.array([(e_amp(y + h * ei) - e_amp(y - h * ei)) / (2 * h) for ei in np.eye(m.nV)[:50]])
    assert np.allclose(fd, (Ha @ y + reg * np.where(afree, y - key.amp, 0))[:50], atol=1e-6)


def test_weights_and_face_mask_patches(wave):
    m, k, key = wave
    x = m.V[:, 0]
    w = np.clip((1.2 - x) / 0.4, 0, 1)  # 1 for x < 0.8, falloff to 0 at x = 1.2
    sel, iface, s = resolve_patch(m, Region(weights=w, dilation=1))
    assert sel.any() and iface.any() and not (sel & iface).any()
    assert (w[m.F[sel]] >= 1 - 1e-6).all()
    assert (s == np.where(w >= 1 - 1e-6, 1, w)).all()
    r = edit_keyframe(m, key, Region(weights=w, rotate_deg=90.0, dilation=1))
    assert np.isfinite(r.key.z).all() and (r.face_flag[iface] == -1).all() and (r.face_flag[sel] == 1).all()
    assert np.array_equal(r.key.z[r.unselected_vertices], key.z[r.unselected_vertices])
    mask = np.zeros(m.nF, dtype=bool)
    mask[[100, 101]] = True
    sel, iface, s = resolve_patch(m, Region(faces=mask, radius=1, dilation=2))
    assert sel[[100, 101]].all() and sel.sum() > 2 and iface.sum() > sel.sum()
    r = edit_keyframe(m, key, Region(faces=mask, radius=1, dilation=2, amp_scale=2.0))
    assert np.allclose(r.key.amp[r.selected_vertices], 2 * key.amp[r.selected_vertices])
    assert np.allclose(r.key.amp[r.unselected_vertices], key.amp[r.unselected_vertices])


def test_weight_strength_scales_rotation():
    m = grid(12)
    k = np.array([6.0, 0.0, 0.0])
    omega, z = plane_wave(m, k)
    key = Keyframe.from_z(omega, z)
    r = edit_keyframe(m, key, Region(weights=np.full(m.nV, 0.5), rotate_deg=90.0))
    exp = (m.V[m.E[:, 1]] - m.V[m.E[:, 0]]) @ (_rot(45) @ k)
    assert np.abs(r.raw_omega - exp).max() < 1e-12
    r = edit_keyframe(m, key, Region(weights=np.full(m.nV, 0.5), freq_scale=4.0, amp_scale=9.0))
    assert np.abs(r.raw_omega - 2 * omega).max() < 1e-12 and np.allclose(r.raw_amp, 3.0)


def test_several_regions_and_overlap(wave):
    m, k, key = wave
    a = Region(face_id=40, radius=2, dilation=1, rotate_deg=30)
    b = Region(face_id=400, radius=2, dilation=1, freq_scale=1.5)
    r = edit_keyframe(m, key, [a, b])
    assert r.selected_vertices[m.F[40]].all() and r.selected_vertices[m.F[400]].all()
    assert np.isfinite(r.key.z).all()
    with pytest.raises(ValueError, match="regions 0 and 1 overlap"):
        edit_keyframe(m, key, [a, Region(face_id=41, radius=1, rotate_deg=10)])
    with pytest.raises(ValueError, match="global .select_all. region must be the only region"):
        edit_keyframe(m, key, [a, Region(select_all=True)])


def test_bad_input(wave):
    m, k, key = wave
    with pytest.raises(ValueError, match="at least one Region"):
        edit_keyframe(m, key, [])
    with pytest.raises(ValueError, match="painted weights are all zero: empty region"):
        edit_keyframe(m, key, Region(weights=np.zeros(m.nV), rotate_deg=10))
    with pytest.raises(ValueError, match="face mask selects no faces: empty region"):
        edit_keyframe(m, key, Region(faces=np.zeros(m.nF, bool)))
    with pytest.raises(ValueError, match=f"face_id {m.nF} out of range"):
        edit_keyframe(m, key, Region(face_id=m.nF))
    with pytest.raises(ValueError, match="weights must have shape"):
        edit_keyframe(m, key, Region(weights=np.ones(3)))
    w = np.ones(m.nV)
    w[5] = np.nan
    with pytest.raises(ValueError, match="NaN/inf values .first: vertex 5"):
        edit_keyframe(m, key, Region(weights=w))
    with pytest.raises(ValueError, match="exactly one of face_id, faces or weights"):
        edit_keyframe(m, key, Region(face_id=1, weights=np.ones(m.nV)))
    with pytest.raises(ValueError, match="radius must be an integer >= 0"):
        edit_keyframe(m, key, Region(face_id=1, radius=-1))
    with pytest.raises(ValueError, match="freq_scale must be > 0"):
        edit_keyframe(m, key, Region(select_all=True, freq_scale=0))
    with pytest.raises(ValueError, match="rotate_deg must be finite"):
        edit_keyframe(m, key, Region(select_all=True, rotate_deg=np.nan))
    small = Keyframe(key.omega[:-1], key.amp, key.z)
    with pytest.raises(ValueError, match="omega has .* values but the mesh has .* edges"):
        edit_keyframe(m, small, Region(select_all=True))


def test_bunny_local_rotation(shared_dir):
    ex = load_example(shared_dir / "data" / "bunny_localRotation")
    m, key = ex.mesh, ex.key
    r = edit_keyframe(m, key, ex.regions, phase_convention="authors")
    ff = r.face_flag
    assert ((ff == 1).sum(), (ff == -1).sum()) == (88, 79)
    assert (r.selected_vertices.sum(), r.interface_vertices.sum(), r.unselected_vertices.sum()) == (59, 5, 438)
    assert r.mixed_edges_outside_interface == 0
    k1 = r.key
    assert np.isfinite(k1.z).all() and np.isfinite(k1.omega).all() and np.isfinite(k1.amp).all()
    assert np.abs(np.abs(k1.z) - k1.amp).max() < 1e-15
    assert np.array_equal(k1.z[r.unselected_vertices], key.z[r.unselected_vertices])
    assert np.array_equal(k1.omega[r.unselected_edges], key.omega[r.unselected_edges])
    sel = r.selected_edges
    fit_new = compat_residual(m, k1.omega, k1.z)[sel].mean()
    fit_old_omega = compat_residual(m, key.omega, k1.z)[sel].mean()
    fit_first = compat_residual(m, key.omega, key.z)[sel].mean()
    # the new phase follows the rotated 1-form, as well as the first keyframe follows its own
    assert fit_new < 0.5 * fit_old_omega and fit_new <= fit_first


def test_bunny_global_rotation(shared_dir):
    ex = load_example(shared_dir / "data" / "bunny_globalRotation")
    r = edit_keyframe(ex.mesh, ex.key, ex.regions, phase_convention="authors")
    assert r.is_global and (r.face_flag == 0).all()
    assert np.isfinite(r.key.z).all() and np.allclose(np.abs(r.key.z), r.key.amp)
    # the authors' phase (C2) is a fixed global rotation of the aligned one
    ra = edit_keyframe(ex.mesh, ex.key, ex.regions)
    q = ra.key.z / r.key.z
    assert np.abs(q / q[0] - 1).max() < 1e-6
