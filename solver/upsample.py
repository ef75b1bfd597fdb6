"""CWF upsampling and the wrinkled surface (supplement §2-3).

One level maps (mesh, omega, z) to (mesh', omega', z'):

- positions by Loop, ``x' = S0 x`` (supplement §2); the 1-form by ``omega' = S1 omega`` (supplement §2);
- z by sample-and-transport (supplement §3): each fine vertex t is the mean of K samples P_k in coarse
  faces, ``z'_t = (1/K) sum_k z_f(P_k) exp(i gbar . (P - P_k))`` with the corner-wise phase
  extension ``z_f(P) = sum_c b_c z_c exp(i (b_{c+1} w(c->c+1) + b_{c+2} w(c->c+2)))`` and the
  sample-averaged cotangent vector ``gbar = (1/K) sum_k sum_c b_{k,c} u_{f_k,c}``.

:class:`Upsampler` does all topology work once (fine faces, S0, S1, the sample layout) and, for a
static base mesh, all geometry on the first frame (or :meth:`Upsampler.prepare`): the transport
phases ``gbar . (P - P_k)`` of every sample are linear in omega for a fixed geometry, so the
corner vectors, the sample average and the dot product are composed into one sparse operator per
level.  What is not linear in omega (the phases enter through cos/sin, and z' at one level is the
input of the next; supplement §3) runs per frame, per level: one sparse product for the transport
phases, a block loop over faces for the sample terms (z in polar form, standard barycentrics as
constants), one sparse sum into the fine vertices, ``omega_{l+1} = S1 omega_l`` (skipped at the
last level).  :meth:`Upsampler.frame` runs it in float64; :meth:`Upsampler.heights` (the bake's
``scale * Re z'``) in float32 by default (numpy's float32 cos/sin are vectorised, about 3x faster
overall; error measured in ``tests/solver/test_upsample.py``).  A deforming base mesh passes ``V`` per
frame: positions are pushed through S0 and the transport phases computed step by step from that
frame's geometry (still vectorised).

The fine topology (vertex order supplement §2, 4 children per face, lexicographic edges at every level) is
deterministic and the same for every frame.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import threading
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .loop_stencils import (
    BOUNDARY_MODES,
    fine_faces,
    loop_S0,
    loop_S1,
    vertex_rings,
    z_samples,
)
from .mesh import TriMesh
from .sysmem import upsample_budget

__all__ = [
    "Upsampler",
    "UpsampledFrame",
    "estimate_memory",
    "MAX_LEVELS",
    "DEFAULT_MEMORY_BUDGET",
    "vertex_normals",
]

MAX_LEVELS = 6
DEFAULT_MEMORY_BUDGET = None  # bytes; None: sysmem.upsample_budget(), from the memory available now
# Peak process memory per fine vertex (precomputation + frames, static geometry): bench/upsample.py
# style runs on the bunny, one level per process, measured a peak RSS of 983 MB at level 5 (512K
# fine vertices, ~1900 B each, interpreter and libraries included) for float64 frames, 867 MB for
# float32 heights (the bake), 1178 MB (~2300 B) with both built; 291 MB at level 4; rounded up.
BYTES_PER_FINE_VERTEX = 2048
BASE_BYTES = 128 * 1024**2
_BLOCK = 2048  # faces per block in the per-frame loop (its work arrays stay in the L2 cache)


def estimate_memory(n_vertices: int, levels: int) -> int:
    """Rough peak memory in bytes for ``levels`` levels on a base mesh of ``n_vertices``.

    Uses the fine vertex count ``nV * 4**levels`` (slightly over the true ``nV'``)."""
    return BASE_BYTES + int(n_vertices) * 4 ** int(levels) * BYTES_PER_FINE_VERTEX


def vertex_normals(X: np.ndarray, F: np.ndarray) -> np.ndarray:
    """``(nV, 3)`` area-weighted unit vertex normals (libigl's default weighting)."""
    x = X[F]
    n = np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0])  # length = twice the face area
    acc = np.empty((X.shape[0], 3))
    idx = F.ravel()
    for d in range(3):
        acc[:, d] = np.bincount(idx, weights=np.repeat(n[:, d], 3), minlength=X.shape[0])
    nrm = np.linalg.norm(acc, axis=1, keepdims=True)
    return acc / np.where(nrm > 0, nrm, 1.0)


@dataclass(eq=False)
class UpsampledFrame:
    """One upsampled frame on the fine mesh (faces: :attr:`Upsampler.faces`).

    ``positions (nV', 3) float64``: the Loop surface (undisplaced); ``normals (nV', 3) float64``:
    its area-weighted unit vertex normals; ``z (nV',) complex128``: the complex phase (amplitude
    included).  For a static base mesh ``positions``/``normals`` are the Upsampler's shared
    read-only arrays.
    """

    positions: np.ndarray
    normals: np.ndarray
    z: np.ndarray

    @property
    def amplitude(self) -> np.ndarray:
        """``(nV',)`` |z|, the wrinkle amplitude (same length unit as the positions)."""
        return np.abs(self.z)

    @property
    def phase(self) -> np.ndarray:
        """``(nV',)`` arg z in radians, in (-pi, pi]."""
        return np.angle(self.z)

    def displaced(self, scale: float = 1.0) -> np.ndarray:
        """``(nV', 3)`` the wrinkled surface ``x + scale * Re(z) * n`` (supplement §1.3)."""
        return self.positions + (float(scale) * self.z.real)[:, None] * self.normals


# --- float64 cosine and sine -----------------------------------------------------------------
# numpy's float64 cos/sin are scalar libm calls (about 20 ns a value on the development machine,
# more than half of a level's time), its float32 ones are vectorised (0.6 ns).  A 1024-entry
# table of exp(2 pi i j / 1024) and a short Taylor series of exp(i delta), |delta| <= pi / 1024,
# give both in float64 in a quarter of libm's time (12 against 45 ns a value), within 7e-16 of it
# (|theta| < 1e3; see tests/solver/test_upsample.py).
_TAB_N = 1024
_TAB_COS = np.cos(np.arange(_TAB_N) * (2.0 * np.pi / _TAB_N))
_TAB_SIN = np.sin(np.arange(_TAB_N) * (2.0 * np.pi / _TAB_N))
_TAB_INV = _TAB_N / (2.0 * np.pi)
# 2 pi / 1024 = A + B: A has 24 significant bits, so j * A is exact for |j| < 2**29, and B is
# the rest of 2 pi / 1024 (2 pi = hi + lo, hi the float64 nearest; 1024 a power of two), so the
# reduction below carries about 100 bits.
_STEP_A = float(np.float32(6.283185307179586 / _TAB_N))
_STEP_B = (6.283185307179586 / _TAB_N - _STEP_A) + 2.4492935982947064e-16 / _TAB_N


def _cos_sin64(theta: np.ndarray, cos_out: np.ndarray, sin_out: np.ndarray | None, work: list[np.ndarray]) -> None:
    """``cos(theta)`` (and ``sin(theta)`` unless ``sin_out`` is None) of a float64 array.

    ``work``: four float64 arrays and one int64 array shaped like ``theta`` (scratch).
    ``theta`` itself is left unchanged.
    """
    j, d, d2, tmp, ji = work
    np.multiply(theta, _TAB_INV, out=j)
    np.rint(j, out=j)
    np.multiply(j, _STEP_A, out=tmp)
    np.subtract(theta, tmp, out=d)  # exact (Sterbenz): theta and j * A are within one step
    np.multiply(j, _STEP_B, out=tmp)
    d -= tmp  # delta = theta - 2 pi j / 1024, |delta| <= pi / 1024
    np.copyto(ji, j, casting="unsafe")
    np.bitwise_and(ji, _TAB_N - 1, out=ji)
    np.multiply(d, d, out=d2)
    # sin(delta) = delta (1 - delta^2/6 + delta^4/120) (next term < 6e-22),
    # cos(delta) - 1 = delta^2 (-1/2 + delta^2/24)      (next term < 1.2e-18)
    np.multiply(d2, 1.0 / 120.0, out=tmp)
    tmp -= 1.0 / 6.0
    tmp *= d2
    tmp *= d
    d += tmp  # d = sin(delta)
    np.multiply(d2, 1.0 / 24.0, out=tmp)
    tmp -= 0.5
    tmp *= d2  # tmp = cos(delta) - 1
    tc = np.take(_TAB_COS, ji, out=j, mode="clip")  # "clip": no bounds-check buffering (ji < 1024)
    ts = np.take(_TAB_SIN, ji, out=d2, mode="clip")
    # sin(theta) = ts + ts (cos d - 1) + tc sin d;  cos(theta) = tc + tc (cos d - 1) - ts sin d
    if sin_out is not None:
        np.multiply(ts, tmp, out=sin_out)
        sin_out += ts
        np.multiply(tc, d, out=cos_out)
        sin_out += cos_out
    np.multiply(ts, d, out=cos_out)
    tmp *= tc
    tmp += tc
    np.subtract(tmp, cos_out, out=cos_out)


def _cos_sin(theta: np.ndarray, cos_out: np.ndarray, sin_out: np.ndarray | None, work: list[np.ndarray]) -> None:
    """cos (and sin) of ``theta`` in its own dtype: numpy's vectorised float32 functions, the
    table above for float64."""
    if theta.dtype == np.float32:
        np.cos(theta, out=cos_out)
        if sin_out is not None:
            np.sin(theta, out=sin_out)
    else:
        _cos_sin64(theta, cos_out, sin_out, work)


@dataclass(eq=False)
class _Geometry:
    """Position-dependent arrays of one level (see :meth:`_Level.geometry`)."""

    Au: np.ndarray  # (3 xyz, 3 corners, nF): u_{f,c} = Au W1 + Bu W2 (see _Level.step)
    Bu: np.ndarray
    D: np.ndarray  # (3 xyz, 6 slots, nF): P - P_k of the regular samples (0 in unused slots)
    D_irr: np.ndarray  # (nI, 3): P - P_k of the irregular samples
    X_next: np.ndarray  # (nV + nE, 3) fine positions S0 X


# Barycentrics of the regular samples (supplement §3) over the corners (0, 1, 2) of their face,
# per slot: the vertex sample of corner k (slots 0-2) at 1 - 2 beta on k and beta = n alpha_n / 2
# = 3/16 on the others (every valence but 3), the edge sample of the edge opposite k (slots 3-5)
# at 1/4 on k and 3/8 on the others (interior edges).  Slots that differ (valence-3 vertices,
# boundary edges) are the level's "exceptions", recomputed after the main pass.
_B_STD = np.array(
    [[5 / 8, 3 / 16, 3 / 16, 1 / 4, 3 / 8, 3 / 8],
     [3 / 16, 5 / 8, 3 / 16, 3 / 8, 1 / 4, 3 / 8],
     [3 / 16, 3 / 16, 5 / 8, 3 / 8, 3 / 8, 1 / 4]]
)  # (3 corners, 6 slots)


@dataclass(eq=False)
class _Kernel:
    """One level's per-frame arrays in one float dtype (built on first use).

    ``BM``: ``(3 corners, 6 slots, 3)`` the standard weights of ``W1``, ``W2`` and ``arg z_c`` in
    a sample's phase, one matrix per corner; ``B0``: ``(3, 6, 1)`` the barycentric of the
    sample's own corner (see :meth:`_Level.step`);
    ``FS``: ``(3, nF)`` CCW edge directions; ``R``: ``(nV + nE, 6 nF)`` the mean of each fine
    vertex's used slots (``1 / K``); ``S1``: the 1-form stencil (None at the last level);
    ``T`` ``(6 nF, nE)`` and ``T_irr`` ``(nI, nE)`` float64: the transport phases
    ``gbar . (P - P_k)`` as linear maps of omega for the static geometry (None until built).
    """

    BM: np.ndarray
    B0: np.ndarray
    FS: np.ndarray
    R: sp.csr_matrix
    S1: sp.csr_matrix | None
    T: sp.csr_matrix | None = None
    T_irr: sp.csr_matrix | None = None


class _Level:
    """Precomputed topology of one subdivision step (coarse mesh ``mesh`` -> next level).

    The supplement §3 samples are split in two groups:

    - *regular*, laid out per coarse face as 6 slots: slot k < 3 is the vertex sample of corner k
      (an interior vertex; unused when that vertex is on the boundary), slot 3 + k the edge
      sample of the edge opposite corner k (every face holds exactly one per edge).  Arrays over
      these are ``(3, 6, nF)`` = (corner of the face, slot, face): a frame needs no gathers of
      sample size, the corner sum is three contiguous slabs, and per-corner or per-slot factors
      broadcast along the contiguous face axis.  Almost all slots have the barycentrics of
      ``_B_STD``, so a frame streams no weight arrays; the others are a short list;
    - *irregular*: the boundary-vertex samples (few), kept as a flat list.
    """

    def __init__(self, mesh: TriMesh, boundary: str, need_S1: bool) -> None:
        self.mesh = mesh
        rings = vertex_rings(mesh)
        self.S0 = loop_S0(mesh, boundary)
        self.S1 = loop_S1(mesh, boundary, rings) if need_S1 else None
        self.faces_fine = fine_faces(mesh)
        self.n_new = mesh.nV + mesh.nE
        self.FE = np.ascontiguousarray(mesh.FE.T, dtype=np.intp)  # (3, nF) edge opposite corner c
        self.FT = np.ascontiguousarray(mesh.F.T, dtype=np.intp)  # (3, nF) vertex at corner c
        self._slots(z_samples(mesh, boundary, rings, ordered=False))
        self._kernels: dict[np.dtype, _Kernel] = {}
        self._work: dict[tuple, list[np.ndarray]] = {}

    def _slots(self, smp: dict[str, np.ndarray]) -> None:
        """Split the samples into the regular slots and the irregular list (see the class doc)."""
        mesh = self.mesh
        nV, nF = mesh.nV, mesh.nF
        F, FE = mesh.F, mesh.FE
        fs, b, tg, slot = smp["face"], smp["bary"], smp["target"], smp["slot"]
        K = smp["count"][tg]
        irr = (tg < nV) & mesh.boundary_vertices[np.minimum(tg, nV - 1)]
        reg = ~irr
        lin = slot[reg] * nF + fs[reg]  # flat (slot, face) index
        where = np.full(6 * nF, -1, dtype=np.int64)  # sample of each slot; sorts lin by scattering
        where[lin] = np.flatnonzero(reg)
        if np.count_nonzero(where >= 0) != lin.size:
            raise ValueError("internal error: two regular samples share a face slot")
        idt = np.int32 if max(6 * nF, self.n_new) < 2**31 else np.int64
        self.lin = np.flatnonzero(where >= 0).astype(idt)  # increasing
        sample = where[self.lin]
        self.lin_target = tg[sample].astype(idt)
        self.lin_K = K[sample].astype(np.int32)
        self.lin_rank = smp["rank"][sample].astype(np.int32)
        target = np.empty((6, nF), dtype=np.intp)
        target[:3] = F.T  # unused vertex slots (boundary corners) are not summed by R
        target[3:] = nV + FE.T
        target.reshape(-1)[lin] = tg[reg]
        self.target = target
        used = np.zeros(6 * nF, dtype=bool)
        used[lin] = True
        self.used = used.reshape(6, nF)
        breg = b[sample]
        exc = np.flatnonzero((breg != _B_STD.T[self.lin // nF]).any(axis=1))
        self.exc_lin = self.lin[exc].astype(np.intp)
        self.exc_s, self.exc_f = self.exc_lin // nF, self.exc_lin % nF
        self.exc_b = breg[exc]  # (nX, 3) barycentrics of the exception slots
        # Irregular samples (boundary vertices).
        self.irr_face = fs[irr]
        self.irr_target = tg[irr]
        self.irr_b = b[irr]
        self.irr_bw = b[irr] / K[irr, None]
        self.irr_Fv = F[fs[irr]]
        self.irr_rank = smp["rank"][irr]

    def bary(self) -> np.ndarray:
        """``(3, 6, nF) float64`` barycentrics of every slot (0 in unused slots)."""
        nF = self.mesh.nF
        b = np.empty((3, 6, nF))
        b[:] = _B_STD[:, :, None]
        b[:, ~self.used] = 0.0
        b[:, self.exc_s, self.exc_f] = self.exc_b.T
        return b

    def kernel(self, dtype: np.dtype) -> _Kernel:
        """The per-frame arrays in ``dtype`` (float32 or float64), built on first use."""
        dt = np.dtype(dtype)
        k = self._kernels.get(dt)
        if k is None:
            k = _Kernel(
                # per corner c: b_{c+1} (the weight of w(c -> c+1) = W1[c]), -b_{c+2} (w(c -> c+2) = -W2[c]), 1
                BM=np.stack([_B_STD[[1, 2, 0]], -_B_STD[[2, 0, 1]], np.ones((3, 6))], axis=2).astype(dt),
                B0=_B_STD[:, :, None].astype(dt),
                FS=np.ascontiguousarray(self.mesh.FE_sign.T, dtype=dt),
                R=sp.csr_matrix((1.0 / self.lin_K, (self.lin_target, self.lin)), shape=(self.n_new, 6 * self.mesh.nF)).astype(dt),
                S1=None if self.S1 is None else self.S1.astype(dt),
            )
            self._kernels[dt] = k
        return k

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_work"] = {}  # scratch arrays are rebuilt on first use (smaller pickles for workers)
        return state

    def geometry(self, X: np.ndarray) -> _Geometry:
        """Position-dependent arrays for coarse positions ``X (nV, 3)``.

        ``u_{f,c} = w(c->c+1) Aco[f,c] + w(c->c+2) Bco[f,c]`` (supplement eq. 52's Gram inverse
        folded with the edge vectors, so corner vectors are linear in omega), stored as
        :class:`_Geometry` ``Au = Aco``, ``Bu = -Bco`` over ``W1``, ``W2`` (:meth:`step`); ``D =
        P - P_k`` of the samples; the fine positions ``S0 X``.
        """
        x = X.T[:, self.FT]  # (3 xyz, 3 corners, nF)
        e1 = x[:, [1, 2, 0]] - x  # x_{c+1} - x_c
        e2 = x[:, [2, 0, 1]] - x  # x_{c+2} - x_c
        g11, g12, g22 = (e1 * e1).sum(axis=0), (e1 * e2).sum(axis=0), (e2 * e2).sum(axis=0)  # (3, nF)
        det = g11 * g22 - g12 * g12  # = |e1 x e2|^2, the same at the three corners
        bad = ~(det[0] > 1e-30 * g11[0] * g22[0])
        if bad.any():
            f = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"{int(bad.sum())} degenerate (zero-area) faces in the given positions "
                f"(first: face {f} of a mesh with {bad.size} faces)"
            )
        Au = (g22 * e1 - g12 * e2) / det
        Bu = (g12 * e1 - g11 * e2) / det
        X_next = self.S0 @ X
        D = X_next.T[:, self.target]  # (3, 6, nF): P - P_k, P_k = sum_c b_c x_c
        for c in range(3):
            D -= _B_STD[c, :, None] * x[:, c, None]
        s, f = self.exc_s, self.exc_f  # the slots with other barycentrics
        D[:, s, f] = X_next.T[:, self.target[s, f]] - np.einsum("xc,dcx->dx", self.exc_b, x[:, :, f])
        D[:, ~self.used] = 0.0
        D_irr = X_next[self.irr_target] - np.einsum("sc,scd->sd", self.irr_b, X[self.irr_Fv])
        return _Geometry(Au, Bu, D, D_irr, X_next)

    def transport_matrices(self, geo: _Geometry, dtype: np.dtype) -> tuple[sp.csr_matrix, sp.csr_matrix]:
        """``T (6 nF, nE)`` in ``dtype`` and ``T_irr (nI, nE)`` float64 with ``t = T @ omega`` the
        transport phases ``gbar . (P - P_k)`` of the regular slots (row ``s nF + f``) and of the
        irregular samples: the corner vectors, the sample average and the dot product composed
        (all linear in omega for a fixed geometry), one sparse product a frame instead of three
        steps (about 50 nonzeros a face; 2.8x faster at 250K faces).

        Built without sorts or sparse products: ``gbar_d = M_d @ omega`` with the three ``M_d`` on
        one pattern known from the topology (:meth:`_gbar_pattern`), so that row ``(s, f)`` of
        ``T`` is ``sum_d D[d, s, f] M_d[target]``: a gather of ``M``'s rows (:func:`_row_sums`).
        """
        nF, nE = self.mesh.nF, self.mesh.nE
        lin, used = self.lin, self.used
        K = np.ones(6 * nF)
        K[lin] = self.lin_K
        K = K.reshape(6, nF)
        FS = self.mesh.FE_sign.T
        fi = self.irr_face
        ex = np.searchsorted(lin, self.exc_lin)  # positions of the exception slots in lin (sorted)
        pos, cols, nnz, indptr = self._gbar_pattern()
        data = []
        for d in range(3):  # edge k of a face is W1 of corner k+1 and W2 of corner k+2
            coef = []
            for k in range(3):
                c1, c2 = (k + 1) % 3, (k + 2) % 3
                A1, B2 = geo.Au[d, c1], geo.Bu[d, c2]
                reg = ((FS[k] * (_B_STD[c1, :, None] * A1 + _B_STD[c2, :, None] * B2)) / K)[used]
                xb = self.exc_b  # exception slots: their own barycentrics
                reg[ex] = FS[k, self.exc_f] * (xb[:, c1] * A1[self.exc_f] + xb[:, c2] * B2[self.exc_f]) / K[self.exc_s, self.exc_f]
                irr = FS[k, fi] * (self.irr_bw[:, c1] * geo.Au[d, c1, fi] + self.irr_bw[:, c2] * geo.Bu[d, c2, fi])
                coef += [reg, irr]
            data.append(np.bincount(pos, weights=np.concatenate(coef), minlength=nnz))
        M = (indptr, np.zeros(nnz, dtype=cols.dtype), data)
        M[1][pos] = cols
        del pos, cols
        T = _row_sums(M, self.lin_target, geo.D.reshape(3, -1)[:, lin], lin, 6 * nF, nE, np.dtype(dtype))
        nI = self.irr_target.size
        T_irr = _row_sums(M, self.irr_target, geo.D_irr.T, np.arange(nI), nI, nE, np.dtype(np.float64))
        return T, T_irr

    def _gbar_pattern(self) -> tuple[np.ndarray, np.ndarray, int, np.ndarray]:
        """Where each (sample, face edge k) term of ``gbar`` lands: ``(pos, cols, nnz, indptr)``
        of a CSR ``(nV + nE, nE)`` whose row t holds the edges of t's samples' faces, each once
        where the supplement §3 layout shares it (topology only, no sort): an interior vertex of
        valence n has its n spokes {v, a_k} (shared by F_{k-1} and F_k) then its n rims; an edge
        vertex its edge (shared by both faces) then two edges per face; a boundary vertex 3 per
        sample.  Terms are ordered as in :meth:`transport_matrices` (k-major; regular slots, then
        irregular samples)."""
        mesh = self.mesh
        nV, nF = mesh.nV, mesh.nF
        cnt = np.bincount(np.concatenate([self.lin_target, self.irr_target]), minlength=self.n_new)
        rowlen = np.where(np.arange(self.n_new) < nV, 2 * cnt, 2 * cnt + 1)  # interior vertex 2n, edge 5 or 3
        rowlen[self.irr_target] = 3 * cnt[self.irr_target]
        indptr = np.concatenate([[0], np.cumsum(rowlen)])
        s, f, r = self.lin // nF, self.lin % nF, self.lin_rank.astype(np.int64)
        n = cnt[self.lin_target]
        start = indptr[self.lin_target]
        vert = s < 3
        c = np.where(vert, s, s - 3)
        pos, cols = [], []
        for k in range(3):
            j = (k - c) % 3  # face edge k seen from the slot's corner c: 0 = opposite c, 1 = c+1, 2 = c+2
            local_v = np.select([j == 0, j == 1], [n + r, (r + 1) % n], r)  # rim, spoke a_{r+1}, spoke a_r
            local_e = np.where(j == 0, 0, 2 * r + j)  # the edge itself, or 1 + 2 r, 2 + 2 r
            pos.append(start + np.where(vert, local_v, local_e))
            cols.append(self.FE[k, f])
            pos.append(indptr[self.irr_target] + 3 * self.irr_rank + k)
            cols.append(self.FE[k, self.irr_face])
        idt = np.int32 if max(int(indptr[-1]), mesh.nE) < 2**31 else np.int64
        pos_k = [np.concatenate(pos[2 * k : 2 * k + 2]) for k in range(3)]
        return np.concatenate(pos_k), np.concatenate([np.concatenate(cols[2 * k : 2 * k + 2]) for k in range(3)]).astype(idt), int(indptr[-1]), indptr

    def _corner_omega(self, k: _Kernel, om: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(W1, W2)``, ``(3, nF)`` each: ``w(c -> c+1) = W1[c]`` and ``w(c -> c+2) = -W2[c]``
        (the CCW values of the edges opposite c+2 and c+1)."""
        W = np.take(om, self.FE, mode="clip")
        W *= k.FS
        return W[[2, 0, 1]], W[[1, 2, 0]]

    def chain_transport(self, geo: _Geometry, om: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The transport phases ``(6, nF)`` and ``(nI,)`` step by step (float64; for per-frame
        geometry, where composing :meth:`transport_matrices` would cost more than it saves)."""
        k = self.kernel(np.float64)
        W1, W2 = self._corner_omega(k, om)
        u = geo.Au * W1 + geo.Bu * W2  # (3 xyz, 3 corners, nF) corner vectors
        g = np.einsum("csf,dcf->dsf", self.bary(), u)  # each slot's b_c-weighted sum of its face's u
        gbar = np.stack([k.R @ g[d].ravel() for d in range(3)])  # (3, nNew) sample-averaged
        if self.irr_target.size:
            gi = np.einsum("sc,dcs->ds", self.irr_bw, u[:, :, self.irr_face])
            for d in range(3):
                np.add.at(gbar[d], self.irr_target, gi[d])
        t = np.einsum("dsf,dsf->sf", geo.D, gbar[:, self.target])
        t_irr = np.einsum("sd,ds->s", geo.D_irr, gbar[:, self.irr_target])
        return t, t_irr

    def _scratch(self, dt: np.dtype, n: int, tid: int = 0) -> list[np.ndarray]:
        # Persistent work arrays (first-touch page faults of fresh temporaries cost more than the
        # arithmetic): theta, weights, cos, sin, the phase's inputs, then the float64 table's scratch.
        key = (dt, n, tid)  # one set per thread
        bufs = self._work.get(key)
        if bufs is None:
            bufs = self._work[key] = [np.empty((3, 6, n), dtype=dt) for _ in range(4)] + [np.empty((3, 3, n), dtype=dt)]
            if dt == np.float64:
                bufs += [np.empty((3, 6, n)) for _ in range(4)] + [np.empty((3, 6, n), dtype=np.int64)]
        return bufs

    def step(
        self, k: _Kernel, om: np.ndarray, A: np.ndarray, psi: np.ndarray, t: np.ndarray, t_irr: np.ndarray,
        imag: bool, amp: float, pool: ThreadPoolExecutor | None = None,
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """supplement §3 for one level in the kernel's dtype.

        Coarse ``om (nE,)``, ``z = A exp(i psi)`` (``(nV,)`` each), transport phases ``t (6, nF)``
        and ``t_irr (nI,)``; returns ``amp`` times the fine ``(Re z', Im z')`` (``(nV + nE,)``;
        ``Im`` None unless ``imag``).  Sample k of fine vertex t adds ``b_c |z_c| exp(i theta) / K``
        over its face's corners c, ``theta = b_{c+1} w(c->c+1) + b_{c+2} w(c->c+2) + arg z_c +
        gbar . (P - P_k)``: z in polar form makes the corner sum two products instead of four.
        ``pool``: threads for the face blocks and the sums (the same bits for any number).
        """
        nF = self.mesh.nF
        W1, W2 = self._corner_omega(k, om)
        Ac, Pc = np.take(A, self.FT, mode="clip"), np.take(psi, self.FT, mode="clip")
        if amp != 1.0:
            Ac *= amp
        dt = k.FS.dtype
        re = np.empty((6, nF), dtype=dt)
        im = np.empty((6, nF), dtype=dt) if imag else None
        ch = min(_BLOCK, nF)

        def blocks(lo: int, hi: int, tid: int) -> None:
            for a in range(lo, hi, ch):
                b = min(a + ch, hi)
                TH, X, C, S, V, *work = self._scratch(dt, b - a, tid)
                V[:, 0], V[:, 1], V[:, 2] = W1[:, a:b], W2[:, a:b], Pc[:, a:b]
                np.matmul(k.BM, V, out=TH)  # B1 W1 + B2 W2 + arg z_c: 3x faster than three broadcasts
                TH += t[None, :, a:b]
                _cos_sin(TH, C, S if imag else None, work)
                np.multiply(k.B0, Ac[:, None, a:b], out=X)
                C *= X
                np.add(C[0], C[1], out=re[:, a:b])
                re[:, a:b] += C[2]
                if im is not None:
                    S *= X
                    np.add(S[0], S[1], out=im[:, a:b])
                    im[:, a:b] += S[2]

        _in_parallel(pool, blocks, nF, ch)
        if self.exc_f.size:  # the slots whose barycentrics are not _B_STD's
            f, b = self.exc_f, self.exc_b
            th = b[:, [1, 2, 0]] * W1[:, f].T - b[:, [2, 0, 1]] * W2[:, f].T + Pc[:, f].T + t[self.exc_s, f][:, None]
            val = b * Ac[:, f].T
            re.reshape(-1)[self.exc_lin] = (val * np.cos(th)).sum(axis=1)
            if im is not None:
                im.reshape(-1)[self.exc_lin] = (val * np.sin(th)).sum(axis=1)
        zr = _matvec(k.R, re.reshape(-1), pool)
        zi = None if im is None else _matvec(k.R, im.reshape(-1), pool)
        if self.irr_target.size:
            self._irregular(W1, W2, A, psi, t_irr, amp, zr, zi)
        return zr, zi

    def _irregular(self, W1, W2, A, psi, t_irr, amp, zr, zi) -> None:  # noqa: ANN001
        """Add the boundary-vertex samples (float64) to ``zr``/``zi`` in place."""
        fi, Fv, b = self.irr_face, self.irr_Fv, self.irr_b
        W1i, W2i = W1[:, fi].T.astype(np.float64), W2[:, fi].T.astype(np.float64)
        th = b[:, [1, 2, 0]] * W1i - b[:, [2, 0, 1]] * W2i + psi[Fv] + t_irr[:, None]
        val = (amp * self.irr_bw) * A[Fv]
        np.add.at(zr, self.irr_target, (val * np.cos(th)).sum(axis=1).astype(zr.dtype))
        if zi is not None:
            np.add.at(zi, self.irr_target, (val * np.sin(th)).sum(axis=1).astype(zi.dtype))


def _row_sums(
    M: tuple[np.ndarray, np.ndarray, list[np.ndarray]], targets: np.ndarray, D: np.ndarray, rows: np.ndarray,
    n_rows: int, n_cols: int, dt: np.dtype,
) -> sp.csr_matrix:
    """``(n_rows, n_cols)`` CSR in ``dt`` whose row ``rows[i]`` (increasing) is
    ``sum_d D[d, i] M_d[targets[i]]``, with ``M = (indptr, indices, [data_0, data_1, data_2])``
    three CSR matrices on one pattern; other rows empty.  Filled in blocks of rows (the gather
    indices stay a fraction of the result)."""
    indptr_m, indices_m, data_m = M
    length = np.diff(indptr_m)[targets]
    counts = np.zeros(n_rows, dtype=np.int64)
    counts[rows] = length
    indptr = np.concatenate([[0], np.cumsum(counts)])
    nnz = int(indptr[-1])
    indices = np.empty(nnz, dtype=np.int32 if max(nnz, n_cols) < 2**31 else np.int64)
    data = np.empty(nnz, dtype=dt)
    step = max(1, (rows.size + 11) // 12)
    for a in range(0, rows.size, step):
        b = min(a + step, rows.size)
        lo, hi = int(indptr[rows[a]]), int(indptr[rows[b - 1] + 1])  # one contiguous run of the result
        if hi == lo:
            continue
        ln = length[a:b]
        first = np.cumsum(ln) - ln
        seg = np.repeat(indptr_m[targets[a:b]] - first, ln) + np.arange(hi - lo)  # positions in M
        indices[lo:hi] = indices_m[seg]
        val = np.repeat(D[0, a:b], ln) * data_m[0][seg]
        for d in (1, 2):
            val += np.repeat(D[d, a:b], ln) * data_m[d][seg]
        data[lo:hi] = val
    return sp.csr_matrix((data, indices, indptr), shape=(n_rows, n_cols))


def _in_parallel(pool: ThreadPoolExecutor | None, fn: Callable[[int, int, int], None], n: int, ch: int) -> None:
    """``fn(lo, hi, thread)`` over ``[0, n)`` cut into one run of whole blocks of ``ch`` per
    thread of ``pool`` (or all of it here)."""
    if pool is None or n <= ch:
        fn(0, n, 0)
        return
    nb = -(-n // ch)
    p = min(pool._max_workers, nb)
    cuts = [min(n, ch * (nb * i // p)) for i in range(p + 1)]
    for f in [pool.submit(fn, cuts[i], cuts[i + 1], i) for i in range(p)]:
        f.result()


def _matvec(M: sp.csr_matrix, x: np.ndarray, pool: ThreadPoolExecutor | None) -> np.ndarray:
    """``M @ x``; with a pool, in row blocks on its threads (scipy's sparse products release the
    GIL).  The same bits either way: each row is summed the same way."""
    n = M.shape[0]
    if pool is None or n < 2 * _BLOCK:
        return M @ x
    out = np.empty(n, dtype=np.result_type(M.dtype, x.dtype))
    p = pool._max_workers
    cuts = [n * i // p for i in range(p + 1)]

    def rows(i: int) -> None:
        a, b = cuts[i], cuts[i + 1]
        lo, hi = M.indptr[a], M.indptr[b]
        part = sp.csr_matrix((M.data[lo:hi], M.indices[lo:hi], M.indptr[a : b + 1] - lo), shape=(b - a, M.shape[1]))
        out[a:b] = part @ x

    for f in [pool.submit(rows, i) for i in range(p)]:
        f.result()
    return out


_POOLS: dict[tuple[int, int], ThreadPoolExecutor] = {}
_POOLS_LOCK = threading.Lock()


def _thread_pool(threads: int) -> ThreadPoolExecutor | None:
    """A shared pool of ``threads`` threads for this process (None for one thread); made again
    in a forked child, whose copy of the parent's pool has no threads."""
    if threads <= 1:
        return None
    key = (os.getpid(), threads)
    with _POOLS_LOCK:
        pool = _POOLS.get(key)
        if pool is None:
            pool = _POOLS[key] = ThreadPoolExecutor(threads, thread_name_prefix="cwf-upsample")
        return pool


def _polar(zr: np.ndarray, zi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(|z|, arg z)`` of ``z = zr + i zi`` in their dtype (``np.hypot`` is 5x slower here)."""
    return np.sqrt(zr * zr + zi * zi), np.arctan2(zi, zr)


def _float_dtype(dtype: type | np.dtype) -> np.dtype:
    dt = np.dtype(dtype)
    if dt not in (np.float32, np.float64):
        raise ValueError(f"dtype must be float32 or float64, got {dt}")
    return dt


def _as_int_levels(levels: int) -> int:
    if isinstance(levels, bool) or not isinstance(levels, int | np.integer):
        raise ValueError(f"levels must be an integer in 0..{MAX_LEVELS}, got {levels!r}")
    levels = int(levels)
    if not 0 <= levels <= MAX_LEVELS:
        raise ValueError(f"levels must be in 0..{MAX_LEVELS}, got {levels}")
    return levels


class Upsampler:
    """CWF upsampling of one base-mesh topology to ``levels`` Loop levels (supplement §2-3).

    Args:
        V: ``(nV, 3) float64`` rest positions (used for the static precomputation).
        F: ``(nF, 3) int`` CCW triangles (manifold, consistently oriented; boundaries allowed).
        levels: subdivision levels, 0..6.
        boundary: ``"free"`` (standard Loop; the authors' CLI default) or ``"fixed"``
            (boundary vertices stay put; the supplement's modified 1-form rules).
        memory_budget: bytes; a request whose estimate (:func:`estimate_memory`) exceeds it
            raises ``ValueError`` before anything is allocated.  Default: 80% of the memory
            available now (``solver.sysmem.upsample_budget``).
        threads: threads per frame (numpy and scipy release the GIL in the per-frame work, so
            they run in parallel, also inside Blender; results do not depend on the number).

    Attributes:
        faces: ``(nF * 4**levels, 3) int64`` fine faces.  n_vertices: fine vertex count.
        positions, normals: ``(nV', 3)`` fine rest positions and area-weighted unit normals.
    """

    def __init__(
        self,
        V: np.ndarray,
        F: np.ndarray,
        levels: int,
        boundary: str = "free",
        *,
        memory_budget: float | None = DEFAULT_MEMORY_BUDGET,
        threads: int = 1,
    ) -> None:
        levels = _as_int_levels(levels)
        if isinstance(threads, bool) or not isinstance(threads, int | np.integer) or not 1 <= threads <= 64:
            raise ValueError(f"threads must be an integer in 1..64, got {threads!r}")
        #: threads of a frame's face blocks and sparse products (the same bits for any number;
        #: may be changed between frames)
        self.threads = int(threads)
        if boundary not in BOUNDARY_MODES:
            raise ValueError(f"boundary mode must be one of {BOUNDARY_MODES}, got {boundary!r}")
        V = np.asarray(V, dtype=np.float64)
        if V.ndim != 2 or V.shape[1] != 3:
            raise ValueError(f"vertex array must have shape (nV, 3), got {V.shape}")
        est = estimate_memory(V.shape[0], levels)
        source = ""
        if memory_budget is None:
            memory_budget, source = upsample_budget(), " (80% of the memory available now)"
        if est > memory_budget:
            raise ValueError(
                f"upsampling {V.shape[0]} vertices by {levels} levels needs about "
                f"{est / 1024**3:.2f} GB (~{V.shape[0] * 4**levels:,} fine vertices), over the "
                f"memory budget of {memory_budget / 1024**3:.2f} GB{source}; use fewer levels, free memory or raise "
                "the budget"
            )
        self.levels = levels
        self.boundary = boundary
        self.base = TriMesh(V, F)
        self._levels: list[_Level] = []
        mesh = self.base
        X = mesh.V
        faces = mesh.F
        for lv in range(levels):
            L = _Level(mesh, boundary, need_S1=lv < levels - 1)
            X = L.S0 @ X
            self._levels.append(L)
            faces = L.faces_fine
            if lv < levels - 1:
                mesh = TriMesh(X, faces)
        self.faces = faces
        self.n_vertices = X.shape[0]
        self.positions = X
        self.normals = vertex_normals(X, faces) if levels else self.base.vertex_normals.copy()
        self.positions.setflags(write=False)
        self.normals.setflags(write=False)
        self._lock = threading.Lock()  # the levels' work buffers are shared between calls

    def prepare(self, dtype: type | np.dtype = np.float64) -> Upsampler:
        """Build the static-geometry arrays of the per-frame step in ``dtype`` now (float64:
        :meth:`frame`, :meth:`upsample_z`; float32: :meth:`heights`) instead of on the first
        frame; e.g. before forking workers, which then share them.  Returns ``self``."""
        dt = _float_dtype(dtype)
        with self._lock:
            for L in self._levels:
                k = L.kernel(dt)
                if k.T is None:
                    k.T, k.T_irr = L.transport_matrices(L.geometry(L.mesh.V), dt)
        return self

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        del state["_lock"]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._lock = threading.Lock()

    # --- per frame --------------------------------------------------------------------------
    @property
    def n_base_vertices(self) -> int:
        return self.base.nV

    @property
    def n_base_edges(self) -> int:
        return self.base.nE

    def _check(self, omega: np.ndarray, z: np.ndarray, V: np.ndarray | None):
        omega = np.asarray(omega, dtype=np.float64)
        z = np.asarray(z, dtype=np.complex128)
        if omega.shape != (self.base.nE,):
            raise ValueError(f"omega must have shape ({self.base.nE},) (one value per edge), got {omega.shape}")
        if z.shape != (self.base.nV,):
            raise ValueError(f"z must have shape ({self.base.nV},) (one value per vertex), got {z.shape}")
        if not np.isfinite(omega).all():
            raise ValueError(f"omega has NaN or infinite values (first: edge {int(np.flatnonzero(~np.isfinite(omega))[0])})")
        if not np.isfinite(z).all():
            raise ValueError(f"z has NaN or infinite values (first: vertex {int(np.flatnonzero(~np.isfinite(z))[0])})")
        if V is not None:
            V = np.asarray(V, dtype=np.float64)
            if V.shape != (self.base.nV, 3):
                raise ValueError(f"V must have shape ({self.base.nV}, 3), got {V.shape}")
            if not np.isfinite(V).all():
                raise ValueError("V has NaN or infinite coordinates")
        return omega, z, V

    def upsample_z(self, omega: np.ndarray, z: np.ndarray, V: np.ndarray | None = None) -> np.ndarray:
        """Fine ``z (nV',) complex128`` only (positions/normals not computed when ``V`` is None)."""
        omega, z, V = self._check(omega, z, V)
        return self._run(omega, z, V)[0]

    def heights(
        self, omega: np.ndarray, z: np.ndarray, *, scale: float = 1.0, dtype: type | np.dtype = np.float32
    ) -> np.ndarray:
        """``(nV',)`` ``scale * Re z'``, the wrinkle's offset along the fine normals
        (:attr:`normals`; the bake's displacement), computed in ``dtype``.  The default float32
        is about 3x faster than float64 (57 against 174 CPU ms a frame at level 5 on the bunny),
        within 2e-6 of max |z'| of it (measured 4.6e-7, ``tests/solver/test_upsample.py``).  Static base
        mesh only (the rest positions)."""
        omega, z, _ = self._check(omega, z, None)
        scale = float(scale)
        if not np.isfinite(scale):
            raise ValueError(f"scale must be finite, got {scale}")
        dt = _float_dtype(dtype)
        if not self._levels:
            return (scale * z.real).astype(dt)
        with self._lock:
            return self._levels_run(omega, z, None, dt, imag=False, scale=scale)[0]

    def _run(self, omega: np.ndarray, z: np.ndarray, V: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
        """``(z' (nV',) complex128, fine positions or None)`` in float64."""
        if not self._levels:
            return z.copy(), V
        with self._lock:
            zr, zi, X = self._levels_run(omega, z, V, np.dtype(np.float64), imag=True, scale=1.0)
        out = np.empty(zr.size, dtype=np.complex128)
        out.real, out.imag = zr, zi
        return out, X

    def _levels_run(self, omega: np.ndarray, z: np.ndarray, V: np.ndarray | None, dt: np.dtype, imag: bool, scale: float):
        om = omega.astype(dt)
        A, psi = np.abs(z).astype(dt), np.angle(z).astype(dt)
        X = V
        last = len(self._levels) - 1
        pool = _thread_pool(self.threads)
        for lv, L in enumerate(self._levels):
            k = L.kernel(dt)
            if V is None:
                if k.T is None:
                    k.T, k.T_irr = L.transport_matrices(L.geometry(L.mesh.V), dt)
                t, t_irr = _matvec(k.T, om, pool).reshape(6, -1), k.T_irr @ om.astype(np.float64, copy=False)
            else:
                geo = L.geometry(X)
                X = geo.X_next
                t, t_irr = L.chain_transport(geo, om)
            zr, zi = L.step(k, om, A, psi, t, t_irr, imag or lv < last, scale if lv == last else 1.0, pool)
            if lv < last:
                A, psi = _polar(zr, zi)
                om = k.S1 @ om
        return zr, zi, X

    def frame(self, omega: np.ndarray, z: np.ndarray, V: np.ndarray | None = None) -> UpsampledFrame:
        """Upsample one frame (float64).

        Args:
            omega: ``(nE,) float64`` radians per base edge (low -> high, lexicographic edges).
            z: ``(nV,) complex128`` base complex phase (amplitude included).
            V: optional ``(nV, 3)`` base positions of this frame (deforming base mesh); default
                the rest positions given to the constructor.
        """
        omega, z, V = self._check(omega, z, V)
        zf, X = self._run(omega, z, V)
        if V is None:
            return UpsampledFrame(self.positions, self.normals, zf)
        return UpsampledFrame(X, vertex_normals(X, self.faces), zf)

    def iter_frames(
        self,
        omegas: Iterable[np.ndarray],
        zs: Iterable[np.ndarray],
        Vs: Iterable[np.ndarray] | None = None,
        *,
        processes: int = 1,
        chunksize: int = 1,
    ) -> Iterator[UpsampledFrame]:
        """Yield :class:`UpsampledFrame` s one at a time, in input order.

        ``omegas``/``zs`` (and ``Vs`` for a deforming base mesh) are iterables of per-frame arrays
        (e.g. ``(n_frames, nE)`` arrays).  With ``processes > 1`` frames are computed by a
        process pool that inherits this precomputation (fork where available, else it is
        pickled once per worker); results come back in order.  Inside Blender prefer
        ``processes=1`` (forking Blender is not safe).
        """
        Vs_it = iter(Vs) if Vs is not None else None

        def args() -> Iterator[tuple]:
            for om, zz in zip(omegas, zs, strict=True):
                Vf = next(Vs_it) if Vs_it is not None else None
                yield self._check(om, zz, Vf)

        if processes <= 1:
            for om, zz, Vf in args():
                zf, X = self._run(om, zz, Vf)
                yield self._wrap(zf, X, Vf is None)
            return
        if Vs is None:
            self.prepare(np.float64)  # once here, shared by the forked workers (pickled when spawned)
        methods = mp.get_all_start_methods()
        ctx = mp.get_context("fork" if "fork" in methods else "spawn")
        with ctx.Pool(int(processes), initializer=_worker_init, initargs=(self,)) as pool:
            for zf, X, N in pool.imap(_worker_frame, args(), chunksize=max(1, int(chunksize))):
                if X is None:
                    yield UpsampledFrame(self.positions, self.normals, zf)
                else:
                    yield UpsampledFrame(X, N, zf)

    def _wrap(self, zf: np.ndarray, X: np.ndarray | None, static: bool) -> UpsampledFrame:
        if static:
            return UpsampledFrame(self.positions, self.normals, zf)
        return UpsampledFrame(X, vertex_normals(X, self.faces), zf)


_WORKER: Upsampler | None = None


def _worker_init(up: Upsampler) -> None:
    global _WORKER
    _WORKER = up


def _worker_frame(a: tuple) -> tuple:
    om, zz, Vf = a
    zf, X = _WORKER._run(om, zz, Vf)
    if Vf is None:  # static: send back only z, the fine positions/normals are in the parent
        return zf, None, None
    return zf, X, vertex_normals(X, _WORKER.faces)
