"""Solved keyframe pairs -> one coarse wrinkle state ``(omega, z)`` per scene frame.

CWF keyframes sit on their scene frames; between consecutive keyframes the solved guide frames
are resampled to one output frame per scene frame (``solver.interpolate.resample``, linear
blending of z and omega between guide frames).  A bake covers ``frame_start..frame_end`` and holds the
first/last keyframe outside the solved span.  No bpy.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..solver.interpolate import GuideFrames, resample
from .errors import BakeError

__all__ = ["Segment", "Timeline", "SolvedSource", "guide_frames"]


@dataclass
class Segment:
    """Guide frames solved between two CWF keyframes at scene frames ``frame_a < frame_b``.

    ``frames`` is a ``solver.interpolate.GuideFrames`` (``omega (n, nE)``, ``z (n, nV)``,
    ``times (n,)``) whose first/last frames are the keyframes themselves.
    """

    frame_a: int
    frame_b: int
    frames: Any


@dataclass
class Timeline:
    """One coarse ``(omega (nE,), z (nV,))`` per scene frame of ``frame_start..frame_end``.

    Built from solved segments; each segment is resampled once, lazily, to one output frame per
    scene frame (coarse arrays only: a few MB per segment).
    """

    segments: list[Segment]
    frame_start: int
    frame_end: int
    _cache: dict[int, Any] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        if not self.segments:
            raise BakeError("No solved frames: solve the wrinkle animation before baking")
        self.segments = sorted(self.segments, key=lambda s: s.frame_a)
        for s in self.segments:
            if s.frame_b <= s.frame_a:
                raise BakeError(f"Solved segment has frame range {s.frame_a}..{s.frame_b}: keyframes must be on increasing frames")
            n = int(np.asarray(s.frames.z).shape[0])
            if n < 2:
                raise BakeError(f"Solved segment {s.frame_a}..{s.frame_b} has {n} guide frames (need >= 2)")
        if self.frame_end < self.frame_start:
            raise BakeError(f"Bake frame range {self.frame_start}..{self.frame_end} is empty")

    @property
    def n_frames(self) -> int:
        return self.frame_end - self.frame_start + 1

    @property
    def scene_frames(self) -> np.ndarray:
        return np.arange(self.frame_start, self.frame_end + 1)

    def _resampled(self, i: int) -> Any:
        if i not in self._cache:
            s = self.segments[i]
            n_out = s.frame_b - s.frame_a + 1
            if np.asarray(s.frames.z).shape[0] == n_out:
                r = s.frames  # already one guide frame per scene frame
            else:
                r = resample(s.frames, n_out)
            self._cache = {i: r}  # keep one segment's coarse frames
        return self._cache[i]

    def coarse_frame(self, scene_frame: int) -> tuple[np.ndarray, np.ndarray]:
        """``(omega (nE,), z (nV,))`` shown at ``scene_frame`` (held outside the solved span)."""
        segs = self.segments
        if scene_frame <= segs[0].frame_a:
            i, k = 0, 0
        elif scene_frame >= segs[-1].frame_b:
            i, k = len(segs) - 1, segs[-1].frame_b - segs[-1].frame_a
        else:
            i = next(j for j, s in enumerate(segs) if s.frame_a <= scene_frame <= s.frame_b)
            k = scene_frame - segs[i].frame_a
        r = self._resampled(i)
        return np.asarray(r.omega[k]), np.asarray(r.z[k])

    def __iter__(self) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        for f in range(self.frame_start, self.frame_end + 1):
            yield self.coarse_frame(f)



@dataclass
class SolvedSource:
    """The solved animation of a coarse object as arrays (object space).

    ``V (nV, 3) float64``, ``F (nF, 3) int64`` the coarse mesh in solver order, ``segments`` the
    solved keyframe pairs, ``fingerprint`` the topology fingerprint recorded at solve time (or
    ``None`` to skip the check).
    """

    V: np.ndarray
    F: np.ndarray
    segments: list[Segment]
    fingerprint: str | None = None
    #: solved on the per-frame evaluated geometry (``Object.cwf.deforming`` at solve time)
    deforming: bool = False

    def check(self, name: str) -> None:
        """Raise :class:`BakeError` when there is nothing to bake or the frames do not fit ``V``."""
        if not self.segments:
            raise BakeError(f"No solved frames for '{name}': solve the wrinkle animation before baking")
        nV = self.V.shape[0]
        for s in self.segments:
            n = np.asarray(s.frames.z).shape[-1]
            if n != nV:
                raise BakeError(
                    f"Solved frames of '{name}' have {n} vertices but the mesh has {nV}: the topology changed "
                    "since the solve, solve again"
                )

    @property
    def frame_range(self) -> tuple[int, int]:
        """First and last keyframe's scene frame."""
        return min(s.frame_a for s in self.segments), max(s.frame_b for s in self.segments)


def guide_frames(z: np.ndarray, omega: np.ndarray, times: np.ndarray | None = None) -> GuideFrames:
    """Stored guide frames ``z (n, nV) complex``, ``omega (n, nE)`` as a ``GuideFrames``."""
    z = np.asarray(z, dtype=np.complex128)
    omega = np.asarray(omega, dtype=np.float64)
    times = np.linspace(0.0, 1.0, z.shape[0]) if times is None else np.asarray(times, dtype=np.float64)
    return GuideFrames(z=z, omega=omega, amp=np.abs(z), times=times, info={})
