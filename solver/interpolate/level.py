"""One Newton solve of one time level (the fast schedule's building block): the starts (the
minimiser of the kinetic and compatibility terms, one compatibility eigenvector per frame), the
continuation in the unit weight, and the linear solver each level uses."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from ..energy import to_complex, to_real
from ..keyframe import unit_phase
from ..linsolve import SPDSolver, SubpatternSolver
from ..newton import NewtonOptions, NewtonResult, newton
from ..ordering import spacetime_nested_dissection
from ..starts import eigen_start
from .problem import InterpolationProblem
from .reduced import Reduced, unit_pairs

__all__ = ["STAGE", "compatible_guess", "continue_unit", "eigen_start_of", "merged", "result_info", "solve_level"]


def solve_level(
    prob: InterpolationProblem,
    X_init: np.ndarray,
    opts: NewtonOptions,
    backend: str,
    fixed: np.ndarray | None,
    progress,
    cancel,
    iterate: Callable[[int, Callable[[], np.ndarray], float], None] | None = None,
    compatible_start: bool = False,
    on_start: Callable[[np.ndarray], None] | None = None,
    blocks: str | None = None,
    unit_stages: tuple[float, ...] = (),
) -> tuple[np.ndarray, NewtonResult]:
    """Newton on the interior frames of ``prob`` with the vertices in ``fixed`` held at their
    values in ``X_init (M, nV)``.  ``iterate(iteration, get_X, energy)`` after every step;
    ``get_X()`` gives the interior frames ``(M, nV)`` (built only when called).  With
    ``compatible_start`` the free vertices start from :func:`compatible_guess` instead of
    ``X_init`` (``on_start(X (M, nV))`` receives it).  With ``blocks`` the Newton systems are
    solved by CG preconditioned by the factor of part of them (``SubpatternSolver``) instead of
    by the factor of the whole system: ``"frame"`` their within-frame blocks, ``"vertex"`` each
    vertex's chain through the frames (its 2x2 blocks and their kinetic coupling).
    ``unit_stages``: the unit weight's continuation before the final solve
    (:func:`continue_unit`)."""
    fixed = np.zeros(prob.mesh.nV, dtype=bool) if fixed is None else fixed
    red = Reduced(prob, fixed)
    y0 = red.set_base(X_init)
    M = X_init.shape[0]
    if blocks == "vertex":
        # independent chains: no fill in CHOLMOD's own ordering, no space-time dissection needed
        solver = SubpatternSolver(red.indptr, red.indices, red.n, red.same_vertex(), backend)
    else:
        perm = spacetime_nested_dissection(prob.mesh, red.free_v, M)
        if blocks == "frame" and M > 1:
            solver = SubpatternSolver(red.indptr, red.indices, red.n, red.within_frame(), backend, perm=perm)
        else:
            solver = SPDSolver(red.indptr, red.indices, red.n, backend, perm=perm)
    if compatible_start:
        y0 = compatible_guess(red, solver)
        if on_start is not None:
            on_start(red.full_X(y0))
    hook = None if iterate is None else (lambda it, y, f: iterate(it, lambda: red.full_X(y), f))
    done: list[NewtonResult] = []
    if unit_stages:
        y0, done = continue_unit(red, solver, y0, opts, unit_stages, progress, cancel, hook)
    if done:
        off = sum(r.iterations for r in done)
        progress = None if progress is None else (lambda it, f, g, p=progress: p(off + it, f, g))
        hook = None if hook is None else (lambda it, y, f, h=hook: h(off + it, y, f))
        opts = replace(opts, max_iter=opts.max_iter - off)
    res = newton(red.fun, red.hess_data, solver, y0, opts, progress, cancel, red.value, hook)
    return red.full_X(res.x), merged(done + [res])


#: Newton settings of a continuation stage (``continue_unit``): a loose stop, no saddle escapes
STAGE = dict(rel_decrease_tol=1e-4, rel_decrease_max_grad=1e-1, escape_saddles=0)


def continue_unit(red: Reduced, solver, y: np.ndarray, opts: NewtonOptions, stages, progress, cancel, hook):
    """Continuation in the unit term's weight: minimise with ``s * lam_u`` for each ``s`` of
    ``stages`` in turn (loosely, ``STAGE``), renormalising to unit phases after each, from ``y``.
    Returns ``(y, stage results)``; ``red`` is left at the problem's own ``lam_u``.

    Why: a vortex of the phase has a core of about ``sqrt(lam_c / lam_u)`` edges where the
    unit term's Hessian is indefinite, and Newton moves a vortex by about a core per step; the
    vortices of the start must move (and pairs annihilate) across the edited patch, which on a
    finer mesh is more edges.  With a weaker unit term the cores are wider, the vortices travel
    and annihilate in fewer steps, and the last solve only sharpens them.
    """
    done: list[NewtonResult] = []
    try:
        for s in stages:
            red.scale_unit(s)
            off = sum(r.iterations for r in done)
            budget = opts.max_iter - off - 1  # at least one iteration is left for the own weight
            if budget < 1:
                break
            sopts = replace(opts, max_iter=budget, **STAGE)
            # progress and provisional results report the iterate as unit phases (what the preview
            # shows: the weaker unit term leaves the stage's wrinkles faded) with its energy at
            # the own weight, not the stage's: a log's energy does not jump when the stage ends
            shown = _Shown(red)
            prog = None if progress is None else (lambda it, f, g, o=off, sh=shown: progress(o + it, sh.energy(), g))
            itr = None if hook is None else (lambda it, x, f, o=off, sh=shown: hook(o + it, *sh.unit(x)))
            res = newton(shown.fun, red.hess_data, solver, y, sopts, prog, cancel, red.value, itr)
            done.append(res)
            y = unit_pairs(res.x)
    finally:
        red.scale_unit(1.0)
    return y, done


class _Shown:
    """A stage's accepted iterate as shown: unit phases and their energy at the own weight,
    computed once per iterate (``fun`` records the point newton evaluates after each step)."""

    def __init__(self, red: Reduced) -> None:
        self.red = red
        self.x = self._key = None
        self._out = (None, 0.0)

    def fun(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        self.x = x
        return self.red.fun(x)

    def unit(self, x: np.ndarray | None = None) -> tuple[np.ndarray, float]:
        """``(unit-phase unknowns, own-weight energy)`` of ``x`` (default: the last evaluated)."""
        x = self.x if x is None else x
        if self._key is not x:
            yu = unit_pairs(x)
            self._key, self._out = x, (yu, self.red.own_value(yu))
        return self._out

    def energy(self) -> float:
        return self.unit()[1]



def merged(results: list[NewtonResult]) -> NewtonResult:
    """The last result with the work counts of all of them."""
    last = results[-1]
    if len(results) == 1:
        return last
    return replace(
        last,
        iterations=sum(r.iterations for r in results),
        factorizations=sum(r.factorizations for r in results),
        seconds=sum(r.seconds for r in results),
        history=[h for r in results for h in r.history],
        saddle_escapes=sum(r.saddle_escapes for r in results),
        cg_iterations=sum(r.cg_iterations for r in results),
        linear_solves=sum(r.linear_solves for r in results),
    )


def eigen_start_of(lp: InterpolationProblem) -> np.ndarray:
    """``(M, nV)`` the start of a global edit's first level (``solver.starts.eigen_start``)."""
    if lp.geometry is not None:
        ea, va = lp.geometry.edge_area[1:-1], lp.geometry.vert_area[1:-1]
    else:
        M = lp.n_frames - 2
        ea = np.broadcast_to(lp.mesh.edge_area, (M, lp.mesh.nE))
        va = np.broadcast_to(lp.mesh.vertex_area, (M, lp.mesh.nV))
    return eigen_start(lp.mesh, lp.omega_hat[1:-1], ea, va, lp.kappa, lp.x0, lp.x1, lp.times)


def compatible_guess(red: Reduced, solver: SPDSolver) -> np.ndarray:
    """The start of a fast-path solve: the minimiser of the kinetic and compatibility terms
    alone (supplement eq. 47 without U), renormalised to unit phases.

    K + C is quadratic, so its minimiser with the keyframes (and the frozen vertices) held is
    one linear solve, with the Hessian at x = 0 (where the projected unit block vanishes) in the
    Newton systems' own pattern and symbolic analysis.  Every frame of it is as compatible
    with its interpolated 1-form as the kinetic term allows, so its zeros sit near the vortices
    the solution needs; the authors' start, the linear blend of the keyframe phases, has a zero
    wherever the two keyframes' phases differ by pi (every half wavelength of an edited patch)
    and Newton spends most of its iterations moving and removing them (docs/tuning.md#starts).
    """
    zero = np.zeros(red.n)
    _, g = red.fun(zero)
    # the exact minimiser (one factorisation of the whole system), not CG on a preconditioner:
    # the start's round-off steers which minimum a global edit finds (docs/tuning.md#starts)
    if not solver.exact:
        solver = solver.exact_solver()
    solver.factor(red.hess_data(zero, True), 0.0)
    # a vertex where K + C leave exactly 0 gets phase 1 (Newton moves it at once: U's gradient)
    x = unit_phase(to_complex(-solver.solve(g), 1)[:, 0], at_zero=1.0)
    return to_real(x[:, None])


def result_info(res: NewtonResult) -> dict:
    return {
        "energy": res.energy,
        "grad_norm": res.grad_norm,
        "iterations": res.iterations,
        "factorizations": res.factorizations,
        "stop_reason": res.stop_reason,
        "converged": res.converged,
        "seconds": res.seconds,
        "saddle_escapes": res.saddle_escapes,
        "linear_solves": res.linear_solves,
        "cg_iterations": res.cg_iterations,
    }

