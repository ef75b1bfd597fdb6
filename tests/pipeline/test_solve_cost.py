"""``pipeline.solve_cost``: the solve's cost said before it starts (bpy-free)."""

from __future__ import annotations

import pytest

from pipeline import solve_cost


def test_durations_read_as_an_artist_reads_them():
    d = solve_cost.describe_seconds
    assert [d(x) for x in (0.2, 8.04, 41.0, 89.4, 210.0, 3000.0, 4320.0, 7200.0)] == [
        "1 s", "8.0 s", "41 s", "89 s", "3.5 min", "50 min", "72 min", "2.0 h"]


def test_the_estimate_grows_with_the_mesh_and_the_frames_and_follows_the_machine():
    est = solve_cost.estimate
    small = est(642, 9, [False], probe=0.05).seconds
    assert est(2562, 9, [False], probe=0.05).seconds > small
    assert est(642, 25, [False], probe=0.05).seconds > small
    assert est(642, 9, [False], probe=0.10).seconds == pytest.approx(2 * small)  # a machine half as fast
    c_local, p_local = solve_cost.MODEL["local"]
    assert est(642, 9, [True], probe=1.0).seconds == pytest.approx(c_local * (642 * 7) ** p_local)


def test_pairs_at_once_share_the_wait_and_the_slowest_pair_bounds_it():
    est = solve_cost.estimate
    one = est(2562, 9, [False], probe=0.05)
    four = est(2562, 9, [False] * 4, at_once=1, probe=0.05)
    assert four.seconds == pytest.approx(4 * one.seconds) and four.pair_seconds == (one.seconds,) * 4
    two = est(2562, 9, [False] * 4, at_once=2, probe=0.05)
    assert two.seconds == pytest.approx(2 * one.seconds) and two.at_once == 2
    assert est(2562, 9, [False], at_once=8, probe=0.05).seconds == pytest.approx(one.seconds)  # one pair
    mixed = est(2562, 9, [False, True], at_once=2, probe=0.05)
    assert mixed.seconds == pytest.approx(max(mixed.pair_seconds))
    assert two.describe().endswith("(2 pairs at once)") and one.describe().startswith("about ")


def test_the_probe_is_measured_once_per_process():
    a = solve_cost.probe_seconds()
    assert 0.0 < a < 30.0 and solve_cost.probe_seconds() == a
