"""The CWF interpolation energy (supplement §1.3, eqs. 29, 47) with gradient and sparse Hessian.

Unknowns are the unit phases ``x^n_v`` of the interior guide frames ``n = 1..N-1``, stored as a
complex array ``X (M, nV)`` with ``M = N - 1``, or as a real vector
(index ``(n-1)*2nV + 2v + {0: Re, 1: Im}``).  The keyframes ``x^0`` and ``x^N`` are fixed.

E(x) = sum_{n=0}^{N-1} K_n + sum_{n=1}^{N-1} (U_n + C_n)

- K_n = sum_v 1/2 kappa_v |x^{n+1}_v - x^n_v|^2 / dt          (kinetic, constant Hessian)
- U_n = sum_v lam_u A_v dt (|x^n_v|^2 - 1)^2                    (unit, 2x2 block per vertex)
- C_n = sum_e 1/2 lam_c A_e dt |x^n_i exp(i w^n_e) - x^n_j|^2   (compatibility, constant Hessian)

On a deforming base mesh (the authors' ``WrinkleEditingBaseMeshSeqCWF``) the areas are per frame,
``A^n_v``, ``A^n_e``, and the kinetic weight per interval, ``kappa^n_v``; pass them as
``(M, nV)``, ``(M, nE)`` and ``(M+1, nV)`` arrays (see ``solver.deforming``).  ``(nV,)``/``(nE,)``
arrays mean the same value in every frame, as before.

Everything is vectorised over frames, vertices and edges.  The Hessian's sparsity pattern is
fixed; only the unit term's 2x2 blocks change between Newton iterations, so the constant part
is assembled once and the CSC data of the full matrix is refreshed with one ``bincount``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

__all__ = ["CWFEnergy", "to_real", "to_complex"]


def to_real(X: np.ndarray) -> np.ndarray:
    """Complex ``(M, nV)`` -> real ``(2 M nV,)`` (index ``(n-1)*2nV + 2v + {0: Re, 1: Im}``)."""
    return np.stack([X.real, X.imag], axis=-1).ravel()


def to_complex(x: np.ndarray, nV: int) -> np.ndarray:
    """Real ``(2 M nV,)`` -> complex ``(M, nV)``."""
    y = x.reshape(-1, nV, 2)
    return y[..., 0] + 1j * y[..., 1]


@dataclass(eq=False)
class CWFEnergy:
    """Energy of one interpolation problem.

    Args:
        E: ``(nE, 2)`` edges (i < j).
        omega: ``(M, nE)`` the interpolated adjusted 1-form of the unknown frames (radians).
        kappa: ``(nV,)`` kinetic weights kappa_v (supplement §1.3), or ``(M+1, nV)`` one row per time
            interval ``n -> n+1`` (deforming base mesh).
        vert_area, edge_area: ``(nV,)``, ``(nE,)``, or per unknown frame ``(M, nV)``, ``(M, nE)``
            (deforming base mesh).
        x0, x1: ``(nV,)`` complex keyframe unit phases.
        dt: 1/N.
        lam_u, lam_c: unit and compatibility ratios (1000 in every example).
    """

    E: np.ndarray
    omega: np.ndarray
    kappa: np.ndarray
    vert_area: np.ndarray
    edge_area: np.ndarray
    x0: np.ndarray
    x1: np.ndarray
    dt: float
    lam_u: float = 1000.0
    lam_c: float = 1000.0
    _cache: dict = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        self.M, self.nE = self.omega.shape
        self.nV = np.shape(self.vert_area)[-1]
        self.w = np.exp(1j * self.omega)  # (M, nE)
        M, nV, nE = self.M, self.nV, self.nE
        # Always per frame / per interval internally (a static mesh broadcasts): one code path.
        self.ce = _per_frame(0.5 * self.lam_c * self.dt * np.asarray(self.edge_area, float), M, nE, "edge_area")
        self.cu = _per_frame(self.lam_u * self.dt * np.asarray(self.vert_area, float), M, nV, "vert_area")
        self.kdt = _per_frame(np.asarray(self.kappa, float) / self.dt, M + 1, nV, "kappa")  # (M+1, nV)
        fr = np.arange(self.M)[:, None] * self.nV
        self._flat_i = (fr + self.E[:, 0][None, :]).ravel()
        self._flat_j = (fr + self.E[:, 1][None, :]).ravel()

    @property
    def n_unknowns(self) -> int:
        return 2 * self.M * self.nV

    # ------------------------------------------------------------------ values
    def _full(self, X: np.ndarray) -> np.ndarray:
        return np.concatenate([self.x0[None], X, self.x1[None]], axis=0)

    def terms(self, X: np.ndarray) -> dict[str, np.ndarray]:
        """Per-frame energy terms: ``kinetic (M+1,)`` per interval, ``unit (M,)``,
        ``compat (M,)`` per unknown frame."""
        Xf = self._full(X)
        d = np.diff(Xf, axis=0)
        kin = 0.5 * np.einsum("nv,nv->n", np.abs(d) ** 2, self.kdt)
        unit = np.einsum("nv,nv->n", (np.abs(X) ** 2 - 1.0) ** 2, self.cu)
        i, j = self.E[:, 0], self.E[:, 1]
        r = X[:, i] * self.w - X[:, j]
        comp = np.einsum("ne,ne->n", np.abs(r) ** 2, self.ce)
        return {"kinetic": kin, "unit": unit, "compat": comp}

    def value(self, X: np.ndarray) -> float:
        t = self.terms(X)
        return float(t["kinetic"].sum() + t["unit"].sum() + t["compat"].sum())

    def gradient(self, X: np.ndarray) -> np.ndarray:
        """Complex ``(M, nV)`` holding (dE/dRe, dE/dIm) as real + 1j*imag."""
        Xf = self._full(X)
        k = self.kdt
        g = k[:-1] * (X - Xf[:-2]) + k[1:] * (X - Xf[2:])
        g += 4.0 * self.cu * (np.abs(X) ** 2 - 1.0) * X
        i, j = self.E[:, 0], self.E[:, 1]
        r = X[:, i] * self.w - X[:, j]
        cr = 2.0 * self.ce * r  # d/dx of c|r|^2 with c = ce
        gi = cr * np.conj(self.w)
        n = self.M * self.nV
        for flat, vals in ((self._flat_i, gi), (self._flat_j, -cr)):
            g += (
                np.bincount(flat, weights=vals.real.ravel(), minlength=n)
                + 1j * np.bincount(flat, weights=vals.imag.ravel(), minlength=n)
            ).reshape(self.M, self.nV)
        return g

    def value_and_gradient(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        X = to_complex(x, self.nV)
        return self.value(X), to_real(self.gradient(X))

    # ------------------------------------------------------------------ Hessian
    def _pattern(self) -> dict:
        """Lower-triangular COO pattern, constant data and the COO -> CSC scatter map."""
        if "pattern" in self._cache:
            return self._cache["pattern"]
        M, nV = self.M, self.nV
        base = (np.arange(M) * 2 * nV)[:, None]  # (M, 1)
        v = np.arange(nV)[None, :]
        # unit/diagonal 2x2 blocks: (0,0), (1,0), (1,1)
        r_d = np.stack([base + 2 * v, base + 2 * v + 1, base + 2 * v + 1], axis=-1)
        c_d = np.stack([base + 2 * v, base + 2 * v, base + 2 * v + 1], axis=-1)
        # compatibility off-diagonal block (j, i), j > i: -ce * R(w), R(a) = [[Re,-Im],[Im,Re]]
        i, j = self.E[:, 0][None, :], self.E[:, 1][None, :]
        r_c = np.stack([base + 2 * j, base + 2 * j, base + 2 * j + 1, base + 2 * j + 1], axis=-1)
        c_c = np.stack([base + 2 * i, base + 2 * i + 1, base + 2 * i, base + 2 * i + 1], axis=-1)
        wr, wi = self.w.real, self.w.imag
        ce2 = 2.0 * self.ce  # (M, nE)
        v_c = np.stack([-ce2 * wr, ce2 * wi, -ce2 * wi, -ce2 * wr], axis=-1)
        # diagonal constant part: kinetic (kappa/dt of both intervals) + compat 2 ce per incident edge
        fe = (np.arange(M)[:, None] * nV + self.E.ravel()[None, :]).ravel()
        deg = np.bincount(fe, weights=np.repeat(2.0 * self.ce, 2, axis=1).ravel(), minlength=M * nV).reshape(M, nV)
        dconst = self.kdt[:-1] + self.kdt[1:] + deg
        v_d = np.zeros((M, nV, 3))
        v_d[..., 0] = dconst
        v_d[..., 2] = dconst
        # kinetic coupling between frames m+1 (row) and m (col), per component
        if M > 1:
            bk = (np.arange(M - 1) * 2 * nV)[:, None]
            r_k = np.stack([bk + 2 * nV + 2 * v, bk + 2 * nV + 2 * v + 1], axis=-1)
            c_k = np.stack([bk + 2 * v, bk + 2 * v + 1], axis=-1)
            # interval m+1 couples unknown frames m and m+1
            v_k = np.broadcast_to(-self.kdt[1:-1, :, None], (M - 1, nV, 2))
        else:
            r_k = c_k = np.zeros((0, 2), dtype=np.int64)
            v_k = np.zeros((0, 2))
        rows = np.concatenate([r_d.ravel(), r_c.ravel(), r_k.ravel()])
        cols = np.concatenate([c_d.ravel(), c_c.ravel(), c_k.ravel()])
        vals = np.concatenate([v_d.ravel(), v_c.ravel(), np.asarray(v_k).ravel()])
        n = self.n_unknowns
        # CSC (lower) with sorted indices; map every COO entry to its slot.
        key = cols.astype(np.int64) * n + rows
        ukey, slot = np.unique(key, return_inverse=True)
        ucol = ukey // n
        urow = ukey % n
        indptr = np.searchsorted(ucol, np.arange(n + 1))
        const = np.bincount(slot, weights=vals, minlength=ukey.size)
        n_unit = r_d.size
        diag_slot = slot[:n_unit].reshape(M, nV, 3)
        pat = {
            "indptr": indptr.astype(np.int64),
            "indices": urow.astype(np.int64),
            "const": const,
            "unit_slot": diag_slot,
            "shape": (n, n),
        }
        self._cache["pattern"] = pat
        return pat

    def unit_blocks(self, X: np.ndarray, project: bool) -> np.ndarray:
        """``(M, nV, 3)`` lower entries (00, 10, 11) of the unit term's 2x2 Hessian blocks.

        H = 8c y y^T + 4c(|y|^2 - 1) I; with ``project`` its eigenvalues
        4c(|y|^2-1) (across y) and 4c(3|y|^2-1) (along y) are clamped at 0.
        """
        c = self.cu
        yr, yi = X.real, X.imag
        s = yr * yr + yi * yi
        if not project:
            return np.stack([8 * c * yr * yr + 4 * c * (s - 1), 8 * c * yr * yi, 8 * c * yi * yi + 4 * c * (s - 1)], -1)
        lam_perp = np.maximum(4 * c * (s - 1), 0.0)
        lam_par = np.maximum(4 * c * (3 * s - 1), 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            inv = np.where(s > 0, 1.0 / s, 0.0)
        # H = lam_par * P + lam_perp * (I - P), P = y y^T/|y|^2 (P := 0 at y = 0 -> lam_perp I)
        dpar = (lam_par - lam_perp) * inv
        return np.stack([lam_perp + dpar * yr * yr, dpar * yr * yi, lam_perp + dpar * yi * yi], -1)

    def hessian(self, X: np.ndarray, project: bool = False) -> sp.csc_matrix:
        """Lower triangle of the real Hessian as CSC ``(n, n)`` (sorted indices, fixed pattern)."""
        pat = self._pattern()
        return sp.csc_matrix((self.hessian_data(X, project), pat["indices"], pat["indptr"]), shape=pat["shape"])

    def hessian_data(self, X: np.ndarray, project: bool = False) -> np.ndarray:
        """CSC data of ``hessian`` (same pattern every call) without building a matrix."""
        pat = self._pattern()
        data = pat["const"].copy()
        # unit slots are distinct (one per diagonal-block entry), so fancy add is exact
        data[pat["unit_slot"].ravel()] += self.unit_blocks(X, project).ravel()
        return data


def _per_frame(a: np.ndarray, rows: int, n: int, name: str) -> np.ndarray:
    """``(n,)`` -> broadcast ``(rows, n)`` view; ``(rows, n)`` passes; anything else is an error."""
    if a.shape == (n,):
        return np.broadcast_to(a[None, :], (rows, n))
    if a.shape == (rows, n):
        return a
    raise ValueError(f"{name} has shape {a.shape}, expected ({n},) or ({rows}, {n})")


def full_from_lower(L: sp.csc_matrix) -> sp.csc_matrix:
    """Symmetric matrix from its lower triangle (for tests and scipy fallbacks)."""
    return (L + sp.tril(L, -1).T).tocsc()
