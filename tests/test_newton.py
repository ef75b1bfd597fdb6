"""solver.newton: the saddle escape and the iteration count across runs."""

from __future__ import annotations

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
