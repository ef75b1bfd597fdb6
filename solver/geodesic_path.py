"""Keyframe preprocessing and the closed-form parts of the CWF geodesic (supplement §1.3,
eqs. 35-46).

- ``adjust_omega``: make a keyframe 1-form exactly compatible with its phases (the authors' adjustOmegaForConsistency).
- ``interpolate_omega``: the interpolated 1-form omega(t) (supplement §1.3, eqs. 41-46).
- ``vertex_f`` / ``kinetic_weights``: the kinetic weights kappa_v (supplement §1.3; g_ave as the
  authors' code computes it).
- ``initial_guess``: the linear blend of the keyframe unit phases (the authors' initial guess).

All functions are vectorised over faces, corners and frames.
"""

from __future__ import annotations

import numpy as np

from .keyframe import unit_phase
from .mesh import TriMesh, rotate_about

__all__ = [
    "adjust_omega",
    "interpolate_omega",
    "vertex_f",
    "kinetic_weights",
    "initial_guess",
    "unit_phase",
    "vertex_classes",
]

_TINY = 1e-10


def adjust_omega(E: np.ndarray, omega: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """As the authors' ``adjustOmegaForConsistency``: ``omega_hat = dtheta + 2 pi k`` nearest to ``omega``, and ``delta = omega - omega_hat``.

    Args:
        E: ``(nE, 2)`` edges.  omega: ``(nE,)`` radians.  z: ``(nV,)`` complex keyframe phase.
    Returns:
        ``omega_hat (nE,)`` (exactly compatible with arg z) and ``delta (nE,)`` in [-pi, pi].
    """
    th = np.angle(z)
    dth = th[E[:, 1]] - th[E[:, 0]]
    k = np.round((omega - dth) / (2 * np.pi))
    omega_hat = dth + 2 * np.pi * k
    return omega_hat, omega - omega_hat


def _corner_scatter(mesh: TriMesh, vij: np.ndarray, vik: np.ndarray) -> np.ndarray:
    """Sum corner values on (i->j, i->k) into low->high edges, each divided by 2|N_e|.

    ``vij``, ``vik``: ``(T, nF, 3)``.  Returns ``(T, nE)``.
    """
    T = vij.shape[0]
    s = mesh.FE_sign
    e_ij = np.roll(mesh.FE, -2, axis=1)  # edge opposite corner c+2
    s_ij = np.roll(s, -2, axis=1)
    e_ik = np.roll(mesh.FE, -1, axis=1)
    s_ik = -np.roll(s, -1, axis=1)
    idx = np.concatenate([e_ij.ravel(), e_ik.ravel()])
    vals = np.concatenate([(vij * s_ij).reshape(T, -1), (vik * s_ik).reshape(T, -1)], axis=1)
    nE = mesh.nE
    flat = (np.arange(T)[:, None] * nE + idx[None, :]).ravel()
    out = np.bincount(flat, weights=vals.ravel(), minlength=T * nE).reshape(T, nE)
    return out / (2.0 * mesh.edge_face_count)[None, :]


def interpolate_omega(
    mesh: TriMesh,
    omega0: np.ndarray,
    omega1: np.ndarray,
    amp0: np.ndarray,
    amp1: np.ndarray,
    t: np.ndarray,
) -> np.ndarray:
    """Supplement eqs. 41-46: the interpolated 1-form at times ``t``.

    Per face corner: the corner vectors u0, u1 of ``omega0``/``omega1`` are blended by a
    rotation about the face normal (angle t*phi in [-pi, pi]) and a length
    ``s(t)^2 = f(t)/a(t)`` with f, a linear; degenerate cases blend the vectors linearly.
    Then every corner vector is dotted with its two edges and averaged into the edges.

    Args:
        omega0, omega1: ``(nE,)`` adjusted keyframe 1-forms.  amp0, amp1: ``(nV,)``.
        t: ``(T,)`` times in [0, 1].
    Returns:
        ``(T, nE)``.
    """
    t = np.asarray(t, dtype=np.float64)
    u0 = mesh.corner_vectors(omega0)  # (nF, 3, 3)
    u1 = mesh.corner_vectors(omega1)
    n = np.broadcast_to(mesh.face_normals[:, None, :], u0.shape)
    l0 = np.linalg.norm(u0, axis=-1)
    l1 = np.linalg.norm(u1, axis=-1)
    dbl = 2.0 * mesh.face_area
    lin = (dbl[:, None] < _TINY) | (l0 < _TINY) | (l1 < _TINY)  # (nF, 3)
    a0 = amp0[mesh.F]
    a1 = amp1[mesh.F]
    tt = t[:, None, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        num = (1 - tt) * a0 * l0**2 + tt * a1 * l1**2
        den = (1 - tt) * a0 + tt * a1
        s2 = num / den
    small_a = (a0 < _TINY) | (a1 < _TINY)
    s2 = np.where(small_a[None], (1 - tt) * l0**2 + tt * l1**2, s2)
    cosang = np.clip(np.einsum("fcd,fcd->fc", u0, u1) / np.where(lin, 1.0, l0 * l1), -1.0, 1.0)
    sign = np.sign(np.einsum("fcd,fcd->fc", np.cross(u0, u1), n))
    sign = np.where(sign == 0, 1.0, sign)
    phi = np.arccos(cosang) * sign  # (nF, 3)
    dirn = u0 / np.where(lin, 1.0, l0)[..., None]
    # dirn and n (nF, 3, 3) broadcast against the angles (T, nF, 3): the cross product and the
    # dot product are computed once, not per time (interpolate_omega at 10,242 vertices and 9
    # frames: 0.17-0.19 -> 0.11 s)
    rot = rotate_about(dirn, n, tt * phi[None])
    u = np.sqrt(np.maximum(s2, 0.0))[..., None] * rot
    ulin = (1 - tt)[..., None] * u0[None] + tt[..., None] * u1[None]
    u = np.where(lin[None, ..., None], ulin, u)
    x = mesh.V[mesh.F]
    e1 = np.roll(x, -1, axis=1) - x
    e2 = np.roll(x, -2, axis=1) - x
    vij = np.einsum("tfcd,fcd->tfc", u, e1)
    vik = np.einsum("tfcd,fcd->tfc", u, e2)
    return _corner_scatter(mesh, vij, vik)


def vertex_f(mesh: TriMesh, omega_hat: np.ndarray, amp: np.ndarray) -> np.ndarray:
    """``f_v = (1/|N_v|) sum_{corners (f, v)} a_v |u_{f,v}|^2`` (supplement §1.3; the code's variant).

    Args:
        omega_hat: ``(nE,)`` adjusted keyframe 1-form.  amp: ``(nV,)``.
    Returns:
        ``(nV,)``.
    """
    u = mesh.corner_vectors(omega_hat)
    sq = np.einsum("fcd,fcd->fc", u, u)
    acc = np.bincount(mesh.F.ravel(), weights=sq.ravel(), minlength=mesh.nV)
    nf = np.maximum(mesh.vertex_face_count, 1)
    return amp * acc / nf


def vertex_classes(mesh: TriMesh, face_flag: np.ndarray) -> dict[str, np.ndarray]:
    """Vertex sets of the authors' region selection from ``face_flag (nF,)`` (1 selected, -1 interface, 0 other).

    Returns boolean ``(nV,)`` masks ``selected``, ``unselected``, ``interface``.
    """
    F = mesh.F
    sel = np.zeros(mesh.nV, dtype=bool)
    sel[F[face_flag == 1].ravel()] = True
    zero = np.zeros(mesh.nV, dtype=bool)
    zero[F[face_flag == 0].ravel()] = True
    unsel = zero & ~sel
    return {"selected": sel, "unselected": unsel, "interface": ~sel & ~unsel}


def kinetic_weights(
    mesh: TriMesh,
    f0: np.ndarray,
    f1: np.ndarray,
    n_frames: int,
    face_flag: np.ndarray | None = None,
    distance_weight: np.ndarray | None = None,
) -> np.ndarray:
    """kappa_v = w_v A_v g_v / g_ave (supplement §1.3).

    ``g_v = ((f0_v)^2 + (f1_v)^2)/2``; ``g_ave`` averages ``A_v (f^n_v)^2`` over the N+1
    guide frames (f linear in t) and over the active vertices: all vertices for a global
    edit (``face_flag is None``), counted twice as the authors' code does (which
    doubles every kappa), or the not-unselected vertices once for a local edit.

    Args:
        f0, f1: ``(nV,)`` from ``vertex_f``.  n_frames: N+1.
        face_flag: ``(nF,)`` or None for a global edit.
        distance_weight: ``(nV,)`` w_v (1 if None).
    """
    A = mesh.vertex_area
    g = 0.5 * (f0**2 + f1**2)
    t = np.linspace(0.0, 1.0, n_frames)
    fn = (1 - t)[:, None] * f0[None] + t[:, None] * f1[None]  # (N+1, nV)
    if face_flag is None:
        act = np.ones(mesh.nV, dtype=bool)
        denom = 2.0 * A.sum()  # the authors' global path counts the area twice
    else:
        act = ~vertex_classes(mesh, face_flag)["unselected"]
        denom = A[act].sum()
    gbar = float(np.mean((fn[:, act] ** 2) @ A[act]) / denom)
    w = np.ones(mesh.nV) if distance_weight is None else distance_weight
    if gbar <= 0:
        raise ValueError("both keyframes have zero amplitude or zero frequency everywhere")
    return w * A * g / gbar


def initial_guess(x0: np.ndarray, x1: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The initial guess (as the authors' code): ``x^n = (1 - t_n) x0 + t_n x1`` (not renormalised).  Returns ``(T, nV)``."""
    t = np.asarray(t, dtype=np.float64)[:, None]
    return (1 - t) * x0[None] + t * x1[None]
