"""pipeline.maps.margin: texels around the UV islands take the value of the nearest island texel
(Blender's *Extend* margin), within ``margin`` pixels, never the background's."""

from __future__ import annotations

import numpy as np


def test_margin_fills_within_margin_pixels_from_the_nearest_island_texel(extension):
    from complex_wrinkle_fields.pipeline.maps.margin import margin_index

    covered = np.zeros((40, 40), bool)
    covered[10:20, 10:20] = True  # island A
    covered[10:20, 30:32] = True  # island B
    dst, src = margin_index(covered, 3)
    assert covered.ravel()[src].all() and not covered.ravel()[dst].any()
    dy, dx = np.divmod(dst, 40)
    sy, sx = np.divmod(src, 40)
    d = np.hypot(dy - sy, dx - sx)
    assert d.max() <= 3 and d.min() >= 1
    # every texel within 3 pixels of an island is filled, none farther
    from scipy import ndimage

    dist = ndimage.distance_transform_edt(~covered)
    np.testing.assert_array_equal(np.sort(dst), np.flatnonzero((dist > 0) & (dist <= 3)))
    # the nearest island: the texel (15, 25) lies 5 from B and 6 from A: not filled (margin 3);
    # with margin 6 it takes B's value
    dst6, src6 = margin_index(covered, 6)
    assert src6[dst6 == 15 * 40 + 25] == 15 * 40 + 30
    e = margin_index(covered, 0)
    assert e[0].size == 0 and e[1].size == 0


def test_nothing_to_fill_gives_empty_index_arrays(extension):
    from complex_wrinkle_fields.pipeline.maps.margin import margin_index

    for covered in (np.zeros((8, 8), bool), np.ones((8, 8), bool)):  # no island; all island
        dst, src = margin_index(covered, 4)
        assert dst.dtype == np.int32 and src.dtype == np.int32 and dst.size == src.size == 0


def test_applying_the_margin_is_one_gather_that_keeps_the_islands(extension):
    from complex_wrinkle_fields.pipeline.maps.margin import margin_index

    covered = np.zeros((16, 24), bool)  # not square: rows and columns must not be swapped
    covered[3:6, 2:9] = True
    image = np.where(covered, np.arange(16 * 24, dtype=float).reshape(16, 24), -1.0)
    dst, src = margin_index(covered, 2)
    filled = image.copy()
    filled.flat[dst] = filled.flat[src]
    np.testing.assert_array_equal(filled[covered], image[covered])  # the islands unchanged
    assert (filled[2, 2:9] == image[3, 2:9]).all()  # the row above the island repeats its border row
    assert (filled[6, 2:9] == image[5, 2:9]).all() and (filled[7, 2:9] == image[5, 2:9]).all()
    assert (filled[3:6, 9] == image[3:6, 8]).all()
    assert (filled[:, 12:] == -1).all() and (filled[9:] == -1).all()  # beyond 2 pixels: the background
