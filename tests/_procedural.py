"""Procedural test meshes shared by the I/O, editing, Knöppel and design tests."""

from __future__ import annotations

import numpy as np

from solver.mesh import TriMesh


def grid(n: int = 20, size: float = 2.0, jitter: float = 0.0, seed: int = 0) -> TriMesh:
    """Flat ``n x n`` vertex grid on ``[0, size]^2`` (z = 0), CCW triangles, optional jitter."""
    xs = np.linspace(0.0, size, n)
    X, Y = np.meshgrid(xs, xs)
    V = np.c_[X.ravel(), Y.ravel(), np.zeros(n * n)]
    if jitter:
        rng = np.random.default_rng(seed)
        inner = (X.ravel() > 0) & (X.ravel() < size) & (Y.ravel() > 0) & (Y.ravel() < size)
        V[inner, :2] += jitter * size / n * rng.uniform(-1, 1, (inner.sum(), 2))
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    F = np.r_[np.c_[a, b, c], np.c_[a, c, d]]
    return TriMesh(V, F)


def cylinder(nu: int = 24, nv: int = 12, radius: float = 1.0, height: float = 2.0) -> TriMesh:
    """Open cylinder around the z axis (two boundary loops)."""
    u = np.linspace(0, 2 * np.pi, nu, endpoint=False)
    h = np.linspace(0, height, nv)
    U, H = np.meshgrid(u, h)
    V = np.c_[radius * np.cos(U.ravel()), radius * np.sin(U.ravel()), H.ravel()]
    idx = np.arange(nu * nv).reshape(nv, nu)
    a = idx[:-1, :].ravel()
    b = np.roll(idx, -1, axis=1)[:-1, :].ravel()
    c = np.roll(idx, -1, axis=1)[1:, :].ravel()
    d = idx[1:, :].ravel()
    F = np.r_[np.c_[a, b, c], np.c_[a, c, d]]
    return TriMesh(V, F)


def plane_wave(mesh: TriMesh, k: np.ndarray, amp: float = 1.0):
    """``(omega, z)`` of the exact plane wave ``theta = k . x`` on a (flat) mesh."""
    k = np.asarray(k, dtype=np.float64)
    E = mesh.E
    omega = (mesh.V[E[:, 1]] - mesh.V[E[:, 0]]) @ k
    z = amp * np.exp(1j * (mesh.V @ k))
    return omega, z


def compat_residual(mesh: TriMesh, omega: np.ndarray, z: np.ndarray) -> np.ndarray:
    """``(nE,)`` ``|z_i exp(i omega_e) - z_j|``."""
    i, j = mesh.E[:, 0], mesh.E[:, 1]
    return np.abs(z[i] * np.exp(1j * omega) - z[j])


def rotated_wave_grid(n: int, wavelength: float, rotate_deg: float = 90.0):
    """``(mesh, key0, key1)``: a plane wave along x on ``grid(n)`` and its global rotation."""
    from solver.design import plane_wave_keyframe
    from solver.editing import Region, edit_keyframe

    mesh = grid(n=n, size=2.0)
    key0 = plane_wave_keyframe(mesh, np.array([1.0, 0.0, 0.0]), wavelength=wavelength, amplitude=1.0)
    return mesh, key0, edit_keyframe(mesh, key0, [Region(select_all=True, rotate_deg=rotate_deg)]).key


def patch_edit_grid(n: int = 12, wavelength: float = 0.6, rotate_deg: float = 60.0):
    """``(mesh, key0, key1, face_flag)``: a plane wave along x on ``grid(n)`` and a local edit
    rotating it in the round patch of radius 0.5 at the centre (dilation 1)."""
    from solver.design import plane_wave_keyframe
    from solver.editing import Region, edit_keyframe

    mesh = grid(n=n, size=2.0)
    key0 = plane_wave_keyframe(mesh, np.array([1.0, 0.0, 0.0]), wavelength=wavelength, amplitude=1.0)
    centres = mesh.V[mesh.F].mean(axis=1)
    patch = np.linalg.norm(centres[:, :2] - 1.0, axis=1) < 0.5
    edit = edit_keyframe(mesh, key0, [Region(faces=patch, dilation=1, rotate_deg=rotate_deg)])
    return mesh, key0, edit.key, edit.face_flag
