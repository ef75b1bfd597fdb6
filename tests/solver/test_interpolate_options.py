"""solver.interpolate.options: the settings of a solve and the fast schedule's knobs (every bad
value refused with its name; the defaults are the measured constants)."""

from __future__ import annotations

import importlib

import pytest

from solver.interpolate import ScheduleOptions, SolveOptions

opts_mod = importlib.import_module("solver.interpolate.options")


def test_defaults_are_the_public_constants() -> None:
    opts = SolveOptions()
    assert opts.provisional_interval == opts_mod.PROVISIONAL_INTERVAL and opts.lam_u == opts.lam_c == 1000.0
    s = opts.schedule
    assert (s.coarsest(True), s.coarsest(False)) == (opts_mod.COARSEST_LOCAL, opts_mod.COARSEST_GLOBAL)
    assert s.grad_tol == opts_mod.GRAD_TOL
    assert s.unit_stages == (0.1,) and s.frame_blocks and s.polish_blocks == "vertex"
    assert s.global_unit_stages == (0.01, 0.1) and s.stall_iterations == 5
    assert ScheduleOptions(unit_stages=[0.5, 0.1]).unit_stages == (0.5, 0.1)  # frozen: a tuple
    assert ScheduleOptions(global_unit_stages=[]).global_unit_stages == ()


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"lam_u": float("nan")}, "lam_u"),
        ({"lam_c": 0.0}, "lam_c"),
        ({"max_iter": 0}, "max_iter"),
        ({"max_iter": 2.5}, "max_iter"),
        ({"provisional_interval": -1.0}, "provisional_interval"),
        ({"provisional_interval": float("nan")}, "provisional_interval"),
        ({"provisional_interval": "1"}, "provisional_interval"),
        ({"schedule": {"coarsest_local": 5}}, "schedule"),
    ],
)
def test_bad_solve_options_are_refused_by_name(kwargs: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        SolveOptions(**kwargs)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"coarsest_local": 1}, "coarsest_local"),
        ({"coarsest_global": 7.0}, "coarsest_global"),
        ({"grad_tol": 0.0}, "grad_tol"),
        ({"krylov_reuse": -1}, "krylov_reuse"),
        ({"unit_stages": (0.1, -2.0)}, "unit_stages"),
        ({"global_unit_stages": (float("inf"),)}, "global_unit_stages"),
        ({"global_stage_unknowns": -1}, "global_stage_unknowns"),
        ({"stall_iterations": -1}, "stall_iterations"),
        ({"stall_iterations": True}, "stall_iterations"),
        ({"polish_max_iter": 0}, "polish_max_iter"),
        ({"polish_blocks": "edge"}, "polish_blocks"),
    ],
)
def test_bad_schedule_options_are_refused_by_name(kwargs: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        ScheduleOptions(**kwargs)
