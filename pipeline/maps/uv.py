"""UVs of the fine (upsampled) mesh from the base mesh's per-corner UVs.

CWF upsampling (``solver.loop_stencils.fine_faces``, supplement §2) splits every face into four
children in a fixed order, level after level: face ``f`` with corners ``(i0, i1, i2)`` and edge
midpoints ``m0 = (i0 i1)``, ``m1 = (i1 i2)``, ``m2 = (i2 i0)`` becomes
``[i0 m0 m2], [i1 m1 m0], [i2 m2 m1], [m0 m1 m2]`` at indices ``4 f + 0..3``.  So after ``L``
levels fine face ``j`` lies inside base face ``j // 4**L``, and its corners sit at fixed
barycentric coordinates of that base face that depend only on ``j % 4**L``
(:func:`fine_barycentrics`).  UVs are linear over a base triangle, so a fine corner's UV is the
base corner UVs at those coordinates, whatever Loop does to the positions; per corner (not per
vertex), so a seam splits the fine vertices on it as it splits the base ones.  No bpy.
"""

from __future__ import annotations

import numpy as np

from ..errors import MeshError

__all__ = ["fine_barycentrics", "fine_corner_uvs", "check_uv_range"]


def fine_barycentrics(levels: int) -> np.ndarray:
    """``(4**levels, 3, 3) float64``: ``B[j, c]`` = barycentric coordinates, in the base face, of
    corner ``c`` of the ``j``-th fine face inside it (the upsampler's face order, see the module
    doc).  Rows sum to 1; level 0 is the identity."""
    B = np.eye(3)[None]  # (1, 3 corners, 3 base weights)
    for _ in range(int(levels)):
        p0, p1, p2 = B[:, 0], B[:, 1], B[:, 2]
        m0, m1, m2 = 0.5 * (p0 + p1), 0.5 * (p1 + p2), 0.5 * (p2 + p0)
        children = np.stack(
            [np.stack(c, axis=1) for c in ((p0, m0, m2), (p1, m1, m0), (p2, m2, m1), (m0, m1, m2))], axis=1
        )  # (n, 4 children, 3 corners, 3)
        B = children.reshape(-1, 3, 3)
    return B


def fine_corner_uvs(base_corner_uv: np.ndarray, levels: int) -> np.ndarray:
    """``(nF * 4**levels, 3, 2) float64`` UVs of every fine face corner (fine face order).

    Args:
        base_corner_uv: ``(nF, 3, 2)`` UV of each corner of the base triangles, in the solver's
            face and corner order (``TriMesh.F``).
        levels: upsampling levels (``Upsampler.levels``).
    """
    uv = np.asarray(base_corner_uv, dtype=np.float64)
    if uv.ndim != 3 or uv.shape[1:] != (3, 2):
        raise ValueError(f"base corner UVs must have shape (nF, 3, 2), got {uv.shape}")
    if not np.isfinite(uv).all():
        raise MeshError("The UV map has NaN or infinite coordinates")
    B = fine_barycentrics(levels)
    # (n_sub * 3, 3) @ (nF, 3, 2): one small matrix product per base face, 14x faster than the
    # same sum as np.einsum("jck,fkd->fjcd") (0.05 s against 0.67 s for 20K faces at 3 levels)
    return (B.reshape(-1, 3) @ uv).reshape(-1, 3, 2)


def check_uv_range(base_corner_uv: np.ndarray, uv_name: str = "the UV map", *, resolution: int = 256) -> None:
    """Refuse UVs outside the unit square (UDIM tiles are not supported), naming the share of
    the UV area outside, in texels of a ``resolution`` grid (the map's).

    UVs less than half a texel of the map beyond the square's edges are on it: no texel centre
    lies outside, so the map loses nothing (Blender's own unwraps put seams at 1 + 1.2e-7, the
    float32 rounding, e.g. a cylinder's).  The share is measured by rasterising the base
    triangles on a grid that covers all of their UVs (coarser for a layout spread over many
    tiles, so the count stays bounded).
    """
    from .raster import rasterise  # raster imports nothing from here; keeps load light

    uv = np.asarray(base_corner_uv, dtype=np.float64)
    lo, hi = uv.min(axis=(0, 1)), uv.max(axis=(0, 1))
    edge = 0.5 / int(resolution)
    if lo.min() >= -edge and hi.max() <= 1.0 + edge:
        return
    origin = np.floor(lo)
    extent = float(np.max(np.ceil(hi) - origin))  # >= 2 here: the grid spans whole tiles
    n = int(min(1024, resolution * extent))
    r = rasterise((uv - origin) / extent, n)
    centre = (np.stack([r.texels % n, r.texels // n], axis=1) + 0.5) / n * extent + origin
    outside = ((centre < 0.0) | (centre > 1.0)).any(axis=1)
    share = float(outside.mean()) if outside.size else 1.0
    raise MeshError(
        f"{uv_name} has UVs outside 0..1 (U {lo[0]:.3g}..{hi[0]:.3g}, V {lo[1]:.3g}..{hi[1]:.3g}): "
        f"{100 * share:.1f}% of its texels lie outside the unit square. Wrinkle maps are one tile "
        "(UDIM tiles are not supported): pack the islands into 0..1 (UV > Pack Islands) or pick another UV map"
    )
