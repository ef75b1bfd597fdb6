"""solver.interpolate.problem: the problem of one keyframe pair (keyframe ends, time grids,
frozen vertices, input checks) and resampling guide frames to output frames."""

from __future__ import annotations

import numpy as np
import pytest

from solver.editing import Region, edit_keyframe
from solver.interpolate import FREEZE_WEIGHT, interpolate, prepare, resample
from tests._procedural import patch_edit_grid, rotated_wave_grid


@pytest.fixture(scope="module")
def rotated_plane_wave():
    # 1.6 wavelengths across: a 90 degree rotation far from the pivot moves the phase too fast
    # for a vortex-free path to be cheapest on much finer waves (then CWF creates vortices).
    return rotated_wave_grid(16, wavelength=1.25)


@pytest.fixture(scope="module")
def local_edit():
    return patch_edit_grid(12, wavelength=0.6, rotate_deg=60.0)


def test_plane_wave_keyframe_is_compatible(rotated_plane_wave) -> None:
    mesh, key0, key1 = rotated_plane_wave
    prob = prepare(mesh, key0, key1, 3)
    # C = 0 at both keyframes, with the adjusted 1-forms the energy uses
    for om, x in ((prob.omega_hat[0], prob.x0), (prob.omega_hat[-1], prob.x1)):
        r = x[mesh.E[:, 0]] * np.exp(1j * om) - x[mesh.E[:, 1]]
        assert np.abs(r).max() < 1e-9
    assert np.abs(prob.delta[0]).max() < 1e-9


def test_coarse_grids_keep_the_keyframes_and_the_frozen_vertices(local_edit) -> None:
    """``on_times`` rebuilds only the time-grid fields: the keyframe ends (omega_hat, delta and
    amp at t = 0, 1) are the fine grid's, and the frozen vertices are those of ``FREEZE_WEIGHT``."""
    from solver.geodesic import kinetic_distance_weight

    mesh, key0, key1, flag = local_edit
    prob = prepare(mesh, key0, key1, 9, flag)
    coarse = prob.on_times(np.linspace(0.0, 1.0, 5))
    assert coarse.n_frames == 5 and coarse.local and not coarse.deforming
    for a, b in ((coarse.omega_hat, prob.omega_hat), (coarse.delta, prob.delta), (coarse.amp, prob.amp)):
        np.testing.assert_allclose(a[[0, -1]], b[[0, -1]], rtol=0, atol=1e-12)
    np.testing.assert_allclose(coarse.amp[2], prob.amp[4], atol=1e-12)  # t = 1/2 on both grids
    assert np.array_equal(coarse.frozen, prob.frozen)
    assert np.array_equal(prob.frozen, kinetic_distance_weight(mesh, flag) >= FREEZE_WEIGHT)
    assert prob.frozen.any() and (~prob.frozen).any()
    assert not prepare(mesh, key0, key1, 9).frozen.any()  # a global edit freezes nothing


def test_resample_hits_guide_frames_and_blends_between(rotated_plane_wave) -> None:
    mesh, key0, key1 = rotated_plane_wave
    g = interpolate(mesh, key0, key1, 5, method="linear")
    r = resample(g, 9)  # every other output frame is a guide frame
    assert np.allclose(r.z[::2], g.z) and np.allclose(r.omega[::2], g.omega)
    assert np.allclose(r.z[1], 0.5 * (g.z[0] + g.z[1]))
    with pytest.raises(ValueError):
        resample(g, 1)


def test_mismatched_keyframes_are_refused(rotated_plane_wave) -> None:
    from solver.keyframe import Keyframe

    mesh, key0, key1 = rotated_plane_wave
    short = Keyframe(omega=key1.omega[:-1], amp=key1.amp, z=key1.z)
    with pytest.raises(ValueError, match="omega|edges|nE"):
        interpolate(mesh, key0, short, 5)


@pytest.mark.parametrize("part, value", [("omega", np.nan), ("amp", np.inf), ("z", complex(np.nan, 0.0))])
def test_non_finite_values_written_after_construction_are_refused(rotated_plane_wave, part: str, value) -> None:
    import warnings

    mesh, key0, key1 = rotated_plane_wave
    bad = key1.copy()
    getattr(bad, part)[3] = value  # a caller writes into the arrays after building the Keyframe
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a ValueError, not NaN frames with a RuntimeWarning
        with pytest.raises(ValueError, match=f"key1 {part} has 1 NaN or infinite values"):
            interpolate(mesh, key0, bad, 5)
        with pytest.raises(ValueError, match=f"key {part} has 1 NaN or infinite values"):
            edit_keyframe(mesh, bad, [Region(select_all=True, rotate_deg=30.0)])


@pytest.mark.parametrize("n_frames", [9.0, 9.5, "9", True, 1])
def test_n_frames_must_be_an_integer_of_at_least_two(rotated_plane_wave, n_frames) -> None:
    mesh, key0, key1 = rotated_plane_wave
    with pytest.raises(ValueError, match="n_frames"):
        interpolate(mesh, key0, key1, n_frames)
