"""Diagnostics of guide frames: face singularity indices (vortices) and per-frame energy terms."""

from __future__ import annotations

import numpy as np

from ..geodesic_path import unit_phase
from ..mesh import TriMesh
from .problem import InterpolationProblem

__all__ = ["check_result", "frame_diagnostics", "singularity_count", "unit_phase_of"]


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



def unit_phase_of(z: np.ndarray, amp: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(amp > 0, z / np.where(amp > 0, amp, 1.0), unit_phase(z))




def check_result(z: np.ndarray, info: dict) -> None:
    """``ValueError`` when the solve produced a non-finite energy or frames (never return them)."""
    bad = ~np.isfinite(z)
    if not np.isfinite(info["energy"]) or bad.any():
        raise ValueError(
            f"the CWF solve produced non-finite results (energy {info['energy']}, {int(bad.sum())} "
            "non-finite phase values): check the keyframes, the mesh and lam_u/lam_c"
        )


