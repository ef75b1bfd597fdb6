"""A steady progress estimate of a solve from the solver's reports (bpy-free).

:class:`SolveProgress` turns the reports ``(pair, iteration, |grad|)`` of a running solve
(``pipeline.solve_jobs.Job.add_listener``) into a fraction that moves steadily: it reads the
solver's own schedule (``solver.interpolate.time_levels``, ``COARSEST_LOCAL``/``COARSEST_GLOBAL``)
and tolerance (``GRAD_TOL``) instead of copying them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from ..solver.interpolate import COARSEST_GLOBAL, COARSEST_LOCAL, GRAD_TOL, ScheduleOptions, time_levels
from ..solver.interpolate.level import STAGE

__all__ = ["SolveProgress", "phases"]

#: the fraction shown until the solve's result arrived (the caller sets 1.0 then)
CAP = 0.99


#: the local edits' unit-weight stages (``ScheduleOptions.unit_stages``: each a Newton solve of
#: its own; a global edit's stages, only above ``global_stage_unknowns``, are read as levels)
UNIT_STAGES = ScheduleOptions().unit_stages
#: the gradient norm at which a unit-weight stage and a coarse time level end: their Newton
#: solves stop on a small relative energy decrease once the gradient is below these (the stage's
#: ``rel_decrease_max_grad``, the coarse levels' ``coarse_max_grad``); the last level runs to
#: ``GRAD_TOL``
STAGE_GRAD, COARSE_GRAD = STAGE["rel_decrease_max_grad"], ScheduleOptions().coarse_max_grad


def phases(n_frames: int, local: bool) -> list[tuple[float, float]]:
    """``[(share of the pair, gradient norm it ends at)]`` of one pair's Newton phases, in order.

    The solver runs a pair coarse-to-fine in time (``time_levels``); a level's share is its frame
    count over the pair's (its cost).  A local pair's first level starts with the unit-weight
    stages (:data:`UNIT_STAGES`, each a Newton solve of its own), which share that level's part with it:
    measured on a 32 x 32 sheet with a patch (17 guide frames) the stage took 0.4 s, the rest of
    the first level 0.2 s and the second level 1.4 s."""
    lv = time_levels(int(n_frames), COARSEST_LOCAL if local else COARSEST_GLOBAL)
    tot = float(sum(lv))
    stages = len(UNIT_STAGES) if local else 0
    out: list[tuple[float, float]] = []
    for i, f in enumerate(lv):
        end = GRAD_TOL if i == len(lv) - 1 else COARSE_GRAD
        if i == 0 and stages:
            out += [(f / tot / (2 * stages), STAGE_GRAD)] * stages
            out.append((f / tot / 2, end))
        else:
            out.append((f / tot, end))
    return out


class SolveProgress:
    """A steady progress estimate from the solver's reports ``(pair, iteration, |grad|)``.

    Each pair runs a sequence of Newton *phases* (:func:`phases`: the unit-weight stages of a
    local edit, then each time level), each ending when ``|grad|`` reaches its own end (a stage
    about 1e-1, a coarse level 1e-2, the last level ``GRAD_TOL``).  Counting iterations against a
    fixed guess (the old bar) stopped at 57% when a solve converged early; here a phase's share
    comes from its cost, and inside a phase the estimate is ``it / (it + remaining)`` with the
    remaining iterations guessed from the lowest ``|grad|`` of the phase so far: Newton needs
    about two steps per decade to its end, so the bar nears the phase's end as the gradient falls
    (and never moves back when the gradient rises).  A new phase shows as the gradient jumping up
    (over 30x, from below ten times the phase's end).  Reading the stages as levels (the estimate
    before) gave a local edit's whole first level away at the stage's end: 0.26 -> 0.51 at one
    report, then 0.88 for the last second of the solve.  The fraction never decreases and stays at
    most :data:`CAP`.

    ``n_frames``: guide frames per pair; ``local``: per pair, whether its edit is local (a flagged
    region: the local schedule's coarsest level and the unit stages).  ``concurrent``: the pairs
    are solved at once (``pipeline.pair_pool``), their reports interleaved; otherwise one after
    another, so a report of pair ``s`` means every pair before it is done.  Each pair keeps its
    own estimate and the fraction is their mean.
    """

    def __init__(self, n_frames: int, local: Sequence[bool], *, concurrent: bool = False) -> None:
        #: per pair, the time levels' shares (frame counts over their sum)
        self.weights: list[list[float]] = []
        #: per pair, its phases (:func:`phases`)
        self.phases: list[list[tuple[float, float]]] = []
        for is_local in local:
            lv = time_levels(int(n_frames), COARSEST_LOCAL if is_local else COARSEST_GLOBAL)
            tot = float(sum(lv))
            self.weights.append([f / tot for f in lv])
            self.phases.append(phases(int(n_frames), bool(is_local)))
        self._stages = [len(UNIT_STAGES) if is_local else 0 for is_local in local]
        self.concurrent = bool(concurrent)
        self.pairs = [_Pair() for _ in self.phases]
        self.seg = 0  # the pair of the last report
        self.fraction = 0.0

    @property
    def phase(self) -> int:
        """The phase of the last reported pair (an index into its :attr:`phases`)."""
        return self.pairs[self.seg].phase

    @property
    def level(self) -> int:
        """The time level of the last reported pair."""
        return max(self.phase - self._stages[self.seg], 0)

    @property
    def it0(self) -> int:
        """The iteration at which the last reported pair's phase started."""
        return self.pairs[self.seg].it0

    def update(self, seg: int, it: int, gnorm: float) -> float:
        """Take one report (pair ``seg``, Newton iteration ``it`` counted over the pair's phases,
        gradient norm ``gnorm``; NaN allowed); returns the fraction in [0, CAP]."""
        seg = self.seg = max(int(seg), 0)
        while seg >= len(self.pairs):  # more pairs than declared: each with the last one's schedule
            self.weights.append(self.weights[-1])
            self.phases.append(self.phases[-1])
            self._stages.append(self._stages[-1])
            self.pairs.append(_Pair())
        if not self.concurrent:
            for done in self.pairs[:seg]:
                done.share = 1.0
        self.pairs[seg].update(self.phases[seg], it, gnorm)
        est = sum(p.share for p in self.pairs) / len(self.pairs)
        self.fraction = max(self.fraction, min(est, CAP))
        return self.fraction


class _Pair:
    """One pair's estimate: its phase, the iteration the phase started at, the last and the lowest
    gradient norm of the phase and the share of the pair done (0..1)."""

    def __init__(self) -> None:
        self.phase = 0
        self.it0 = 0
        self.last_g = math.inf
        self.best_g = math.inf
        self.share = 0.0

    def update(self, ph: list[tuple[float, float]], it: int, gnorm: float) -> None:
        g = gnorm if gnorm == gnorm else math.inf
        if self.phase < len(ph) - 1 and self.last_g < 10.0 * ph[self.phase][1] and g > 30.0 * self.last_g:
            self.phase += 1  # the phase ended near its gradient; the next one starts further away
            self.it0 = it - 1
            self.best_g = math.inf
        self.last_g = g
        self.best_g = min(self.best_g, g)
        end = ph[self.phase][1]
        k = max(it - self.it0, 0)
        remaining = 2.0 * max(math.log10(max(self.best_g, end) / end), 0.0) + 1.0
        within = k / (k + remaining)
        done = sum(w for w, _ in ph[: self.phase])
        self.share = max(self.share, min(done + ph[self.phase][0] * within, 1.0))
