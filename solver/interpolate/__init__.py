"""CWF geodesic interpolation between two keyframes (supplement §1.2-1.3; baselines
of supplement §6).

``interpolate(mesh, key0, key1, n_frames, face_flag)`` returns ``GuideFrames``: the unit
phase of the interior frames minimises the energy of ``solver.energy`` with the amplitude and
1-form of ``solver.geodesic_path``; the baselines of supplement §6 run through the same function
(``method="linear"`` / ``"knoppel"``).  ``interpolate`` is :func:`prepare` then :func:`solve`.

Methods:

- ``"authors"``: the authors' Newton schedule on all frames at once, for
  regression against their numbers.
- ``"fast"`` (default): the same energy by the fast schedule (``schedule``; its knobs are
  ``ScheduleOptions``).  On the authors' examples it reaches a lower energy than their schedule
  (the objective is non-convex: several minima).

Modules: ``problem`` (the problem of one pair and its guide frames), ``options`` (the settings),
``reduced`` (the energy on the free vertices), ``level`` (one Newton solve of one time level and
its starts), ``schedule`` (the fast schedule), ``provisional`` (results while the solve refines),
``diagnostics`` (singularities, per-frame terms), ``methods`` (``interpolate``, ``solve``).
"""

from __future__ import annotations

from ..newton import SolveCancelled
from .diagnostics import frame_diagnostics, singularity_count, unit_phase_of
from .methods import METHODS, interpolate, solve
from .options import (
    COARSEST_GLOBAL,
    COARSEST_LOCAL,
    GRAD_TOL,
    PROVISIONAL_INTERVAL,
    ScheduleOptions,
    SolveOptions,
)
from .problem import (
    FREEZE_WEIGHT,
    DeformingBase,
    FrameGeometry,
    GuideFrames,
    InterpolationProblem,
    KeyframeEnds,
    check_n_frames,
    prepare,
    resample,
)
from .schedule import time_levels

__all__ = [
    "COARSEST_GLOBAL",
    "COARSEST_LOCAL",
    "FREEZE_WEIGHT",
    "GRAD_TOL",
    "METHODS",
    "PROVISIONAL_INTERVAL",
    "DeformingBase",
    "FrameGeometry",
    "GuideFrames",
    "InterpolationProblem",
    "KeyframeEnds",
    "ScheduleOptions",
    "SolveCancelled",
    "SolveOptions",
    "check_n_frames",
    "frame_diagnostics",
    "interpolate",
    "prepare",
    "resample",
    "singularity_count",
    "solve",
    "time_levels",
    "unit_phase_of",
]
