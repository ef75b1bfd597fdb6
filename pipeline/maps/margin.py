"""The bake margin: texels outside every UV island take the value of the nearest island texel.

Blender's own bake does the same with its *Extend* margin: ``margin`` pixels around each island
repeat the island's border, so bilinear filtering and mipmaps near a seam average island texels
only, never the background.  The nearest covered texel of every texel is one Euclidean distance
transform (``scipy.ndimage.distance_transform_edt`` with ``return_indices``: the maintained,
exact, vectorised implementation); the result is a fixed pair of index arrays, so applying the
margin to a frame is one gather.  No bpy.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

__all__ = ["margin_index"]


def margin_index(covered: np.ndarray, margin: int) -> tuple[np.ndarray, np.ndarray]:
    """``(dst, src)`` flat ``int32`` texel indices: ``image.flat[dst] = image.flat[src]`` fills
    every uncovered texel within ``margin`` pixels (Euclidean, centre to centre) of an island with
    its nearest covered texel's value.

    Args:
        covered: ``(R, R) bool``, True on island texels (:meth:`Raster.mask`).
        margin: pixels, >= 0 (0: no fill).
    """
    covered = np.asarray(covered, dtype=bool)
    if margin <= 0 or not covered.any() or covered.all():
        empty = np.zeros(0, dtype=np.int32)
        return empty, empty.copy()
    dist, (iy, ix) = ndimage.distance_transform_edt(~covered, return_indices=True)
    fill = (dist > 0) & (dist <= margin)
    dst = np.flatnonzero(fill)
    src = iy.ravel()[dst].astype(np.int64) * covered.shape[1] + ix.ravel()[dst]
    return dst.astype(np.int32), src.astype(np.int32)
