"""Provisional results of a solve (``interpolate(on_provisional=...)``): the best full-length
guide frames so far, sent while the solve refines."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from ..deforming import lerp_in_time
from .problem import GuideFrames, InterpolationProblem

__all__ = ["Provisional"]


class Provisional:
    """Provisional results for ``interpolate(on_provisional=...)``: the best full-length guide
    frames so far, at most one per ``interval`` seconds during Newton iterations, and always
    after the initial guess and after each coarse time level."""

    def __init__(self, prob: InterpolationProblem, callback: Callable[[GuideFrames, dict], None], interval: float) -> None:
        self.prob, self.callback, self.interval = prob, callback, interval
        self.last = -np.inf
        self.count = 0

    def emit(self, X: np.ndarray, times: np.ndarray, stage: str, **extra) -> None:
        """``X (T_level, nV)`` unit phases (keyframes included) on the grid ``times``."""
        prob = self.prob
        if times.shape != prob.times.shape or not np.array_equal(times, prob.times):
            X = lerp_in_time(times, X, prob.times)
        self.count += 1
        info = {"provisional": True, "stage": stage, "index": self.count, "n_frames": prob.n_frames, **extra}
        frames = GuideFrames(prob.times.copy(), prob.amp * X, prob.omega_hat + prob.delta, prob.amp.copy(), info)
        self.callback(frames, info)
        self.last = time.perf_counter()

    def during(self, lp: InterpolationProblem, offset: int) -> Callable[[int, Callable[[], np.ndarray], float], None]:
        """The ``iterate`` hook of a level solved on ``lp`` whose iterations start after ``offset``."""

        def hook(it: int, get_X: Callable[[], np.ndarray], f: float) -> None:
            if time.perf_counter() - self.last < self.interval:
                return
            X = np.concatenate([lp.x0[None], get_X(), lp.x1[None]])
            self.emit(X, lp.times, "iterate", level_frames=lp.n_frames, iteration=offset + it, level_energy=float(f))

        return hook

