"""``solver.keyframe``: a keyframe ``(omega, amp, z)`` normalised and validated (sizes, NaN/inf,
negative amplitudes, against a mesh), and the unit phase of a complex field."""

from __future__ import annotations

import numpy as np
import pytest
from _procedural import grid

from solver.keyframe import Keyframe, unit_phase


def test_keyframe_validation():
    m = grid(5)
    omega = np.zeros(m.nE)
    z = np.ones(m.nV, dtype=complex)
    k = Keyframe.from_z(omega, 2 * z)
    assert np.allclose(k.amp, 2) and k.check(m) is k
    with pytest.raises(ValueError, match=f"omega has {m.nE - 1} values but the mesh has {m.nE} edges"):
        Keyframe(omega[:-1], np.abs(z), z).check(m)
    with pytest.raises(ValueError, match="amp has 25 values but z has 24"):
        Keyframe(omega, np.ones(25), z[:-1])
    bad = z.copy()
    bad[7] = np.nan
    with pytest.raises(ValueError, match=r"keyframe z has 1 NaN or infinite values \(first at index 7\)"):
        Keyframe(omega, np.ones(25), bad)
    a = np.ones(25)
    a[3] = -1
    with pytest.raises(ValueError, match="negative values .first: vertex 3"):
        Keyframe(omega, a, z)
    assert np.array_equal(unit_phase(np.array([0, 2j, -3])), np.array([0, 1j, -1]))


def test_unit_phase_keeps_shape_and_fills_zeros_only_when_asked():
    z = np.array([[3 + 4j, 0], [-2, 1j]])
    u = unit_phase(z)
    assert u.shape == (2, 2) and u.dtype == np.complex128
    np.testing.assert_allclose(u, [[0.6 + 0.8j, 0], [-1, 1j]])
    np.testing.assert_array_equal(unit_phase(z, at_zero=1.0)[0, 1], 1.0)
    assert unit_phase([1, 2]).dtype == np.complex128  # real input: complex output
    assert z[0, 1] == 0 and z[0, 0] == 3 + 4j  # the input is not changed


def test_dtypes_are_normalised_and_copies_are_independent():
    m = grid(4)
    k = Keyframe(np.zeros(m.nE, dtype=np.float32).tolist(), np.ones(m.nV, dtype=int), np.ones(m.nV))
    assert (k.omega.dtype, k.amp.dtype, k.z.dtype) == (np.float64, np.float64, np.complex128)
    assert (k.nV, k.nE) == (m.nV, m.nE) and k.omega.flags.c_contiguous
    c = k.copy()
    c.omega[0] = 5.0
    c.z[0] = 2j
    assert k.omega[0] == 0.0 and k.z[0] == 1.0
    np.testing.assert_array_equal(Keyframe.from_z(k.omega, 2j * k.z).unit_z, 1j * np.ones(m.nV))


def test_values_written_after_construction_are_checked_again():
    """The arrays are plain numpy arrays: ``check`` validates them again (a caller may write into them)."""
    m = grid(4)
    k = Keyframe(np.zeros(m.nE), np.ones(m.nV), np.ones(m.nV, complex))
    k.omega[2] = np.inf
    with pytest.raises(ValueError, match=r"^key1 omega has 1 NaN or infinite values \(first at index 2\)"):
        k.check(m, name="key1")
    k.omega[2] = 0.0
    k.amp[1] = -0.5
    with pytest.raises(ValueError, match="key1 amp has 1 negative values"):
        k.check(m, name="key1")
    k.amp[1] = 1.0
    assert k.check(m) is k
    big = grid(5)
    with pytest.raises(ValueError, match=r"amp/z have 16 values but the mesh has 25 vertices"):
        Keyframe(np.zeros(big.nE), k.amp, k.z).check(big)


def test_arrays_must_be_one_dimensional():
    with pytest.raises(ValueError, match=r"keyframe omega must be 1-D, got shape \(2, 3\)"):
        Keyframe(np.zeros((2, 3)), np.ones(3), np.ones(3))
    with pytest.raises(ValueError, match=r"keyframe z must be 1-D"):
        Keyframe(np.zeros(3), np.ones(3), np.ones((3, 1)))
