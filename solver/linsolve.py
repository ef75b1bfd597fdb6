"""Sparse symmetric positive-definite solves with a reused symbolic analysis.

The Newton systems of the CWF solve all share one sparsity pattern (the energy's, supplement §1.3), so
the fill-reducing ordering and symbolic factorisation are computed once per problem and only
the numeric factorisation is repeated.

Backends, best first:

- ``cholmod``: CHOLMOD (supernodal LL^T) from the ``cvxopt`` wheels, which bundle their own
  SuiteSparse and OpenBLAS and exist for Linux, Windows and macOS arm64, so the extension can
  ship them.  scikit-sparse is faster on a system OpenBLAS but links system libraries and
  cannot be bundled.
- ``scipy``: SuperLU in symmetric mode with no pivoting, which detects indefiniteness from the
  signs of U's diagonal.  Much slower (measured on the bunny: 16-24 s a factorisation against ~1 s) but always
  available.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

__all__ = ["NotPositiveDefiniteError", "SPDSolver", "SubpatternSolver", "available_backends"]


class NotPositiveDefiniteError(ArithmeticError):
    """The (shifted) matrix is not numerically positive definite."""


def available_backends() -> list[str]:
    out = []
    try:
        import cvxopt.cholmod  # noqa: F401

        out.append("cholmod")
    except (ImportError, OSError):  # pragma: no cover - not installed, or its shared libraries are missing
        pass
    out.append("scipy")
    return out


class SPDSolver:
    """Factor and solve ``A x = b`` for SPD matrices with a fixed lower-triangular pattern.

    Args:
        indptr, indices: CSC pattern of the lower triangle (sorted row indices per column).
        n: matrix size.
        backend: ``"cholmod"``, ``"scipy"`` or ``"auto"``.
        perm: ``(n,)`` fill-reducing elimination order (``solver.ordering``); the backend's own
            ordering (AMD / MMD) when None.
    """

    #: ``solve`` applies the inverse of the factored matrix (``SubpatternSolver``: a preconditioner)
    exact = True

    def __init__(
        self,
        indptr: np.ndarray,
        indices: np.ndarray,
        n: int,
        backend: str = "auto",
        perm: np.ndarray | None = None,
    ) -> None:
        self.indptr = np.asarray(indptr, dtype=np.int64)
        self.indices = np.asarray(indices, dtype=np.int64)
        self.n = n
        if backend == "auto":
            backend = available_backends()[0]
        if backend not in ("cholmod", "scipy"):
            raise ValueError(f"unknown linear solver backend {backend!r}")
        self.backend = backend
        self.perm = None if perm is None else np.asarray(perm, dtype=np.int64)
        cols = np.repeat(np.arange(n), np.diff(self.indptr))
        self._diag_slot = np.flatnonzero(cols == self.indices)
        if self._diag_slot.size != n:
            raise ValueError("pattern must contain the whole diagonal")
        self._symbolic = None
        self._factor = None
        self._A = None  # the cvxopt matrix whose values each factorisation replaces
        self.n_factorizations = 0
        self.n_solves = 0
        if backend == "cholmod":
            import cvxopt

            self._cvx = cvxopt
            from cvxopt import cholmod

            self._ch = cholmod
            self._I = cvxopt.matrix(self.indices, tc="i")
            self._J = cvxopt.matrix(cols, tc="i")

    @property
    def has_factor(self) -> bool:
        """A valid numeric factorisation is held (from the last successful ``factor``)."""
        return self._factor is not None

    @property
    def diag_slot(self) -> np.ndarray:
        """``(n,)`` positions of the diagonal entries in the CSC data."""
        return self._diag_slot

    def _cvx_matrix(self, data: np.ndarray):
        """The cvxopt matrix of ``data``: built from triplets once, then only its values replaced
        (its column-compressed storage is our CSC order; building from triplets sorts them again,
        18 ms a factorisation on the 10,242-vertex local edit)."""
        values = self._cvx.matrix(np.ascontiguousarray(data, dtype=np.float64))
        if self._A is None:
            A = self._cvx.spmatrix(values, self._I, self._J, (self.n, self.n))
            if len(A.V) != len(data):  # never expected: cvxopt keeps explicit zeros
                return A
            self._A = A
        else:
            self._A.V = values
        return self._A

    def factor(self, data: np.ndarray, shift: float = 0.0) -> None:
        """Numeric factorisation of ``A + shift*I`` given A's CSC ``data`` (lower triangle).

        Raises ``NotPositiveDefiniteError`` if it fails.
        """
        if shift:
            data = data.copy()
            data[self._diag_slot] += shift
        self.n_factorizations += 1
        if self.backend == "cholmod":
            ch = self._ch
            A = self._cvx_matrix(data)
            if self._symbolic is None:
                ch.options["supernodal"] = 2
                ch.options["postorder"] = True
                if self.perm is None:  # cvxopt refuses p=None: leave it out for CHOLMOD's own order
                    self._symbolic = ch.symbolic(A, uplo="L")
                else:
                    self._symbolic = ch.symbolic(A, p=self._cvx.matrix(self.perm, tc="i"), uplo="L")
            try:
                ch.numeric(A, self._symbolic)
            except ArithmeticError as exc:
                self._factor = None
                raise NotPositiveDefiniteError(str(exc)) from exc
            self._factor = self._symbolic
            return
        L = sp.csc_matrix((data, self.indices, self.indptr), shape=(self.n, self.n))
        A = (L + sp.tril(L, -1).T).tocsc()
        try:
            lu = spla.splu(
                A,
                permc_spec="MMD_AT_PLUS_A",
                diag_pivot_thresh=0.0,
                options={"SymmetricMode": True},
            )
        except RuntimeError as exc:
            self._factor = None
            raise NotPositiveDefiniteError(str(exc)) from exc
        d = lu.U.diagonal()
        if not np.all(d > 0) or not np.all(np.isfinite(d)):
            self._factor = None
            raise NotPositiveDefiniteError("matrix is not positive definite (non-positive pivot)")
        self._factor = lu

    def solve(self, b: np.ndarray) -> np.ndarray:
        """Solve with the current factor; ``b`` is ``(n,)``."""
        if self._factor is None:
            raise RuntimeError("no valid factorisation")
        self.n_solves += 1
        if self.backend == "cholmod":
            B = self._cvx.matrix(np.array(b, dtype=np.float64))
            self._ch.solve(self._factor, B)
            return np.asarray(B).ravel()
        return self._factor.solve(np.asarray(b, dtype=np.float64))


class SubpatternSolver:
    """A preconditioner that factors part of a matrix's pattern: ``A``'s entries where ``keep``
    is True (e.g. the within-frame blocks of a space-time Hessian, dropping the kinetic
    coupling between frames), as an ``SPDSolver`` of that sub-pattern.

    It takes and describes data in the full pattern (``indptr``, ``indices``, ``diag_slot`` are
    the full matrix's, for the matrix-vector products of CG) and solves with the factor of the
    kept part, so ``solve`` is not ``A^{-1}``: ``exact`` is False, and ``exact_solver()`` gives an
    ``SPDSolver`` of the full pattern (built once) for what needs the exact inverse.

    Why: the factor of the whole space-time system fills in across frames; on a 2,562-vertex,
    9-frame global edit it costs 0.46 s to factor and 22 ms to apply, the per-frame blocks
    0.084 s and 4 ms (a 2-D mesh each), while CG needs 14 instead of 10 steps near convergence.
    """

    exact = False

    def __init__(self, indptr: np.ndarray, indices: np.ndarray, n: int, keep: np.ndarray, backend: str = "auto", perm: np.ndarray | None = None) -> None:
        self.indptr = np.asarray(indptr, dtype=np.int64)
        self.indices = np.asarray(indices, dtype=np.int64)
        self.n = n
        self._backend, self._perm = backend, perm
        keep = np.asarray(keep, dtype=bool)
        cols = np.repeat(np.arange(n), np.diff(self.indptr))
        self._diag_slot = np.flatnonzero(cols == self.indices)
        if not keep[self._diag_slot].all():
            raise ValueError("the kept sub-pattern must contain the whole diagonal")
        self._keep = keep
        sub_ptr = np.concatenate([[0], np.cumsum(np.bincount(cols[keep], minlength=n))])
        self._inner = SPDSolver(sub_ptr, self.indices[keep], n, backend, perm=perm)
        self._exact: SPDSolver | None = None

    @property
    def has_factor(self) -> bool:
        return self._inner.has_factor

    @property
    def diag_slot(self) -> np.ndarray:
        return self._diag_slot

    @property
    def n_factorizations(self) -> int:
        return self._inner.n_factorizations + (self._exact.n_factorizations if self._exact else 0)

    @property
    def n_solves(self) -> int:
        return self._inner.n_solves + (self._exact.n_solves if self._exact else 0)

    def factor(self, data: np.ndarray, shift: float = 0.0) -> None:
        """Factor the kept part of ``data`` (full-pattern CSC data) + ``shift*I``."""
        self._inner.factor(np.asarray(data)[self._keep], shift)

    def solve(self, b: np.ndarray) -> np.ndarray:
        """Apply the kept part's inverse (the preconditioner)."""
        return self._inner.solve(b)

    def exact_solver(self) -> SPDSolver:
        """An ``SPDSolver`` of the full pattern (same ordering), built on first use."""
        if self._exact is None:
            self._exact = SPDSolver(self.indptr, self.indices, self.n, self._backend, perm=self._perm)
        return self._exact
