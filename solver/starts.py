"""Starting points for the fast path's Newton solve of a global edit (``solver.interpolate``).

A global edit changes the wrinkles everywhere, and the interior frames need vortices that
neither keyframe has.  The authors' start, the linear blend of the keyframe phases (supplement
§1.3's initial guess), has a zero wherever the two keyframes' phases differ by pi, and Newton
then spends most of its iterations moving and removing vortices.  :func:`eigen_start` instead
gives every interior frame the phase field most compatible with that frame's interpolated
1-form (the smallest eigenvector of the compatibility term, Knöppel et al. 2015, the form of
supplement eq. 47's C), which already has its vortices where the 1-form needs them, and fixes
the one free global phase of each frame by the kinetic term against the frame before.

The fast path uses it for a global edit solved in one time level (``solver.interpolate.schedule``;
the measurements that chose it are in docs/tuning.md#starts).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .energy import to_real
from .keyframe import unit_phase
from .knoppel import knoppel_hermitian, park_miller_start, real_form
from .linsolve import SPDSolver

__all__ = ["eigen_start"]


def eigen_start(
    mesh,
    omega: np.ndarray,
    edge_area: np.ndarray,
    vert_area: np.ndarray,
    kappa: np.ndarray,
    x0: np.ndarray,
    x1: np.ndarray,
    times: np.ndarray,
) -> np.ndarray:
    """Unit phases of the interior frames, one compatibility eigenvector per frame.

    Args:
        mesh: ``TriMesh`` (its edges).
        omega: ``(M, nE)`` the interior frames' interpolated 1-forms (radians).
        edge_area, vert_area: ``(M, nE)``, ``(M, nV)`` per interior frame (the compatibility
            weights and the mass of the eigenproblem).
        kappa: ``(nV,)`` kinetic weights (the weights of the phase alignment).
        x0, x1: ``(nV,)`` complex keyframe unit phases.  times: ``(M + 2,)`` in [0, 1].
    Returns:
        ``(M, nV) complex128`` with ``|x| = 1``.

    Frame n's global phase makes ``sum_v kappa_v conj(x^{n-1}_v) x^n_v`` real and positive
    (the kinetic term's best rotation against the frame before, from x0 on); what is left
    against x1 at the end is spread linearly in time.  Each eigen-solve starts from the frame
    before (ARPACK shift-invert with a fixed start: deterministic).
    """
    M = omega.shape[0]
    X = np.empty((M, mesh.nV), complex)
    prev = np.asarray(x0, complex)
    v0 = park_miller_start(2 * mesh.nV)
    inverse = _ShiftInverse()
    for n in range(M):
        H = knoppel_hermitian(mesh, omega[n], None, weights=edge_area[n])
        q = _smallest(real_form(H), np.repeat(vert_area[n], 2), v0, inverse)
        q = q * np.exp(1j * np.angle(np.sum(kappa * np.conj(q) * prev)))
        X[n] = q
        prev = q
        v0 = to_real(q[None])
    rest = np.angle(np.sum(kappa * np.conj(X[-1]) * x1))
    X *= np.exp(1j * rest * np.asarray(times)[1:-1])[:, None]
    return X


class _ShiftInverse:
    """``(S - sigma M)^-1`` for ARPACK's shift-invert mode by a CHOLMOD factor (positive
    definite: sigma is below the spectrum), with the symbolic analysis of the first frame's
    pattern reused by the others (SuperLU, scipy's default there, costs several times more)."""

    def __init__(self) -> None:
        self._solver: SPDSolver | None = None

    def operator(self, S: sp.csr_matrix, m2: np.ndarray, sigma: float) -> spla.LinearOperator:
        L = sp.tril(S + sp.diags(-sigma * m2)).tocsc()
        L.sort_indices()
        s = self._solver
        if s is None or s.n != L.shape[0] or not (np.array_equal(s.indptr, L.indptr) and np.array_equal(s.indices, L.indices)):
            s = self._solver = SPDSolver(L.indptr, L.indices, L.shape[0])
        s.factor(L.data)
        return spla.LinearOperator(L.shape, matvec=s.solve, dtype=np.float64)


def _smallest(S: sp.csr_matrix, m2: np.ndarray, v0: np.ndarray, inverse: _ShiftInverse) -> np.ndarray:
    """Unit phases of the smallest generalised eigenvector of ``(S, diag(m2))`` (real 2n form)."""
    scale = float(S.diagonal().sum()) / max(float(m2.sum()), 1e-300)
    sigma = -1e-6 * max(scale, 1e-300)  # below the spectrum: S is positive semidefinite
    # a start guess, not a keyframe: 1e-8 relative accuracy is far below what Newton corrects
    # (knoppel.smallest_eigvec_hermitian solves to machine precision, as keyframe rounding needs)
    op = inverse.operator(S, m2, sigma)
    _, vec = spla.eigsh(sp.csc_matrix(S), k=1, M=sp.diags(m2).tocsc(), sigma=sigma, which="LM", v0=v0, tol=1e-8,
                        OPinv=op)
    return unit_phase(vec[0::2, 0] + 1j * vec[1::2, 0], at_zero=1.0)
