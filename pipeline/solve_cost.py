"""What a solve will cost, said before it starts (bpy-free).

A solve's time grows faster than its size (more Newton iterations on a bigger problem, each a
sparse factorisation), and a global edit costs several times a local one of the same mesh.  So
the panel and the command line say what a solve will take before it starts:
:func:`estimate` gives seconds on *this* machine from the mesh's vertex count, the guide frames,
each pair's kind (local or global edit) and the worker processes that solve pairs at once.

The model, per pair: ``seconds = probe * C[kind] * (vertices * (guide_frames - 2)) ** P[kind]``
(the unknowns the solver moves), fitted by least squares on ``bench/scale.py``'s figures in
yardstick units ``Y`` (the local and global edits of unit icospheres of 642 to 10,242 vertices
with 9 and 25 guide frames, docs/performance.md; the fit is within 0.76-1.2 of each) and
converted to probe units by the ratio ``Y / probe`` = 24.6 (the median of twelve paired runs of
``bench/solve_cost.py --ratio``, 19-62 on a loaded 2-core machine).  ``probe`` is
:func:`probe_seconds`, a fixed workload timed once per process on this machine, so the estimate
follows the machine's speed.  It is an order of magnitude, not a promise: the probe alone varies
by up to 2x on a busy machine, an artist's patch frees more or fewer vertices than the
benchmark's, and a mesh with many vortices takes longer.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

__all__ = ["SolveCost", "estimate", "probe_seconds", "measured_probe", "probe_in_background", "describe_seconds",
           "MODEL"]

#: ``kind -> (C, P)`` of the per-pair model above (in probe units: C_Y 1.14e-5 and 8.14e-6 times 24.6)
MODEL = {"local": (2.80e-4, 1.284), "global": (2.00e-4, 1.47)}

_PROBE: list[float] = []


def probe_seconds() -> float:
    """Seconds of a fixed workload on this machine, measured once per process and kept: the
    sparse LU factorisation of a 3-D Laplacian of 1,728 unknowns and elementwise work on 300,000
    numbers (the kinds of work a Newton step of the solver does), the fastest of three runs (the
    fastest is the machine's speed; the others add what other processes took from it).  About
    0.02 s on a laptop core."""
    if not _PROBE:
        n = 12
        lap = sp.diags([-1.0, 2.0, -1.0], [-1, 0, 1], shape=(n, n))
        eye = sp.identity(n)
        A = (sp.kron(sp.kron(lap, eye), eye) + sp.kron(sp.kron(eye, lap), eye) + sp.kron(sp.kron(eye, eye), lap)).tocsc()
        x = np.linspace(0.0, 1.0, 300_000)
        runs = []
        for _ in range(3):
            t0 = time.perf_counter()
            spla.splu(A, permc_spec="COLAMD")
            np.sin(x) * np.cos(x) + np.sqrt(x)
            runs.append(time.perf_counter() - t0)
        _PROBE.append(min(runs))
    return _PROBE[0]


def measured_probe() -> float | None:
    """:func:`probe_seconds` if it has been measured in this process, else None (never measures)."""
    return _PROBE[0] if _PROBE else None


_PROBING: list[threading.Thread] = []


def probe_in_background() -> None:
    """Measure :func:`probe_seconds` in a daemon thread (once): a panel asks for the estimate
    without waiting on the probe, and shows it from the next redraw on."""
    if not _PROBE and not _PROBING:
        _PROBING.append(threading.Thread(target=probe_seconds, name="cwf-solve-cost-probe", daemon=True))
        _PROBING[0].start()


@dataclass(frozen=True)
class SolveCost:
    """A solve's estimated wall time on this machine: ``seconds``; ``pairs`` keyframe pairs,
    ``at_once`` solved at a time (worker processes), ``pair_seconds`` each pair's estimate."""

    seconds: float
    pairs: int
    at_once: int
    pair_seconds: tuple[float, ...]

    def describe(self) -> str:
        """``"about 40 s"``, with the pairs solved at once when there are several."""
        text = f"about {describe_seconds(self.seconds)}"
        if self.pairs > 1 and self.at_once > 1:
            text += f" ({self.at_once} pairs at once)"
        return text


def describe_seconds(seconds: float) -> str:
    """A duration as an artist reads it, to two significant digits: ``"8 s"``, ``"40 s"``,
    ``"3.5 min"``, ``"1.2 h"``."""
    if seconds < 1.0:
        return "1 s"
    if seconds < 90.0:
        return f"{_two_digits(seconds)} s"
    if seconds < 5400.0:
        return f"{_two_digits(seconds / 60.0)} min"
    return f"{_two_digits(seconds / 3600.0)} h"


def _two_digits(x: float) -> str:
    digits = max(0, 1 - int(math.floor(math.log10(x))))
    value = round(x, digits)
    return f"{value:.{digits}f}" if digits else f"{value:.0f}"


def estimate(vertices: int, guide_frames: int, local: Sequence[bool], at_once: int = 1,
             probe: float | None = None) -> SolveCost:
    """The estimated cost of a solve of ``len(local)`` keyframe pairs (``local[s]``: pair ``s`` is
    a local edit) on a mesh of ``vertices`` vertices with ``guide_frames`` per pair, ``at_once``
    pairs solved at a time (``pipeline.pair_pool.worker_count``).  ``probe``: this machine's
    :func:`probe_seconds` (measured when None)."""
    probe = probe_seconds() if probe is None else float(probe)
    unknowns = max(1, int(vertices)) * max(1, int(guide_frames) - 2)
    per_pair = []
    for is_local in local:
        c, p = MODEL["local" if is_local else "global"]
        per_pair.append(probe * c * unknowns**p)
    at_once = max(1, min(int(at_once), len(per_pair) or 1))
    # pairs go to the workers as they free up: the slowest pair bounds the wait from below
    total = max(sum(per_pair) / at_once, max(per_pair, default=0.0))
    return SolveCost(total, len(per_pair), at_once, tuple(per_pair))
