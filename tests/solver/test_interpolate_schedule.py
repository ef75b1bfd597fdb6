"""solver.interpolate.schedule: the fast schedule (time levels, their starts, iteration
counts and budget, determinism, the CG path) and its knobs."""

from __future__ import annotations

import numpy as np
import pytest

from solver.interpolate import ScheduleOptions, SolveOptions, interpolate, time_levels
from tests._procedural import patch_edit_grid, rotated_wave_grid


@pytest.fixture(scope="module")
def rotated_plane_wave():
    # 1.6 wavelengths across: a 90 degree rotation far from the pivot moves the phase too fast
    # for a vortex-free path to be cheapest on much finer waves (then CWF creates vortices).
    return rotated_wave_grid(16, wavelength=1.25)


@pytest.fixture(scope="module")
def local_edit():
    return patch_edit_grid(12, wavelength=0.6, rotate_deg=60.0)


@pytest.fixture(scope="module")
def global_edit():
    return rotated_wave_grid(12, wavelength=0.8)


def test_time_levels_halve_down_to_the_coarsest() -> None:
    assert time_levels(51) == [7, 13, 26, 51]
    assert time_levels(51, 13) == [13, 26, 51]
    assert time_levels(9, 7) == [9] and time_levels(13, 7) == [7, 13] and time_levels(3, 7) == [3]
    for n in range(2, 120):
        lv = time_levels(n, 7)
        assert lv[-1] == n and all(b == 2 * a - 1 or b == 2 * a for a, b in zip(lv, lv[1:], strict=False))


def test_schedule_options_choose_the_levels(local_edit) -> None:
    mesh, key0, key1, flag = local_edit
    out = interpolate(mesh, key0, key1, 13, flag, options=SolveOptions(schedule=ScheduleOptions(coarsest_local=13)))
    assert [lv["frames"] for lv in out.info["levels"] if not lv.get("polish_frozen")] == [13]
    out = interpolate(mesh, key0, key1, 13, flag)
    assert [lv["frames"] for lv in out.info["levels"] if not lv.get("polish_frozen")] == [7, 13]


@pytest.mark.parametrize("n_frames", [25, 5])
def test_fast_path_reports_progress_from_its_first_time_level(rotated_plane_wave, n_frames: int) -> None:
    mesh, key0, key1 = rotated_plane_wave
    seen = []
    out = interpolate(mesh, key0, key1, n_frames, progress=lambda it, f, g: seen.append(it))
    levels = out.info["levels"]
    if n_frames == 25:
        assert len(levels) >= 2  # coarse-to-fine ran
    assert seen[0] == 1 and all(b == a + 1 for a, b in zip(seen, seen[1:], strict=False))
    assert len(seen) == sum(lv["iterations"] for lv in levels if not lv.get("polish_frozen"))


def test_global_single_level_and_local_solves_converge_below_the_authors_schedule(local_edit, global_edit) -> None:
    """Both starts reach a minimum no higher than the authors' schedule from theirs here (to the
    fast path's stopping tolerance)."""
    mesh, key0, key1, flag = local_edit
    fast = interpolate(mesh, key0, key1, 7, flag)
    authors = interpolate(mesh, key0, key1, 7, flag, method="authors")
    assert fast.info["converged"] and fast.info["energy"] <= authors.info["energy"] * (1 + 1e-6)
    mesh, key0, key1 = global_edit
    fast = interpolate(mesh, key0, key1, 7)
    authors = interpolate(mesh, key0, key1, 7, method="authors")
    assert fast.info["converged"] and fast.info["energy"] <= authors.info["energy"] * (1 + 1e-6)


@pytest.mark.parametrize("max_iter", [1, 2, 5])
def test_unit_continuation_keeps_to_the_iteration_limit(local_edit, max_iter) -> None:
    """The stages and the final solve share ``max_iter`` (at least one iteration is left for the
    own weight, so the result is never the stage's)."""
    mesh, key0, key1, flag = local_edit
    with pytest.warns(RuntimeWarning, match="iteration limit"):
        out = interpolate(mesh, key0, key1, 9, flag, options=SolveOptions(max_iter=max_iter))
    first = out.info["levels"][0]
    assert first["iterations"] == max_iter and out.info["stop_reason"] == "max_iter"


def test_default_path_is_deterministic_and_local_edits_take_the_cg_path() -> None:
    """Same input, same bits (twice in one process); a local edit's solve reuses factorisations
    for CG (fewer factorisations than Newton iterations)."""
    mesh, key0, key1, flag = patch_edit_grid(14)
    runs = [interpolate(mesh, key0, key1, 9, flag) for _ in range(2)]
    assert np.array_equal(runs[0].z, runs[1].z) and runs[0].info["energy"] == runs[1].info["energy"]
    info = runs[0].info
    assert info["cg_iterations"] > 0 and info["factorizations"] < info["iterations"]


def test_global_unit_stages_start_at_their_problem_size(global_edit, monkeypatch) -> None:
    """A global edit's first level runs ``global_unit_stages`` only from ``global_stage_unknowns``
    unknowns (2 x vertices x interior frames) on; with them the solve still converges below the
    authors' schedule, and the default leaves this small edit without them."""
    import importlib

    level_mod = importlib.import_module("solver.interpolate.level")
    seen = []
    real = level_mod.continue_unit

    def spy(red, solver, y, opts, stages, *a):
        seen.append(tuple(stages))
        return real(red, solver, y, opts, stages, *a)

    monkeypatch.setattr(level_mod, "continue_unit", spy)
    mesh, key0, key1 = global_edit
    unknowns = 2 * mesh.nV * 5
    interpolate(mesh, key0, key1, 7)
    assert seen == [] and unknowns < ScheduleOptions().global_stage_unknowns
    for at, stages in ((unknowns + 1, []), (unknowns, [(0.01, 0.1)])):
        seen.clear()
        out = interpolate(mesh, key0, key1, 7, options=SolveOptions(schedule=ScheduleOptions(global_stage_unknowns=at)))
        assert seen == stages and out.info["converged"]
    authors = interpolate(mesh, key0, key1, 7, method="authors")
    assert out.info["energy"] <= authors.info["energy"] * (1 + 1e-6)
