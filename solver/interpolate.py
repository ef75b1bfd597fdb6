"""CWF geodesic interpolation between two keyframes (supplement §1.2-1.3; baselines
of supplement §6).

``interpolate(mesh, key0, key1, n_frames, face_flag)`` returns ``GuideFrames``: the unit
phase of the interior frames minimises the energy of ``solver.energy`` with the amplitude and
1-form of ``solver.geodesic_path``; the baselines of supplement §6 run through the same function
(``method="linear"`` / ``"knoppel"``).

Methods:

- ``"authors"``: the authors' Newton schedule on all frames at once, for
  regression against their numbers.
- ``"fast"`` (default): the same energy, solved coarse-to-fine in time (each level warm-starts
  the next by linear interpolation in time), vertices frozen by the local-edit kinetic weight
  held out of the Newton systems (then polished alone), a nested-dissection ordering, an early
  switch to the exact Hessian, Newton systems solved by CG on a reused factorisation of the
  projected Hessian (local edits, and a global edit's last level), a continuation in the unit
  weight on a local edit's first level and an escape from saddle points.  On the authors' examples it
  reaches a lower energy than their schedule (the objective is non-convex: several minima).
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from .deforming import (
    check_positions,
    deforming_kinetic_coefficients,
    frame_areas,
    interpolate_omega_frames,
    interval_kappa,
    lerp_in_time,
)
from .energy import CWFEnergy, to_complex, to_real
from .geodesic_path import (
    adjust_omega,
    initial_guess,
    interpolate_omega,
    kinetic_weights,
    unit_phase,
    vertex_f,
)
from .keyframe import Keyframe
from .linsolve import SPDSolver, SubpatternSolver
from .mesh import TriMesh
from .newton import NewtonOptions, NewtonResult, SolveCancelled, newton
from .ordering import spacetime_nested_dissection
from .starts import eigen_start

__all__ = [
    "GuideFrames",
    "InterpolationProblem",
    "KeyframeEnds",
    "DeformingBase",
    "FrameGeometry",
    "interpolate",
    "resample",
    "singularity_count",
    "frame_diagnostics",
    "SolveCancelled",
    "prepare",
]

#: the ``method`` values of :func:`interpolate`
METHODS = ("fast", "authors", "exact", "linear", "knoppel")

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
        from .geodesic import kinetic_distance_weight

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


# ----------------------------------------------------------------------------- solving
class _Reduced:
    """The energy as a function of the vertices not in ``frozen``; those keep their values in
    the base frames (:meth:`set_base`).

    Vertices with a large local-edit distance weight move by O(1/kappa) in the full problem;
    holding them fixed removes over half of the bunny's unknowns (290 of 502 vertices).  The
    energy is evaluated on the free vertices and their frozen neighbours only (the edges that
    touch a free vertex): the other terms are constant, ``offset`` adds them back.  Measured:
    on the 10,242-vertex local edit (5,158 free vertices) this halves the cost of an energy
    and gradient evaluation.
    """

    def __init__(self, prob: InterpolationProblem, frozen: np.ndarray) -> None:
        mesh = prob.mesh
        self.prob = prob
        self.free_v = np.flatnonzero(~frozen)
        self.frozen = frozen
        free = ~frozen
        e_keep = free[mesh.E[:, 0]] | free[mesh.E[:, 1]]
        v_keep = free.copy()
        v_keep[mesh.E[e_keep].ravel()] = True
        #: ``(nS,)`` the full index of each vertex of the sub-problem (increasing)
        self.sub_v = np.flatnonzero(v_keep)
        self._full = prob.energy()  # for the constant offset
        self.energy = _sub_energy(self._full, prob.mesh.E, v_keep, e_keep)
        M, nS = self.energy.M, self.sub_v.size
        # free real indices in the sub-problem's layout
        free_sub = np.flatnonzero(free[self.sub_v])
        base = (np.arange(M) * 2 * nS)[:, None]
        self.idx = np.stack([base + 2 * free_sub[None], base + 2 * free_sub[None] + 1], axis=-1).ravel()
        self.n = self.idx.size
        # the reduced pattern: the sub-problem's entries between free unknowns, in their order
        # (``idx`` is increasing, so renumbering keeps each column's rows sorted)
        pat = self.energy._pattern()
        n_sub = self.energy.n_unknowns
        new_index = np.full(n_sub, -1, dtype=np.int64)
        new_index[self.idx] = np.arange(self.n)
        cols = np.repeat(np.arange(n_sub), np.diff(pat["indptr"]))
        keep = (new_index[cols] >= 0) & (new_index[pat["indices"]] >= 0)
        #: ``(nnz_reduced,)`` the sub-problem's CSC slot of each reduced one
        self.slot = np.flatnonzero(keep)
        self.indices = new_index[pat["indices"][keep]]
        self.indptr = np.concatenate([[0], np.cumsum(np.bincount(new_index[cols[keep]], minlength=self.n))]).astype(np.int64)
        self._X = None  # (M, nV) complex: the base frames
        self._x_sub = None  # their sub-problem part, real layout
        self.offset = 0.0
        self._unit1 = (self._full, self.energy)  # the energies at the problem's own lam_u

    def scale_unit(self, s: float) -> None:
        """Use ``s * lam_u`` as the unit term's weight from now on (``s = 1``: the problem's own).

        The Hessian pattern does not depend on ``lam_u``, so the scaled energies share it."""
        full1, sub1 = self._unit1
        if s == 1.0:
            self._full, self.energy = full1, sub1
        else:
            self._full = replace(full1, lam_u=full1.lam_u * s, _cache=full1._cache)
            self.energy = self._full if sub1 is full1 else replace(sub1, lam_u=sub1.lam_u * s, _cache=sub1._cache)
        if self._X is not None:
            self.offset = self._offset(self._full, self.energy)

    def set_base(self, X: np.ndarray) -> np.ndarray:
        """Hold the frozen vertices at their values in ``X (M, nV)``; returns the free unknowns
        ``y (n,)`` of ``X``."""
        self._X = np.array(X, dtype=complex)
        self._x_sub = to_real(self._X[:, self.sub_v])
        self.offset = self._offset(self._full, self.energy)
        self._offset1 = self.offset if self._unit1[1] is self.energy else self._offset(*self._unit1)
        return self._x_sub[self.idx].copy()

    def _offset(self, full: CWFEnergy, sub: CWFEnergy) -> float:
        """The terms of ``full`` at the base frames that ``sub`` (on the free vertices and their
        neighbours) leaves out: constant while only free vertices move."""
        return full.value(self._X) - sub.value(self._X[:, self.sub_v])

    def full_X(self, y: np.ndarray) -> np.ndarray:
        """``(M, nV)`` complex frames with the free unknowns ``y``."""
        X = self._X.copy()
        X[:, self.sub_v] = to_complex(self.expand(y), self.sub_v.size)
        return X

    def within_frame(self) -> np.ndarray:
        """``(nnz,) bool`` the pattern's entries that couple unknowns of one frame."""
        return self._couples(self.idx // (2 * self.sub_v.size))

    def same_vertex(self) -> np.ndarray:
        """``(nnz,) bool`` the pattern's entries that couple unknowns of one vertex (its 2x2
        blocks in every frame and the kinetic coupling between frames)."""
        return self._couples((self.idx % (2 * self.sub_v.size)) // 2)

    def _couples(self, label: np.ndarray) -> np.ndarray:
        """``(nnz,) bool`` the pattern's entries whose row and column unknowns share ``label (n,)``."""
        cols = np.repeat(np.arange(self.n), np.diff(self.indptr))
        return label[cols] == label[self.indices]

    def expand(self, y: np.ndarray) -> np.ndarray:
        """The sub-problem's real unknowns with the free ones ``y``."""
        x = self._x_sub.copy()
        x[self.idx] = y
        return x

    def fun(self, y: np.ndarray) -> tuple[float, np.ndarray]:
        f, g = self.energy.value_and_gradient(self.expand(y))
        return f + self.offset, g[self.idx]

    def value(self, y: np.ndarray) -> float:
        return self.energy.value(to_complex(self.expand(y), self.sub_v.size)) + self.offset

    def own_value(self, y: np.ndarray) -> float:
        """The energy at ``y`` with the problem's own unit weight (whatever ``scale_unit`` set)."""
        return self._unit1[1].value(to_complex(self.expand(y), self.sub_v.size)) + self._offset1

    def hess_data(self, y: np.ndarray, project: bool) -> np.ndarray:
        X = to_complex(self.expand(y), self.sub_v.size)
        return self.energy.hessian_data(X, project)[self.slot]


def _sub_energy(full: CWFEnergy, E: np.ndarray, v_keep: np.ndarray, e_keep: np.ndarray) -> CWFEnergy:
    """``full`` (on the edges ``E``) restricted to the vertices ``v_keep`` and the edges ``e_keep``
    (both ``bool``)."""
    if v_keep.all() and e_keep.all():
        return full
    renum = np.cumsum(v_keep) - 1
    return CWFEnergy(
        renum[E[e_keep]],
        full.omega[:, e_keep],
        np.asarray(full.kappa)[..., v_keep],
        np.asarray(full.vert_area)[..., v_keep],
        np.asarray(full.edge_area)[..., e_keep],
        full.x0[v_keep],
        full.x1[v_keep],
        full.dt,
        full.lam_u,
        full.lam_c,
    )


def _solve_level(
    prob: InterpolationProblem,
    X_init: np.ndarray,
    opts: NewtonOptions,
    backend: str,
    fixed: np.ndarray | None,
    progress,
    cancel,
    iterate: Callable[[int, Callable[[], np.ndarray], float], None] | None = None,
    compatible_start: bool = False,
    on_start: Callable[[np.ndarray], None] | None = None,
    blocks: str | None = None,
    unit_stages: tuple[float, ...] = (),
) -> tuple[np.ndarray, NewtonResult]:
    """Newton on the interior frames of ``prob`` with the vertices in ``fixed`` held at their
    values in ``X_init (M, nV)``.  ``iterate(iteration, get_X, energy)`` after every step;
    ``get_X()`` gives the interior frames ``(M, nV)`` (built only when called).  With
    ``compatible_start`` the free vertices start from :func:`_compatible_guess` instead of
    ``X_init`` (``on_start(X (M, nV))`` receives it).  With ``blocks`` the Newton systems are
    solved by CG preconditioned by the factor of part of them (``SubpatternSolver``) instead of
    by the factor of the whole system: ``"frame"`` their within-frame blocks, ``"vertex"`` each
    vertex's chain through the frames (its 2x2 blocks and their kinetic coupling).
    ``unit_stages``: the unit weight's continuation before the final solve
    (:func:`_continue_unit`)."""
    fixed = np.zeros(prob.mesh.nV, dtype=bool) if fixed is None else fixed
    red = _Reduced(prob, fixed)
    y0 = red.set_base(X_init)
    M = X_init.shape[0]
    if blocks == "vertex":
        # independent chains: no fill in CHOLMOD's own ordering, no space-time dissection needed
        solver = SubpatternSolver(red.indptr, red.indices, red.n, red.same_vertex(), backend)
    else:
        perm = spacetime_nested_dissection(prob.mesh, red.free_v, M)
        if blocks == "frame" and M > 1:
            solver = SubpatternSolver(red.indptr, red.indices, red.n, red.within_frame(), backend, perm=perm)
        else:
            solver = SPDSolver(red.indptr, red.indices, red.n, backend, perm=perm)
    if compatible_start:
        y0 = _compatible_guess(red, solver)
        if on_start is not None:
            on_start(red.full_X(y0))
    hook = None if iterate is None else (lambda it, y, f: iterate(it, lambda: red.full_X(y), f))
    done: list[NewtonResult] = []
    if unit_stages:
        y0, done = _continue_unit(red, solver, y0, opts, unit_stages, progress, cancel, hook)
    if done:
        off = sum(r.iterations for r in done)
        progress = None if progress is None else (lambda it, f, g, p=progress: p(off + it, f, g))
        hook = None if hook is None else (lambda it, y, f, h=hook: h(off + it, y, f))
        opts = replace(opts, max_iter=opts.max_iter - off)
    res = newton(red.fun, red.hess_data, solver, y0, opts, progress, cancel, red.value, hook)
    return red.full_X(res.x), _merged(done + [res])


#: Newton settings of a continuation stage (``_continue_unit``): a loose stop, no saddle escapes
_STAGE = dict(rel_decrease_tol=1e-4, rel_decrease_max_grad=1e-1, escape_saddles=0)


def _continue_unit(red: _Reduced, solver, y: np.ndarray, opts: NewtonOptions, stages, progress, cancel, hook):
    """Continuation in the unit term's weight: minimise with ``s * lam_u`` for each ``s`` of
    ``stages`` in turn (loosely, ``_STAGE``), renormalising to unit phases after each, from ``y``.
    Returns ``(y, stage results)``; ``red`` is left at the problem's own ``lam_u``.

    Why: a vortex of the phase has a core of about ``sqrt(lam_c / lam_u)`` edges where the
    unit term's Hessian is indefinite, and Newton moves a vortex by about a core per step; the
    vortices of the start must move (and pairs annihilate) across the edited patch, which on a
    finer mesh is more edges.  With a weaker unit term the cores are wider, the vortices travel
    and annihilate in fewer steps, and the last solve only sharpens them.
    """
    done: list[NewtonResult] = []
    try:
        for s in stages:
            red.scale_unit(s)
            off = sum(r.iterations for r in done)
            budget = opts.max_iter - off - 1  # at least one iteration is left for the own weight
            if budget < 1:
                break
            sopts = replace(opts, max_iter=budget, **_STAGE)
            # progress and provisional results report the iterate as unit phases (what the preview
            # shows: the weaker unit term leaves the stage's wrinkles faded) with its energy at
            # the own weight, not the stage's: a log's energy does not jump when the stage ends
            shown = _Shown(red)
            prog = None if progress is None else (lambda it, f, g, o=off, sh=shown: progress(o + it, sh.energy(), g))
            itr = None if hook is None else (lambda it, x, f, o=off, sh=shown: hook(o + it, *sh.unit(x)))
            res = newton(shown.fun, red.hess_data, solver, y, sopts, prog, cancel, red.value, itr)
            done.append(res)
            y = _unit_pairs(res.x)
    finally:
        red.scale_unit(1.0)
    return y, done


class _Shown:
    """A stage's accepted iterate as shown: unit phases and their energy at the own weight,
    computed once per iterate (``fun`` records the point newton evaluates after each step)."""

    def __init__(self, red: _Reduced) -> None:
        self.red = red
        self.x = self._key = None
        self._out = (None, 0.0)

    def fun(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        self.x = x
        return self.red.fun(x)

    def unit(self, x: np.ndarray | None = None) -> tuple[np.ndarray, float]:
        """``(unit-phase unknowns, own-weight energy)`` of ``x`` (default: the last evaluated)."""
        x = self.x if x is None else x
        if self._key is not x:
            yu = _unit_pairs(x)
            self._key, self._out = x, (yu, self.red.own_value(yu))
        return self._out

    def energy(self) -> float:
        return self.unit()[1]


def _unit_pairs(y: np.ndarray) -> np.ndarray:
    """Real unknowns ``(2k,)`` (pairs re, im) scaled to unit modulus per pair (0 -> phase 1)."""
    p = y.reshape(-1, 2)
    mag = np.hypot(p[:, 0], p[:, 1])
    out = np.where(mag[:, None] > 0, p / np.where(mag > 0, mag, 1.0)[:, None], np.array([1.0, 0.0]))
    return out.ravel()


def _merged(results: list[NewtonResult]) -> NewtonResult:
    """The last result with the work counts of all of them."""
    last = results[-1]
    if len(results) == 1:
        return last
    return replace(
        last,
        iterations=sum(r.iterations for r in results),
        factorizations=sum(r.factorizations for r in results),
        seconds=sum(r.seconds for r in results),
        history=[h for r in results for h in r.history],
        saddle_escapes=sum(r.saddle_escapes for r in results),
        cg_iterations=sum(r.cg_iterations for r in results),
        linear_solves=sum(r.linear_solves for r in results),
    )


def _eigen_start(lp: InterpolationProblem) -> np.ndarray:
    """``(M, nV)`` the start of a global edit's first level (``solver.starts.eigen_start``)."""
    if lp.geometry is not None:
        ea, va = lp.geometry.edge_area[1:-1], lp.geometry.vert_area[1:-1]
    else:
        M = lp.n_frames - 2
        ea = np.broadcast_to(lp.mesh.edge_area, (M, lp.mesh.nE))
        va = np.broadcast_to(lp.mesh.vertex_area, (M, lp.mesh.nV))
    return eigen_start(lp.mesh, lp.omega_hat[1:-1], ea, va, lp.kappa, lp.x0, lp.x1, lp.times)


def _compatible_guess(red: _Reduced, solver: SPDSolver) -> np.ndarray:
    """The start of a fast-path solve: the minimiser of the kinetic and compatibility terms
    alone (supplement eq. 47 without U), renormalised to unit phases.

    K + C is quadratic, so its minimiser with the keyframes (and the frozen vertices) held is
    one linear solve, with the Hessian at x = 0 (where the projected unit block vanishes) in the
    Newton systems' own pattern and symbolic analysis.  Every frame of it is as compatible
    with its interpolated 1-form as the kinetic term allows, so its zeros sit near the vortices
    the solution needs; the authors' start, the linear blend of the keyframe phases, has a zero
    wherever the two keyframes' phases differ by pi (every half wavelength of an edited patch)
    and Newton spends most of its iterations moving and removing them.  Measured with
    bench/scale.py: ico2562-f9-local 104 -> 53 Newton iterations and energy 141.35 -> 100.80;
    bunny_localRotation 213 -> 153 iterations, 501.54 -> 501.42.
    """
    zero = np.zeros(red.n)
    _, g = red.fun(zero)
    # the exact minimiser (one factorisation of the whole system), not CG on a preconditioner:
    # measured, the start's round-off steers which minimum a global edit finds
    # (bunny_globalRotation from a CG start to 1e-10: 4,868 singular faces, from this one 4,837)
    if not solver.exact:
        solver = solver.exact_solver()
    solver.factor(red.hess_data(zero, True), 0.0)
    # a vertex where K + C leave exactly 0 gets phase 1 (Newton moves it at once: U's gradient)
    x = unit_phase(to_complex(-solver.solve(g), 1)[:, 0], at_zero=1.0)
    return to_real(x[:, None])


#: seconds between two provisional results of one solve (``interpolate(on_provisional=...)``)
PROVISIONAL_INTERVAL = 1.0


class _Provisional:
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


#: the fast schedule's gradient tolerance (the progress estimate reads it too)
GRAD_TOL = 1e-6


def time_levels(n_frames: int, coarsest: int = 7) -> list[int]:
    """Frame counts of the coarse-to-fine schedule, finest last (e.g. 51 -> [7, 13, 26, 51])."""
    levels = [n_frames]
    while (levels[-1] - 1) // 2 + 1 >= coarsest and levels[-1] > coarsest:
        levels.append((levels[-1] - 1) // 2 + 1)
    return levels[::-1]


def interpolate(
    mesh: TriMesh,
    key0: Keyframe,
    key1: Keyframe,
    n_frames: int,
    face_flag: np.ndarray | None = None,
    *,
    method: str = "fast",
    progress: Callable[[int, float, float], None] | None = None,
    cancel: Callable[[], bool] | None = None,
    lam_u: float = 1000.0,
    lam_c: float = 1000.0,
    max_iter: int = 1000,
    backend: str = "auto",
    distance_weight: np.ndarray | None = None,
    diagnostics: bool = True,
    positions: np.ndarray | None = None,
    on_provisional: Callable[[GuideFrames, dict], None] | None = None,
    provisional_interval: float = PROVISIONAL_INTERVAL,
) -> GuideFrames:
    """Interpolate two keyframes with the CWF geodesic.

    Args:
        mesh: base mesh.  key0, key1: keyframes at t = 0 and t = 1.
        n_frames: guide frames N+1, keyframes included.
        face_flag: ``(nF,) int8`` from ``solver.editing.EditResult`` for a local edit, or None.
        method: ``"fast"`` (default), ``"authors"`` (their Newton schedule on all frames),
            ``"exact"`` (exact Hessian from the start), ``"linear"`` (direct linear
            interpolation of z) or ``"knoppel"`` (per-frame Knöppel); the baselines of supplement §6.
        progress: ``progress(iteration, energy, grad_norm)`` after every Newton iteration.
        cancel: polled between iterations; True raises ``SolveCancelled``.
        positions: ``(n_frames, nV, 3)`` base positions per guide frame for a deforming base
            mesh (``solver.deforming``), or None.  The result's ``z``/``omega`` live on those
            frames (upsample frame n with ``V=positions[n]``).  Not with ``method="knoppel"``.
        on_provisional: ``on_provisional(frames, info)`` with the best result so far while the
            solve refines (``"fast"``, ``"authors"``, ``"exact"``): ``frames`` is a
            ``GuideFrames`` of the full ``n_frames`` (coarse levels interpolated in time; fresh
            arrays the callback may keep) and ``info`` (also ``frames.info``) has
            ``provisional=True``, ``stage`` (``"initial_guess"`` at once, ``"start"`` with the
            fast path's start on its first level, ``"level"`` after each
            coarse time level, ``"iterate"`` during Newton iterations, at most one per
            ``provisional_interval`` seconds), ``index`` (1, 2, ...), ``level_frames``,
            ``iteration`` and ``level_energy`` (the energy on that level's grid).  The final
            result is the same, bit for bit, with or without it.  Exceptions it raises end the
            solve (as ``cancel`` does, but with that exception).
        provisional_interval: seconds (>= 0) between two ``"iterate"`` provisional results.
    Returns:
        ``GuideFrames`` with ``n_frames`` frames; ``info`` has ``energy``, ``grad_norm``,
        ``iterations``, ``factorizations``, ``linear_solves``, ``cg_iterations``,
        ``stop_reason``, ``seconds``, per-frame ``diagnostics`` and, with ``on_provisional``,
        ``provisional_results`` (how many were sent).
    Raises:
        ValueError: a bad setting (named in the message), keyframes that do not fit the mesh or
            hold NaN/inf, or a solve whose energy or frames are not finite.
        SolveCancelled: ``cancel()`` returned True.
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}: use {', '.join(METHODS)}")
    if positions is not None and method == "knoppel":
        raise ValueError("the Knoppel baseline is defined on a static mesh: use positions=None or another method")
    if not (isinstance(provisional_interval, (int, float)) and np.isfinite(provisional_interval) and provisional_interval >= 0):
        raise ValueError(f"provisional_interval (seconds) must be a finite number >= 0, got {provisional_interval!r}")
    prob = prepare(
        mesh, key0, key1, n_frames, face_flag, lam_u=lam_u, lam_c=lam_c, distance_weight=distance_weight,
        positions=positions,
    )
    T = prob.times
    X0 = initial_guess(prob.x0, prob.x1, T)
    info: dict = {"method": method, "n_frames": n_frames, "n_vertices": mesh.nV, "deforming": prob.deforming}
    if method in ("linear", "knoppel"):
        z = _baseline(prob, method)
        frames = GuideFrames(T, z, prob.omega_hat + prob.delta, prob.amp, info)
        if diagnostics:
            info["diagnostics"] = frame_diagnostics(prob, unit_phase_of(z, prob.amp))
        return frames
    prov = None
    if on_provisional is not None and n_frames > 2:
        prov = _Provisional(prob, on_provisional, provisional_interval)
        prov.emit(X0, T, "initial_guess", level_frames=n_frames, iteration=0)
    if n_frames == 2:
        X = np.stack([prob.x0, prob.x1])
        info.update(energy=float(prob.energy().terms(np.zeros((0, mesh.nV), complex))["kinetic"].sum()),
                    iterations=0, factorizations=0, stop_reason="no_unknowns", grad_norm=0.0, seconds=0.0)
    elif method in ("authors", "exact"):
        opts = NewtonOptions(max_iter=max_iter, start_exact=method == "exact")
        hook = None if prov is None else prov.during(prob, 0)
        Xi, res = _solve_level(prob, X0[1:-1], opts, backend, None, progress, cancel, hook)
        X = np.concatenate([prob.x0[None], Xi, prob.x1[None]])
        info.update(_result_info(res))
    else:
        X, stats = _solve_fast(prob, X0, max_iter, backend, progress, cancel, prov)
        info.update(stats)
    if prov is not None:
        info["provisional_results"] = prov.count
    if info["stop_reason"] == "max_iter":
        warnings.warn(
            f"CWF solve stopped at its iteration limit ({max_iter}) before converging: "
            f"energy {info['energy']:.6g}, |grad| {info['grad_norm']:.3g}",
            RuntimeWarning,
            stacklevel=2,
        )
    z = prob.amp * X
    _check_result(z, info)
    frames = GuideFrames(T, z, prob.omega_hat + prob.delta, prob.amp, info)
    info["initial_energy"] = prob.energy().value(X0[1:-1]) if n_frames > 2 else 0.0
    if diagnostics:
        info["diagnostics"] = frame_diagnostics(prob, X)
    return frames


def _check_result(z: np.ndarray, info: dict) -> None:
    """``ValueError`` when the solve produced a non-finite energy or frames (never return them)."""
    bad = ~np.isfinite(z)
    if not np.isfinite(info["energy"]) or bad.any():
        raise ValueError(
            f"the CWF solve produced non-finite results (energy {info['energy']}, {int(bad.sum())} "
            "non-finite phase values): check the keyframes, the mesh and lam_u/lam_c"
        )


def _result_info(res: NewtonResult) -> dict:
    return {
        "energy": res.energy,
        "grad_norm": res.grad_norm,
        "iterations": res.iterations,
        "factorizations": res.factorizations,
        "stop_reason": res.stop_reason,
        "converged": res.converged,
        "seconds": res.seconds,
        "saddle_escapes": res.saddle_escapes,
        "linear_solves": res.linear_solves,
        "cg_iterations": res.cg_iterations,
    }


#: coarsest time level (guide frames) of the fast path.  A global edit moves every wrinkle, and
#: on few frames the phase moves so far per step that the coarse solve seeds vortices that
#: survive refinement (measured on torus_globalRotation: from 7 frames 1002 singular faces
#: over the sequence against 940 on the authors' path; from 13 frames 934).  A local edit
#: moves only the patch and gains from starting coarser (bunny_localRotation: from 7 frames
#: 501.54 with 5267 singular faces, from 13 frames 503.11 with 5287; the authors' path 506.44
#: with 5286).
COARSEST_LOCAL = 7
COARSEST_GLOBAL = 13


#: Newton settings of the fast path's CG-on-a-reused-factor solves (``NewtonOptions``)
_PCG = dict(exact_fallback="pcg", krylov_reuse=4, krylov_projected=True)
#: Unit-weight continuation of a local edit's first level (``_continue_unit``): the factors of
#: lam_u solved for before the problem's own.  Measured (bench/scale.py, Newton iterations /
#: energy, without -> with): ico10242-f9-local 101 / 43.376 -> 31 / 43.376 (11.2 -> 6.0 s),
#: ico2562-f9-local 52 / 100.80 -> 39 / 98.80, ico642-f9-local 53 / 291.96 -> 30 / 284.89,
#: ico2562-f25-local 133 / 117.97 -> 109 / 117.85; bunny_localRotation 145 / 501.42 -> 176 /
#: 502.12 (another minimum, below the authors' 506.44; 5,266 singular faces against their 5,286).
#: On seven other 9-frame local edits (icospheres of 2,562 and 10,242 vertices, the torus and
#: the bunny; rotations and scalings of 30-90 degrees and 0.7-1.5) iterations -43% to +36%,
#: energy lower on three, equal on three, higher on one (19.38 against 18.92).
UNIT_STAGES: tuple[float, ...] = (0.1,)
#: Newton systems preconditioned by their within-frame blocks (``SubpatternSolver``), not the
#: whole space-time factor.  Measured (bench/scale.py, the compatible start, CPU s): ico642-f9-
#: global 1.84 -> 0.70, ico2562-f9-local 3.00 -> 2.06, ico2562-f9-global 34.1 -> 5.7
FRAME_BLOCKS = True


#: The first level's start.  A local edit, and a global edit solved coarse-to-fine, start from
#: ``_compatible_guess``; a global edit solved in one level from ``solver.starts.eigen_start``.
#: Measured (fast path, one thread, CPU s / energy / singular faces; compatible vs eigen):
#: ico642-f9-global 1.40 / 1852.8 vs 0.70 / 1633.9; ico2562-f9-global 11.8 / 1119.0 vs
#: 5.7 / 988.1; and with coarse levels torus_globalRotation 5.8 / 3464.9 / 908 vs 14.1 / 3477.8
#: / 992 (more than the authors' 940), bunny_globalRotation 9.1 / 3167.5 vs 11.3 / 3167.9,
#: ico642-f25-global 6.1 / 2157.8 vs 8.5 / 2170.4, ico2562-f25-global 55 / 1283.5 vs 99 / 1276.0.
#: Our reading: the eigen start places each frame's vortices without regard to its
#: neighbours, which on a coarse time grid are far apart, and the finer levels then pay for
#: moving them.


def _solve_fast(prob, X0, max_iter, backend, progress, cancel, prov: _Provisional | None = None) -> tuple[np.ndarray, dict]:
    levels = time_levels(prob.n_frames, COARSEST_LOCAL if prob.local else COARSEST_GLOBAL)
    X_full = X0
    times_prev = None
    total_it = total_fac = 0
    secs = 0.0
    res = None
    per_level = []
    for li, nf in enumerate(levels):
        lp = prob if nf == prob.n_frames else prob.on_times(np.linspace(0.0, 1.0, nf))
        if times_prev is None:
            Xi = initial_guess(prob.x0, prob.x1, lp.times)
            if not prob.local and len(levels) == 1:
                Xi[1:-1] = _eigen_start(lp)
        else:
            Xi = lerp_in_time(times_prev, X_full, lp.times)
        last = li == len(levels) - 1
        budget = max_iter - total_it
        if budget <= 0:
            break
        opts = NewtonOptions(
            max_iter=budget,
            switch_rel_decrease=1e-3,
            rel_decrease_tol=1e-9 if last else 1e-6,
            rel_decrease_max_grad=1e-4 if last else 1e-2,
            grad_tol=GRAD_TOL,
            exact_try_unshifted=False,
            shift_policy="sticky",
            escape_saddles=3 if last else 0,
            # Every Newton system by CG on the current (projected or exact) Hessian,
            # preconditioned by a factor of the projected one's within-frame blocks, reused for up
            # to 4 Newton steps (FRAME_BLOCKS; SubpatternSolver says why; a block factorisation
            # costs about 9 of its solves, and an older one needs more CG steps: with reuse 20
            # -> 4, ico10242-f9-local 838 -> 297 solves, 18.7 -> 13.6 s; ico2562-f9-global 796 ->
            # 380, 6.7 -> 4.8 s; the shared examples' minima as good or better).  On every level: from
            # the compatible start the global edits' coarse levels no longer need exact steps
            # to find their basin (before, inexact steps there led the torus to 3534.2 with 960
            # singular faces; now 3464.9 with 908, the authors 3580.3 with 940).
            **_PCG,
        )
        Xi = Xi[1:-1].copy()
        # frozen vertices sit at their keyframe value (x0 == x1 there for a local edit)
        Xi[:, prob.frozen] = prob.x0[prob.frozen][None]
        # iterations count on across levels, so a progress bar moves from the first one on
        prog = None if progress is None else (lambda it, f, g, off=total_it: progress(off + it, f, g))
        hook = None if prov is None else prov.during(lp, total_it)
        first = times_prev is None
        compatible = first and (prob.local or len(levels) > 1)
        start = None
        if first and prov is not None:
            def start(Xs0, lp=lp):
                prov.emit(np.concatenate([lp.x0[None], Xs0, lp.x1[None]]), lp.times, "start", level_frames=lp.n_frames, iteration=0)
            if not compatible:
                start(Xi)
        stages = UNIT_STAGES if compatible and prob.local else ()
        Xs, res = _solve_level(lp, Xi, opts, backend, prob.frozen, prog, cancel, hook, compatible_start=compatible, on_start=start,
                                blocks="frame" if FRAME_BLOCKS else None, unit_stages=stages)
        X_full = np.concatenate([lp.x0[None], Xs, lp.x1[None]])
        if prov is not None and not last:
            prov.emit(X_full, lp.times, "level", level_frames=nf, iteration=total_it + res.iterations,
                      level_energy=res.energy)
        times_prev = lp.times
        total_it += res.iterations
        total_fac += res.factorizations
        secs += res.seconds
        per_level.append({"frames": nf, **_result_info(res)})
        if res.stop_reason == "max_iter":
            break
    if lp is not prob:  # the budget ran out on a coarse level: bring it to the full grid
        X_full = lerp_in_time(lp.times, X_full, prob.times)
    en = prob.energy()
    # the energy and gradient of the full (unfrozen) problem: reported, and they say whether the
    # frozen vertices need a polish (then evaluated again after it)
    f, g = en.value_and_gradient(to_real(X_full[1:-1]))
    if prob.frozen.any() and (~prob.frozen).any() and _frozen_gradient(g, prob.frozen) >= POLISH_TOL:
        # polish: the frozen vertices alone, the others fixed (kinetic-dominated, near
        # quadratic: a couple of Newton steps on a small system, POLISH_BLOCKS).  Skipped when
        # their gradient is below the tolerance already
        polish = NewtonOptions(max_iter=5, start_exact=True, grad_tol=POLISH_TOL, exact_try_unshifted=False)
        Xs, pres = _solve_level(prob, X_full[1:-1], polish, backend, ~prob.frozen, None, cancel, blocks=POLISH_BLOCKS)
        X_full = np.concatenate([prob.x0[None], Xs, prob.x1[None]])
        total_it += pres.iterations
        total_fac += pres.factorizations
        secs += pres.seconds
        per_level.append({"frames": prob.n_frames, "polish_frozen": True, **_result_info(pres)})
        f, g = en.value_and_gradient(to_real(X_full[1:-1]))
    stats = _result_info(res)
    stats.update(
        energy=f,
        grad_norm=float(np.linalg.norm(g)),
        iterations=total_it,
        factorizations=total_fac,
        linear_solves=sum(lv["linear_solves"] for lv in per_level),
        cg_iterations=sum(lv["cg_iterations"] for lv in per_level),
        seconds=secs,
        levels=per_level,
        frozen_vertices=int(prob.frozen.sum()),
    )
    return X_full, stats


#: gradient norm below which the frozen vertices need no polish (the Newton tolerance)
POLISH_TOL = 1e-6
#: The polish's Newton systems by CG preconditioned by each frozen vertex's chain through the
#: frames (``_solve_level(blocks="vertex")``): with the large kinetic weights that froze them,
#: the time coupling dominates those systems, and the chains have no fill.  Measured (polish
#: seconds, the factor of the whole system -> the chains, same energy to 1e-13):
#: ico2562-f25-local 4.45 -> 0.08, bunny_localRotation 0.69 -> 0.04, ico642-f9-local 0.075 -> 0.006.
POLISH_BLOCKS = "vertex"


def _frozen_gradient(g: np.ndarray, frozen: np.ndarray) -> float:
    """``||dE/dx||`` over the frozen vertices' unknowns of the real gradient ``g (2 M nV,)``."""
    return float(np.linalg.norm(g.reshape(-1, frozen.size, 2)[:, frozen]))


def unit_phase_of(z: np.ndarray, amp: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(amp > 0, z / np.where(amp > 0, amp, 1.0), unit_phase(z))


def _baseline(prob: InterpolationProblem, method: str) -> np.ndarray:
    T = prob.times[:, None]
    if method == "linear":
        z0 = prob.ends.a0 * prob.x0
        z1 = prob.ends.a1 * prob.x1
        return (1 - T) * z0[None] + T * z1[None]
    from .knoppel import knoppel_baseline_phase

    om = prob.omega_hat + prob.delta
    z = np.empty((prob.n_frames, prob.mesh.nV), complex)
    z[0] = prob.ends.a0 * prob.x0
    z[-1] = prob.ends.a1 * prob.x1
    for n in range(1, prob.n_frames - 1):  # one eigen-solve per frame: the baseline's nature
        z[n] = prob.amp[n] * unit_phase(knoppel_baseline_phase(prob.mesh, om[n]))
    return z


# ----------------------------------------------------------------------------- diagnostics
def singularity_count(mesh: TriMesh, omega: np.ndarray | None, z: np.ndarray) -> np.ndarray:
    """Face singularity indices: ``n_f = round(1/2pi sum_CCW (w_pq - arg(e^{i w_pq} z_p / z_q)))``.

    Args:
        omega: ``(T, nE)`` or ``(nE,)``; None: no 1-form (w = 0), the plain winding number of
            the phase of ``z`` around each face (the preview's fine mesh has z but no omega).
        z: ``(T, nV)`` or ``(nV,)``.
    Returns:
        ``(T, nF)`` (or ``(nF,)``) integer face indices; non-zero faces are singular.
    """
    single = np.ndim(z) == 1
    zz = np.atleast_2d(z)
    E = mesh.E
    if omega is None:
        per_edge = -np.angle(zz[:, E[:, 0]] * np.conj(zz[:, E[:, 1]]))  # low -> high
    else:
        om = np.atleast_2d(omega)
        r = np.angle(np.exp(1j * om) * zz[:, E[:, 0]] * np.conj(zz[:, E[:, 1]]))
        per_edge = om - r  # low -> high
    circ = per_edge[:, mesh.FE] * mesh.FE_sign[None]
    idx = np.rint(circ.sum(axis=2) / (2 * np.pi)).astype(np.int64)
    return idx[0] if single else idx


def frame_diagnostics(prob: InterpolationProblem, X: np.ndarray) -> dict[str, np.ndarray]:
    """Per-frame K (per interval), U, C, ||z^{n+1} - z^n|| and singularity counts.

    Args:
        X: ``(T, nV)`` unit phases including the keyframes.
    """
    en = prob.energy()
    terms = en.terms(X[1:-1]) if prob.n_frames > 2 else {"kinetic": np.zeros(1), "unit": np.zeros(0), "compat": np.zeros(0)}
    z = prob.amp * X
    sing = singularity_count(prob.mesh, prob.omega_hat + prob.delta, z)
    return {
        "kinetic": terms["kinetic"],
        "unit": terms["unit"],
        "compat": terms["compat"],
        "z_step": np.linalg.norm(np.diff(z, axis=0), axis=1),
        "singularities": (sing != 0).sum(axis=1),
    }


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

