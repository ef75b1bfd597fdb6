"""Tangent frames of the base mesh at the fine mesh's corners, and normals into tangent space.

A tangent-space normal map is read by the renderer in the frame of the mesh it is applied to:
Blender's Normal Map node (Cycles ``svm_node_normal_map``, EEVEE ``node_normal_map``) and
MikkTSpace-based engines take, per shading point, the interpolated corner tangent ``T``, the
interpolated normal ``N`` and the bitangent ``B = sign * (N x T)``, and shade with
``normalize(x T + y B + z N)`` for the map's ``(x, y, z)``.  The inverse of that 3 x 3 frame turns
a wanted normal into the map's value; Blender's own normal bake does the same
(``RE_bake_normal_world_to_tangent``: ``invert_m3_m3`` of ``[T, B, N]``).

The frames come from the base mesh (the mesh the maps are applied to), per base corner, in
MikkTSpace as Blender's ``Mesh.calc_tangents`` gives them (``MeshLoop.tangent``,
``bitangent_sign`` and the corner normals): the Blender layer reads them, this module only takes
arrays.  Each fine corner gets the base frame interpolated at its barycentric coordinates in its
base triangle (``uv.fine_barycentrics``), as the renderer interpolates it there; ``T`` and ``N``
are renormalised (EEVEE normalises them, Cycles' difference is second order in the angle between
corner frames).  No bpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .uv import fine_barycentrics

__all__ = ["CornerFrames", "fine_inverse_frames", "to_tangent_space"]


@dataclass(frozen=True)
class CornerFrames:
    """Tangent frames of the base mesh per triangle corner (solver face and corner order).

    Attributes:
        tangent: ``(nF, 3, 3) float`` MikkTSpace tangents (object space, unit).
        sign: ``(nF, 3) float`` bitangent signs (+-1): ``B = sign * cross(N, T)``.
        normal: ``(nF, 3, 3) float`` the shading normals of the corners (object space, unit).
    """

    tangent: np.ndarray
    sign: np.ndarray
    normal: np.ndarray

    def __post_init__(self) -> None:
        nF = np.shape(self.sign)[0] if np.ndim(self.sign) == 2 else -1
        for name, want in (("tangent", (nF, 3, 3)), ("sign", (nF, 3)), ("normal", (nF, 3, 3))):
            arr = np.asarray(getattr(self, name), dtype=np.float64)
            if arr.shape != want or nF < 0:
                raise ValueError(f"corner frames: {name} must have shape (nF, 3{', 3' if name != 'sign' else ''}), "
                                 f"got {arr.shape}")
            if not np.isfinite(arr).all():
                raise ValueError(f"corner frames: {name} has NaN or infinite values")
            object.__setattr__(self, name, arr)


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0, n, 1.0)


def fine_inverse_frames(frames: CornerFrames, levels: int) -> np.ndarray:
    """``(nF * 4**levels * 3, 3, 3) float32``: per fine corner (fine face-major, corner-minor) the
    matrix ``M^-1`` with ``M = [T | B | N]`` (columns) interpolated there, so that
    ``M^-1 @ n`` is the tangent-space value of the object-space normal ``n``.

    Where a frame is degenerate (zero tangent: a UV triangle of zero area) the row for ``z`` is
    ``N`` and the others zero, so the map holds the flat normal there.
    """
    W = fine_barycentrics(levels)  # (4^L, 3, 3)
    T = _unit(np.einsum("jck,fkd->fjcd", W, frames.tangent).reshape(-1, 3))
    N = _unit(np.einsum("jck,fkd->fjcd", W, frames.normal).reshape(-1, 3))
    s = np.einsum("jck,fk->fjc", W, frames.sign).reshape(-1)
    B = np.where(s < 0, -1.0, 1.0)[:, None] * np.cross(N, T)
    rows = np.stack([np.cross(B, N), np.cross(N, T), np.cross(T, B)], axis=1)  # adjugate rows
    det = np.einsum("nd,nd->n", T, rows[:, 0])
    ok = np.abs(det) > 1e-6
    inv = np.zeros_like(rows)
    inv[ok] = rows[ok] / det[ok, None, None]
    inv[~ok, 2] = N[~ok]
    return inv.astype(np.float32)


def to_tangent_space(inverse: np.ndarray, corner_normals: np.ndarray) -> np.ndarray:
    """``(nC, 3) float32`` tangent-space normals (not normalised) of ``corner_normals (nC, 3)``
    (object space) through ``inverse (nC, 3, 3)`` (:func:`fine_inverse_frames`)."""
    n = np.asarray(corner_normals, dtype=np.float32)
    return np.einsum("cij,cj->ci", inverse, n)
