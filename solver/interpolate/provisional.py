"""Provisional results of a solve (``interpolate(on_provisional=...)``): the best full-length
guide frames so far, sent while the solve refines, never a frame worse than the one sent before."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from ..deforming import lerp_in_time
from .problem import GuideFrames, InterpolationProblem

__all__ = ["Provisional", "frame_energies"]


def frame_energies(energy, X: np.ndarray) -> np.ndarray:
    """``(T,)`` the energy of each guide frame of ``X (T, nV)`` (keyframes included): its unit and
    compatibility terms and half of the kinetic term of each interval it bounds (the keyframes
    have only the latter).  They sum to the energy; ``energy`` is the problem's ``CWFEnergy``."""
    T = X.shape[0]
    t = energy.terms(X[1:-1])
    e = np.zeros(T)
    e[:-1] += 0.5 * t["kinetic"]
    e[1:] += 0.5 * t["kinetic"]
    e[1:-1] += t["unit"] + t["compat"]
    return e


class Provisional:
    """Provisional results for ``interpolate(on_provisional=...)``: the best full-length guide
    frames so far, at most one per ``interval`` seconds during Newton iterations, and always
    after the initial guess and after each coarse time level.

    Each result's energy on the full time grid (and per frame, :func:`frame_energies`) goes
    with it; a candidate whose energy is higher than the last sent one's is not sent (a coarse
    level's iterate interpolated in time, or a unit-weight stage's shown as unit phases, can be),
    so the results sent never get worse."""

    def __init__(self, prob: InterpolationProblem, callback: Callable[[GuideFrames, dict], None], interval: float) -> None:
        self.prob, self.callback, self.interval = prob, callback, interval
        self.last = -np.inf
        self.count = 0
        self._energy = prob.energy()
        self.sent_energy = np.inf  # the energy of the last result sent

    def emit(self, X: np.ndarray, times: np.ndarray, stage: str, **extra) -> None:
        """``X (T_level, nV)`` unit phases (keyframes included) on the grid ``times``."""
        prob = self.prob
        if times.shape != prob.times.shape or not np.array_equal(times, prob.times):
            X = lerp_in_time(times, X, prob.times)
        self.last = time.perf_counter()
        e = frame_energies(self._energy, X)
        if not float(e.sum()) <= self.sent_energy:
            return
        self.sent_energy = float(e.sum())
        self.count += 1
        info = {"provisional": True, "stage": stage, "index": self.count, "n_frames": prob.n_frames,
                "energy": float(e.sum()), "frame_energy": e.copy(), **extra}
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
