"""solver.newton: the saddle escape, the iteration count across runs and the stall stop."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest


def test_newton_escapes_a_saddle_and_counts_iterations_on() -> None:
    """f(x, y) = x^2 - y^2 + y^4 from near its saddle (0, 0): the run stops there (zero
    gradient), the escape steps along -y/+y and the second run finds a minimum at y = +-1/sqrt2;
    progress numbers iterations across both runs."""
    from solver.linsolve import SPDSolver
    from solver.newton import NewtonOptions, newton

    def fun(v):
        x, y = v
        return x * x - y * y + y**4, np.array([2 * x, -2 * y + 4 * y**3])

    def hess_data(v, project):  # lower triangle of diag(2, -2 + 12 y^2), CSC order (0,0), (1,0), (1,1)
        h11 = -2 + 12 * v[1] ** 2
        return np.array([2.0, 0.0, max(h11, 1e-3) if project else h11])

    solver = SPDSolver(np.array([0, 2, 3]), np.array([0, 1, 1]), 2, backend="scipy")
    seen = []
    res = newton(fun, hess_data, solver, np.array([0.3, 0.0]), NewtonOptions(escape_saddles=2, start_exact=True),
                 progress=lambda it, f, g: seen.append(it))
    assert res.saddle_escapes == 1
    assert res.converged and abs(abs(res.x[1]) - 2**-0.5) < 1e-6 and abs(res.x[0]) < 1e-8
    assert res.energy == pytest.approx(-0.25, abs=1e-10)
    assert seen == list(range(1, res.iterations + 1))


def _slow_valley():
    """f(x) = 1 + sum(x^2) / 2 + 1e-12 sum(x) with a Hessian "projection" that is off by 1e6:
    every Newton step lowers f by a factor (1 - 1e-6)^2 of its excess only, so the gradient
    stays far above any tolerance while f no longer moves (relative decrease ~1e-12 a step)."""

    def fun(v):
        return 1.0 + 0.5 * float(v @ v) + 1e-12 * float(v.sum()), v + 1e-12

    def hess_data(v, project):  # a diagonal 2x2, CSC lower (0,0), (1,1)
        return np.array([1e6, 1e6])

    return fun, hess_data


def test_newton_stops_on_a_stall_only_when_asked() -> None:
    """``stall_iterations``: after that many exact steps each lowering the energy by less than
    ``stall_rel_decrease`` (relative) on average the run stops, converged, "stalled"; off (0, the
    default) it runs to ``max_iter``."""
    from solver.linsolve import SPDSolver
    from solver.newton import NewtonOptions, newton

    fun, hess_data = _slow_valley()
    x0 = np.array([1e-3, -2e-3])
    base = NewtonOptions(max_iter=60, start_exact=True, grad_tol=1e-30, rel_decrease_tol=0.0)
    runs = {}
    for w in (0, 5):
        solver = SPDSolver(np.array([0, 1, 2]), np.array([0, 1]), 2, backend="scipy")
        runs[w] = newton(fun, hess_data, solver, x0.copy(), replace(base, stall_iterations=w, stall_rel_decrease=1e-9))
    assert runs[0].stop_reason == "max_iter" and runs[0].iterations == 60 and not runs[0].converged
    assert runs[5].stop_reason == "stalled" and runs[5].converged and runs[5].iterations == 5
    assert np.linalg.norm(fun(runs[5].x)[1]) > 1e-4  # the gradient was far from the tolerance
