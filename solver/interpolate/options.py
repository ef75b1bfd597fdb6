"""The settings of a solve (:class:`SolveOptions`) and the fast schedule's knobs
(:class:`ScheduleOptions`, like ``solver.newton.NewtonOptions``).

Every default below was chosen by a measurement; ``docs/tuning.md`` has each one with the
command and the commit that made it.  The comments keep the one-line reason.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "COARSEST_GLOBAL",
    "COARSEST_LOCAL",
    "GRAD_TOL",
    "PROVISIONAL_INTERVAL",
    "ScheduleOptions",
    "SolveOptions",
]

#: coarsest time level (guide frames) of a local edit: it moves only the patch and gains from
#: starting coarse (docs/tuning.md#coarsest-time-level)
COARSEST_LOCAL = 7
#: ... of a global edit: on fewer frames the phase moves so far per step that the coarse solve
#: seeds vortices that survive refinement
COARSEST_GLOBAL = 13
#: the fast schedule's gradient tolerance (supplement §4's 1e-6; the progress estimate reads it)
GRAD_TOL = 1e-6
#: seconds between two provisional results of one solve (``interpolate(on_provisional=...)``)
PROVISIONAL_INTERVAL = 1.0


def _check_number(name: str, value, what: str, low: float, strict: bool) -> None:
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
    ok = ok and bool(np.isfinite(value)) and (value > low if strict else value >= low)
    if not ok:
        bound = f"> {low:g}" if strict else f">= {low:g}"
        raise ValueError(f"{name} ({what}) must be a finite number {bound}, got {value!r}")


def _check_int(name: str, value, what: str, low: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name} ({what}) must be an integer >= {low}, got {value!r}")


@dataclass(frozen=True)
class ScheduleOptions:
    """The fast schedule's knobs (``method="fast"``); the defaults are the measured choices."""

    #: coarsest time level of a local / a global edit (``time_levels``)
    coarsest_local: int = COARSEST_LOCAL
    coarsest_global: int = COARSEST_GLOBAL
    #: gradient norm at which a level's Newton solve has converged
    grad_tol: float = GRAD_TOL
    #: a coarse level also stops when one step lowers the energy by less than this (relative)
    #: once ``|grad|`` is below ``coarse_max_grad``; the last level with ``last_rel_decrease``,
    #: ``last_max_grad`` (the coarse levels only start the next one: a loose stop pays)
    coarse_rel_decrease: float = 1e-6
    coarse_max_grad: float = 1e-2
    last_rel_decrease: float = 1e-9
    last_max_grad: float = 1e-4
    #: the projected Hessian gives way to the exact one when a step lowers the energy by less
    #: than this (relative): earlier than the authors' 1e-5, CG needs no shift ladder
    switch_rel_decrease: float = 1e-3
    #: a level also stops after this many exact steps that lowered the energy by less than its
    #: relative decrease tolerance (``coarse_rel_decrease``, ``last_rel_decrease``) each on
    #: average, whatever the gradient (a stall: the energy no longer moves; 0: off)
    stall_iterations: int = 5
    #: saddle escapes of the last level (a coarse level's saddle is left by the next level)
    escape_saddles: int = 3
    #: Newton steps one factorisation serves as CG's preconditioner (a block factorisation
    #: costs about 9 of its solves; an older one needs more CG steps)
    krylov_reuse: int = 4
    #: unit-weight continuation of a local edit's first level: the factors of lam_u solved
    #: for before the problem's own (the vortices of the start travel in fewer steps)
    unit_stages: tuple[float, ...] = (0.1,)
    #: the same for a global edit's first level (a weaker unit term first: the vortices of the
    #: eigenvector or compatible start travel and annihilate in fewer Newton steps), when the
    #: whole problem has at least ``global_stage_unknowns`` unknowns (2 x vertices x interior
    #: frames); measured (docs/tuning.md): 10,242 V x 9 frames (143,388) 592 -> 148 iterations,
    #: 2,562 V x 25 (117,852) 483 -> 112, 642 V x 50 (61,632) 416 -> 188; on smaller problems
    #: it costs iterations: 642 V x 9 (8,988) 44 -> 133, 2,562 V x 9 (35,868) 79 -> 93, the
    #: torus (38,400) 201 -> 216, the bunny (48,192) 312 -> 347
    global_unit_stages: tuple[float, ...] = (0.01, 0.1)
    global_stage_unknowns: int = 55_000
    #: precondition the Newton systems by their within-frame blocks, not the whole space-time
    #: factor (no fill across frames)
    frame_blocks: bool = True
    #: the frozen vertices are polished when their gradient norm is at least this
    polish_tol: float = 1e-6
    #: Newton iterations of that polish (kinetic-dominated, near quadratic: a couple suffice)
    polish_max_iter: int = 5
    #: its systems by CG preconditioned by each frozen vertex's chain through the frames
    polish_blocks: str = "vertex"

    def __post_init__(self) -> None:
        for name in ("coarsest_local", "coarsest_global"):
            _check_int(name, getattr(self, name), "guide frames of the coarsest time level", 2)
        for name in ("grad_tol", "coarse_rel_decrease", "coarse_max_grad", "last_rel_decrease", "last_max_grad",
                     "switch_rel_decrease", "polish_tol"):
            _check_number(name, getattr(self, name), "a Newton tolerance", 0.0, strict=True)
        for name in ("escape_saddles", "krylov_reuse", "stall_iterations", "global_stage_unknowns"):
            _check_int(name, getattr(self, name), "a count", 0)
        _check_int("polish_max_iter", self.polish_max_iter, "Newton iterations", 1)
        for name in ("unit_stages", "global_unit_stages"):
            stages = tuple(getattr(self, name))
            for s in stages:
                _check_number(name, s, "factors of lam_u", 0.0, strict=True)
            object.__setattr__(self, name, stages)
        if self.polish_blocks not in ("vertex", "frame", None):
            raise ValueError(f"polish_blocks must be 'vertex', 'frame' or None, got {self.polish_blocks!r}")

    def coarsest(self, local: bool) -> int:
        """The coarsest time level of a local (True) or a global edit."""
        return self.coarsest_local if local else self.coarsest_global


@dataclass(frozen=True)
class SolveOptions:
    """Settings of one solve (``interpolate(options=...)``, ``solve(options=...)``).

    Attributes:
        lam_u, lam_c: the unit and compatibility weights of the energy (supplement eq. 47; 1000
            in every example of the authors).
        max_iter: Newton iterations in all (levels and stages together).
        backend: the linear solver (``solver.linsolve``: ``"auto"``, ``"cholmod"``, ``"scipy"``).
        diagnostics: add per-frame ``diagnostics`` to the result's ``info``.
        provisional_interval: seconds (>= 0) between two ``"iterate"`` provisional results.
        schedule: the fast schedule's knobs.
    """

    lam_u: float = 1000.0
    lam_c: float = 1000.0
    max_iter: int = 1000
    backend: str = "auto"
    diagnostics: bool = True
    provisional_interval: float = PROVISIONAL_INTERVAL
    schedule: ScheduleOptions = field(default_factory=ScheduleOptions)

    def __post_init__(self) -> None:
        _check_number("lam_u", self.lam_u, "energy weight", 0.0, strict=True)
        _check_number("lam_c", self.lam_c, "energy weight", 0.0, strict=True)
        _check_int("max_iter", self.max_iter, "Newton iterations", 1)
        _check_number("provisional_interval", self.provisional_interval, "seconds", 0.0, strict=False)
        if not isinstance(self.schedule, ScheduleOptions):
            raise ValueError(f"schedule must be a ScheduleOptions, got {type(self.schedule).__name__}")
