"""CWF on a deforming base mesh: per-frame geometry for the interpolation (issue 7).

The base mesh keeps its topology and moves: ``positions (T, nV, 3) float64`` gives its vertex
positions at the ``T`` guide frames (object units).  This is the authors' base-mesh-sequence
variant (``WrinkleEditingBaseMeshSeqCWF`` in the authors' code): every geometric quantity of a frame
is taken on that frame's surface.

What follows the moving surface, and the choices made:

- **Areas.**  The unit and compatibility terms of frame n use ``A^n_v``, ``A^n_e`` of frame n
  (as the authors).  The kinetic term of the interval ``n -> n+1`` uses
  ``kappa^n_v = w_v g_v / gbar * (A^n_v + A^{n+1}_v) / 2``: the authors take the area of the
  interval's first frame; the midpoint mean is the same to first order and keeps the problem
  symmetric under swapping the two keyframes (time reversal).
- **g_v and gbar.**  ``f^0`` is measured on keyframe 0's geometry (frame 0) and ``f^1`` on
  keyframe 1's (the last frame), as the authors do; gbar averages ``A^n_v (f^n_v)^2`` with each
  frame's own areas (the static formula of supplement §1.3, including the authors' doubled area for
  global edits, when the mesh
  does not move).  The local-edit distance weight ``w_v`` (heat geodesics) is measured on frame 0.
- **The keyframe 1-forms.**  A keyframe's corner vector ``u`` in face f (keyframe geometry) is
  carried to frame t's face by the face's deformation gradient ``J`` (the linear map taking the
  keyframe triangle's edges to frame t's) *as a covector*: ``u_t = J^{-T} u`` (see
  :func:`transport_corner_vectors`).  Then ``u_t . e_t = u . e`` for every edge ``e`` of the
  face, so the transported 1-form has exactly the keyframe's edge values: omega is intrinsic
  and needs no per-frame work.  Why covector and not ``J u`` (pushing ``u`` as a vector):
  (1) the phase is a function attached to the cloth's material, so its differential transforms
  as a covector: wrinkles stretched with the cloth get a longer wavelength (``J u`` would make
  them denser); (2) the keyframe's phase z stays exactly compatible with its 1-form on every
  frame (the compatible keyframe ``omega_hat`` is unchanged, C = 0 at the keyframes on any geometry); (3) for
  rigid motions and isometric bending, ``J`` is a rotation on the tangent plane and the two
  rules coincide.  The authors' variant instead measures each keyframe vector's angle from a
  reference edge and rebuilds it on frame t's edge, which agrees with ours for isometries.
- **omega(t).**  Supplement eqs. 41-46 run on frame t's geometry (:func:`interpolate_omega_frames`): both
  transported keyframe corner vectors, the rotation about frame t's face normal, the length
  blend and the scatter onto frame t's edges.  At t = 0 and t = 1 it returns the keyframe
  1-forms exactly.
- **delta and a(t)** are per-edge / per-vertex numbers and stay linear in t.

Everything here is invariant under a rigid motion of the whole base mesh (per frame, any
rotation and translation): areas, angles between transported vectors and edge values are.  So
the solve on ``R_t V + b_t`` gives the static result, and only the upsampled surface moves.

Nothing here imports bpy.  Vectorised over frames, faces and corners (frames in blocks to bound
memory).
"""

from __future__ import annotations

import numpy as np

from .geodesic_path import _TINY, _corner_scatter, vertex_classes
from .mesh import TriMesh, gram_solve, rotate_about

__all__ = [
    "check_positions",
    "frame_areas",
    "interpolate_omega_frames",
    "lerp_in_time",
    "lerp_positions",
    "transport_corner_vectors",
    "deforming_kinetic_coefficients",
    "interval_kappa",
    "corner_vectors_frames",
]

#: frames x faces per block in the batched eqs. 41-46 of the supplement (about 50 MB of temporaries)
_BLOCK = 200_000


def check_positions(mesh: TriMesh, positions: np.ndarray, n_frames: int | None = None) -> np.ndarray:
    """Validate per-frame positions; return them as ``(T, nV, 3) float64``.

    Raises ``ValueError`` naming the frame for a wrong shape, NaN/inf or degenerate
    (zero-area) faces.
    """
    P = np.asarray(positions, dtype=np.float64)
    if P.ndim != 3 or P.shape[1:] != (mesh.nV, 3):
        raise ValueError(f"positions must have shape (n_frames, {mesh.nV}, 3), got {P.shape}")
    if n_frames is not None and P.shape[0] != n_frames:
        raise ValueError(f"positions have {P.shape[0]} frames, expected one per guide frame ({n_frames})")
    bad = ~np.isfinite(P).all(axis=(1, 2))
    if bad.any():
        raise ValueError(f"positions of frame {int(np.flatnonzero(bad)[0])} contain NaN or infinite values")
    x = P[:, mesh.F]
    dbl = np.linalg.norm(np.cross(x[:, :, 1] - x[:, :, 0], x[:, :, 2] - x[:, :, 0]), axis=-1)  # (T, nF)
    scale = np.maximum(np.ptp(P, axis=1).max(axis=1), 1e-300)  # (T,)
    degen = dbl <= 1e-14 * (scale * scale)[:, None]
    if degen.any():
        t, f = np.argwhere(degen)[0]
        raise ValueError(
            f"frame {int(t)} of the deforming base mesh has {int(degen[t].sum())} degenerate (zero-area) "
            f"faces (first: face {int(f)})"
        )
    return P


def lerp_in_time(times_src: np.ndarray, P: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Linear interpolation in time of frames ``P (Ts, ...)`` given at ``times_src`` onto
    ``times (T,)``; returns ``(T, ...)`` (positions, complex phases, 1-forms alike).

    Exact (bit for bit) at the source times.  Used for the coarse time levels of the solver,
    their prolongation, and resampling guide frames to output frames.
    """
    ts = np.asarray(times_src, dtype=np.float64)
    t = np.asarray(times, dtype=np.float64)
    k = np.clip(np.searchsorted(ts, t, side="right") - 1, 0, ts.size - 2)
    s = ((t - ts[k]) / (ts[k + 1] - ts[k])).reshape((-1,) + (1,) * (P.ndim - 1))
    out = (1.0 - s) * P[k] + s * P[k + 1]
    flat = s.reshape(-1)
    exact = flat == 0.0
    out[exact] = P[k[exact]]
    one = flat == 1.0
    out[one] = P[k[one] + 1]
    return out


#: the former name of :func:`lerp_in_time` (it interpolates any per-frame array, not only
#: positions); kept so callers outside ``solver/`` keep working until they move to the new name
lerp_positions = lerp_in_time


def frame_areas(mesh: TriMesh, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame barycentric vertex areas ``(T, nV)`` and edge areas ``(T, nE)`` (supplement §3)."""
    x = P[:, mesh.F]
    fa = 0.5 * np.linalg.norm(np.cross(x[:, :, 1] - x[:, :, 0], x[:, :, 2] - x[:, :, 0]), axis=-1)  # (T, nF)
    T = P.shape[0]
    fv = (np.arange(T)[:, None] * mesh.nV + mesh.F.ravel()[None, :]).ravel()
    va = np.bincount(fv, weights=np.repeat(fa / 3.0, 3, axis=1).ravel(), minlength=T * mesh.nV)
    fe = (np.arange(T)[:, None] * mesh.nE + mesh.FE.ravel()[None, :]).ravel()
    ea = np.bincount(fe, weights=np.repeat(fa / 2.0, 3, axis=1).ravel(), minlength=T * mesh.nE)
    return va.reshape(T, mesh.nV), ea.reshape(T, mesh.nE)


def _corner_edges(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``x (..., nF, 3, 3)`` corner positions -> edge vectors ``e1 = x_j - x_i``, ``e2 = x_k - x_i``."""
    return np.roll(x, -1, axis=-2) - x, np.roll(x, -2, axis=-2) - x


def corner_vectors_frames(mesh: TriMesh, P: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """``(T, nF, 3, 3)`` corner vectors of the edge 1-form ``omega (nE,)`` on every frame of ``P``.

    This *is* the covector transport of the keyframe's corner vectors to each frame (module doc).
    """
    oij, oik = mesh.corner_edge_omega(omega)
    e1, e2 = _corner_edges(P[:, mesh.F])
    return gram_solve(e1, e2, oij[None], oik[None])


def transport_corner_vectors(
    mesh: TriMesh, V_from: np.ndarray, V_to: np.ndarray, u: np.ndarray, mode: str = "covector"
) -> np.ndarray:
    """Carry corner vectors ``u (nF, 3, 3)`` from geometry ``V_from`` to ``V_to`` face by face.

    The deformation gradient of face f is the 3x3 map ``J = [e1' e2' n'] [e1 e2 n]^{-1}`` taking
    the source triangle's edges and unit normal to the target's.  ``mode="covector"`` (what the
    solver uses, module doc) returns ``J^{-T} u``; ``"vector"`` returns ``J u``.  Written out with
    explicit matrices for the tests and as the definition; the solver uses the equivalent
    :func:`corner_vectors_frames`.
    """
    def frames(V: np.ndarray) -> np.ndarray:
        x = V[mesh.F]
        e1, e2 = _corner_edges(x)  # (nF, 3, 3): per corner
        n = np.cross(e1, e2)
        n /= np.linalg.norm(n, axis=-1, keepdims=True)
        return np.stack([e1, e2, n], axis=-1)  # columns (nF, 3corners, 3, 3)

    A, B = frames(np.asarray(V_from, float)), frames(np.asarray(V_to, float))
    J = B @ np.linalg.inv(A)
    if mode == "covector":
        return np.einsum("fcji,fcj->fci", np.linalg.inv(J), u)  # J^{-T} u
    if mode == "vector":
        return np.einsum("fcij,fcj->fci", J, u)
    raise ValueError(f"unknown transport mode {mode!r}: covector or vector")


def interpolate_omega_frames(mesh: TriMesh, P: np.ndarray, omega0: np.ndarray, omega1: np.ndarray, amp0: np.ndarray,
                             amp1: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Supplement eqs. 41-46 on a deforming mesh: the interpolated 1-form at times ``t`` on frames ``P``.

    Same formulas as ``solver.geodesic_path.interpolate_omega`` (which it equals to round-off on a
    static mesh), with every geometric quantity of time ``t[n]`` taken on ``P[n]``: the keyframe
    corner vectors transported to frame n (covector rule), the rotation about frame n's face
    normal, and the scatter with frame n's edges.

    Args:
        P: ``(T, nV, 3)`` positions at the times ``t (T,)``.
        omega0, omega1: ``(nE,)`` adjusted keyframe 1-forms.  amp0, amp1: ``(nV,)``.
    Returns:
        ``(T, nE)``.
    """
    t = np.asarray(t, dtype=np.float64)
    T = t.shape[0]
    if P.shape[0] != T:
        raise ValueError(f"{P.shape[0]} frames of positions for {T} times")
    oij0, oik0 = mesh.corner_edge_omega(omega0)
    oij1, oik1 = mesh.corner_edge_omega(omega1)
    a0 = amp0[mesh.F]
    a1 = amp1[mesh.F]
    small_a = (a0 < _TINY) | (a1 < _TINY)
    out = np.empty((T, mesh.nE))
    step = max(1, _BLOCK // max(mesh.nF, 1))
    for b in range(0, T, step):  # blocks of frames bound the (frames, nF, 3, 3) temporaries
        sl = slice(b, min(T, b + step))
        x = P[sl][:, mesh.F]  # (B, nF, 3, 3)
        e1, e2 = _corner_edges(x)
        u0 = gram_solve(e1, e2, oij0[None], oik0[None])
        u1 = gram_solve(e1, e2, oij1[None], oik1[None])
        fn = np.cross(x[:, :, 1] - x[:, :, 0], x[:, :, 2] - x[:, :, 0])  # (B, nF, 3)
        dbl = np.linalg.norm(fn, axis=-1)
        n = np.broadcast_to((fn / dbl[..., None])[:, :, None, :], u0.shape)
        l0 = np.linalg.norm(u0, axis=-1)
        l1 = np.linalg.norm(u1, axis=-1)
        lin = (dbl[..., None] < _TINY) | (l0 < _TINY) | (l1 < _TINY)  # (B, nF, 3)
        tt = t[sl][:, None, None]
        with np.errstate(invalid="ignore", divide="ignore"):
            s2 = ((1 - tt) * a0 * l0**2 + tt * a1 * l1**2) / ((1 - tt) * a0 + tt * a1)
        s2 = np.where(small_a[None], (1 - tt) * l0**2 + tt * l1**2, s2)
        cosang = np.clip(np.einsum("bfcd,bfcd->bfc", u0, u1) / np.where(lin, 1.0, l0 * l1), -1.0, 1.0)
        sign = np.sign(np.einsum("bfcd,bfcd->bfc", np.cross(u0, u1), n))
        sign = np.where(sign == 0, 1.0, sign)
        phi = np.arccos(cosang) * sign
        dirn = u0 / np.where(lin, 1.0, l0)[..., None]
        u = np.sqrt(np.maximum(s2, 0.0))[..., None] * rotate_about(dirn, n, tt * phi)
        ulin = (1 - tt)[..., None] * u0 + tt[..., None] * u1
        u = np.where(lin[..., None], ulin, u)
        vij = np.einsum("bfcd,bfcd->bfc", u, e1)
        vik = np.einsum("bfcd,bfcd->bfc", u, e2)
        out[sl] = _corner_scatter(mesh, vij, vik)
    return out


def deforming_kinetic_coefficients(
    mesh: TriMesh,
    P: np.ndarray,
    f0: np.ndarray,
    f1: np.ndarray,
    face_flag: np.ndarray | None = None,
    distance_weight: np.ndarray | None = None,
) -> np.ndarray:
    """``c_v = w_v g_v / gbar`` with gbar over the frames' own areas (module doc).

    ``kappa^n_v = c_v * (A^n_v + A^{n+1}_v)/2`` (:func:`interval_kappa`).  On a static mesh
    ``c_v A_v`` is ``solver.geodesic_path.kinetic_weights``.

    Args:
        P: ``(N+1, nV, 3)`` the guide frames' positions.  f0, f1: ``(nV,)`` ``vertex_f`` of the
            keyframes on their own geometry (frames 0 and N).
    Returns:
        ``(nV,)``.
    """
    A, _ = frame_areas(mesh, P)  # (N+1, nV)
    n_frames = P.shape[0]
    g = 0.5 * (f0**2 + f1**2)
    t = np.linspace(0.0, 1.0, n_frames)
    fn = (1 - t)[:, None] * f0[None] + t[:, None] * f1[None]
    if face_flag is None:
        act = np.ones(mesh.nV, dtype=bool)
        denom = 2.0 * A.sum(axis=1)  # as the authors' code: global edits count the area twice
    else:
        act = ~vertex_classes(mesh, face_flag)["unselected"]
        denom = A[:, act].sum(axis=1)
    gbar = float(np.mean(np.einsum("nv,nv->n", fn[:, act] ** 2, A[:, act]) / denom))
    if gbar <= 0:
        raise ValueError("both keyframes have zero amplitude or zero frequency everywhere")
    w = np.ones(mesh.nV) if distance_weight is None else distance_weight
    return w * g / gbar


def interval_kappa(coef: np.ndarray, vert_area: np.ndarray) -> np.ndarray:
    """``(T-1, nV)`` per-interval kinetic weights from ``coef (nV,)`` and areas ``(T, nV)``."""
    return coef[None, :] * 0.5 * (vert_area[:-1] + vert_area[1:])
