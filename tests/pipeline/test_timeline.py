"""``pipeline.timeline``: solved keyframe pairs resampled to one coarse state per scene frame, held
outside the solved span; the checks of segments, frame ranges and solved sources (no bpy)."""

from __future__ import annotations

import numpy as np
import pytest
from _bake_helpers import bare_module, grid, plane_wave_segments


@pytest.fixture(scope="module")
def tl():
    return bare_module("pipeline.timeline")


@pytest.fixture(scope="module")
def BakeError():
    return bare_module("pipeline.errors").BakeError


def _segments(tl, key_frames=(1, 9, 17), n_per_segment=None):
    V, F = grid(5)
    return V, F, [tl.Segment(a, b, tl.guide_frames(z, om))
                  for a, b, z, om in plane_wave_segments(V, F, key_frames, n_per_segment=n_per_segment)]


def test_one_guide_frame_per_scene_frame_is_used_as_it_is(tl):
    _, _, segs = _segments(tl)
    t = tl.Timeline(segs, 1, 17)
    assert t.n_frames == 17 and t.scene_frames.tolist() == list(range(1, 18))
    for f in (1, 4, 9, 12, 17):
        s = segs[0] if f <= 9 else segs[1]
        omega, z = t.coarse_frame(f)
        np.testing.assert_array_equal(z, s.frames.z[f - s.frame_a])
        np.testing.assert_array_equal(omega, s.frames.omega[f - s.frame_a])
    assert len(list(t)) == 17


def test_fewer_guide_frames_are_resampled_hitting_each_guide_frame(tl):
    """Frames 1..9 from 5 guide frames at times 0, 1/4, ..., 1: scene frames 1, 3, 5, 7, 9 are the
    guide frames themselves, the frames between lie between their neighbours."""
    _, _, segs = _segments(tl, (1, 9), n_per_segment=5)
    t = tl.Timeline(segs, 1, 9)
    g = segs[0].frames
    for i, f in enumerate((1, 3, 5, 7, 9)):
        np.testing.assert_allclose(t.coarse_frame(f)[1], g.z[i], atol=1e-15)
        np.testing.assert_allclose(t.coarse_frame(f)[0], g.omega[i], atol=1e-15)
    omega, _ = t.coarse_frame(2)
    lo, hi = np.minimum(g.omega[0], g.omega[1]), np.maximum(g.omega[0], g.omega[1])
    assert (omega >= lo - 1e-12).all() and (omega <= hi + 1e-12).all()
    assert not np.allclose(omega, g.omega[0]) and not np.allclose(omega, g.omega[1])


def test_frames_outside_the_solved_span_hold_the_first_and_last_keyframe(tl):
    _, _, segs = _segments(tl, (5, 9, 13))
    t = tl.Timeline(list(reversed(segs)), 1, 20)  # any order: sorted by their first frame
    assert [s.frame_a for s in t.segments] == [5, 9]
    for f in (1, 4, 5):
        np.testing.assert_array_equal(t.coarse_frame(f)[1], segs[0].frames.z[0])
    for f in (13, 14, 20):
        np.testing.assert_array_equal(t.coarse_frame(f)[1], segs[1].frames.z[-1])


def test_bad_segments_and_ranges_are_refused(tl, BakeError):
    _, _, segs = _segments(tl)
    with pytest.raises(BakeError, match="No solved frames: solve the wrinkle animation before baking"):
        tl.Timeline([], 1, 10)
    with pytest.raises(BakeError, match=r"frame range 9..9: keyframes must be on increasing frames"):
        tl.Timeline([tl.Segment(9, 9, segs[0].frames)], 1, 10)
    one = tl.guide_frames(segs[0].frames.z[:1], segs[0].frames.omega[:1])
    with pytest.raises(BakeError, match=r"Solved segment 1..9 has 1 guide frames \(need >= 2\)"):
        tl.Timeline([tl.Segment(1, 9, one)], 1, 10)
    with pytest.raises(BakeError, match=r"Bake frame range 10..3 is empty"):
        tl.Timeline(segs, 10, 3)


def test_solved_source_checks_and_frame_range(tl, BakeError):
    V, F, segs = _segments(tl)
    src = tl.SolvedSource(V, F, segs)
    src.check("Cloth")
    assert src.frame_range == (1, 17) and src.fingerprint is None and not src.deforming
    with pytest.raises(BakeError, match="No solved frames for 'Cloth'"):
        tl.SolvedSource(V, F, []).check("Cloth")
    with pytest.raises(BakeError, match=r"have 25 vertices but the mesh has 24: the topology changed"):
        tl.SolvedSource(V[:-1], F, segs).check("Cloth")


def test_guide_frames_from_stored_arrays(tl):
    z = np.exp(1j * np.arange(6.0)).reshape(2, 3) * 2
    g = tl.guide_frames(z, np.ones((2, 4), dtype=np.float32))
    assert g.z.dtype == np.complex128 and g.omega.dtype == np.float64
    np.testing.assert_allclose(g.amp, 2.0)
    np.testing.assert_array_equal(g.times, [0.0, 1.0])
    np.testing.assert_array_equal(tl.guide_frames(z, np.ones((2, 4)), times=[0.0, 0.5]).times, [0.0, 0.5])
