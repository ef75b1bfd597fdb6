"""``interpolate`` and ``solve``: one keyframe pair by one of the :data:`METHODS` (the fast
schedule, the authors' Newton schedule, or a baseline of supplement §6)."""

from __future__ import annotations

import warnings
from collections.abc import Callable

import numpy as np

from ..geodesic_path import initial_guess, unit_phase
from ..keyframe import Keyframe
from ..mesh import TriMesh
from ..newton import NewtonOptions
from .diagnostics import check_result, frame_diagnostics, unit_phase_of
from .level import result_info, solve_level
from .options import SolveOptions
from .problem import GuideFrames, InterpolationProblem, prepare
from .provisional import Provisional
from .schedule import solve_fast

__all__ = ["METHODS", "interpolate", "solve"]

#: the ``method`` values of :func:`interpolate`
METHODS = ("fast", "authors", "exact", "linear", "knoppel")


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
    positions: np.ndarray | None = None,
    on_provisional: Callable[[GuideFrames, dict], None] | None = None,
    options: SolveOptions | None = None,
) -> GuideFrames:
    """Interpolate two keyframes with the CWF geodesic (:func:`prepare`, then :func:`solve`).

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
        on_provisional: see :func:`solve`.
        options: :class:`SolveOptions` (energy weights, iteration limit, linear solver,
            diagnostics, provisional interval, the fast schedule's knobs); None: the defaults.
    Returns and raises: as :func:`solve`; also ``ValueError`` for a bad setting (named in the
    message) or keyframes that do not fit the mesh or hold NaN/inf.
    """
    options = SolveOptions() if options is None else options
    _check_method(method, positions)
    prob = prepare(mesh, key0, key1, n_frames, face_flag, lam_u=options.lam_u, lam_c=options.lam_c,
                   positions=positions)
    return solve(prob, method=method, progress=progress, cancel=cancel, on_provisional=on_provisional, options=options)


def _check_method(method: str, positions) -> None:
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}: use {', '.join(METHODS)}")
    if positions is not None and method == "knoppel":
        raise ValueError("the Knoppel baseline is defined on a static mesh: use positions=None or another method")


def solve(
    prob: InterpolationProblem,
    *,
    method: str = "fast",
    progress: Callable[[int, float, float], None] | None = None,
    cancel: Callable[[], bool] | None = None,
    on_provisional: Callable[[GuideFrames, dict], None] | None = None,
    options: SolveOptions | None = None,
) -> GuideFrames:
    """Solve a prepared problem (:func:`prepare`; its own ``lam_u``, ``lam_c``).

    Args:
        prob: the problem.  method, progress, cancel: as :func:`interpolate`.
        on_provisional: ``on_provisional(frames, info)`` with the best result so far while the
            solve refines (``"fast"``, ``"authors"``, ``"exact"``): ``frames`` is a
            ``GuideFrames`` of the full ``n_frames`` (coarse levels interpolated in time; fresh
            arrays the callback may keep) and ``info`` (also ``frames.info``) has
            ``provisional=True``, ``stage`` (``"initial_guess"`` at once, ``"start"`` with the
            fast path's start on its first level, ``"level"`` after each
            coarse time level, ``"iterate"`` during Newton iterations, at most one per
            ``options.provisional_interval`` seconds), ``index`` (1, 2, ...), ``level_frames``,
            ``iteration`` and ``level_energy`` (the energy on that level's grid).  The final
            result is the same, bit for bit, with or without it.  Exceptions it raises end the
            solve (as ``cancel`` does, but with that exception).
        options: :class:`SolveOptions` (its ``lam_u``, ``lam_c`` are not used: the problem's are).
    Returns:
        ``GuideFrames`` with ``n_frames`` frames; ``info`` has ``energy``, ``grad_norm``,
        ``iterations``, ``factorizations``, ``linear_solves``, ``cg_iterations``,
        ``stop_reason``, ``seconds``, per-frame ``diagnostics`` and, with ``on_provisional``,
        ``provisional_results`` (how many were sent).
    Raises:
        ValueError: an unknown method, or a solve whose energy or frames are not finite.
        SolveCancelled: ``cancel()`` returned True.
    """
    options = SolveOptions() if options is None else options
    _check_method(method, prob.base.positions if prob.base is not None else None)
    T = prob.times
    X0 = initial_guess(prob.x0, prob.x1, T)
    info: dict = {"method": method, "n_frames": prob.n_frames, "n_vertices": prob.mesh.nV, "deforming": prob.deforming}
    if method in ("linear", "knoppel"):
        z = baseline(prob, method)
        frames = GuideFrames(T, z, prob.omega_hat + prob.delta, prob.amp, info)
        if options.diagnostics:
            info["diagnostics"] = frame_diagnostics(prob, unit_phase_of(z, prob.amp))
        return frames
    prov = None
    if on_provisional is not None and prob.n_frames > 2:
        prov = Provisional(prob, on_provisional, options.provisional_interval)
        prov.emit(X0, T, "initial_guess", level_frames=prob.n_frames, iteration=0)
    X = _solve_newton(prob, X0, method, options, progress, cancel, prov, info)
    if prov is not None:
        info["provisional_results"] = prov.count
    if info["stop_reason"] == "max_iter":
        warnings.warn(
            f"CWF solve stopped at its iteration limit ({options.max_iter}) before converging: "
            f"energy {info['energy']:.6g}, |grad| {info['grad_norm']:.3g}",
            RuntimeWarning,
            stacklevel=3,
        )
    z = prob.amp * X
    check_result(z, info)
    frames = GuideFrames(T, z, prob.omega_hat + prob.delta, prob.amp, info)
    info["initial_energy"] = prob.energy().value(X0[1:-1]) if prob.n_frames > 2 else 0.0
    if options.diagnostics:
        info["diagnostics"] = frame_diagnostics(prob, X)
    return frames


def _solve_newton(prob, X0, method: str, options: SolveOptions, progress, cancel, prov, info: dict) -> np.ndarray:
    """``(T, nV)`` unit phases of a Newton method (``info`` gets its statistics)."""
    if prob.n_frames == 2:
        info.update(energy=float(prob.energy().terms(np.zeros((0, prob.mesh.nV), complex))["kinetic"].sum()),
                    iterations=0, factorizations=0, stop_reason="no_unknowns", grad_norm=0.0, seconds=0.0)
        return np.stack([prob.x0, prob.x1])
    if method in ("authors", "exact"):
        opts = NewtonOptions(max_iter=options.max_iter, start_exact=method == "exact")
        hook = None if prov is None else prov.during(prob, 0)
        Xi, res = solve_level(prob, X0[1:-1], opts, options.backend, None, progress, cancel, hook)
        info.update(result_info(res))
        return np.concatenate([prob.x0[None], Xi, prob.x1[None]])
    X, stats = solve_fast(prob, X0, options, progress, cancel, prov)
    info.update(stats)
    return X


def baseline(prob: InterpolationProblem, method: str) -> np.ndarray:
    """``(T, nV) complex`` guide frames of a baseline of supplement §6: ``"linear"`` (z blended
    linearly) or ``"knoppel"`` (each frame's Knöppel phase of its interpolated 1-form)."""
    T = prob.times[:, None]
    if method == "linear":
        z0 = prob.ends.a0 * prob.x0
        z1 = prob.ends.a1 * prob.x1
        return (1 - T) * z0[None] + T * z1[None]
    from ..knoppel import knoppel_baseline_phase

    om = prob.omega_hat + prob.delta
    z = np.empty((prob.n_frames, prob.mesh.nV), complex)
    z[0] = prob.ends.a0 * prob.x0
    z[-1] = prob.ends.a1 * prob.x1
    for n in range(1, prob.n_frames - 1):  # one eigen-solve per frame: the baseline's nature
        z[n] = prob.amp[n] * unit_phase(knoppel_baseline_phase(prob.mesh, om[n]))
    return z
