"""A CWF keyframe ``(omega, a, z)`` (the authors' data format).

- ``omega (nE,) float64``: the frequency 1-form, radians per edge, edge ``(i, j)`` with ``i < j``
  oriented low -> high (``TriMesh.E`` order).
- ``amp (nV,) float64``: the amplitude ``a >= 0``.
- ``z (nV,) complex128``: the complex phase including the amplitude, ``z = a * z~``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Keyframe", "unit_phase"]


def unit_phase(z: np.ndarray, at_zero: complex | None = None) -> np.ndarray:
    """``z / |z|`` where ``|z| > 0``, else ``z`` (or ``at_zero`` if given); complex128, same shape."""
    z = np.asarray(z, dtype=np.complex128)
    r = np.abs(z)
    out = z.copy()
    nz = r > 0
    out[nz] = z[nz] / r[nz]
    if at_zero is not None:
        out[~nz] = at_zero
    return out


def _check_finite(name: str, arr: np.ndarray) -> None:
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = np.flatnonzero(bad)
        raise ValueError(f"{name} has {idx.size} NaN or infinite values (first at index {idx[0]})")


@dataclass(eq=False)
class Keyframe:
    """One keyframe of a complex wrinkle field.

    Attributes:
        omega: ``(nE,) float64`` radians per edge, low -> high.
        amp: ``(nV,) float64`` amplitude (same length unit as the mesh), ``>= 0``.
        z: ``(nV,) complex128``, ``z = amp * unit phase``.

    The constructor normalises dtypes and rejects NaN/inf, negative amplitudes and length
    mismatches between ``amp`` and ``z``; :meth:`check` also checks the sizes against a mesh.
    """

    omega: np.ndarray
    amp: np.ndarray
    z: np.ndarray

    def __post_init__(self) -> None:
        self.omega = np.ascontiguousarray(self.omega, dtype=np.float64)
        self.amp = np.ascontiguousarray(self.amp, dtype=np.float64)
        self.z = np.ascontiguousarray(self.z, dtype=np.complex128)
        self.validate()

    def validate(self, name: str = "keyframe") -> Keyframe:
        """Raise ``ValueError`` on non-1-D arrays, NaN/inf, negative amplitudes or an ``amp``/``z``
        length mismatch; returns self.  ``name`` prefixes the message (e.g. ``"key1"``).

        The constructor calls it, and so does :meth:`check`, because the arrays are plain
        numpy arrays a caller may write into after construction.
        """
        for part, arr in (("omega", self.omega), ("amp", self.amp), ("z", self.z)):
            if np.ndim(arr) != 1:
                raise ValueError(f"{name} {part} must be 1-D, got shape {np.shape(arr)}")
            _check_finite(f"{name} {part}", arr)
        if self.amp.shape != self.z.shape:
            raise ValueError(
                f"{name} amp has {self.amp.size} values but z has {self.z.size}: both are per vertex"
            )
        neg = self.amp < 0
        if neg.any():
            idx = np.flatnonzero(neg)
            raise ValueError(
                f"{name} amp has {idx.size} negative values (first: vertex {idx[0]} = {self.amp[idx[0]]:.3g})"
            )
        return self

    @classmethod
    def from_z(cls, omega: np.ndarray, z: np.ndarray) -> Keyframe:
        """Keyframe with ``amp = |z|`` (how the authors' loader treats a file with z)."""
        z = np.asarray(z, dtype=np.complex128)
        return cls(omega=omega, amp=np.abs(z), z=z)

    @property
    def nV(self) -> int:
        return self.amp.size

    @property
    def nE(self) -> int:
        return self.omega.size

    @property
    def unit_z(self) -> np.ndarray:
        """``(nV,) complex128`` ``z~ = z/|z|`` where ``|z| > 0``, else ``z``."""
        return unit_phase(self.z)

    def check(self, mesh, name: str = "keyframe") -> Keyframe:
        """Raise ``ValueError`` unless the values are valid (:meth:`validate`) and the sizes
        match ``mesh`` (a ``TriMesh``); returns self."""
        self.validate(name)
        if self.omega.size != mesh.nE:
            raise ValueError(
                f"{name} omega has {self.omega.size} values but the mesh has {mesh.nE} edges"
            )
        if self.amp.size != mesh.nV:
            raise ValueError(
                f"{name} amp/z have {self.amp.size} values but the mesh has {mesh.nV} vertices"
            )
        return self

    def copy(self) -> Keyframe:
        return Keyframe(self.omega.copy(), self.amp.copy(), self.z.copy())
