"""A steady progress estimate of a solve from the solver's reports (bpy-free).

:class:`SolveProgress` turns the reports ``(pair, iteration, |grad|)`` of a running solve
(``pipeline.solve_jobs.Job.add_listener``) into a fraction that moves steadily: it reads the
solver's own schedule (``solver.interpolate.time_levels``, ``COARSEST_LOCAL``/``COARSEST_GLOBAL``)
and tolerance (``GRAD_TOL``) instead of copying them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from ..solver.interpolate import COARSEST_GLOBAL, COARSEST_LOCAL, GRAD_TOL, time_levels

__all__ = ["SolveProgress"]

#: the fraction shown until the solve's result arrived (the caller sets 1.0 then)
CAP = 0.99


class SolveProgress:
    """A steady progress estimate from the solver's reports ``(pair, iteration, |grad|)``.

    The solver runs each pair coarse-to-fine in time (``solver.interpolate.time_levels``), each
    level a Newton solve that ends when ``|grad|`` reaches ``GRAD_TOL``.  Counting iterations
    against a fixed guess (the old bar) stopped at 57% when a solve converged early; here a
    level's share of the pair is its number of frames (its cost), and inside a level the estimate
    is ``it / (it + remaining)`` with the remaining iterations guessed from ``|grad|``: Newton
    needs about two steps per decade to the tolerance, so the bar nears the level's end as the
    gradient falls.  A new level shows as the gradient jumping up from below 1e-2 (each level
    but the last stops there).  The fraction never decreases and stays at most :data:`CAP`.

    ``n_frames``: guide frames per pair; ``local``: per pair, whether its edit is local (a
    flagged region: the local schedule's coarsest level).  ``concurrent``: the pairs are solved
    at once (``pipeline.pair_pool``), their reports interleaved; otherwise one after another, so a
    report of pair ``s`` means every pair before it is done.  Each pair keeps its own estimate and
    the fraction is their mean.
    """

    def __init__(self, n_frames: int, local: Sequence[bool], *, concurrent: bool = False) -> None:
        self.weights: list[list[float]] = []
        for is_local in local:
            lv = time_levels(int(n_frames), COARSEST_LOCAL if is_local else COARSEST_GLOBAL)
            tot = float(sum(lv))
            self.weights.append([f / tot for f in lv])
        self.concurrent = bool(concurrent)
        self.pairs = [_Pair() for _ in self.weights]
        self.seg = 0  # the pair of the last report
        self.fraction = 0.0

    @property
    def level(self) -> int:
        """The time level of the last reported pair."""
        return self.pairs[self.seg].level

    @property
    def it0(self) -> int:
        """The iteration at which the last reported pair's level started."""
        return self.pairs[self.seg].it0

    def update(self, seg: int, it: int, gnorm: float) -> float:
        """Take one report (pair ``seg``, Newton iteration ``it`` counted over the pair's levels,
        gradient norm ``gnorm``; NaN allowed); returns the fraction in [0, CAP]."""
        seg = self.seg = max(int(seg), 0)
        while seg >= len(self.pairs):  # more pairs than declared: each with the last one's schedule
            self.weights.append(self.weights[-1])
            self.pairs.append(_Pair())
        if not self.concurrent:
            for done in self.pairs[:seg]:
                done.share = 1.0
        self.pairs[seg].update(self.weights[seg], it, gnorm)
        est = sum(p.share for p in self.pairs) / len(self.pairs)
        self.fraction = max(self.fraction, min(est, CAP))
        return self.fraction


class _Pair:
    """One pair's estimate: its time level, the iteration its level started at, the last
    gradient norm and the share of the pair done (0..1)."""

    def __init__(self) -> None:
        self.level = 0
        self.it0 = 0
        self.last_g = math.inf
        self.share = 0.0

    def update(self, w: list[float], it: int, gnorm: float) -> None:
        g = gnorm if gnorm == gnorm else math.inf
        if self.last_g < 1e-2 and g > 100 * self.last_g and self.level < len(w) - 1:
            self.level += 1  # converged on a coarse level; the next one starts further away
            self.it0 = it - 1
        self.last_g = g
        k = max(it - self.it0, 0)
        remaining = 2.0 * max(math.log10(max(g, GRAD_TOL) / GRAD_TOL), 0.0) + 1.0
        within = k / (k + remaining)
        self.share = max(self.share, min(sum(w[: self.level]) + w[self.level] * within, 1.0))
