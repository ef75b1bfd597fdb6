"""pipeline.maps.raster: exact coverage (no texel twice, none missed on shared edges), overlaps
counted, barycentrics, mirrored UVs, bilinear sampling (the margin is in test_maps_margin.py)."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="module")
def raster(extension):
    from complex_wrinkle_fields.pipeline.maps import raster

    return raster


def _grid_tris(n: int, lo: float = 0.0, hi: float = 1.0, alternate: bool = True) -> np.ndarray:
    """An n x n grid of squares over [lo, hi]^2, each split by a diagonal (alternating)."""
    xs = np.linspace(lo, hi, n + 1)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    i, j = i.ravel(), j.ravel()
    a = np.stack([xs[i], xs[j]], 1)
    b = np.stack([xs[i + 1], xs[j]], 1)
    c = np.stack([xs[i + 1], xs[j + 1]], 1)
    d = np.stack([xs[i], xs[j + 1]], 1)
    alt = ((i + j) % 2 == 1) if alternate else np.zeros(i.size, bool)
    t1 = np.where(alt[:, None, None], np.stack([a, b, c], 1), np.stack([a, b, d], 1))
    t2 = np.where(alt[:, None, None], np.stack([a, c, d], 1), np.stack([b, c, d], 1))
    return np.concatenate([t1, t2])


@pytest.mark.parametrize("res", [64, 100, 257])
def test_a_tiling_covers_every_texel_exactly_once(raster, res):
    # 8 x 8 squares: their diagonals run through texel centres at res 64 (the tie cases)
    tris = _grid_tris(8)
    r = raster.rasterise(tris, res)
    assert r.n_covered == res * res and r.n_twice == 0 and r.overlap_share == 0.0
    np.testing.assert_array_equal(r.texels, np.arange(res * res))
    assert r.mask().all()
    # the barycentrics reproduce the texel centres
    centre = np.stack([r.texels % res, r.texels // res], 1) + 0.5
    got = np.einsum("nk,nkd->nd", r.bary.astype(np.float64), tris[r.tri]) * res
    np.testing.assert_allclose(got, centre, atol=1e-3)
    assert (r.bary >= -1e-7).all()


def test_mirrored_triangles_and_a_random_triangulation(raster, rng=np.random.default_rng(3)):
    tris = _grid_tris(5, alternate=False)[:, ::-1]  # clockwise
    r = raster.rasterise(tris, 128)
    assert r.n_covered == 128 * 128 and r.n_twice == 0
    # a jittered grid: no texel lost or doubled along arbitrary shared edges
    n = 9
    xs = np.linspace(0, 1, n + 1)
    P = np.stack(np.meshgrid(xs, xs, indexing="ij"), -1)
    P[1:-1, 1:-1] += rng.uniform(-0.3, 0.3, (n - 1, n - 1, 2)) / n
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    i, j = i.ravel(), j.ravel()
    tri = np.concatenate([np.stack([P[i, j], P[i + 1, j], P[i + 1, j + 1]], 1),
                          np.stack([P[i, j], P[i + 1, j + 1], P[i, j + 1]], 1)])
    r = raster.rasterise(tri, 300)
    assert r.n_covered == 300 * 300 and r.n_twice == 0


def test_overlaps_are_counted_and_the_first_triangle_kept(raster):
    base = _grid_tris(4, 0.0, 0.5)  # covers the lower-left quarter
    moved = base + [0.25, 0.0]  # a copy moved right by half its width: half of it overlaps
    r = raster.rasterise(np.concatenate([base, moved]), 64)
    assert r.n_covered == 32 * 32 + 16 * 32  # the union
    assert r.n_twice == 16 * 32
    assert r.overlap_share == pytest.approx(0.5 * 1024 / 1536)
    both = r.texels[(r.texels % 64 >= 16) & (r.texels % 64 < 32)]
    assert both.size == 16 * 32 and (r.tri[np.isin(r.texels, both)] < base.shape[0]).all()


def test_degenerate_and_outside_triangles_cover_nothing(raster):
    tris = np.array([[[0.1, 0.1], [0.5, 0.5], [0.9, 0.9]],  # zero area
                     [[1.5, 1.5], [2.0, 1.5], [1.5, 2.0]]])  # outside the map
    r = raster.rasterise(tris, 64)
    assert r.n_covered == 0 and r.n_degenerate == 1


def test_bilinear_sampling_is_exact_on_linear_images(raster):
    R = 32
    iy, ix = np.mgrid[0:R, 0:R]
    img = 2.0 * (ix + 0.5) / R - 3.0 * (iy + 0.5) / R
    uv = np.random.default_rng(0).uniform(0.5 / R, 1 - 0.5 / R, (100, 2))
    np.testing.assert_allclose(raster.sample_bilinear(img, uv), 2 * uv[:, 0] - 3 * uv[:, 1], atol=1e-12)
    rgb = np.stack([img, -img, img * 0 + 1], -1)
    np.testing.assert_allclose(raster.sample_bilinear(rgb, uv)[:, 1], -(2 * uv[:, 0] - 3 * uv[:, 1]), atol=1e-12)
