"""Triangles rasterised in UV space: which triangle covers each texel centre, and where.

A texel ``(ix, iy)`` of an ``R x R`` map is the UV square ``[ix, ix+1] x [iy, iy+1] / R`` and is
sampled at its centre; row ``iy = 0`` is ``v`` near 0 (the bottom of the image, as in Blender's
pixel order; the file writers flip rows for the top-down file formats).

The coverage test is exact: UVs are snapped to a fixed-point grid of :data:`SUB` steps per texel
(as a GPU does) and the edge functions are evaluated in int64, with the top-left rule for points
on an edge.  Two triangles sharing an edge therefore never both claim a texel on it and never
both miss it, so a texel covered twice means two UV islands (or two parts of one) really overlap:
:attr:`Raster.n_twice` counts those texels, and the lowest-numbered triangle's value is the one
kept (deterministic, and reported by the callers, never silent).

Everything is vectorised: each triangle's bounding box of texel centres is enumerated with
``np.repeat`` (blocks of triangles bound the temporaries), no Python loop over triangles or
texels.  No bpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Raster", "rasterise", "sample_bilinear", "SUB"]

#: sub-texel steps of the fixed-point UV grid (8 bits, as graphics hardware uses)
SUB = 256
#: candidate texels per block (bounds the temporaries at about 0.1 GB)
BLOCK = 1 << 20


@dataclass(frozen=True)
class Raster:
    """The covered texel centres of an ``resolution`` x ``resolution`` map.

    Attributes:
        resolution: pixels per side.
        texels: ``(n,) int32`` flat texel indices ``iy * resolution + ix``, ascending, unique.
        tri: ``(n,) int32`` the triangle covering each (the lowest-numbered where several do).
        bary: ``(n, 3) float32`` the texel centre's barycentric coordinates in that triangle
            (weights of its corners 0, 1, 2 as given).
        n_twice: texels covered by more than one triangle (overlapping UVs).
        n_degenerate: triangles with zero UV area (they cover nothing).
    """

    resolution: int
    texels: np.ndarray
    tri: np.ndarray
    bary: np.ndarray
    n_twice: int
    n_degenerate: int

    @property
    def n_covered(self) -> int:
        return int(self.texels.size)

    @property
    def overlap_share(self) -> float:
        """Share (0..1) of the covered texels that more than one triangle covers."""
        return self.n_twice / self.n_covered if self.n_covered else 0.0

    def mask(self) -> np.ndarray:
        """``(resolution, resolution) bool``: True where a triangle covers the texel centre."""
        m = np.zeros(self.resolution * self.resolution, dtype=bool)
        m[self.texels] = True
        return m.reshape(self.resolution, self.resolution)


def _edge(ax: np.ndarray, ay: np.ndarray, bx: np.ndarray, by: np.ndarray, px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """Twice the signed area of (a, b, p): > 0 when p is left of a -> b (int64, exact)."""
    return (bx - ax) * (py - ay) - (by - ay) * (px - ax)


def _top_left(ax: np.ndarray, ay: np.ndarray, bx: np.ndarray, by: np.ndarray) -> np.ndarray:
    """Edges a -> b of a counter-clockwise triangle (v up) that own the points on them."""
    dx, dy = bx - ax, by - ay
    return (dy < 0) | ((dy == 0) & (dx < 0))


def rasterise(tri_uv: np.ndarray, resolution: int) -> Raster:
    """Rasterise triangles given by their corner UVs.

    Args:
        tri_uv: ``(nT, 3, 2)`` UVs (any float; the unit square maps onto the map, parts outside
            it are clipped away), either winding.
        resolution: pixels per side.

    Returns:
        :class:`Raster`.  Memory: about 30 bytes per covered texel plus a block of candidates.
    """
    res = int(resolution)
    uv = np.asarray(tri_uv, dtype=np.float64)
    if uv.ndim != 3 or uv.shape[1:] != (3, 2):
        raise ValueError(f"triangle UVs must have shape (nT, 3, 2), got {uv.shape}")
    q = np.rint((uv * res - 0.5) * SUB).astype(np.int64)  # texel centre i sits at i * SUB
    x, y = q[..., 0].copy(), q[..., 1].copy()
    area = _edge(x[:, 0], y[:, 0], x[:, 1], y[:, 1], x[:, 2], y[:, 2])
    cw = area < 0  # mirrored UVs: swap corners 1 and 2 to make every triangle counter-clockwise
    x[cw, 1], x[cw, 2] = x[cw, 2], x[cw, 1].copy()
    y[cw, 1], y[cw, 2] = y[cw, 2], y[cw, 1].copy()
    area = np.abs(area)
    degenerate = area == 0
    x0 = np.maximum(-(-x.min(axis=1) // SUB), 0)  # first texel centre >= the leftmost corner
    x1 = np.minimum(x.max(axis=1) // SUB, res - 1)
    y0 = np.maximum(-(-y.min(axis=1) // SUB), 0)
    y1 = np.minimum(y.max(axis=1) // SUB, res - 1)
    nx = np.maximum(x1 - x0 + 1, 0)
    ny = np.maximum(y1 - y0 + 1, 0)
    count = np.where(degenerate, 0, nx * ny)
    tl = [_top_left(x[:, a], y[:, a], x[:, b], y[:, b]) for a, b in ((1, 2), (2, 0), (0, 1))]
    parts_t, parts_i, parts_b = [], [], []
    ends = np.cumsum(count)
    start = 0
    while start < count.size:
        # the triangles whose candidates fit in one block (at least one triangle)
        base = ends[start - 1] if start else 0
        stop = max(int(np.searchsorted(ends, base + BLOCK, side="right")), start + 1)
        ids = np.arange(start, stop)[count[start:stop] > 0]
        start = stop
        if ids.size == 0:
            continue
        c = count[ids]
        rep = np.repeat(ids, c)
        off = np.arange(rep.size, dtype=np.int64) - np.repeat(np.cumsum(c) - c, c)
        w_ = nx[rep]
        ix = x0[rep] + off % w_
        iy = y0[rep] + off // w_
        px, py = ix * SUB, iy * SUB
        xs, ys = x[rep], y[rep]
        w = [_edge(xs[:, a], ys[:, a], xs[:, b], ys[:, b], px, py) for a, b in ((1, 2), (2, 0), (0, 1))]
        inside = np.ones(rep.size, dtype=bool)
        for k in range(3):
            inside &= (w[k] > 0) | ((w[k] == 0) & tl[k][rep])
        rep, ix, iy = rep[inside], ix[inside], iy[inside]
        b = np.stack([wk[inside] for wk in w], axis=1).astype(np.float64) / area[rep, None]
        flip = cw[rep]
        b[flip, 1], b[flip, 2] = b[flip, 2], b[flip, 1].copy()  # back to the corners as given
        parts_t.append(rep.astype(np.int32))
        parts_i.append((iy * res + ix).astype(np.int32))
        parts_b.append(b.astype(np.float32))
    if not parts_t:
        empty = np.zeros(0, dtype=np.int32)
        return Raster(res, empty, empty.copy(), np.zeros((0, 3), np.float32), 0, int(degenerate.sum()))
    texel = np.concatenate(parts_i)
    order = np.argsort(texel, kind="stable")  # stable: the lowest triangle first on a tie
    texel = texel[order]
    first = np.ones(texel.size, dtype=bool)
    first[1:] = texel[1:] != texel[:-1]
    dup = ~first
    n_twice = int(np.count_nonzero(dup[1:] & first[:-1])) if texel.size > 1 else 0
    keep = order[first]
    return Raster(res, texel[first], np.concatenate(parts_t)[keep], np.concatenate(parts_b)[keep], n_twice,
                  int(degenerate.sum()))


def sample_bilinear(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear samples of ``image (R, R[, C])`` (bottom row first, texel centres at
    ``(i + 0.5) / R``) at ``uv (n, 2)``, clamped at the border, as a renderer's linear filter."""
    img = np.asarray(image)
    R = img.shape[0]
    p = np.asarray(uv, dtype=np.float64) * R - 0.5
    i0 = np.floor(p).astype(np.int64)
    f = p - i0
    x0, y0 = np.clip(i0[:, 0], 0, R - 1), np.clip(i0[:, 1], 0, R - 1)
    x1, y1 = np.clip(i0[:, 0] + 1, 0, R - 1), np.clip(i0[:, 1] + 1, 0, R - 1)
    fx, fy = f[:, 0], f[:, 1]
    if img.ndim == 3:
        fx, fy = fx[:, None], fy[:, None]
    a = img[y0, x0] * (1 - fx) + img[y0, x1] * fx
    b = img[y1, x0] * (1 - fx) + img[y1, x1] * fx
    return a * (1 - fy) + b * fy
