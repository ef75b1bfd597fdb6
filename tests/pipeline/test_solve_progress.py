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
    assert (two.pairs[0].phase, two.pairs[1].phase) == (1, 0)


def test_phases_follow_the_gradient_jump(bare):
    """A new phase shows as the gradient jumping up over 30x from below ten times the phase's end;
    a local pair's unit-weight stage comes first and shares the first level's part (it is not the
    second level); the bar is then past the phases done; a jump from higher up, or past the last
    phase, is not a new phase."""
    sp, ip, tol = bare.progress, bare.interpolate, bare.interpolate.GRAD_TOL
    est = sp.SolveProgress(25, [True])  # local: 7, 13, 25 frames, the first with the unit stage
    w, ph = est.weights[0], est.phases[0]
    assert len(w) == 3 and len(ph) == 3 + len(ip.ScheduleOptions().unit_stages) == 4
    assert sum(s for s, _ in ph) == pytest.approx(1.0) and ph[0][0] + ph[1][0] == pytest.approx(w[0])
    assert [e for _, e in ph] == [sp.STAGE_GRAD, sp.COARSE_GRAD, sp.COARSE_GRAD, tol]
    for it, g in enumerate([10.0, 1e-1, 5e-2], start=1):  # the stage ends near 1e-1
        est.update(0, it, g)
    assert (est.phase, est.level) == (0, 0) and est.fraction < ph[0][0]
    est.update(0, 4, 3.0)  # up 60x from 5e-2: the first level proper
    assert (est.phase, est.level, est.it0) == (1, 0, 3) and est.fraction >= ph[0][0]
    est.update(0, 5, 1e-1)
    est.update(0, 6, 50.0)  # up from 1e-1 (ten times the coarse level's end): not converged, same phase
    assert est.phase == 1
    for it, g in ((7, 1e-3), (8, 1.0), (9, 1e-5), (10, 1.0)):
        est.update(0, it, g)
    assert (est.phase, est.level) == (3, 2)  # and no phase past the last
    assert est.fraction >= w[0] + w[1]
    est.update(1, 1, 10.0)  # the next pair starts at its first phase
    assert (est.seg, est.phase, est.it0) == (1, 0, 0)
    glob = sp.SolveProgress(25, [False])  # a global pair: its levels (13, 25 frames), no stage
    assert [e for _, e in glob.phases[0]] == [sp.COARSE_GRAD, tol]


#: a real local edit's reports ``(iteration, |grad|, seconds since the solve started)``: a 32 x 32
#: sheet, a 102-face patch rotated 90 degrees, 17 guide frames, worker thread (the unit stage to
#: iteration 21, the first level to 42, the second to 58)
SHEET_LOCAL_17 = [
    (1, 1.76e+00, 0.42), (2, 4.16e-01, 0.43), (3, 2.09e-01, 0.44), (4, 1.60e-01, 0.45), (5, 1.31e-01, 0.47),
    (6, 1.09e-01, 0.49), (7, 1.03e-01, 0.50), (8, 9.92e-02, 0.50), (9, 8.72e-02, 0.51), (10, 6.97e-02, 0.53),
    (11, 5.50e-02, 0.55), (12, 1.55e-01, 0.57), (13, 4.44e-02, 0.58), (14, 1.98e-01, 0.61), (15, 2.01e-01, 0.63),
    (16, 1.37e-01, 0.65), (17, 9.85e-02, 0.67), (18, 1.02e-01, 0.69), (19, 4.81e-02, 0.73), (20, 1.07e-02, 0.75),
    (21, 1.15e-03, 0.78), (22, 2.56e+00, 0.79), (23, 1.12e+00, 0.80), (24, 8.08e-01, 0.82), (25, 4.50e-01, 0.83),
    (26, 2.45e-01, 0.84), (27, 2.26e-01, 0.84), (28, 2.20e-01, 0.86), (29, 2.18e-01, 0.88), (30, 5.75e-01, 0.88),
    (31, 1.50e-01, 0.89), (32, 5.67e-01, 0.91), (33, 1.68e-01, 0.91), (34, 5.08e-01, 0.92), (35, 1.85e-01, 0.94),
    (36, 3.33e-01, 0.95), (37, 4.35e-01, 0.97), (38, 1.02e-01, 0.97), (39, 6.76e-02, 0.98), (40, 1.24e-02, 0.98),
    (41, 2.08e-03, 1.02), (42, 7.24e-05, 1.04), (43, 1.82e+00, 1.37), (44, 1.22e+00, 1.39), (45, 1.26e+00, 1.41),
    (46, 1.01e+00, 1.44), (47, 4.76e-01, 1.47), (48, 2.55e-01, 1.50), (49, 1.78e-01, 1.52), (50, 1.26e-01, 1.54),
    (51, 9.25e-02, 1.58), (52, 8.44e-02, 1.64), (53, 2.23e-02, 1.69), (54, 1.66e-02, 1.83), (55, 2.86e-03, 1.90),
    (56, 2.42e-04, 2.03), (57, 4.14e-06, 2.18), (58, 3.83e-08, 2.42),
]


def test_a_local_edits_bar_is_steady_on_its_real_reports(bare):
    """The recorded reports of a local edit: no step over 15% (the step to done included), the
    phases seen in order, and the bar close to the share of the time gone (it used to read the
    stage's end as the second level's start: 0.26 -> 0.51 at one report, then 0.88 for the last
    second)."""
    est = bare.progress.SolveProgress(17, [True])
    tr = np.array([est.update(0, it, g) for it, g, _ in SHEET_LOCAL_17])
    t = np.array([s for _, _, s in SHEET_LOCAL_17])
    steps = np.diff(np.concatenate([[0.0], tr, [1.0]]))
    assert steps.max() <= 0.15, steps.max()
    assert est.phase == len(est.phases[0]) - 1
    t0, t1 = 0.42, 2.94  # the first report; the result (the solve's end)
    assert np.abs(tr - (t - t0) / (t1 - t0)).mean() < 0.12  # the old estimate: 0.31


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
