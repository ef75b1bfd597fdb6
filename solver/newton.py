"""Newton's method for the CWF energy (the authors' ``NewtonDescent`` schedule,
supplement §4's convergence criterion ||grad|| < 1e-6).

Projected (PSD) Hessian first, switching permanently to the exact Hessian once progress
stalls, with diagonal regularisation on failed factorisations and a backtracking Armijo line
search.  The sparsity pattern is fixed, so one ``SPDSolver`` (symbolic analysis) serves every
iteration.  Optionally (``NewtonOptions.exact_fallback="pcg"``, ``krylov_reuse``) a factorisation
of the projected Hessian is kept for several iterations as the preconditioner of truncated CG on
the current (projected or exact) Newton system: the exact Hessian is then never factored, and a
factorisation (the cost of ~10 solves) serves up to ``krylov_reuse`` steps.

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
    """Stopping and schedule settings (defaults: the authors' values)."""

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
    #: from the last successful shift, halved (measured: same result, ~40% fewer factorisations)
    exact_try_unshifted: bool = True
    #: exact mode, unshifted Hessian not positive definite: ``"shift"`` (the authors: add r*I,
    #: doubling r), ``"projected"`` (take this iteration's step with the projected Hessian:
    #: one extra factorisation instead of a doubling sequence), ``"blend"`` (factor
    #: theta*H_exact + (1-theta)*H_projected, theta = 1/2, 1/8, 0), or ``"pcg"`` (never factor
    #: the exact Hessian: truncated CG on the exact Newton system, preconditioned by a factor of
    #: the projected Hessian, which is positive definite: one factorisation, no shift ladder)
    exact_fallback: str = "shift"
    start_exact: bool = False
    #: at a stop for convergence, check that the exact Hessian is positive definite; if not
    #: (a saddle), step along its most negative eigenvector and continue, at most this often
    escape_saddles: int = 0
    #: reuse one factorisation for up to this many Newton steps as the preconditioner of
    #: truncated CG on the current Newton system (0: factor every step).  CG stops at
    #: ``||r|| <= min(0.5, sqrt(||g||)) ||g||`` (an Eisenstat-Walker forcing term).
    krylov_reuse: int = 0
    krylov_maxiter: int = 25
    #: reuse the factor in projected mode too (else only once the exact Hessian is in use)
    krylov_projected: bool = False
    #: stop (``"stalled"``, converged) when the last this many steps, all in exact mode, lowered
    #: the energy by less than ``stall_rel_decrease`` each on average (relative), whatever the
    #: gradient (0: off, as the authors).  Bounds the time when the linear solves cannot get the
    #: gradient below ``rel_decrease_max_grad`` though the energy no longer moves.
    stall_iterations: int = 0
    stall_rel_decrease: float = 1e-9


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
    linear_solves: int = 0


@dataclass
class _Mode:
    """What one Newton run carries from iteration to iteration."""

    project: bool  # projected (PSD) Hessian, else the exact one
    reg: float = 1e-8  # the current diagonal shift of the shift ladder
    perturbed_projected: bool = False  # the projected Hessian needed a shift once: keep it
    factor_age: int = 0  # Newton steps served by the current factorisation
    cg_iterations: int = 0


def _newton_run(fun: Callable[[np.ndarray], tuple[float, np.ndarray]],
                hess_data: Callable[[np.ndarray, bool], np.ndarray], solver: SPDSolver, x0: np.ndarray,
                opts: NewtonOptions | None = None,
                progress: Callable[[int, float, float], None] | None = None, cancel: Callable[[], bool] | None = None,
                value: Callable[[np.ndarray], float] | None = None,
                iterate: Callable[[int, np.ndarray, float], None] | None = None) -> NewtonResult:
    """One run of the iteration (``newton`` adds the saddle escapes around it; the arguments are
    :func:`newton`'s)."""
    opts = opts or NewtonOptions()
    value = value or (lambda y: fun(y)[0])
    t_start = time.perf_counter()
    nfac0, nsol0 = solver.n_factorizations, solver.n_solves
    x = np.array(x0, dtype=np.float64)
    f, g = fun(x)
    mode = _Mode(project=not opts.start_exact)
    history = []
    window: list[float] = []  # the energies around the exact-mode steps so far (stall test)
    stop = "max_iter"
    it = 0
    gnorm = float(np.linalg.norm(g))
    for it in range(1, opts.max_iter + 1):
        if cancel is not None and cancel():
            raise SolveCancelled(f"cancelled at iteration {it - 1}")
        if gnorm < opts.grad_tol:
            stop, it = "grad_tol", it - 1
            break
        dx = _direction(hess_data, solver, x, g, mode, opts)
        dnorm = float(np.linalg.norm(dx))
        alpha, x_new, dx = _line_search(value, x, f, g, dx, opts)
        if alpha < opts.min_alpha:
            stop = "line_search"
            history.append((it, f, gnorm, alpha, mode.project))
            break
        f_old = f
        x = x_new
        f, g = fun(x)
        gnorm = float(np.linalg.norm(g))
        history.append((it, f, gnorm, alpha, mode.project))
        if progress is not None:
            progress(it, f, gnorm)
        if iterate is not None:
            iterate(it, x, f)
        rel = (f_old - f) / abs(f_old) if f_old != 0 else 0.0
        window = ((window or [f_old]) + [f]) if not mode.project else []
        if mode.project and (rel < opts.switch_rel_decrease or dnorm < opts.switch_step or gnorm < opts.switch_grad):
            mode.project = False
        stop = _stop_reason(opts, mode, gnorm, float(np.linalg.norm(alpha * dx)), f_old - f, rel)
        if not stop and _stalled(window, opts):
            stop = "stalled"
        if stop:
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
        converged=stop in ("grad_tol", "rel_decrease", "stalled"),
        seconds=time.perf_counter() - t_start,
        history=history,
        cg_iterations=mode.cg_iterations,
        linear_solves=solver.n_solves - nsol0,
    )


def _stalled(window: list[float], opts: NewtonOptions) -> bool:
    """The last ``stall_iterations`` exact steps lowered the energy by less than
    ``stall_rel_decrease`` each on average (``window``: the energies before and after them)."""
    w = opts.stall_iterations
    if not w or len(window) <= w:
        return False
    return window[-w - 1] - window[-1] < w * opts.stall_rel_decrease * abs(window[-1])


def _stop_reason(opts: NewtonOptions, mode: _Mode, gnorm: float, step: float, decrease: float, rel: float) -> str:
    """Why to stop after an accepted step, or ``""`` to go on."""
    if gnorm < opts.grad_tol:
        return "grad_tol"
    if step < 1e-16:
        return "step_tol"
    if decrease < 1e-16:
        return "no_decrease"
    if opts.rel_decrease_tol and not mode.project and rel < opts.rel_decrease_tol and gnorm < opts.rel_decrease_max_grad:
        return "rel_decrease"
    return ""


def _line_search(value, x: np.ndarray, f: float, g: np.ndarray, dx: np.ndarray, opts: NewtonOptions):
    """Backtracking Armijo search along ``dx`` (steepest descent if ``dx`` is not a descent
    direction, from round-off).  Returns ``(alpha, x + alpha dx, dx)``; ``alpha < min_alpha``
    means no acceptable step."""
    slope = float(g @ dx)
    if slope >= 0:
        dx = -g
        slope = -float(g @ g)
    alpha = 1.0
    while True:
        x_new = x + alpha * dx
        f_new = value(x_new)
        if np.isfinite(f_new) and f_new <= f + opts.armijo_c * alpha * slope:
            return alpha, x_new, dx
        alpha *= 0.5
        if alpha < opts.min_alpha:
            return alpha, x_new, dx


def _direction(hess_data, solver: SPDSolver, x: np.ndarray, g: np.ndarray, mode: _Mode, opts: NewtonOptions) -> np.ndarray:
    """The Newton direction of this iteration: CG on a reused factor when allowed and good
    enough, else a fresh factorisation (the ladder of ``_factor_step``) and one solve."""
    H = hess_data(x, mode.project)
    pcg = opts.exact_fallback == "pcg"
    reuse = opts.krylov_reuse and (not mode.project or opts.krylov_projected)
    if reuse and solver.has_factor and mode.factor_age < opts.krylov_reuse:
        dx = _pcg_direction(solver, H, g, mode, opts, accept_truncated=pcg)
        if dx is not None:
            mode.factor_age += 1
            return dx
    mode.factor_age = 0
    if pcg and not mode.project:
        Hp = hess_data(x, True)
        try:
            solver.factor(Hp, 0.0)
        except NotPositiveDefiniteError:
            solver.factor(Hp, 1e-8)
        dx = _pcg_direction(solver, H, g, mode, opts, accept_truncated=True)
        return -solver.solve(g) if dx is None else dx
    _factor_step(hess_data, solver, x, H, mode, opts)
    if not solver.exact:
        # the factor is only a preconditioner (``SubpatternSolver``): CG for the step
        dx = _pcg_direction(solver, H, g, mode, opts, accept_truncated=True)
        if dx is not None:
            return dx
    return -solver.solve(g)


def _pcg_direction(solver, H, g, mode: _Mode, opts: NewtonOptions, accept_truncated: bool) -> np.ndarray | None:
    """CG on ``H d = -g`` preconditioned by the held factor; None when it is not usable.

    A run cut short by negative curvature or the iteration limit still gives a descent
    direction after one step or more (Steihaug); ``accept_truncated`` takes it.
    """
    dx, status, cg_its = _truncated_pcg(solver, H, g, opts.krylov_maxiter)
    mode.cg_iterations += cg_its
    if status == "converged" or (accept_truncated and cg_its > 1 and dx.any()):
        return dx
    return None


def _factor_projected(solver: SPDSolver, H: np.ndarray, mode: _Mode) -> None:
    """Factor a projected Hessian: PSD, so at most a tiny shift (kept once needed)."""
    try:
        solver.factor(H, 1e-8 if mode.perturbed_projected else 0.0)
    except NotPositiveDefiniteError:
        mode.perturbed_projected = True
        solver.factor(H, 1e-8)


def _factor_step(hess_data, solver: SPDSolver, x: np.ndarray, H: np.ndarray, mode: _Mode, opts: NewtonOptions) -> None:
    """Leave ``solver`` holding a factorisation to step with: the projected Hessian in projected
    mode, else the exact one or the ``exact_fallback`` substitute."""
    if mode.project:
        _factor_projected_doubling(solver, H, mode)
        return
    if opts.exact_try_unshifted or opts.exact_fallback in ("projected", "blend"):
        try:
            solver.factor(H, 0.0)
            return
        except NotPositiveDefiniteError:
            pass
    if opts.exact_fallback == "blend":
        _factor_blend(solver, H, hess_data(x, True))
    elif opts.exact_fallback == "projected":
        _factor_projected(solver, hess_data(x, True), mode)
    elif not _factor_shifted(solver, H, mode, opts):
        # no shift up to 1e4 made it positive definite: the projected Hessian this iteration
        mode.reg = 1e-6
        mode.project = True
        _factor_projected_doubling(solver, hess_data(x, True), mode)


def _factor_projected_doubling(solver: SPDSolver, H: np.ndarray, mode: _Mode) -> None:
    """The authors' projected-mode factorisation: on failure a shift from 1e-8, doubled until
    it works (and the shift is used from then on)."""
    try:
        solver.factor(H, 1e-8 if mode.perturbed_projected else 0.0)
        return
    except NotPositiveDefiniteError:
        pass
    mode.perturbed_projected = True
    mode.reg = 1e-8
    while True:
        try:
            solver.factor(H, mode.reg)
            return
        except NotPositiveDefiniteError:
            mode.reg *= 2.0


def _factor_blend(solver: SPDSolver, H: np.ndarray, Hp: np.ndarray) -> None:
    """Shrink the unit term's negative curvature instead of shifting the whole matrix:
    theta*H_exact + (1-theta)*H_projected for theta = 1/2, 1/8, then the projected one."""
    for theta in (0.5, 0.125, 0.0):
        try:
            solver.factor(theta * H + (1 - theta) * Hp, 1e-8 if theta == 0 else 0.0)
            return
        except NotPositiveDefiniteError:
            continue


def _factor_shifted(solver: SPDSolver, H: np.ndarray, mode: _Mode, opts: NewtonOptions) -> bool:
    """The authors' shift ladder: ``H + r I`` with r doubled until positive definite (r <= 1e4);
    then r is halved for the next iteration (``shift_policy``).  False if no shift worked."""
    tries = 0
    while mode.reg <= 1e4:
        tries += 1
        try:
            solver.factor(H, mode.reg)
        except NotPositiveDefiniteError:
            mode.reg *= 2.0
            continue
        if opts.shift_policy == "halve" or tries == 1:
            mode.reg = max(mode.reg * 0.5, 1e-16)
        return True
    return False


def newton(
    fun: Callable[[np.ndarray], tuple[float, np.ndarray]],
    hess_data: Callable[[np.ndarray, bool], np.ndarray],
    solver: SPDSolver,
    x0: np.ndarray,
    opts: NewtonOptions | None = None,
    progress: Callable[[int, float, float], None] | None = None,
    cancel: Callable[[], bool] | None = None,
    value: Callable[[np.ndarray], float] | None = None,
    iterate: Callable[[int, np.ndarray, float], None] | None = None,
) -> NewtonResult:
    """Minimise ``fun`` from ``x0`` (see the module docstring).

    Args:
        fun: ``x (n,) -> (energy, gradient (n,))``.
        hess_data: ``(x, project) -> CSC data`` of the lower-triangular Hessian in the
            solver's pattern.
        solver: factorises/solves in that pattern.
        value: energy only (for the line search); defaults to ``fun(x)[0]``.
        iterate: ``iterate(iteration, x, energy)`` after every accepted step (``x`` is the
            iterate itself: copy it to keep it); iterations count on across saddle escapes.
    """
    opts = opts or NewtonOptions()
    value = value or (lambda y: fun(y)[0])
    t0 = time.perf_counter()
    nfac0, nsol0 = solver.n_factorizations, solver.n_solves
    res = _newton_run(fun, hess_data, solver, x0, opts, progress, cancel, value, iterate)
    its, history, escapes, cg = res.iterations, list(res.history), 0, res.cg_iterations
    while res.converged and escapes < opts.escape_saddles:
        x_esc = _escape_saddle(fun, hess_data, solver, res.x, res.energy, value)
        if x_esc is None:
            break
        escapes += 1
        rest = replace(opts, max_iter=max(opts.max_iter - its, 1), start_exact=True)
        prog = None if progress is None else (lambda i, f, g, off=its: progress(off + i, f, g))
        itr = None if iterate is None else (lambda i, y, f, off=its: iterate(off + i, y, f))
        res = _newton_run(fun, hess_data, solver, x_esc, rest, prog, cancel, value, itr)
        its += res.iterations
        history += res.history
        cg += res.cg_iterations
    res.iterations = its
    res.history = history
    res.factorizations = solver.n_factorizations - nfac0
    res.seconds = time.perf_counter() - t0
    res.saddle_escapes = escapes
    res.cg_iterations = cg
    res.linear_solves = solver.n_solves - nsol0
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
    if not solver.exact:
        solver = solver.exact_solver()  # a definiteness test and shift-invert need the inverse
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
