"""Heat-method distance and the local-edit kinetic weight (the authors' distance weight)."""

from __future__ import annotations

import numpy as np
import pytest
from _procedural import cylinder, grid

from solver.editing import edit_keyframe
from solver.geodesic import HeatGeodesics, heat_geodesic_distance, kinetic_distance_weight
from solver.io import load_example


def test_heat_distance_on_flat_grid():
    m = grid(31)
    c = 15 * 31 + 15
    d = heat_geodesic_distance(m, np.array([c]))
    true = np.linalg.norm(m.V - m.V[c], axis=1)
    assert d[c] == pytest.approx(0, abs=1e-12)
    # relative to the largest distance: measured 3.8% max, 1.2% mean (the usual heat-method bias)
    assert np.abs(d - true).max() < 0.05 * true.max() and np.abs(d - true).mean() < 0.02 * true.max()
    hg = HeatGeodesics(m)
    src = m.V[:, 0] == 0  # the left border: distance is x
    d2 = hg.distance(src)
    assert np.abs(d2 - m.V[:, 0]).max() < 0.05
    with pytest.raises(ValueError, match="at least one source"):
        hg.distance(np.zeros(m.nV, bool))


def test_heat_distance_on_cylinder_is_geodesic():
    c = cylinder(48, 20, radius=1.0, height=3.0)
    src = np.flatnonzero(c.V[:, 2] == 0)  # bottom loop: distance = height
    d = heat_geodesic_distance(c, src)
    assert np.abs(d - c.V[:, 2]).max() < 0.06


def test_kinetic_weight_global_and_local():
    m = grid(20)
    assert np.array_equal(kinetic_distance_weight(m, None), np.ones(m.nV))
    assert np.array_equal(kinetic_distance_weight(m, np.zeros(m.nF, np.int8)), np.ones(m.nV))
    ff = np.zeros(m.nF, np.int8)
    ff[:20] = 1
    ff[20:40] = -1
    w = kinetic_distance_weight(m, ff)
    src = np.zeros(m.nV, bool)
    src[m.F[ff != 0].ravel()] = True
    assert (w[src] == 1).all() and (w[~src] > 1).all() and w.max() <= 1e10
    assert (w[~src] == 1e10).any()  # sigma = max(d)/8: the farthest vertices hit the cap
    with pytest.raises(ValueError, match="face_flag must have shape"):
        kinetic_distance_weight(m, ff[:-1])


def test_bunny_kinetic_weight_cap_count(shared_dir):
    ex = load_example(shared_dir / "data" / "bunny_localRotation")
    r = edit_keyframe(ex.mesh, ex.key, ex.regions, phase_convention="authors")
    w = kinetic_distance_weight(ex.mesh, r.face_flag)
    assert (w >= 1e10).sum() == 134  # as counted on the authors' setup (issue 3)
    src = np.zeros(ex.mesh.nV, bool)
    src[ex.mesh.F[r.face_flag != 0].ravel()] = True
    assert src.sum() == 105 and np.array_equal(w == 1, src)
