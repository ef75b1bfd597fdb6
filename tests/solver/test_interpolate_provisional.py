"""solver.interpolate.provisional: results while the solve refines (stages, order, fresh
arrays, the final result unchanged; callback errors end the solve)."""

from __future__ import annotations

import numpy as np
import pytest

from solver.interpolate import GuideFrames, SolveOptions, interpolate, prepare
from solver.interpolate.provisional import frame_energies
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
    assert "iterate" in stages
    if method == "fast":  # results from every time level (7 -> 13 -> 25 frames)
        assert {info["level_frames"] for info, _, _ in seen if info["stage"] == "iterate"} == {13, 25}
    assert with_cb.info["provisional_results"] == len(seen) and [i["index"] for i, _, _ in seen] == list(range(1, len(seen) + 1))
    for info, frames, _ in seen:
        assert info["provisional"] and frames.info is not None and frames.info["provisional"]
        assert frames.z.shape == (n, mesh.nV) and frames.omega.shape == (n, mesh.nE) and np.isfinite(frames.z).all()
        assert np.array_equal(frames.z[0], with_cb.z[0]) and np.array_equal(frames.z[-1], with_cb.z[-1])
    # the callback's arrays are its own: later iterations do not overwrite them
    assert not np.array_equal(seen[0][1].z, with_cb.z)
    # never worse than the result sent before: the energy on the full grid, and per frame
    energy = prepare(mesh, key0, key1, n).energy()
    sent = [info["energy"] for info, _, _ in seen]
    assert all(b <= a for a, b in zip(sent, sent[1:], strict=False)) and sent[-1] < sent[0]
    for info, frames, _ in seen:
        e = frame_energies(energy, frames.z / frames.amp)
        np.testing.assert_allclose(info["frame_energy"], e, rtol=1e-12)
        assert abs(e.sum() - info["energy"]) <= 1e-9 * info["energy"]
    assert sent[-1] >= with_cb.info["energy"] * (1 - 1e-12)  # the final result is the best


def test_frame_energies_sum_to_the_energy(rotated_plane_wave) -> None:
    mesh, key0, key1 = rotated_plane_wave
    prob = prepare(mesh, key0, key1, 7)
    X = interpolate(mesh, key0, key1, 7).z / prob.amp
    en = prob.energy()
    e = frame_energies(en, X)
    assert e.shape == (7,) and (e > 0).all()
    assert abs(e.sum() - en.value(X[1:-1])) <= 1e-12 * e.sum()
    t = en.terms(X[1:-1])
    assert e[0] == 0.5 * t["kinetic"][0] and e[-1] == 0.5 * t["kinetic"][-1]


def test_provisional_callback_errors_end_the_solve(rotated_plane_wave) -> None:
    mesh, key0, key1 = rotated_plane_wave

    def boom(frames, info):
        raise KeyError("stop here")

    with pytest.raises(KeyError, match="stop here"):
        interpolate(mesh, key0, key1, 5, on_provisional=boom)
