"""Newton's method for the CWF energy (algorithm.md §5.1, §0b C3/C7).

Projected (PSD) Hessian first, switching permanently to the exact Hessian once progress
stalls, with diagonal regularisation on failed factorisations and a backtracking Armijo line
search.  The sparsity pattern is fixed, so one ``SPDSolver`` (symbolic analysis) serves every
iteration.

The callback ``progress(iteration, energy, grad_norm)`` runs after each iteration, and
``cancel()`` is polled between iterations (``SolveCancelled`` is raised when it returns True).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .linsolve import NotPositiveDefiniteError, SPDSolver

__all__ = ["NewtonOptions", "NewtonResult", "SolveCancelled", "newton"]


class SolveCancelled(RuntimeError):  # noqa: N818 - public name in the API contract
    """The caller's ``cancel()`` asked the solve to stop."""


@dataclass
class NewtonOptions:
    """Stopping and schedule settings (defaults: the authors' §5.1 values)."""

    max_iter: int = 1000
    grad_tol: float = 1e-6
    #: switch to the exact Hessian when the relative decrease falls below this
    switch_rel_decrease: float = 1e-5
    switch_step: float = 1e-5
    switch_grad: float = 1e-4
    #: stop when the relative decrease of one iteration falls below this (0: off, as the authors)
    rel_decrease_tol: float = 0.0
    #: ... but only once the gradient norm is below this (a slow stretch near a saddle is not
    #: convergence)
    rel_decrease_max_grad: float = float("inf")
    #: exact mode shift after a successful shifted factorisation: ``"halve"`` (the authors) or
    #: ``"sticky"`` (halve only when the first try succeeded, keep it when doubling was needed)
    shift_policy: str = "halve"
    min_alpha: float = 1e-8
    armijo_c: float = 0.2
    #: exact mode: try the unshifted Hessian first each iteration (the authors' code) or start
    #: from the last successful shift, halved (§0b C7: same result, ~40% fewer factorisations)
    exact_try_unshifted: bool = True
    #: exact mode, unshifted Hessian not positive definite: ``"shift"`` (the authors: add r*I,
    #: doubling r) or ``"projected"`` (take this iteration's step with the projected Hessian:
    #: one extra factorisation instead of a doubling sequence)
    exact_fallback: str = "shift"
    start_exact: bool = False
    #: at a stop for convergence, check that the exact Hessian is positive definite; if not
    #: (a saddle), step along its most negative eigenvector and continue, at most this often
    escape_saddles: int = 0
    #: exact mode: reuse one factorisation for up to this many Newton steps as the
    #: preconditioner of truncated CG on the exact Newton system (0: factor every step)
    krylov_reuse: int = 0
    krylov_maxiter: int = 25
    #: CG stops at ||r|| <= min(0.5, sqrt(||g||)) ||g|| (an Eisenstat-Walker-type forcing term)


@dataclass
class NewtonResult:
    x: np.ndarray
    energy: float
    grad_norm: float
    iterations: int
    factorizations: int
    stop_reason: str
    converged: bool
    seconds: float
    history: list = field(default_factory=list)
    saddle_escapes: int = 0
    cg_iterations: int = 0


def _newton_run(
    fun: Callable[[np.ndarray], tuple[float, np.ndarray]],
    hess_data: Callable[[np.ndarray, bool], np.ndarray],
    solver: SPDSolver,
    x0: np.ndarray,
    opts: NewtonOptions | None = None,
    progress: Callable[[int, float, float], None] | None = None,
    cancel: Callable[[], bool] | None = None,
    value: Callable[[np.ndarray], float] | None = None,
) -> NewtonResult:
    """One run of the §5.1 iteration (``newton`` adds the saddle escapes around it)."""
    opts = opts or NewtonOptions()
    value = value or (lambda y: fun(y)[0])
    t_start = time.perf_counter()
    nfac0 = solver.n_factorizations
    x = np.array(x0, dtype=np.float64)
    f, g = fun(x)
    project = not opts.start_exact
    reg = 1e-8
    perturbed_projected = False
    history = []
    stop = "max_iter"
    it = 0
    factor_age = 0
    cg_total = 0
    gnorm = float(np.linalg.norm(g))
    for it in range(1, opts.max_iter + 1):
        if cancel is not None and cancel():
            raise SolveCancelled(f"cancelled at iteration {it - 1}")
        if gnorm < opts.grad_tol:
            stop, it = "grad_tol", it - 1
            break
        H = hess_data(x, project)
        dx = None
        if opts.krylov_reuse and not project and solver.has_factor and factor_age < opts.krylov_reuse:
            # inexact Newton: the last factorisation preconditions CG on the exact system
            dx, status, cg_its = _truncated_pcg(solver, H, g, opts.krylov_maxiter)
            cg_total += cg_its
            if status == "converged":
                factor_age += 1
            else:
                dx = None
        while dx is None:
            factor_age = 0
            if project:
                shift = 1e-8 if perturbed_projected else 0.0
                try:
                    solver.factor(H, shift)
                    break
                except NotPositiveDefiniteError:
                    perturbed_projected = True
                    reg = 1e-8
                    while True:
                        try:
                            solver.factor(H, reg)
                            break
                        except NotPositiveDefiniteError:
                            reg *= 2.0
                    break
            else:
                if opts.exact_try_unshifted or opts.exact_fallback in ("projected", "blend"):
                    try:
                        solver.factor(H, 0.0)
                        break
                    except NotPositiveDefiniteError:
                        pass
                if opts.exact_fallback == "blend":
                    # shrink the negative curvature of the unit term's blocks instead of shifting
                    # the whole matrix: theta*H_exact + (1-theta)*H_projected, theta = 1/2, 1/8, 0
                    Hp = hess_data(x, True)
                    for theta in (0.5, 0.125, 0.0):
                        try:
                            solver.factor(theta * H + (1 - theta) * Hp, 1e-8 if theta == 0 else 0.0)
                            break
                        except NotPositiveDefiniteError:
                            continue
                    break
                if opts.exact_fallback == "projected":
                    H = hess_data(x, True)
                    try:
                        solver.factor(H, 1e-8 if perturbed_projected else 0.0)
                    except NotPositiveDefiniteError:
                        perturbed_projected = True
                        solver.factor(H, 1e-8)
                    break
                ok = False
                tries = 0
                while reg <= 1e4:
                    tries += 1
                    try:
                        solver.factor(H, reg)
                        ok = True
                        break
                    except NotPositiveDefiniteError:
                        reg *= 2.0
                if ok:
                    if opts.shift_policy == "halve" or tries == 1:
                        reg = max(reg * 0.5, 1e-16)
                    break
                # give up on the exact Hessian for this iteration
                reg = 1e-6
                project = True
                H = hess_data(x, project)
        if dx is None:
            dx = -solver.solve(g)
        dnorm = float(np.linalg.norm(dx))
        slope = float(g @ dx)
        if slope >= 0:  # not a descent direction (round-off): steepest descent step
            dx = -g
            slope = -float(g @ g)
        # --- backtracking Armijo line search
        alpha = 1.0
        while True:
            x_new = x + alpha * dx
            f_new = value(x_new)
            if np.isfinite(f_new) and f_new <= f + opts.armijo_c * alpha * slope:
                break
            alpha *= 0.5
            if alpha < opts.min_alpha:
                break
        if alpha < opts.min_alpha:
            stop = "line_search"
            history.append((it, f, gnorm, alpha, project))
            break
        f_old = f
        x = x_new
        f, g = fun(x)
        gnorm = float(np.linalg.norm(g))
        history.append((it, f, gnorm, alpha, project))
        if progress is not None:
            progress(it, f, gnorm)
        rel = (f_old - f) / abs(f_old) if f_old != 0 else 0.0
        if project and (rel < opts.switch_rel_decrease or dnorm < opts.switch_step or gnorm < opts.switch_grad):
            project = False
        if gnorm < opts.grad_tol:
            stop = "grad_tol"
            break
        if float(np.linalg.norm(alpha * dx)) < 1e-16:
            stop = "step_tol"
            break
        if f_old - f < 1e-16:
            stop = "no_decrease"
            break
        if (
            opts.rel_decrease_tol
            and not project
            and rel < opts.rel_decrease_tol
            and gnorm < opts.rel_decrease_max_grad
        ):
            stop = "rel_decrease"
            break
    else:
        stop = "max_iter"
    return NewtonResult(
        x=x,
        energy=float(f),
        grad_norm=gnorm,
        iterations=it,
        factorizations=solver.n_factorizations - nfac0,
        stop_reason=stop,
        converged=stop in ("grad_tol", "rel_decrease"),
        seconds=time.perf_counter() - t_start,
        history=history,
        cg_iterations=cg_total,
    )


def newton(
    fun: Callable[[np.ndarray], tuple[float, np.ndarray]],
    hess_data: Callable[[np.ndarray, bool], np.ndarray],
    solver: SPDSolver,
    x0: np.ndarray,
    opts: NewtonOptions | None = None,
    progress: Callable[[int, float, float], None] | None = None,
    cancel: Callable[[], bool] | None = None,
    value: Callable[[np.ndarray], float] | None = None,
) -> NewtonResult:
    """Minimise ``fun`` from ``x0`` (see the module docstring).

    Args:
        fun: ``x (n,) -> (energy, gradient (n,))``.
        hess_data: ``(x, project) -> CSC data`` of the lower-triangular Hessian in the
            solver's pattern.
        solver: factorises/solves in that pattern.
        value: energy only (for the line search); defaults to ``fun(x)[0]``.
    """
    opts = opts or NewtonOptions()
    value = value or (lambda y: fun(y)[0])
    t0 = time.perf_counter()
    nfac0 = solver.n_factorizations
    res = _newton_run(fun, hess_data, solver, x0, opts, progress, cancel, value)
    its, history, escapes, cg = res.iterations, list(res.history), 0, res.cg_iterations
    while res.converged and escapes < opts.escape_saddles:
        x_esc = _escape_saddle(fun, hess_data, solver, res.x, res.energy, value)
        if x_esc is None:
            break
        escapes += 1
        rest = replace(opts, max_iter=max(opts.max_iter - its, 1), start_exact=True)
        prog = None if progress is None else (lambda i, f, g, off=its: progress(off + i, f, g))
        res = _newton_run(fun, hess_data, solver, x_esc, rest, prog, cancel, value)
        its += res.iterations
        history += res.history
        cg += res.cg_iterations
    res.iterations = its
    res.history = history
    res.factorizations = solver.n_factorizations - nfac0
    res.seconds = time.perf_counter() - t0
    res.saddle_escapes = escapes
    res.cg_iterations = cg
    return res


def _truncated_pcg(solver: SPDSolver, H: np.ndarray, g: np.ndarray, maxiter: int) -> tuple[np.ndarray, str, int]:
    """Approximate Newton direction ``H d = -g`` by CG preconditioned with ``solver``'s factor.

    ``H`` is the CSC data of the lower triangle in ``solver``'s pattern.  Stops on the
    forcing-term tolerance (``"converged"``), on non-positive curvature (``"negative"``,
    Steihaug) or after ``maxiter`` steps.  Returns ``(d, status, iterations)``.
    """
    n = solver.n
    L = sp.csc_matrix((H, solver.indices, solver.indptr), shape=(n, n))
    Lt = L.T.tocsr()
    diag = H[solver.diag_slot]

    def matvec(v: np.ndarray) -> np.ndarray:
        return L @ v + Lt @ v - diag * v

    gn = float(np.linalg.norm(g))
    tol = min(0.5, np.sqrt(gn)) * gn
    d = np.zeros(n)
    r = -g.copy()
    zv = solver.solve(r)
    p = zv.copy()
    rz = float(r @ zv)
    for k in range(1, maxiter + 1):
        Hp = matvec(p)
        curv = float(p @ Hp)
        if curv <= 0:
            return d, "negative", k
        a = rz / curv
        d += a * p
        r -= a * Hp
        if float(np.linalg.norm(r)) <= tol:
            return d, "converged", k
        zv = solver.solve(r)
        rz_new = float(r @ zv)
        p = zv + (rz_new / rz) * p
        rz = rz_new
    return d, "maxiter", maxiter


def _escape_saddle(fun, hess_data, solver: SPDSolver, x: np.ndarray, f: float, value) -> np.ndarray | None:
    """A point of lower energy along the exact Hessian's most negative eigenvector, or None
    if the Hessian is positive definite at ``x`` (a local minimum)."""
    H = hess_data(x, False)
    try:
        solver.factor(H, 0.0)
        return None
    except NotPositiveDefiniteError:
        pass
    shift = 1e-6
    while True:  # a shift that makes H + shift I positive definite: shift-invert pole
        try:
            solver.factor(H, shift)
            break
        except NotPositiveDefiniteError:
            shift *= 4.0
            if shift > 1e12:
                return None
    n = solver.n
    Hl = sp.csc_matrix((H, solver.indices, solver.indptr), shape=(n, n))
    Hs = (Hl + sp.tril(Hl, -1).T).tocsr()
    op = spla.LinearOperator((n, n), matvec=solver.solve, dtype=np.float64)
    try:
        lam, vec = spla.eigsh(Hs, k=1, sigma=-shift, which="LM", OPinv=op, tol=1e-6, maxiter=200)
    except (spla.ArpackNoConvergence, spla.ArpackError):
        return None
    if lam[0] >= 0:
        return None
    v = vec[:, 0]
    g = fun(x)[1]
    if g @ v > 0:
        v = -v
    # backtrack from a step that moves the affected unknowns by O(1)
    alpha = 1.0 / max(np.abs(v).max(), 1e-300)
    while alpha * np.abs(v).max() > 1e-8:
        y = x + alpha * v
        if value(y) < f - 1e-12 * abs(f):
            return y
        alpha *= 0.5
    return None
