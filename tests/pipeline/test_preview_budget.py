"""The preview's level from a vertex budget (``pipeline.preview_budget``, no bpy): the Loop
counts are the upsampler's own, and the level is the most that fits."""

from __future__ import annotations

import pytest

from solver.mesh import TriMesh
from solver.upsample import Upsampler
from tests._procedural import grid


@pytest.fixture(scope="module")
def budget(extension):
    from complex_wrinkle_fields.pipeline import preview_budget

    return preview_budget


@pytest.mark.parametrize("n", [3, 6])
def test_counts_are_the_upsamplers(budget, n: int) -> None:
    mesh = grid(n=n, size=1.0, jitter=0.1)  # a boundary
    for levels in range(3):
        up = Upsampler(mesh.V, mesh.F, levels)
        fine = TriMesh(up.positions, up.faces)
        assert budget.fine_counts(mesh.nV, mesh.nE, mesh.nF, levels) == (up.n_vertices, fine.nE, fine.nF)


def test_the_most_levels_within_the_budget(budget) -> None:
    fine_counts, levels_for_budget = budget.fine_counts, budget.levels_for_budget
    ball = (10_242, 30_720, 20_480)  # Blender's icosphere, 6 subdivisions (closed: V - E + F = 2)
    assert fine_counts(*ball, 1)[0] == 40_962 and fine_counts(*ball, 2)[0] == 163_842
    assert levels_for_budget(*ball, 50_000) == 1
    assert levels_for_budget(*ball, 163_842) == 2 and levels_for_budget(*ball, 163_841) == 1
    assert levels_for_budget(*ball, 10_000) == 0  # even the coarse mesh is over: the coarse mesh
    assert levels_for_budget(12, 30, 20, 10**12) == 6  # never past solver.upsample.MAX_LEVELS
    assert levels_for_budget(12, 30, 20, 10**12, max_levels=3) == 3
    # a moving base: a third of the budget (its geometry is upsampled anew every frame)
    sleeve = (192, 552, 360)  # tests/_rigs.py's open tube, triangulated (V - E + F = 0): 4 levels, 46,272
    assert fine_counts(*sleeve, 4)[0] == 46_272
    assert levels_for_budget(*sleeve, 50_000) == 4 and levels_for_budget(*sleeve, 50_000, moving=True) == 3
    assert levels_for_budget(*sleeve, 3 * 46_272, moving=True) == 4
