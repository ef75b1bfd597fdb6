"""First-keyframe generation for the add-on (the kinds of first keyframe the
authors' examples start from).

All generators follow the authors' recipe: a per-vertex tangent frequency vector ``v_v``
(radians per unit length, pointing across the wrinkle crests), the edge 1-form
``omega_e = 1/2 (v_i + v_j) . (x_j - x_i)``, an amplitude, and the phase z from the global
Knöppel eigenproblem (so ``(omega, z)`` is as compatible as the field allows; the
interpolation's compatibility adjustment (``geodesic_path.adjust_omega``) then makes it exactly compatible).

- :func:`plane_wave_keyframe`: one world-space direction, projected onto every tangent plane.
- :func:`direction_field_keyframe`: any per-vertex vector field.
- :func:`smooth_direction_field` / :func:`constrained_direction_keyframe`: a smooth field from a
  few picked ``(vertex, direction)`` constraints, by a connection-Laplacian solve.

The connection Laplacian is written here (libigl's Python bindings have no vector-field
design; potpourri3d's vector heat method would add a compiled dependency): tangent vectors are
complex numbers in per-vertex frames, parallel transport along an edge is the rotation that
takes one vertex normal to the other, and the smoothness energy
``sum_e w_e |z_j - r_ij z_i|^2`` is exactly the Knöppel form of ``knoppel.knoppel_hermitian``
with ``omega_e = arg r_ij``; the picked vertices are fixed (Dirichlet) and the rest solved for.
It is a *vector* field (not a line field), which is what a wrinkle direction needs: flipping it
only conjugates the phase.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse.linalg as spla
from scipy.sparse import csgraph

from .keyframe import Keyframe
from .knoppel import knoppel_hermitian, round_phase_global
from .mesh import rotate_about

__all__ = [
    "edge_omega_from_vectors",
    "edge_omega_from_line_field",
    "transport_angles",
    "tangent_frames",
    "project_tangent",
    "plane_wave_keyframe",
    "direction_field_keyframe",
    "smooth_direction_field",
    "constrained_direction_keyframe",
]


def _check_wavelength(wavelength: float) -> float:
    wl = float(wavelength)
    if not np.isfinite(wl) or wl <= 0:
        raise ValueError(f"wavelength must be a positive length, got {wavelength!r}")
    return wl


def _amplitude(mesh, amplitude: float, mask: np.ndarray | None) -> np.ndarray:
    a = float(amplitude)
    if not np.isfinite(a) or a < 0:
        raise ValueError(f"amplitude must be finite and >= 0, got {amplitude!r}")
    if mask is None:
        return np.full(mesh.nV, a)
    w = np.asarray(mask, dtype=np.float64)
    if w.shape != (mesh.nV,):
        raise ValueError(f"mask must have shape ({mesh.nV},) (one weight per vertex), got {w.shape}")
    bad = ~np.isfinite(w) | (w < 0) | (w > 1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"mask weights must be finite and in [0, 1]; {bad.sum()} are not (first: vertex {i})")
    if not (w > 0).any():
        raise ValueError("mask is zero everywhere: no wrinkles to design")
    return a * w


def edge_omega_from_vectors(mesh, vectors: np.ndarray) -> np.ndarray:
    """``omega_e = 1/2 (v_i + v_j) . (x_j - x_i)`` for ``vectors (nV, 3)``; returns ``(nE,)``."""
    v = np.asarray(vectors, dtype=np.float64)
    if v.shape != (mesh.nV, 3):
        raise ValueError(f"vectors must have shape ({mesh.nV}, 3), got {v.shape}")
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        raise ValueError(f"vectors have NaN/inf on {bad.sum()} vertices (first: vertex {np.flatnonzero(bad)[0]})")
    i, j = mesh.E[:, 0], mesh.E[:, 1]
    return 0.5 * np.einsum("ed,ed->e", v[i] + v[j], mesh.V[j] - mesh.V[i])


def edge_omega_from_line_field(mesh, d: np.ndarray, k: float) -> np.ndarray:
    """``(nE,)`` 1-form ``k * mean(d_i, +-d_j) . (x_j - x_i)`` of a per-vertex unit *line* field ``d (nV, 3)``.

    A line field has no sign (principal curvature or compression directions): ``d_j`` is flipped
    to agree with ``d_i`` on each edge, so the 1-form is consistent wherever the field can be
    oriented; around a half-turn singularity of the field it cannot, and the phase rounding
    (``knoppel.round_phase_global``) puts a phase singularity there.
    """
    E = mesh.E
    di, dj = d[E[:, 0]], d[E[:, 1]]
    s = np.where(np.sum(di * dj, axis=1) < 0, -1.0, 1.0)
    mid = 0.5 * (di + s[:, None] * dj)
    return k * np.sum(mid * (mesh.V[E[:, 1]] - mesh.V[E[:, 0]]), axis=1)


def project_tangent(mesh, vectors: np.ndarray) -> np.ndarray:
    """Project ``(nV, 3)`` (or one ``(3,)``) vectors onto the vertex tangent planes."""
    n = mesh.vertex_normals
    v = np.broadcast_to(np.asarray(vectors, dtype=np.float64), n.shape)
    return v - np.einsum("vd,vd->v", v, n)[:, None] * n


def tangent_frames(mesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-vertex orthonormal frames ``(b1, b2, n)``, each ``(nV, 3)``, ``b1 x b2 = n``."""
    n = mesh.vertex_normals
    ref = np.where((np.abs(n[:, 0]) < 0.9)[:, None], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    b1 = ref - np.einsum("vd,vd->v", ref, n)[:, None] * n
    b1 /= np.linalg.norm(b1, axis=1, keepdims=True)
    return b1, np.cross(n, b1), n


def _transport_angles(mesh, b1: np.ndarray, b2: np.ndarray, n: np.ndarray) -> np.ndarray:
    """``(nE,)`` angle of the transport i -> j expressed in the frames (complex ``r = e^{i rho}``)."""
    i, j = mesh.E[:, 0], mesh.E[:, 1]
    ni, nj = n[i], n[j]
    axis = np.cross(ni, nj)
    s = np.linalg.norm(axis, axis=1)
    c = np.clip(np.einsum("ed,ed->e", ni, nj), -1.0, 1.0)
    ang = np.arctan2(s, c)
    axis = np.divide(axis, s[:, None], out=np.zeros_like(axis), where=s[:, None] > 1e-14)
    t = rotate_about(b1[i], axis, ang)  # b1_i carried into the tangent plane of j
    return np.arctan2(np.einsum("ed,ed->e", t, b2[j]), np.einsum("ed,ed->e", t, b1[j]))


def transport_angles(mesh) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Vertex frames ``(b1, b2, n)`` (each ``(nV, 3)``, :func:`tangent_frames`) and ``rho (nE,)``:
    a tangent vector at angle ``phi`` in vertex i's frame is carried (minimal rotation) to angle
    ``phi + rho_e`` in vertex j's, ``e = (i, j)``, ``i < j``."""
    b1, b2, n = tangent_frames(mesh)
    return b1, b2, n, _transport_angles(mesh, b1, b2, n)


def smooth_direction_field(mesh, constraints) -> np.ndarray:
    """Smooth unit tangent field ``(nV, 3)`` through picked ``(vertex, direction)`` pairs.

    Args:
        constraints: iterable of ``(vertex_index, direction (3,))``; directions are projected
            onto the tangent plane at their vertex and must not be parallel to its normal.
            Every connected component of the mesh needs at least one constraint.
    Returns:
        ``(nV, 3)`` unit vectors (zero where the interpolated field vanishes).
    """
    cons = list(constraints)
    if not cons:
        raise ValueError("smooth_direction_field needs at least one (vertex, direction) constraint")
    vid = np.array([int(c[0]) for c in cons], dtype=np.int64)
    dirs = np.array([np.asarray(c[1], dtype=np.float64).reshape(3) for c in cons])
    if vid.min() < 0 or vid.max() >= mesh.nV:
        raise ValueError(f"constraint vertex out of range 0..{mesh.nV - 1}")
    if np.unique(vid).size != vid.size:
        raise ValueError("a vertex is constrained twice")
    if not np.isfinite(dirs).all():
        raise ValueError("constraint directions must be finite")
    b1, b2, n = tangent_frames(mesh)
    zc = np.einsum("kd,kd->k", dirs, b1[vid]) + 1j * np.einsum("kd,kd->k", dirs, b2[vid])
    if (np.abs(zc) < 1e-12 * np.maximum(np.linalg.norm(dirs, axis=1), 1e-300)).any():
        k = int(np.flatnonzero(np.abs(zc) < 1e-12 * np.linalg.norm(dirs, axis=1))[0])
        raise ValueError(f"constraint {k} (vertex {vid[k]}) is parallel to the surface normal")
    zc = zc / np.abs(zc)
    rho = _transport_angles(mesh, b1, b2, n)
    # positive weights keep the form definite (cotan weights can be negative on obtuse meshes)
    w = np.maximum(mesh.cotan_weights, 1e-3 * np.abs(mesh.cotan_weights).mean())
    H = knoppel_hermitian(mesh, rho, None, weights=w).tocsr()
    fixed = np.zeros(mesh.nV, dtype=bool)
    fixed[vid] = True
    ncomp, label = csgraph.connected_components(abs(H), directed=False)
    if ncomp > 1:
        has = np.zeros(ncomp, dtype=bool)
        has[label[vid]] = True
        if not has.all():
            c = int(np.flatnonzero(~has)[0])
            raise ValueError(
                f"mesh component {c} (first vertex {np.flatnonzero(label == c)[0]}) has no direction constraint"
            )
    free = np.flatnonzero(~fixed)
    z = np.zeros(mesh.nV, dtype=np.complex128)
    z[vid] = zc
    if free.size:
        rhs = -(H[free][:, vid] @ zc)
        z[free] = spla.spsolve(H[free][:, free].tocsc(), rhs)
    r = np.abs(z)
    u = np.divide(z, r, out=np.zeros_like(z), where=r > 1e-12)
    return u.real[:, None] * b1 + u.imag[:, None] * b2


def direction_field_keyframe(
    mesh,
    vectors: np.ndarray,
    *,
    wavelength: float | None = None,
    amplitude: float = 1.0,
    mask: np.ndarray | None = None,
    phase_convention: str = "authors",
) -> Keyframe:
    """Keyframe from a per-vertex direction field (the authors' "analytic fields" keyframes).

    Args:
        vectors: ``(nV, 3)``; projected onto the tangent planes.  With ``wavelength`` the
            projected vectors are normalised and scaled to ``2 pi / wavelength`` (rad per unit
            length); without, their length is the frequency.
        amplitude: wrinkle amplitude (mesh length units), times ``mask (nV,)`` in [0, 1].
        phase_convention: global phase of the eigenvector (deterministic either way).
    Returns:
        :class:`Keyframe` with ``|z| = amp``.
    """
    v = project_tangent(mesh, np.asarray(vectors, dtype=np.float64))
    if wavelength is not None:
        k = 2.0 * np.pi / _check_wavelength(wavelength)
        nrm = np.linalg.norm(v, axis=1, keepdims=True)
        v = np.divide(v, nrm, out=np.zeros_like(v), where=nrm > 1e-12) * k
    amp = _amplitude(mesh, amplitude, mask)
    omega = edge_omega_from_vectors(mesh, v)
    z = round_phase_global(mesh, omega, amp, phase_convention=phase_convention)
    return Keyframe(omega=omega, amp=amp, z=z)


def plane_wave_keyframe(
    mesh,
    direction: np.ndarray,
    wavelength: float,
    amplitude: float,
    mask: np.ndarray | None = None,
    *,
    phase_convention: str = "authors",
) -> Keyframe:
    """Plane-wave keyframe: crests perpendicular to ``direction (3,)`` (world space).

    The direction is projected onto every vertex tangent plane and scaled to the frequency
    ``2 pi / wavelength``; on a flat mesh this is exactly ``theta = k . x`` with
    ``omega_e = k . e``.  Vertices whose normal is parallel to ``direction`` get no frequency.
    """
    d = np.asarray(direction, dtype=np.float64).reshape(-1)
    if d.shape != (3,) or not np.isfinite(d).all() or np.linalg.norm(d) == 0:
        raise ValueError(f"direction must be a finite non-zero 3-vector, got {direction!r}")
    return direction_field_keyframe(
        mesh,
        np.broadcast_to(d / np.linalg.norm(d), (mesh.nV, 3)),
        wavelength=wavelength,
        amplitude=amplitude,
        mask=mask,
        phase_convention=phase_convention,
    )


def constrained_direction_keyframe(
    mesh,
    constraints,
    wavelength: float,
    amplitude: float,
    mask: np.ndarray | None = None,
    *,
    phase_convention: str = "authors",
) -> Keyframe:
    """Keyframe from a smooth field through picked ``(vertex, direction)`` constraints."""
    field = smooth_direction_field(mesh, constraints)
    return direction_field_keyframe(
        mesh, field, wavelength=wavelength, amplitude=amplitude, mask=mask, phase_convention=phase_convention
    )
