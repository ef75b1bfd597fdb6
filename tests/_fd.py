"""Finite-difference check of a CWFEnergy's gradient and Hessian, shared by the energy tests."""

from __future__ import annotations

import numpy as np

from solver.energy import CWFEnergy, full_from_lower, to_complex


def assert_gradient_and_hessian(en: CWFEnergy, seed: int = 2, trials: int = 3) -> None:
    """Central differences at random points and directions; the best step must agree to 1e-7
    (relative), which an O(h^2) scheme reaches only with the right derivatives."""
    rng = np.random.default_rng(seed)
    for _ in range(trials):
        x = rng.normal(size=en.n_unknowns)
        d = rng.normal(size=x.size)
        f, g = en.value_and_gradient(x)
        H = full_from_lower(en.hessian(to_complex(x, en.nV)))
        errs_g, errs_h = [], []
        for h in (1e-3, 1e-4, 1e-5):
            fp, gp = en.value_and_gradient(x + h * d)
            fm, gm = en.value_and_gradient(x - h * d)
            errs_g.append(abs((fp - fm) / (2 * h) - g @ d) / max(1.0, abs(g @ d)))
            errs_h.append(np.abs((gp - gm) / (2 * h) - H @ d).max() / max(1.0, np.abs(H @ d).max()))
        assert min(errs_g) < 1e-7, errs_g
        assert min(errs_h) < 1e-7, errs_h
        assert np.isfinite(f)
