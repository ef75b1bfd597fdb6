"""Knöppel-style phase fields from a 1-form (Knöppel et al. 2015; the
per-frame baseline of supplement §6).

The energy of a complex vertex field ``z (nV,)`` against an edge 1-form ``omega (nE,)`` is

    Q(z) = sum_e 1/2 w_e |a_j z_i exp(i omega_e) - a_i z_j|^2 ,   e = (i -> j), i < j,

with edge weights ``w_e`` (the edge areas ``A_e`` for keyframe rounding, cotan weights for the
Knöppel 2015 baseline) and optional amplitudes ``a`` (``a = 1`` when omitted).  ``Q`` is a
Hermitian form ``Q(z) = z^H H z``; its real ``2n`` form acts on ``x`` interleaved per vertex as
``(Re z_v, Im z_v)``.  The phase of a keyframe is the smallest generalised eigenvector of
``(H, M)`` with the lumped mass ``M = diag(A_v)``.

Why our own eigen-solves rather than a library call: libigl has no Knöppel rounding in its
Python bindings; scipy's ARPACK shift-invert (``eigsh``) is the same algorithm as the authors'
Spectra solver.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse import csgraph

__all__ = [
    "knoppel_hermitian",
    "knoppel_energy",
    "real_form",
    "park_miller_start",
    "smallest_eigvec_hermitian",
    "round_phase_global",
    "round_phase_local",
    "knoppel_baseline_phase",
]


def knoppel_hermitian(
    mesh, omega: np.ndarray, amp: np.ndarray | None = None, weights: np.ndarray | None = None
) -> sp.csr_matrix:
    """Hermitian ``(nV, nV) complex128`` matrix ``H`` with ``Q(z) = z^H H z`` (module doc).

    Args:
        mesh: ``TriMesh``.  omega: ``(nE,)`` radians, low -> high.
        amp: ``(nV,)`` amplitudes, or None for 1.  weights: ``(nE,)``, default ``mesh.edge_area``.
    """
    omega = np.asarray(omega, dtype=np.float64)
    if omega.shape != (mesh.nE,):
        raise ValueError(f"omega must have shape ({mesh.nE},) (one value per edge), got {omega.shape}")
    w = mesh.edge_area if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != (mesh.nE,):
        raise ValueError(f"edge weights must have shape ({mesh.nE},), got {w.shape}")
    i, j = mesh.E[:, 0], mesh.E[:, 1]
    if amp is None:
        ai = aj = np.ones(mesh.nE)
    else:
        amp = np.asarray(amp, dtype=np.float64)
        if amp.shape != (mesh.nV,):
            raise ValueError(f"amp must have shape ({mesh.nV},), got {amp.shape}")
        ai, aj = amp[i], amp[j]
    # H_jj, H_ii from the squared terms; H_ji = -1/2 w a_i a_j e^{i omega}, H_ij its conjugate.
    off = -0.5 * w * ai * aj * np.exp(1j * omega)
    rows = np.concatenate([i, j, j, i])
    cols = np.concatenate([i, j, i, j])
    vals = np.concatenate([0.5 * w * aj * aj + 0j, 0.5 * w * ai * ai + 0j, off, np.conj(off)])
    return sp.coo_matrix((vals, (rows, cols)), shape=(mesh.nV, mesh.nV)).tocsr()


def knoppel_energy(H: sp.spmatrix, z: np.ndarray) -> float:
    """``Q(z) = Re(z^H H z)`` (real up to round-off)."""
    return float(np.real(np.vdot(z, H @ z)))


def real_form(H: sp.spmatrix) -> sp.csr_matrix:
    """Real symmetric ``(2n, 2n)`` form of a Hermitian ``H``: ``x^T S x = z^H H z``.

    ``x[2v] = Re z_v``, ``x[2v+1] = Im z_v``; entry ``h = p + iq`` becomes ``[[p, -q], [q, p]]``.
    """
    C = sp.coo_matrix(H)
    r, c, p, q = C.row, C.col, C.data.real, C.data.imag
    rows = np.concatenate([2 * r, 2 * r, 2 * r + 1, 2 * r + 1])
    cols = np.concatenate([2 * c, 2 * c + 1, 2 * c, 2 * c + 1])
    vals = np.concatenate([p, -q, q, p])
    n = 2 * H.shape[0]
    return sp.coo_matrix((vals, (rows, cols)), shape=(n, n)).tocsr()


def park_miller_start(n: int) -> np.ndarray:
    """``(n,) float64`` the authors' eigensolver start vector (Spectra's ``SimpleRandom``, seed 1).

    Park-Miller minimal standard generator: ``s_0 = 1``, ``s_k = 16807 s_{k-1} mod (2^31 - 1)``,
    value ``s_k / (2^31 - 1) - 0.5`` for ``k = 1..n``.  Vectorised by doubling:
    ``s_{k+m} = s_k * 16807^m mod p`` (products stay below 2^62, exact in int64).
    """
    p = np.int64(2**31 - 1)
    s = np.array([16807], dtype=np.int64)
    mult = np.int64(16807)  # 16807^len(s) mod p
    while s.size < n:
        s = np.concatenate([s, (s * mult) % p])
        mult = (mult * mult) % p
    return s[:n].astype(np.float64) / float(p) - 0.5


def _shift(A: sp.spmatrix, mdiag: np.ndarray) -> float:
    """A small negative shift relative to the spectrum's scale (eigenvector-independent)."""
    scale = float(np.real(A.diagonal()).sum()) / max(float(mdiag.sum()), 1e-300)
    return -1e-10 * max(scale, 1e-300)


def _eigsh_smallest(A: sp.spmatrix, mdiag: np.ndarray, v0: np.ndarray, sigma: float) -> tuple[float, np.ndarray]:
    M = sp.diags(mdiag).tocsc()
    A = sp.csc_matrix(A)
    last_err: Exception | None = None
    for _ in range(12):
        try:
            vals, vecs = spla.eigsh(A, k=1, M=M, sigma=sigma, which="LM", v0=v0, tol=0, maxiter=100000)
            return float(np.real(vals[0])), vecs[:, 0]
        except (RuntimeError, spla.ArpackNoConvergence) as err:  # singular factor or no convergence
            last_err = err
            sigma *= 100.0
    raise RuntimeError(f"Knöppel eigen-solve failed: {last_err}")


def smallest_eigvec_hermitian(
    H: sp.spmatrix, mdiag: np.ndarray, v0: np.ndarray | None = None
) -> tuple[float, np.ndarray]:
    """Smallest generalised eigenpair of ``(H, diag(mdiag))`` for Hermitian PSD ``H``.

    Solved on the real ``2n`` form (ARPACK shift-invert, like the authors); the eigenvalue is
    double there (multiplication by i), any vector of the pair is returned.

    Returns:
        ``(lambda, q)`` with ``q (n,) complex128`` M-normalised (``sum m |q|^2 = 1``).
    """
    n = H.shape[0]
    S = real_form(H)
    m2 = np.repeat(np.asarray(mdiag, dtype=np.float64), 2)
    if v0 is None:
        v0 = park_miller_start(2 * n)
    lam, x = _eigsh_smallest(S, m2, v0, _shift(S, m2))
    q = x[0::2] + 1j * x[1::2]
    q /= np.sqrt(np.sum(mdiag * np.abs(q) ** 2))
    return lam, q


def round_phase_global(
    mesh,
    omega: np.ndarray,
    amp: np.ndarray,
    *,
    phase_convention: str = "align",
    reference: np.ndarray | None = None,
) -> np.ndarray:
    """Keyframe ``z (nV,) complex128`` from ``(omega, amp)`` by the global eigenproblem (Knöppel et al. 2015).

    ``z_v = a_v exp(i arg q_v)`` with ``q`` the smallest generalised eigenvector of
    ``(H(omega, a; A_e), diag(A_v))``.  ``q`` is defined up to a global phase:

    - ``"authors"``: the phase the authors' solver picks from its fixed start vector ``v0``
      (Park-Miller), ``q <- q <q, v0>_M``.  Use it to reproduce their data.
    - ``"align"`` (product default): rotate so that ``Re sum_v A_v conj(ref_v) z~_v`` is
      maximal, ``ref`` = the unit phase of ``reference`` (e.g. the first keyframe's z); without
      a reference it falls back to ``"authors"`` (still deterministic).
    """
    amp = np.asarray(amp, dtype=np.float64)
    if amp.shape != (mesh.nV,):
        raise ValueError(f"amp must have shape ({mesh.nV},), got {amp.shape}")
    if phase_convention not in ("authors", "align"):
        raise ValueError(f"phase_convention must be 'authors' or 'align', got {phase_convention!r}")
    H = knoppel_hermitian(mesh, omega, amp)
    mA = mesh.vertex_area
    active = amp > 0
    if not active.any():  # no wrinkles (an amplitude of 0: wrinkles faded out): z = a e^{i theta} = 0 for any phase
        return np.zeros(mesh.nV, dtype=np.complex128)
    # Zero-amplitude vertices decouple (their rows of H vanish) and would attract the smallest
    # eigenvector, so the problem is solved on the amplitude's support, per connected piece
    # (each piece has its own free phase).  With a > 0 on a connected mesh this is one solve.
    sub = H[active][:, active]
    ncomp, label = csgraph.connected_components(abs(sub), directed=False)
    if ncomp == 1 and active.all():
        v0 = park_miller_start(2 * mesh.nV)
        q = _round_piece(H, mA, v0, amp, phase_convention, reference)
        return amp * np.exp(1j * np.angle(q))
    z = np.zeros(mesh.nV, dtype=np.complex128)
    act_idx = np.flatnonzero(active)
    for c in range(ncomp):  # loop over connected pieces of the support, not over elements
        idx = act_idx[label == c]
        Hc = H[idx][:, idx]
        ref = None if reference is None else np.asarray(reference, dtype=np.complex128)[idx]
        q = _round_piece(Hc, mA[idx], park_miller_start(2 * idx.size), amp[idx], phase_convention, ref)
        z[idx] = amp[idx] * np.exp(1j * np.angle(q))
    return z


def _round_piece(H, mA, v0, amp, phase_convention, reference):
    """Eigenvector of one connected piece with its global phase fixed (see round_phase_global)."""
    if H.shape[0] == 1:
        q = np.ones(1, dtype=np.complex128)
    else:
        _, q = smallest_eigvec_hermitian(H, mA, v0)
    if phase_convention == "align" and reference is not None:
        ref = np.asarray(reference, dtype=np.complex128)
        if ref.shape != q.shape:
            raise ValueError(f"reference must have shape {q.shape}, got {ref.shape}")
        ur = np.where(np.abs(ref) > 0, ref / np.where(np.abs(ref) > 0, np.abs(ref), 1), 0)
        uq = np.exp(1j * np.angle(q))
        c = np.sum(mA * np.conj(uq) * ur)
        q = q * (np.exp(1j * np.angle(c)) if abs(c) > 0 else 1.0)
    else:
        v0c = v0[0::2] + 1j * v0[1::2]
        c = np.sum(mA * np.conj(q) * v0c)  # <q, v0>_M
        q = q * c
    return q


def round_phase_local(
    mesh,
    omega: np.ndarray,
    amp: np.ndarray,
    z_fixed: np.ndarray,
    fixed: np.ndarray,
) -> np.ndarray:
    """Keyframe ``z`` with the vertices in ``fixed`` held at ``z_fixed`` (the local variant of the eigenproblem).

    Unknowns ``y = [x_F; s]`` (free vertices' real pairs and one real homogeneous scale), full
    field ``z_F = x_F``, ``z_C = s z_fixed_C``; smallest generalised eigenpair of
    ``(P S P^T, P M P^T)`` with ``S`` the real form of ``H(omega, a; A_e)``.  Then
    ``z_F = a_F exp(i arg(x_F / s))`` and ``z_C = z_fixed_C``.

    Args:
        omega: ``(nE,)``.  amp: ``(nV,)`` target amplitudes.  z_fixed: ``(nV,) complex``
            (only the fixed entries are read).  fixed: ``(nV,) bool``.
    Returns:
        ``(nV,) complex128``.
    """
    fixed = np.asarray(fixed, dtype=bool)
    z_fixed = np.asarray(z_fixed, dtype=np.complex128)
    amp = np.asarray(amp, dtype=np.float64)
    n = mesh.nV
    if fixed.shape != (n,) or z_fixed.shape != (n,) or amp.shape != (n,):
        raise ValueError(f"fixed, z_fixed and amp must all have shape ({n},)")
    if fixed.all():
        return z_fixed.copy()
    if not fixed.any():
        raise ValueError("local phase solve needs at least one fixed vertex")
    # Free vertices of zero target amplitude decouple from Q; they get z = 0 and leave the solve.
    z_fixed = np.where(~fixed & (amp <= 0), 0.0, z_fixed)
    fixed = fixed | (amp <= 0)
    free = np.flatnonzero(~fixed)
    if free.size == 0:
        return z_fixed.copy()
    S = real_form(knoppel_hermitian(mesh, omega, amp))
    m2 = np.repeat(mesh.vertex_area, 2)
    fi = np.stack([2 * free, 2 * free + 1], axis=1).ravel()
    c = np.zeros(2 * n)
    fx = np.flatnonzero(fixed)
    c[2 * fx] = z_fixed[fx].real
    c[2 * fx + 1] = z_fixed[fx].imag
    nf = fi.size
    # P^T = [selector of the free entries | c]  (2n x (nf+1))
    PT = sp.hstack(
        [sp.csr_matrix((np.ones(nf), (fi, np.arange(nf))), shape=(2 * n, nf)), sp.csr_matrix(c[:, None])]
    ).tocsc()
    A = (PT.T @ S @ PT).tocsc()
    A = 0.5 * (A + A.T)
    mred = np.concatenate([m2[fi], [float(np.sum(m2 * c * c))]])
    v0 = park_miller_start(nf + 1)
    _, y = _eigsh_smallest(A, mred, v0, _shift(A, mred))
    s = y[-1]
    if abs(s) < 1e-300:
        raise RuntimeError("local phase solve: homogeneous scale is zero (fixed values have no weight)")
    x = y[:-1] / s
    z = z_fixed.copy()
    zf = x[0::2] + 1j * x[1::2]
    z[free] = amp[free] * np.exp(1j * np.angle(zf))
    return z


def knoppel_baseline_phase(mesh, omega: np.ndarray) -> np.ndarray:
    """Per-frame Knöppel et al. 2015 baseline phase (supplement §6): ``z~ (nV,) complex128``, ``|z~| = 1``.

    Smallest eigenvector of ``sum_e 1/2 w_e |z_i e^{i omega_e} - z_j|^2`` with cotan weights
    ``w_e`` and identity mass.  Obtuse meshes can have negative cotan weights, making the form
    indefinite; then the shift is put below the Gershgorin bound so that shift-invert still
    returns the smallest eigenvalue.  The global phase is the authors' start-vector one.
    """
    w = mesh.cotan_weights
    H = knoppel_hermitian(mesh, omega, None, weights=w)
    S = real_form(H)
    ones = np.ones(2 * mesh.nV)
    v0 = park_miller_start(2 * mesh.nV)
    sigma = _shift(S, ones)
    if (w < 0).any():
        absS = abs(S)
        d = S.diagonal()
        gersh = float(np.min(2 * d - np.asarray(absS.sum(axis=1)).ravel()))
        sigma = min(sigma, gersh - 1e-8 * max(abs(gersh), 1.0))
    _, x = _eigsh_smallest(S, ones, v0, sigma)
    q = x[0::2] + 1j * x[1::2]
    v0c = v0[0::2] + 1j * v0[1::2]
    q = q * np.sum(np.conj(q) * v0c)
    return np.exp(1j * np.angle(q))
