"""The fast schedule (``method="fast"``): the same energy as the authors' schedule, solved
coarse-to-fine in time (each level warm-starts the next by linear interpolation in time), the
vertices frozen by a local edit's kinetic weight held out of the Newton systems (then polished
alone), a nested-dissection ordering, an early switch to the exact Hessian, Newton systems by CG
on a reused factorisation of the projected Hessian's within-frame blocks, a continuation in the
unit weight on a local edit's first level and an escape from saddle points.  The knobs are
:class:`~solver.interpolate.options.ScheduleOptions`; ``docs/tuning.md`` has their measurements.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..deforming import lerp_in_time
from ..energy import to_real
from ..geodesic_path import initial_guess
from ..newton import NewtonOptions, NewtonResult
from .level import eigen_start_of, result_info, solve_level
from .options import ScheduleOptions, SolveOptions
from .problem import InterpolationProblem
from .provisional import Provisional

__all__ = ["frozen_gradient", "solve_fast", "time_levels"]


def time_levels(n_frames: int, coarsest: int = 7) -> list[int]:
    """Frame counts of the coarse-to-fine schedule, finest last (e.g. 51 -> [7, 13, 26, 51])."""
    levels = [n_frames]
    while (levels[-1] - 1) // 2 + 1 >= coarsest and levels[-1] > coarsest:
        levels.append((levels[-1] - 1) // 2 + 1)
    return levels[::-1]


@dataclass
class _Tally:
    """The work of the levels solved so far (and of the polish)."""

    iterations: int = 0
    factorizations: int = 0
    seconds: float = 0.0
    levels: list[dict] = field(default_factory=list)

    def add(self, res: NewtonResult, frames: int, polish: bool = False) -> None:
        self.iterations += res.iterations
        self.factorizations += res.factorizations
        self.seconds += res.seconds
        self.levels.append({"frames": frames, **({"polish_frozen": True} if polish else {}), **result_info(res)})


def solve_fast(
    prob: InterpolationProblem,
    X0: np.ndarray,
    opts: SolveOptions,
    progress,
    cancel,
    prov: Provisional | None = None,
) -> tuple[np.ndarray, dict]:
    """Solve ``prob`` by the fast schedule from ``X0 (T, nV)`` (used where no level start
    replaces it).  Returns ``(X (T, nV) unit phases, stats)``."""
    sched = opts.schedule
    levels = time_levels(prob.n_frames, sched.coarsest(prob.local))
    tally = _Tally()
    X_full, times_prev, lp, res = X0, None, prob, None
    for li, nf in enumerate(levels):
        budget = opts.max_iter - tally.iterations
        if budget <= 0:
            break
        lp = prob if nf == prob.n_frames else prob.on_times(np.linspace(0.0, 1.0, nf))
        Xi = _level_start(prob, lp, times_prev, X_full, single=len(levels) == 1)
        last = li == len(levels) - 1
        first = times_prev is None
        Xs, res = _solve_time_level(prob, lp, Xi, _level_options(sched, last, budget), opts, first, len(levels),
                                    tally.iterations, progress, cancel, prov)
        X_full = np.concatenate([lp.x0[None], Xs, lp.x1[None]])
        if prov is not None and not last:
            prov.emit(X_full, lp.times, "level", level_frames=nf, iteration=tally.iterations + res.iterations,
                      level_energy=res.energy)
        times_prev = lp.times
        tally.add(res, nf)
        if res.stop_reason == "max_iter":
            break
    if lp is not prob:  # the budget ran out on a coarse level: bring it to the full grid
        X_full = lerp_in_time(lp.times, X_full, prob.times)
    X_full, f, g = _polish(prob, X_full, sched, opts.backend, cancel, tally)
    stats = result_info(res)
    stats.update(
        energy=f,
        grad_norm=float(np.linalg.norm(g)),
        iterations=tally.iterations,
        factorizations=tally.factorizations,
        linear_solves=sum(lv["linear_solves"] for lv in tally.levels),
        cg_iterations=sum(lv["cg_iterations"] for lv in tally.levels),
        seconds=tally.seconds,
        levels=tally.levels,
        frozen_vertices=int(prob.frozen.sum()),
    )
    return X_full, stats


def _level_start(prob: InterpolationProblem, lp: InterpolationProblem, times_prev, X_full: np.ndarray,
                 single: bool) -> np.ndarray:
    """``(M, nV)`` the interior frames a level starts from: the previous level's result
    interpolated in time, or on the first level the linear blend of the keyframes (a global
    edit in one level: one compatibility eigenvector per frame); the frozen vertices at their
    keyframe value (x0 == x1 there for a local edit)."""
    if times_prev is None:
        Xi = initial_guess(prob.x0, prob.x1, lp.times)
        if not prob.local and single:
            Xi[1:-1] = eigen_start_of(lp)
    else:
        Xi = lerp_in_time(times_prev, X_full, lp.times)
    Xi = Xi[1:-1].copy()
    Xi[:, prob.frozen] = prob.x0[prob.frozen][None]
    return Xi


def _unit_stages(prob: InterpolationProblem, sched: ScheduleOptions) -> tuple[float, ...]:
    """The unit-weight continuation of the first level (``ScheduleOptions.unit_stages``,
    ``global_unit_stages`` from ``global_stage_unknowns`` unknowns)."""
    if prob.local:
        return sched.unit_stages
    unknowns = 2 * prob.mesh.nV * (prob.n_frames - 2)
    return sched.global_unit_stages if unknowns >= sched.global_stage_unknowns else ()


def _level_options(sched: ScheduleOptions, last: bool, budget: int) -> NewtonOptions:
    """Newton settings of one level: every system by CG on the current (projected or exact)
    Hessian, preconditioned by a reused factor of the projected one (``exact_fallback="pcg"``)."""
    return NewtonOptions(
        max_iter=budget,
        switch_rel_decrease=sched.switch_rel_decrease,
        rel_decrease_tol=sched.last_rel_decrease if last else sched.coarse_rel_decrease,
        rel_decrease_max_grad=sched.last_max_grad if last else sched.coarse_max_grad,
        grad_tol=sched.grad_tol,
        exact_try_unshifted=False,
        shift_policy="sticky",
        escape_saddles=sched.escape_saddles if last else 0,
        exact_fallback="pcg",
        krylov_reuse=sched.krylov_reuse,
        krylov_projected=True,
        stall_iterations=sched.stall_iterations,
        stall_rel_decrease=sched.last_rel_decrease if last else sched.coarse_rel_decrease,
    )


def _solve_time_level(prob, lp, Xi, newton_opts, opts: SolveOptions, first: bool, n_levels: int, offset: int,
                      progress, cancel, prov: Provisional | None):
    """One level's Newton solve on ``lp`` from ``Xi (M, nV)``; its iterations are numbered
    after ``offset`` (so a progress bar moves from the first level on)."""
    sched = opts.schedule
    prog = None if progress is None else (lambda it, f, g: progress(offset + it, f, g))
    hook = None if prov is None else prov.during(lp, offset)
    # the first level of a local edit, or of a global edit solved coarse-to-fine, starts from
    # the minimiser of K + C; a global edit in one level from the eigen start (_level_start)
    compatible = first and (prob.local or n_levels > 1)
    start = None
    if first and prov is not None:
        def start(Xs0):
            prov.emit(np.concatenate([lp.x0[None], Xs0, lp.x1[None]]), lp.times, "start", level_frames=lp.n_frames,
                      iteration=0)
        if not compatible:
            start(Xi)
    stages = _unit_stages(prob, sched) if first else ()
    return solve_level(lp, Xi, newton_opts, opts.backend, prob.frozen, prog, cancel, hook, compatible_start=compatible,
                       on_start=start, blocks="frame" if sched.frame_blocks else None, unit_stages=stages)


def _polish(prob: InterpolationProblem, X_full: np.ndarray, sched: ScheduleOptions, backend: str, cancel,
            tally: _Tally) -> tuple[np.ndarray, float, np.ndarray]:
    """The frozen vertices polished alone, the others fixed (skipped when their gradient is
    below ``polish_tol`` already).  Returns ``(X, energy, gradient)`` of the full problem."""
    en = prob.energy()
    f, g = en.value_and_gradient(to_real(X_full[1:-1]))
    if prob.frozen.any() and (~prob.frozen).any() and frozen_gradient(g, prob.frozen) >= sched.polish_tol:
        polish = NewtonOptions(max_iter=sched.polish_max_iter, start_exact=True, grad_tol=sched.polish_tol,
                               exact_try_unshifted=False)
        Xs, pres = solve_level(prob, X_full[1:-1], polish, backend, ~prob.frozen, None, cancel,
                               blocks=sched.polish_blocks)
        X_full = np.concatenate([prob.x0[None], Xs, prob.x1[None]])
        tally.add(pres, prob.n_frames, polish=True)
        f, g = en.value_and_gradient(to_real(X_full[1:-1]))
    return X_full, f, g


def frozen_gradient(g: np.ndarray, frozen: np.ndarray) -> float:
    """``||dE/dx||`` over the frozen vertices' unknowns of the real gradient ``g (2 M nV,)``."""
    return float(np.linalg.norm(g.reshape(-1, frozen.size, 2)[:, frozen]))
