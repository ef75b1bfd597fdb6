"""``solver.starts.eigen_start``: the fast path's start of a global edit, one compatibility
eigenvector per interior frame, its global phase aligned by the kinetic term and the phase left
against the last keyframe spread linearly in time."""

from __future__ import annotations

import numpy as np
import pytest
from _procedural import grid, plane_wave

from solver.starts import eigen_start


def _inputs(M: int = 3, k=(5.0, 2.0, 0.0)):
    m = grid(9, jitter=0.2)
    omega, z = plane_wave(m, np.array(k))
    kappa = m.vertex_area.copy()
    tile = lambda a: np.tile(a, (M, 1))  # noqa: E731
    return m, tile(omega), tile(m.edge_area), tile(m.vertex_area), kappa, z, np.linspace(0.0, 1.0, M + 2)


def test_a_plane_waves_frames_start_at_its_phase():
    """A compatible 1-form (a plane wave) in every frame: the most compatible unit field is the
    wave's own phase; aligned with x0 it is x0 itself."""
    m, omega, ea, va, kappa, z, times = _inputs()
    X = eigen_start(m, omega, ea, va, kappa, z, z, times)
    assert X.shape == (3, m.nV) and X.dtype == np.complex128
    np.testing.assert_allclose(np.abs(X), 1.0, atol=1e-12)
    np.testing.assert_allclose(X, np.broadcast_to(z, X.shape), atol=1e-6)


@pytest.mark.parametrize("a", [0.9, -2.5])
def test_the_phase_left_against_the_last_keyframe_is_spread_in_time(a):
    m, omega, ea, va, kappa, z, times = _inputs(M=4)
    X = eigen_start(m, omega, ea, va, kappa, z, z * np.exp(1j * a), times)
    want = z[None] * np.exp(1j * a * times[1:-1])[:, None]
    np.testing.assert_allclose(X, want, atol=1e-6)


def test_each_frame_follows_its_own_one_form_and_the_start_is_deterministic():
    m, omega, ea, va, kappa, z, times = _inputs(M=2)
    k2 = np.array([-3.0, 4.0, 0.0])
    omega[1], z2 = plane_wave(m, k2)
    X = eigen_start(m, omega, ea, va, kappa, z, z, times)
    # frame 1's phase differences are those of its own wave (a global phase aside)
    d = X[1] / z2
    np.testing.assert_allclose(d / d[0], 1.0, atol=1e-6)
    np.testing.assert_array_equal(eigen_start(m, omega, ea, va, kappa, z, z, times), X)
