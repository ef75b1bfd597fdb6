"""pipeline/fine_positions.py: the bake's fine positions on a static base come from the float32
``Upsampler.heights`` path; they stay within 1e-6 of the bounding box of the float64 surface
(what bakes wrote before, rounded to float32)."""

from __future__ import annotations

import numpy as np
import pytest
from _bake_helpers import grid, plane_wave_segments

KEY_FRAMES = (1, 5, 9)


@pytest.fixture(scope="module")
def mods(extension):
    from complex_wrinkle_fields.pipeline import bake_pool, fine_positions, timeline
    from complex_wrinkle_fields.solver.upsample import Upsampler

    return fine_positions, timeline, bake_pool, Upsampler


def _timeline(timeline, n=9, amp=0.03, wavelength=0.5):
    V, F = grid(n)
    segs = plane_wave_segments(V, F, KEY_FRAMES, amp=amp, wavelength=wavelength)
    src = timeline.SolvedSource(V, F, [timeline.Segment(a, b, timeline.guide_frames(z, om)) for a, b, z, om in segs])
    return src, timeline.Timeline(list(src.segments), KEY_FRAMES[0], KEY_FRAMES[-1])


@pytest.mark.parametrize("scale", [1.0, 3.0])
def test_static_bake_within_1e6_of_bbox_of_float64_surface(mods, scale):
    """The float32 heights change the arithmetic (measured: 1.6e-9 of the bounding box on
    bench/bake.py's 200 x 508K bake; a quarter of the values, all z, a few float32 steps off): pinned here
    at 1e-6 of the bounding box against the float64 ``frame().displaced`` rounded to float32."""
    fine_positions, timeline, bake_pool, Upsampler = mods
    src, tl = _timeline(timeline)
    up = Upsampler(src.V, src.F, 3)
    assert bake_pool.has_heights(up)
    got = np.asarray(list(fine_positions.iter_fine_positions(up, tl, scale=scale)))
    ref = np.asarray([up.frame(om, z).displaced(scale) for om, z in tl]).astype(np.float32)
    assert got.dtype == np.float32 and got.shape == ref.shape == (tl.n_frames, up.n_vertices, 3)
    bbox = float(np.linalg.norm(ref.reshape(-1, 3).max(0) - ref.reshape(-1, 3).min(0)))
    err = float(np.abs(got.astype(np.float64) - ref).max())
    print(f"scale {scale}: max |float32 bake - float64 surface| = {err:.2e} = {err / bbox:.2e} of the bounding box")
    assert err <= 1e-6 * bbox
    assert np.abs(ref - up.positions.astype(np.float32)).max() > 0.02 * scale  # the wrinkles are there


def test_offset_only_static_path(mods):
    """``offset_rest``: the rest shape plus the float32 offset along the normals, as the worker
    pool computes it (same bits)."""
    fine_positions, timeline, bake_pool, Upsampler = mods
    src, tl = _timeline(timeline)
    up = Upsampler(src.V, src.F, 2)
    rest = up.positions + np.array([0.0, 0.0, 0.5])
    got = np.asarray(list(fine_positions.iter_fine_positions(up, tl, offset_rest=rest)))
    pool = np.asarray(list(bake_pool.iter_positions(up, tl, processes=2, base=rest)))
    np.testing.assert_array_equal(got, pool)
    h = np.asarray([up.frame(om, z).z.real for om, z in tl])
    want = rest[None] + h[..., None] * up.normals[None]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)


def test_upsampler_without_heights_keeps_the_frame_path(mods):
    """A stand-in with only ``frame`` (no ``heights``) is displaced from its frames as before."""
    fine_positions, timeline, bake_pool, Upsampler = mods
    src, tl = _timeline(timeline, n=5)
    up = Upsampler(src.V, src.F, 1)

    class FrameOnly:
        faces, n_vertices = up.faces, up.n_vertices

        def frame(self, omega, z, V=None):
            return up.frame(omega, z, V)

    assert not bake_pool.has_heights(FrameOnly())
    got = np.asarray(list(fine_positions.iter_fine_positions(FrameOnly(), tl, scale=2.0)))
    ref = np.asarray([up.frame(om, z).displaced(2.0) for om, z in tl])
    np.testing.assert_allclose(got, ref, rtol=0, atol=2e-7 * np.abs(ref).max())
