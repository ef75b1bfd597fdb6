"""The authors' examples rebuilt from their inputs (needs ../shared; see conftest).

- The energy at the initial guess equals what the authors' code evaluates there (relative
  1e-5 on the digits it prints), with the edit of each ``data.json``.
- The default (fast) solve ends at an energy no higher than the authors' final energy
  (bunny local: 506.44; they stop there on a small energy change) without adding
  singularities beyond what their schedule's result has.
"""

from __future__ import annotations

import numpy as np
import pytest

from solver.editing import edit_keyframe
from solver.geodesic_path import initial_guess
from solver.interpolate import interpolate, prepare
from solver.io import load_example

INITIAL = {
    "bunny_localRotation": (1187.08, {"kinetic": 1.18659, "unit": 261.645, "compat": 924.25}),
    "bunny_globalRotation": (8371.65, None),
    "torus_globalRotation": (13883.9, None),
}


def _example(shared_dir, name):
    ex = load_example(shared_dir / "data" / name)
    # the authors' global phase of the edited keyframe (their eigenvector phase)
    res = edit_keyframe(ex.mesh, ex.key, ex.regions, phase_convention="authors")
    return ex, res


def _capped(ex, res) -> np.ndarray:
    from solver.geodesic import kinetic_distance_weight

    return kinetic_distance_weight(ex.mesh, res.face_flag) >= 1e10


def _rel(a: float, b: float) -> float:
    return abs(a - b) / abs(b)


@pytest.mark.shared
@pytest.mark.parametrize("name", sorted(INITIAL))
def test_initial_guess_energy_matches_the_authors(shared_dir, name: str) -> None:
    ex, res = _example(shared_dir, name)
    prob = prepare(ex.mesh, ex.key, res.key, ex.settings.num_frame, None if res.is_global else res.face_flag)
    X0 = initial_guess(prob.x0, prob.x1, prob.times)[1:-1]
    en = prob.energy()
    total, terms = INITIAL[name]
    # the authors print 6 significant digits
    assert _rel(en.value(X0), total) < 1e-5, en.value(X0)
    if terms:
        got = {k: float(v.sum()) for k, v in en.terms(X0).items()}
        for k, ref in terms.items():
            assert _rel(got[k], ref) < 1e-5, (k, got[k], ref)
    assert ex.settings.num_frame == (51 if name == "bunny_localRotation" else 50)


@pytest.mark.shared
@pytest.mark.slow
def test_fast_solve_reaches_the_authors_minimum_or_lower_on_bunny_local(shared_dir) -> None:
    ex, res = _example(shared_dir, "bunny_localRotation")
    frames = interpolate(ex.mesh, ex.key, res.key, ex.settings.num_frame, res.face_flag, method="fast")
    info = frames.info
    assert info["converged"], info["stop_reason"]
    assert info["energy"] <= 506.44 * (1 + 1e-4), info["energy"]
    assert info["energy"] < info["initial_energy"]
    # keyframes are kept exactly; z = a * unit phase
    assert np.allclose(frames.z[0], ex.key.z) and np.allclose(frames.z[-1], res.key.z)
    # far from the patch (kinetic weight at its cap) the wrinkles stay still
    assert info["frozen_vertices"] > 0
    assert np.abs(np.diff(frames.z[:, _capped(ex, res)], axis=0)).max() < 1e-6
    sing = info["diagnostics"]["singularities"]
    # the authors' schedule ends with 86..117 singular faces per frame (bench/solve.py --method
    # authors); the keyframes themselves have 86 and 115
    assert sing[0] == 86 and sing[-1] == 115
    assert sing.max() <= 117, sing.tolist()
