"""First-keyframe design (the authors' keyframe design): plane waves, direction fields, constrained smooth fields."""

from __future__ import annotations

import numpy as np
import pytest
from _procedural import compat_residual, cylinder, grid

from solver.design import (
    constrained_direction_keyframe,
    direction_field_keyframe,
    plane_wave_keyframe,
    smooth_direction_field,
)
from solver.keyframe import unit_phase


def _adjust_delta(mesh, omega, z):
    """The compatibility adjustment: delta = omega - omega_hat (omega_hat compatible with arg z)."""
    th = np.angle(z)
    dth = th[mesh.E[:, 1]] - th[mesh.E[:, 0]]
    k = np.round((omega - dth) / (2 * np.pi))
    return omega - (dth + 2 * np.pi * k)


def test_plane_wave_on_flat_grid_is_compatible():
    m = grid(25, jitter=0.2)
    d = np.array([1.0, 0.5, 0.0])
    key = plane_wave_keyframe(m, d, wavelength=0.5, amplitude=0.1)
    kvec = 2 * np.pi / 0.5 * d / np.linalg.norm(d)
    assert np.abs(key.omega - (m.V[m.E[:, 1]] - m.V[m.E[:, 0]]) @ kvec).max() < 1e-12
    assert np.abs(np.abs(key.z) - key.amp).max() < 1e-15 and np.allclose(key.amp, 0.1)
    assert compat_residual(m, key.omega, key.z).max() < 1e-9  # measured 1e-16
    assert np.abs(_adjust_delta(m, key.omega, key.z)).max() < 1e-8  # the compatibility adjustment is ~0


def test_masked_plane_wave():
    m = grid(20)
    x = m.V[:, 0]
    mask = np.clip(1.5 - x, 0, 1)
    key = plane_wave_keyframe(m, [0, 1, 0], 0.4, 0.05, mask=mask)
    assert np.allclose(key.amp, 0.05 * mask) and np.allclose(np.abs(key.z), key.amp)
    assert (key.z[mask == 0] == 0).all()
    on = (mask[m.E] > 0).all(axis=1)
    assert (compat_residual(m, key.omega, unit_phase(key.z))[on] < 1e-8).all()


def test_plane_wave_on_cylinder_is_tangent():
    c = cylinder(40, 16)
    key = plane_wave_keyframe(c, [0, 0, 1], wavelength=0.5, amplitude=0.02)
    # the axial wave is exact on the cylinder: omega_e = k * dz
    dz = c.V[c.E[:, 1], 2] - c.V[c.E[:, 0], 2]
    assert np.abs(key.omega - 2 * np.pi / 0.5 * dz).max() < 1e-12
    assert compat_residual(c, key.omega, key.z / 0.02).max() < 1e-8
    # a direction along the axis of symmetry of some normals gets projected, never NaN
    key2 = plane_wave_keyframe(c, [1, 0, 0], wavelength=0.5, amplitude=0.02)
    assert np.isfinite(key2.omega).all() and np.isfinite(key2.z).all()


def test_direction_field_magnitude_is_frequency():
    m = grid(15)
    v = np.tile([3.0, 0.0, 0.0], (m.nV, 1))
    key = direction_field_keyframe(m, v, amplitude=1.0)
    assert np.abs(key.omega - 3.0 * (m.V[m.E[:, 1], 0] - m.V[m.E[:, 0], 0])).max() < 1e-12
    key = direction_field_keyframe(m, v + [0, 0, 5.0], wavelength=np.pi, amplitude=1.0)  # normal part dropped
    assert np.abs(key.omega - 2.0 * (m.V[m.E[:, 1], 0] - m.V[m.E[:, 0], 0])).max() < 1e-12


def test_smooth_field_through_constraints():
    m = grid(21)
    n = 21
    cons = [(0, [1.0, 0.0, 0.0]), (n * n - 1, [0.0, 2.0, 0.3])]
    f = smooth_direction_field(m, cons)
    assert np.allclose(f[0], [1, 0, 0]) and np.allclose(f[n * n - 1], [0, 1, 0])
    assert np.allclose(np.linalg.norm(f, axis=1), 1) and np.abs(f[:, 2]).max() < 1e-12
    ang = np.arctan2(f[:, 1], f[:, 0])
    assert ang.min() >= -1e-9 and ang.max() <= np.pi / 2 + 1e-9  # turns monotonically between them
    # neighbouring directions differ little (smoothness)
    dots = np.einsum("ed,ed->e", f[m.E[:, 0]], f[m.E[:, 1]])
    assert dots.min() > 0.95  # measured 0.958 (next to a point constraint), median ~1
    key = constrained_direction_keyframe(m, cons, wavelength=0.4, amplitude=0.1)
    assert np.allclose(np.abs(key.z), 0.1) and np.isfinite(key.omega).all()
    # on the curved cylinder the field stays tangent
    c = cylinder()
    fc = smooth_direction_field(c, [(0, [0, 0, 1.0])])
    assert np.abs(np.einsum("vd,vd->v", fc, c.vertex_normals)).max() < 1e-12


def test_design_bad_input():
    m = grid(8)
    with pytest.raises(ValueError, match="wavelength must be a positive length"):
        plane_wave_keyframe(m, [1, 0, 0], 0.0, 1.0)
    with pytest.raises(ValueError, match="direction must be a finite non-zero 3-vector"):
        plane_wave_keyframe(m, [0, 0, 0], 1.0, 1.0)
    with pytest.raises(ValueError, match="amplitude must be finite and >= 0"):
        plane_wave_keyframe(m, [1, 0, 0], 1.0, np.nan)
    with pytest.raises(ValueError, match="mask must have shape"):
        plane_wave_keyframe(m, [1, 0, 0], 1.0, 1.0, mask=np.ones(3))
    bad = np.ones(m.nV)
    bad[4] = 2
    with pytest.raises(ValueError, match="first: vertex 4"):
        plane_wave_keyframe(m, [1, 0, 0], 1.0, 1.0, mask=bad)
    with pytest.raises(ValueError, match="mask is zero everywhere"):
        plane_wave_keyframe(m, [1, 0, 0], 1.0, 1.0, mask=np.zeros(m.nV))
    v = np.ones((m.nV, 3))
    v[2, 0] = np.nan
    with pytest.raises(ValueError, match="first: vertex 2"):
        direction_field_keyframe(m, v)
    with pytest.raises(ValueError, match="at least one"):
        smooth_direction_field(m, [])
    with pytest.raises(ValueError, match="parallel to the surface normal"):
        smooth_direction_field(m, [(3, [0, 0, 1.0])])
