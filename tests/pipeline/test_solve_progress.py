"""``pipeline.solve_progress.SolveProgress``, the solve's progress estimate, without bpy.

The module is loaded from the source tree as a bare package (the extension's ``__init__``, which
registers bpy classes, is not run), as the job runner's worker loads ``solver``: nothing here needs
bpy.  The estimate never decreases, stays below 1 (the caller shows 1 when the result is there),
gives each time level of the solver's schedule its share, and follows a real solve's reports
through the job's progress listener (``pipeline.solve_jobs.Job.add_listener``).
"""

from __future__ import annotations

import importlib
import sys
import types
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
BARE = "cwf_bare_progress"


@pytest.fixture(scope="module")
def bare():
    """``pipeline`` and ``solver`` of the source tree under a bare root package (no bpy)."""
    if BARE not in sys.modules:
        root = types.ModuleType(BARE)
        root.__path__ = [str(REPO)]
        sys.modules[BARE] = root
    return types.SimpleNamespace(
        progress=importlib.import_module(f"{BARE}.pipeline.solve_progress"),
        jobs=importlib.import_module(f"{BARE}.pipeline.solve_jobs"),
        interpolate=importlib.import_module(f"{BARE}.solver.interpolate"),
    )


def test_weights_are_the_schedules_levels(bare):
    """A level's share of its pair is its frame count over the pair's (its cost); the local and
    global schedules start at their own coarsest level."""
    ip = bare.interpolate
    est = bare.progress.SolveProgress(51, [True, False])
    for w, coarsest in zip(est.weights, (ip.COARSEST_LOCAL, ip.COARSEST_GLOBAL)):
        lv = ip.time_levels(51, coarsest)
        assert len(lv) > 1 and lv[-1] == 51
        np.testing.assert_allclose(w, np.array(lv) / sum(lv))
    assert len(est.weights[0]) > len(est.weights[1])  # the local schedule starts coarser
    assert bare.progress.SolveProgress(5, [False]).weights == [[1.0]]  # one level when too few frames


def test_never_decreases_and_stays_below_one(bare):
    """Random report sequences (pairs in order, iterations counted over a pair, gradients that rise
    and fall, NaN): the fraction is monotone and at most CAP < 1."""
    sp = bare.progress
    rng = np.random.default_rng(7)
    for trial in range(200):
        n_seg = int(rng.integers(1, 4))
        est = sp.SolveProgress(int(rng.integers(3, 60)), list(rng.random(n_seg) < 0.5))
        vals = []
        for seg in range(n_seg):
            for it in range(1, int(rng.integers(1, 40))):
                g = float(10.0 ** rng.uniform(-9, 3)) if rng.random() > 0.05 else float("nan")
                vals.append(est.update(seg, it, g))
        assert vals == sorted(vals), trial
        assert all(0.0 <= v <= sp.CAP < 1.0 for v in vals), trial
    assert sp.SolveProgress(5, [False]).update(0, 10**6, 0.0) == sp.CAP  # one level converged: not done


def test_pairs_solved_at_once_each_keep_their_own_estimate(bare):
    """Interleaved reports of pairs solved at once (the pair pool): a report of pair 1 does not
    count pair 0 as done, each pair keeps its own level, and the fraction is the mean of the
    pairs' shares (the serial estimate would have jumped to past one half at pair 1's first
    report)."""
    sp = bare.progress
    serial = sp.SolveProgress(5, [False, False])  # one level per pair
    serial.update(0, 1, 1.0)
    assert serial.update(1, 1, 1.0) > 0.5  # one after another: pair 0 is done
    est = sp.SolveProgress(5, [False, False], concurrent=True)
    a = est.update(0, 1, 1.0)
    b = est.update(1, 1, 1.0)
    assert 0.0 < a < b < 0.5  # both started, neither done
    assert b == pytest.approx((est.pairs[0].share + est.pairs[1].share) / 2)
    for it in range(2, 30):  # pair 1 converges, pair 0 waits
        c = est.update(1, it, 10.0 ** -it)
    assert est.pairs[1].share == pytest.approx(1.0, abs=0.05) and est.pairs[0].share < 0.5
    assert 0.5 < c < 0.8
    two = sp.SolveProgress(51, [False, False], concurrent=True)  # several levels: each pair its own
    two.update(0, 1, 1e-3)
    two.update(1, 1, 1e-3)
    two.update(0, 2, 1.0)  # pair 0's level 2 begins (the gradient jumps), pair 1 stays on level 0
    assert (two.pairs[0].level, two.pairs[1].level) == (1, 0)


def test_levels_follow_the_gradient_jump(bare):
    """A new level shows as the gradient jumping up by over 100x from below 1e-2; the bar is then
    past the levels done; a jump from higher up, or past the last level, is not a new level."""
    sp, tol = bare.progress, bare.interpolate.GRAD_TOL
    est = sp.SolveProgress(25, [True])  # local: 7, 13, 25 frames
    w = est.weights[0]
    assert len(w) == 3
    for it, g in enumerate([10.0, 1e-1, 1e-3, tol], start=1):
        est.update(0, it, g)
    assert est.level == 0 and est.fraction < w[0]
    est.update(0, 5, 1.0)  # up from 1e-6: the second level
    assert est.level == 1 and est.it0 == 4 and est.fraction >= w[0]
    est.update(0, 6, 1e-1)
    est.update(0, 7, 50.0)  # up from 1e-1: still the second level (it was not converged)
    assert est.level == 1
    for it, g in ((8, 1e-4), (9, 1.0), (10, 1e-5), (11, 1.0)):
        est.update(0, it, g)
    assert est.level == 2 == len(w) - 1  # and no level past the last
    assert est.fraction >= w[0] + w[1]
    est.update(1, 1, 10.0)  # the next pair starts at its first level
    assert (est.seg, est.level, est.it0) == (1, 0, 0)


def test_a_real_solves_reports_through_the_listener(bare):
    """A solve of a rotated plane wave (two time levels) in a worker thread: the listener sees every
    report, in order; the estimate is monotone, below 1 until the job is done, and near the end at
    its last report; the second level was seen."""
    sys.path.insert(0, str(REPO / "tests"))
    from _procedural import rotated_wave_grid

    ip = bare.interpolate
    n_frames = 25
    assert len(ip.time_levels(n_frames, ip.COARSEST_GLOBAL)) == 2
    mesh, k0, k1 = rotated_wave_grid(10, wavelength=0.7, rotate_deg=60.0)
    payload = {
        "task": np.array("interpolate"), "V": mesh.V, "F": mesh.F,
        "omega": np.stack([k0.omega, k1.omega]), "amp": np.stack([k0.amp, k1.amp]), "z": np.stack([k0.z, k1.z]),
        "face_flag": np.zeros((1, mesh.nF), dtype=np.int8), "has_flag": np.zeros(1, dtype=bool),
        "n_frames": np.array(n_frames),
    }
    est = bare.progress.SolveProgress(n_frames, [False])
    seen, trace = [], []

    def listener(p) -> None:
        seen.append(p.lines)
        trace.append(est.update(p.seg, p.iteration, p.gnorm))

    job = bare.jobs.JobRunner().start(payload, mode="THREAD")
    job.add_listener(listener)
    assert job.wait(timeout=300) == "done", job.error
    assert seen == list(range(1, job.progress.lines + 1))  # every report, once, in order
    assert len(trace) > 5 and trace == sorted(trace) and trace[-1] < 1.0
    assert trace[-1] >= 0.75, f"the bar would jump from {trace[-1]:.2f} to done"
    assert est.level == 1, "the second time level was not recognised"
    assert job.result()["z"].shape == (1, n_frames, mesh.nV)
