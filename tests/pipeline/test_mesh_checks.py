"""What a mesh must pass at Generate so that no later step refuses it (``pipeline/mesh_checks.py``),
without bpy: loose vertices, near-degenerate faces, and non-manifold vertices (the upsampler's own
check, so generate and bake can never disagree)."""

from __future__ import annotations

import numpy as np
import pytest
from _bake_helpers import bare_module, grid


@pytest.fixture(scope="module")
def mc():
    return bare_module("pipeline.mesh_checks")


def _bowtie() -> tuple[np.ndarray, np.ndarray]:
    """Two fans of three triangles meeting only at vertex 0: every edge is manifold, vertex 0 is not."""
    ang = np.linspace(0.0, np.pi / 2, 4)
    ring = np.stack([np.cos(ang), np.sin(ang), np.zeros(4)], 1)
    V = np.vstack([[0.0, 0.0, 0.0], ring, -ring])
    F = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 5, 6], [0, 6, 7], [0, 7, 8]])
    return V, F


def test_a_non_manifold_vertex_is_refused_at_the_step_that_takes_the_mesh(mc):
    errors, upsample = bare_module("pipeline.errors"), bare_module("solver.upsample")
    V, F = _bowtie()
    bare_module("solver.mesh").TriMesh(V, F)  # the solve's own check lets it through ...
    with pytest.raises(ValueError, match="non-manifold"):
        upsample.Upsampler(V, F, 1)  # ... the bake's does not
    with pytest.raises(errors.MeshError, match=r"'Bowtie' cannot be subdivided for the bake and the preview: .*vertex 0.*"
                       r"Select All by Trait > Non Manifold"):
        mc.check_mesh(V, F, "Bowtie")


def test_a_good_mesh_passes(mc):
    V, F = grid(6)
    mc.check_mesh(V, F, "Grid")
