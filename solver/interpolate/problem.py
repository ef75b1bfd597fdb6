"""The interpolation problem of one keyframe pair (supplement §1.2-1.3, eqs. 35-46): the
keyframes' closed-form pieces, the time grid, the kinetic weights, the deforming base, and the
guide frames a solve returns (with :func:`resample` to output frames)."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..deforming import (
    check_positions,
    deforming_kinetic_coefficients,
    frame_areas,
    interpolate_omega_frames,
    interval_kappa,
    lerp_in_time,
)
from ..energy import CWFEnergy
from ..geodesic_path import adjust_omega, interpolate_omega, kinetic_weights, unit_phase, vertex_f
from ..keyframe import Keyframe
from ..mesh import TriMesh

__all__ = [
    "FREEZE_WEIGHT",
    "DeformingBase",
    "FrameGeometry",
    "GuideFrames",
    "InterpolationProblem",
    "KeyframeEnds",
    "check_n_frames",
    "prepare",
    "resample",
]

#: vertices whose distance weight w_v (1 .. 1e10, supplement §1.3) is at least this are frozen in time
#: during the solve (x^n = x^0 = x^N), then polished alone at the end
FREEZE_WEIGHT = 1e4

@dataclass(eq=False)
class GuideFrames:
    """Guide frames of an interpolation (keyframes included).

    Attributes:
        times: ``(T,)`` in [0, 1].
        z: ``(T, nV) complex128``, amplitude included.
        omega: ``(T, nE)`` output 1-form (omega_hat + delta), radians.
        amp: ``(T, nV)``.
        info: solver statistics and per-frame diagnostics.
    """

    times: np.ndarray
    z: np.ndarray
    omega: np.ndarray
    amp: np.ndarray
    info: dict = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return self.times.shape[0]


@dataclass(frozen=True, eq=False)
class KeyframeEnds:
    """The closed-form pieces of the two keyframes that every time grid is built from: the
    adjusted 1-forms ``o0, o1 (nE,)`` (omega_hat at t = 0, 1), their corrections
    ``d0, d1 (nE,)`` (omega = omega_hat + delta) and the amplitudes ``a0, a1 (nV,)``."""

    o0: np.ndarray
    o1: np.ndarray
    a0: np.ndarray
    a1: np.ndarray
    d0: np.ndarray
    d1: np.ndarray


@dataclass(frozen=True, eq=False)
class DeformingBase:
    """A deforming base mesh (``solver.deforming``) as given: the guide frames' ``times (Ts,)``
    and ``positions (Ts, nV, 3)``, and the kinetic coefficients ``kin_coef (nV,)`` (``w g / gbar``:
    kappa of an interval = coef * the interval's mean vertex area)."""

    times: np.ndarray
    positions: np.ndarray
    kin_coef: np.ndarray


@dataclass(frozen=True, eq=False)
class FrameGeometry:
    """A deforming base on one time grid ``(T,)``: ``positions (T, nV, 3)``, per-frame areas
    ``vert_area (T, nV)``, ``edge_area (T, nE)`` and per-interval weights ``kappa (T-1, nV)``."""

    positions: np.ndarray
    vert_area: np.ndarray
    edge_area: np.ndarray
    kappa: np.ndarray


@dataclass(eq=False)
class InterpolationProblem:
    """Everything precomputed for one pair of keyframes on one time grid (supplement §1.3).

    Built by :func:`prepare` (the guide frames' grid) and :meth:`on_times` (another grid, for
    the coarse levels), both through :func:`_on_grid`, so every field is set at construction.
    """

    mesh: TriMesh
    times: np.ndarray  # (T,)
    omega_hat: np.ndarray  # (T, nE)
    delta: np.ndarray  # (T, nE)
    amp: np.ndarray  # (T, nV)
    kappa: np.ndarray  # (nV,) kinetic weights (frame 0's on a deforming base)
    x0: np.ndarray  # (nV,) complex unit phases of the keyframes
    x1: np.ndarray
    lam_u: float
    lam_c: float
    ends: KeyframeEnds
    #: ``(nV,) bool`` vertices whose distance weight is at least FREEZE_WEIGHT (frozen in time)
    frozen: np.ndarray
    #: a local edit (kinetic distance weight from the patch) rather than a global one
    local: bool
    #: the deforming base as given, and on this grid; both None for a static mesh
    base: DeformingBase | None
    geometry: FrameGeometry | None

    @property
    def deforming(self) -> bool:
        return self.base is not None

    @property
    def n_frames(self) -> int:
        return self.times.shape[0]

    def energy(self) -> CWFEnergy:
        """The energy of the interior frames (all vertices unknown)."""
        if self.geometry is not None:
            g = self.geometry
            kappa, va, ea = g.kappa, g.vert_area[1:-1], g.edge_area[1:-1]
        else:
            kappa, va, ea = self.kappa, self.mesh.vertex_area, self.mesh.edge_area
        return CWFEnergy(
            self.mesh.E,
            self.omega_hat[1:-1],
            kappa,
            va,
            ea,
            self.x0,
            self.x1,
            1.0 / (self.n_frames - 1),
            self.lam_u,
            self.lam_c,
        )

    def on_times(self, times: np.ndarray) -> InterpolationProblem:
        """Same keyframes and kappa on another time grid (for coarse-to-fine).

        On a deforming mesh the base positions at ``times`` are the given guide frames' positions
        interpolated linearly in time (exact at the guide times), and omega_hat(t), the areas and
        the per-interval kappa are recomputed on them.
        """
        return replace(self, **_on_grid(self.mesh, self.ends, self.base, times))


def _on_grid(mesh: TriMesh, ends: KeyframeEnds, base: DeformingBase | None, times: np.ndarray) -> dict:
    """The time-grid fields of an :class:`InterpolationProblem`: ``times``, ``omega_hat(t)``
    (supplement eqs. 41-46), ``delta(t)`` and ``amp(t)`` linear in time, and the deforming ``geometry``."""
    times = np.asarray(times, dtype=np.float64)
    tt = times[:, None]
    geometry = None
    if base is not None:
        P = lerp_in_time(base.times, base.positions, times)
        om = interpolate_omega_frames(mesh, P, ends.o0, ends.o1, ends.a0, ends.a1, times)
        va, ea = frame_areas(mesh, P)
        geometry = FrameGeometry(P, va, ea, interval_kappa(base.kin_coef, va))
    else:
        om = interpolate_omega(mesh, ends.o0, ends.o1, ends.a0, ends.a1, times)
    return dict(
        times=times,
        omega_hat=om,
        delta=(1 - tt) * ends.d0[None] + tt * ends.d1[None],
        amp=(1 - tt) * ends.a0[None] + tt * ends.a1[None],
        geometry=geometry,
    )


def prepare(
    mesh: TriMesh,
    key0: Keyframe,
    key1: Keyframe,
    n_frames: int,
    face_flag: np.ndarray | None = None,
    *,
    lam_u: float = 1000.0,
    lam_c: float = 1000.0,
    distance_weight: np.ndarray | None = None,
    positions: np.ndarray | None = None,
) -> InterpolationProblem:
    """Precompute a(t), omega_hat(t), delta(t) and kappa (supplement §1.3, eqs. 35-46).

    Args:
        key0, key1: keyframes (``omega (nE,)``, ``amp (nV,)``, ``z (nV,)``).
        n_frames: N+1 guide frames, keyframes included (an int >= 2).
        face_flag: ``(nF,) int8`` of a local edit (1 selected, -1 interface, 0 other), or None
            for a global edit (uniform kinetic weight).
        distance_weight: ``(nV,)`` w_v; computed by the heat method from ``face_flag`` if None.
        positions: ``(n_frames, nV, 3)`` base positions of a deforming mesh at the guide frames
            (``solver.deforming``: per-frame areas, keyframe 1-forms transported to each frame);
            None for a static mesh.  ``mesh`` then gives the topology only, and the problem's
            ``mesh`` is the mesh at frame 0.
    """
    n_frames = check_n_frames(n_frames)
    for name, lam in (("lam_u", lam_u), ("lam_c", lam_c)):
        if not (isinstance(lam, (int, float, np.floating, np.integer)) and np.isfinite(lam) and lam > 0):
            raise ValueError(f"{name} (energy weight) must be a finite number > 0, got {lam!r}")
    key0.check(mesh, "key0")
    key1.check(mesh, "key1")
    if face_flag is not None:
        face_flag = np.asarray(face_flag)
        if face_flag.shape != (mesh.nF,):
            raise ValueError(f"face_flag has shape {face_flag.shape}, expected ({mesh.nF},)")
        if not (face_flag == 0).any() or not (face_flag == 1).any():
            face_flag = None  # nothing selected or nothing untouched: a global edit
    a0, a1 = np.abs(key0.z), np.abs(key1.z)
    o0, d0 = adjust_omega(mesh.E, key0.omega, key0.z)
    o1, d1 = adjust_omega(mesh.E, key1.omega, key1.z)
    ends = KeyframeEnds(o0=o0, o1=o1, a0=a0, a1=a1, d0=d0, d1=d1)
    times = np.linspace(0.0, 1.0, n_frames)
    mesh1 = mesh
    if positions is not None:
        P = check_positions(mesh, positions, n_frames)
        mesh, mesh1 = mesh.with_positions(P[0]), mesh.with_positions(P[-1])
    f0 = vertex_f(mesh, o0, a0)
    f1 = vertex_f(mesh1, o1, a1)
    if face_flag is not None and distance_weight is None:
        from ..geodesic import kinetic_distance_weight

        distance_weight = kinetic_distance_weight(mesh, face_flag)
    base = None
    if positions is None:
        kappa = kinetic_weights(mesh, f0, f1, n_frames, face_flag, distance_weight)
    else:
        coef = deforming_kinetic_coefficients(mesh, P, f0, f1, face_flag, distance_weight)
        kappa = coef * mesh.vertex_area  # frame 0's weights; the energy uses geometry.kappa
        base = DeformingBase(times=times, positions=P, kin_coef=coef)
    frozen = distance_weight >= FREEZE_WEIGHT if distance_weight is not None else np.zeros(mesh.nV, dtype=bool)
    return InterpolationProblem(
        mesh=mesh,
        kappa=kappa,
        x0=unit_phase(key0.z),
        x1=unit_phase(key1.z),
        lam_u=lam_u,
        lam_c=lam_c,
        ends=ends,
        frozen=frozen,
        local=face_flag is not None,
        base=base,
        **_on_grid(mesh, ends, base, times),
    )


def check_n_frames(n_frames) -> int:
    """``n_frames`` as an int, or ``ValueError`` naming the setting: an integer >= 2 (a float
    such as 9.0 is refused too: a frame count that is not an int is a caller's mistake)."""
    if isinstance(n_frames, bool) or not isinstance(n_frames, (int, np.integer)):
        raise ValueError(
            f"n_frames (guide frames, keyframes included) must be an integer >= 2, got {n_frames!r} "
            f"({type(n_frames).__name__})"
        )
    if n_frames < 2:
        raise ValueError(f"n_frames: need at least 2 guide frames (the two keyframes), got {n_frames}")
    return int(n_frames)


def resample(frames: GuideFrames, n_out: int) -> GuideFrames:
    """Guide frames -> ``n_out`` output frames by linear blending of z and omega (supplement §4).

    Output time tau in [0, 1] falls in guide interval n; z and omega are blended with the
    local parameter.  Vectorised over output frames.
    """
    if isinstance(n_out, bool) or not isinstance(n_out, (int, np.integer)) or n_out < 2:  # 10.0 is not a count
        raise ValueError(f"n_out must be an integer >= 2 (output frames), got {n_out!r}")
    tau = np.linspace(0.0, 1.0, int(n_out))
    tg = frames.times
    return GuideFrames(
        tau,
        lerp_in_time(tg, frames.z, tau),
        lerp_in_time(tg, frames.omega, tau),
        lerp_in_time(tg, frames.amp, tau),
        dict(frames.info, resampled_from=tg.size),
    )

