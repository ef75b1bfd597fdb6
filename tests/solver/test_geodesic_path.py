"""``solver.geodesic_path``: the closed-form parts of the CWF geodesic (supplement §1.3): the keyframe
1-form made compatible with its phases, the interpolated 1-form (eqs. 41-46) on plane waves, the
kinetic weights and their normalisation, the vertex classes of a local edit, the initial guess.

(The energy at the initial guess on the authors' examples is in ``test_authors_examples.py``.)"""

from __future__ import annotations

import numpy as np
import pytest
from _procedural import grid, plane_wave

from solver.geodesic_path import (
    adjust_omega,
    initial_guess,
    interpolate_omega,
    kinetic_weights,
    vertex_classes,
    vertex_f,
)


def _rot(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


def test_adjusted_omega_is_the_compatible_form_nearest_to_omega():
    m = grid(8, jitter=0.3)
    omega, z = plane_wave(m, np.array([9.0, 4.0, 0.0]))
    noise = np.random.default_rng(0).uniform(-1.0, 1.0, m.nE)
    hat, delta = adjust_omega(m.E, omega + noise, z)
    np.testing.assert_allclose(hat, omega, atol=1e-12)  # the exact wave is the nearest compatible form
    np.testing.assert_allclose(delta, noise, atol=1e-12)
    th = np.angle(z)
    k = (hat - (th[m.E[:, 1]] - th[m.E[:, 0]])) / (2 * np.pi)
    np.testing.assert_allclose(k, np.round(k), atol=1e-12)  # compatible: differences of arg z plus 2 pi k
    _, far = adjust_omega(m.E, omega + 3.0, z)
    assert np.abs(far).max() <= np.pi + 1e-12  # delta stays in [-pi, pi]


def test_interpolated_omega_keeps_the_keyframes_and_turns_a_plane_wave_at_constant_length():
    """Two plane waves of one wavelength 90 degrees apart on a flat grid: the corner vectors turn
    about the normal at constant length (equal amplitudes), so omega(t) is the plane wave turned by
    90 t degrees, exactly."""
    m = grid(7, jitter=0.3)
    k0 = np.array([6.0, 0.0, 0.0])
    omega0, _ = plane_wave(m, k0)
    omega1, _ = plane_wave(m, _rot(90) @ k0)
    amp = np.full(m.nV, 0.1)
    t = np.array([0.0, 0.25, 0.5, 1.0])
    out = interpolate_omega(m, omega0, omega1, amp, amp, t)
    assert out.shape == (4, m.nE)
    np.testing.assert_allclose(out[0], omega0, atol=1e-12)
    np.testing.assert_allclose(out[-1], omega1, atol=1e-12)
    for i, tt in enumerate(t):
        np.testing.assert_allclose(out[i], plane_wave(m, _rot(90 * tt) @ k0)[0], atol=1e-10)


def test_interpolated_length_follows_the_amplitudes():
    """Same direction, wavelengths differing by 2x: ``|u(t)|^2 = ((1-t) a0 |u0|^2 + t a1 |u1|^2) /
    ((1-t) a0 + t a1)`` (supplement eq. 44), not the linear blend of the lengths; with a zero
    amplitude the squared lengths blend linearly."""
    m = grid(6)
    k = np.array([4.0, 0.0, 0.0])
    omega0, _ = plane_wave(m, k)
    a0, a1 = np.full(m.nV, 1.0), np.full(m.nV, 3.0)
    t = 0.5
    out = interpolate_omega(m, omega0, 2 * omega0, a0, a1, np.array([t]))[0]
    s = np.sqrt(((1 - t) * 1 * 1 + t * 3 * 4) / ((1 - t) * 1 + t * 3))  # |u|/|k| at t
    np.testing.assert_allclose(out, s * omega0, atol=1e-12)
    assert not np.allclose(out, 1.5 * omega0)
    zero = interpolate_omega(m, omega0, 2 * omega0, np.zeros(m.nV), a1, np.array([t]))[0]
    np.testing.assert_allclose(zero, np.sqrt(0.5 + 0.5 * 4) * omega0, atol=1e-12)


def test_vertex_f_of_a_plane_wave_is_amplitude_times_frequency_squared():
    m = grid(6, jitter=0.2)
    k = np.array([3.0, -2.0, 0.0])
    omega, _ = plane_wave(m, k)
    amp = np.linspace(0.5, 1.5, m.nV)
    np.testing.assert_allclose(vertex_f(m, omega, amp), amp * (k @ k), rtol=1e-12)


def test_kinetic_weights_normalisation_global_and_local():
    m = grid(6, jitter=0.2)
    A = m.vertex_area
    c = 2.0
    f = np.full(m.nV, c)
    # global: g = c^2, g_ave = c^2 sum(A) / (2 sum(A)) (the authors count the area twice): kappa = 2 A
    np.testing.assert_allclose(kinetic_weights(m, f, f, 5), 2 * A, rtol=1e-12)
    w = np.linspace(1.0, 2.0, m.nV)
    np.testing.assert_allclose(kinetic_weights(m, f, f, 5, distance_weight=w), w * 2 * A, rtol=1e-12)
    # local: g_ave over the vertices that are not unselected, counted once: kappa = A
    flag = np.zeros(m.nF, dtype=np.int64)
    flag[:10] = 1
    np.testing.assert_allclose(kinetic_weights(m, f, f, 5, face_flag=flag), A, rtol=1e-12)
    # f linear in time: g_ave is the mean over the guide frames of (f^n)^2, area-weighted
    f1 = np.full(m.nV, 3.0)
    gbar = np.mean(np.linspace(2.0, 3.0, 4) ** 2) / 2
    np.testing.assert_allclose(kinetic_weights(m, f, f1, 4), A * 0.5 * (4 + 9) / gbar, rtol=1e-12)
    with pytest.raises(ValueError, match="zero amplitude or zero frequency everywhere"):
        kinetic_weights(m, np.zeros(m.nV), np.zeros(m.nV), 5)


def test_vertex_classes_of_a_local_edit():
    """Selected: on a selected face; else unselected: on a face of neither kind; else interface."""
    m = grid(5)
    flag = np.zeros(m.nF, dtype=np.int64)
    flag[[0, 1]] = 1
    flag[[2, 3, m.nF // 2, m.nF // 2 + 1]] = -1
    cls = vertex_classes(m, flag)
    for v in range(m.nV):
        on = flag[(m.F == v).any(axis=1)]
        want = "selected" if (on == 1).any() else "unselected" if (on == 0).any() else "interface"
        assert [k for k in ("selected", "unselected", "interface") if cls[k][v]] == [want], v
    assert cls["interface"].any() and cls["selected"].sum() == len(np.unique(m.F[[0, 1]]))


def test_initial_guess_is_the_linear_blend_not_renormalised():
    x0 = np.exp(1j * np.array([0.0, 1.0, 2.0]))
    x1 = -x0
    t = np.array([0.0, 0.5, 1.0])
    X = initial_guess(x0, x1, t)
    assert X.shape == (3, 3)
    np.testing.assert_array_equal(X[0], x0)
    np.testing.assert_array_equal(X[2], x1)
    np.testing.assert_allclose(X[1], 0.0, atol=1e-16)  # opposite phases meet at zero: the authors' vortices
