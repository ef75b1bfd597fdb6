"""solver.interpolate.provisional: results while the solve refines (stages, order, fresh
arrays, the final result unchanged; callback errors end the solve)."""

from __future__ import annotations

import numpy as np
import pytest

from solver.interpolate import GuideFrames, SolveOptions, interpolate
from tests._procedural import rotated_wave_grid


@pytest.fixture(scope="module")
def rotated_plane_wave():
    # 1.6 wavelengths across: a 90 degree rotation far from the pivot moves the phase too fast
    # for a vortex-free path to be cheapest on much finer waves (then CWF creates vortices).
    return rotated_wave_grid(16, wavelength=1.25)


@pytest.mark.parametrize("method", ["fast", "authors"])
def test_provisional_results_arrive_early_and_leave_the_result_unchanged(rotated_plane_wave, method: str) -> None:
    mesh, key0, key1 = rotated_plane_wave
    n = 25 if method == "fast" else 9  # fast: coarse levels 7 -> 13 -> 25
    seen: list[tuple[dict, GuideFrames, int]] = []
    iters: list[int] = []

    def on_prov(frames: GuideFrames, info: dict) -> None:
        seen.append((dict(info), frames, len(iters)))

    with_cb = interpolate(mesh, key0, key1, n, method=method, progress=lambda it, f, g: iters.append(it),
                          on_provisional=on_prov, options=SolveOptions(provisional_interval=0.0))
    plain = interpolate(mesh, key0, key1, n, method=method)
    assert np.array_equal(with_cb.z, plain.z) and np.array_equal(with_cb.omega, plain.omega)
    assert with_cb.info["energy"] == plain.info["energy"]
    stages = [info["stage"] for info, _, _ in seen]
    assert stages[0] == "initial_guess" and seen[0][2] == 0  # before the first Newton iteration
    assert "iterate" in stages and ("level" in stages) == (method == "fast")
    assert with_cb.info["provisional_results"] == len(seen) and [i["index"] for i, _, _ in seen] == list(range(1, len(seen) + 1))
    for info, frames, _ in seen:
        assert info["provisional"] and frames.info is not None and frames.info["provisional"]
        assert frames.z.shape == (n, mesh.nV) and frames.omega.shape == (n, mesh.nE) and np.isfinite(frames.z).all()
        assert np.array_equal(frames.z[0], with_cb.z[0]) and np.array_equal(frames.z[-1], with_cb.z[-1])
    # the callback's arrays are its own: later iterations do not overwrite them
    assert not np.array_equal(seen[0][1].z, with_cb.z)


def test_provisional_callback_errors_end_the_solve(rotated_plane_wave) -> None:
    mesh, key0, key1 = rotated_plane_wave

    def boom(frames, info):
        raise KeyError("stop here")

    with pytest.raises(KeyError, match="stop here"):
        interpolate(mesh, key0, key1, 5, on_provisional=boom)
