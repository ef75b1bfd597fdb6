"""CWF upsampling and the wrinkled surface (supplement §2-3).

One level maps (mesh, omega, z) to (mesh', omega', z'):

- positions by Loop, ``x' = S0 x`` (supplement §2); the 1-form by ``omega' = S1 omega`` (supplement §2);
- z by sample-and-transport (supplement §3): each fine vertex t is the mean of K samples P_k in coarse
  faces, ``z'_t = (1/K) sum_k z_f(P_k) exp(i gbar . (P - P_k))`` with the corner-wise phase
  extension ``z_f(P) = sum_c b_c z_c exp(i (b_{c+1} w(c->c+1) + b_{c+2} w(c->c+2)))`` and the
  sample-averaged cotangent vector ``gbar = (1/K) sum_k sum_c b_{k,c} u_{f_k,c}``.

:class:`Upsampler` does all topology work once (fine faces, S0, S1, the sample layout) and, for a
static base mesh, all geometry too (fine positions and normals, the per-corner Gram-inverse
coefficients that make the corner vectors linear in omega, the offsets P - P_k).  A frame is then
a handful of gathers, one sparse product per level for gbar, one cos/sin over the sample terms and
a segmented sum; ``omega_{l+1} = S1 omega_l`` is skipped at the last level (not needed for z).
A deforming base mesh passes ``V`` per frame: positions are pushed through S0 and the geometry
dependent arrays are recomputed for that frame (still vectorised).

The fine topology (vertex order supplement §2, 4 children per face, lexicographic edges at every level) is
deterministic and the same for every frame.
"""

from __future__ import annotations

import multiprocessing as mp
import threading
from collections.abc import Iterable, Iterator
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
# on the bunny measured a peak RSS of 937 MB at level 5 (512K fine vertices, ~1830 B each,
# interpreter and libraries included) and 287 MB at level 4; rounded up.
BYTES_PER_FINE_VERTEX = 2048
BASE_BYTES = 128 * 1024**2
_CHUNK = 4096  # faces per block in the per-frame loop (temporaries of ~0.6 MB stay in cache)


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


class _Level:
    """Precomputed data of one subdivision step (coarse mesh ``mesh`` -> next level).

    The supplement §3 samples are split in two groups:

    - *regular*, laid out per coarse face as 6 slots: slot k < 3 is the vertex sample of corner k
      (an interior vertex; weight 0 when that vertex is on the boundary), slot 3 + k the edge
      sample of the edge opposite corner k (every face holds exactly one per edge).  Arrays over
      these are ``(3, nF, 6)`` = (corner of the face, face, slot), so a frame needs no gathers of
      sample size and the corner sum is three contiguous slab operations;
    - *irregular*: the boundary-vertex samples (few), kept as a flat list.
    """

    def __init__(self, mesh: TriMesh, boundary: str, need_S1: bool) -> None:
        self.mesh = mesh
        nV, nE, nF = mesh.nV, mesh.nE, mesh.nF
        F, FE = mesh.F, mesh.FE
        rings = vertex_rings(mesh)
        self.S0 = loop_S0(mesh, boundary)
        self.S1 = loop_S1(mesh, boundary, rings) if need_S1 else None
        self.faces_fine = fine_faces(mesh)
        smp = z_samples(mesh, boundary, rings)
        fs, b, tg = smp["face"], smp["bary"], smp["target"]
        K = smp["count"][tg].astype(np.float64)
        bw = b / K[:, None]
        self.n_new = nV + nE
        # gbar_t = sum_{k in t} sum_c (b_{k,c} / K) u_{f_k, c}: one (nNew, 3 nF) sparse product.
        self.Gavg = sp.csr_matrix(
            (bw.ravel(), (np.repeat(tg, 3), (3 * fs[:, None] + np.arange(3)).ravel())),
            shape=(self.n_new, 3 * nF),
        )
        # Regular slots.
        is_v = tg < nV
        irr = is_v & mesh.boundary_vertices[np.minimum(tg, nV - 1)]
        reg = ~irr
        slot = np.empty(fs.size, dtype=np.int64)
        fv = F[fs]
        vpos = is_v & reg
        slot[vpos] = np.argmax(fv[vpos] == tg[vpos, None], axis=1)
        ep = ~is_v
        slot[ep] = 3 + np.argmax(FE[fs[ep]] == (tg[ep] - nV)[:, None], axis=1)
        r_f, r_s = fs[reg], slot[reg]
        if np.unique(r_f * 6 + r_s).size != r_f.size:
            raise ValueError("internal error: two regular samples share a face slot")
        self.reg_target = np.empty((nF, 6), dtype=np.int64)
        self.reg_target[:, :3] = F  # unused vertex slots (boundary corners) add 0 to their vertex
        self.reg_target[:, 3:] = nV + FE
        self.reg_target[r_f, r_s] = tg[reg]
        reg_b = np.zeros((3, nF, 6))
        reg_b[:, r_f, r_s] = b[reg].T
        reg_K = np.ones((nF, 6))
        reg_K[r_f, r_s] = K[reg]
        self.reg_b = reg_b
        self.reg_bw = reg_b / reg_K
        self.reg_B1 = reg_b[[1, 2, 0]]  # b_{c+1}: weight of w(c -> c+1)
        self.reg_B2 = reg_b[[2, 0, 1]]  # b_{c+2}: weight of w(c -> c+2)
        self.reg_tflat = self.reg_target.ravel()
        # Irregular samples (boundary vertices).
        self.irr_face = fs[irr]
        self.irr_target = tg[irr]
        self.irr_b = b[irr]
        self.irr_bw = bw[irr]
        self.irr_Fv = fv[irr]
        idt = np.int32 if 3 * self.n_new < 2**31 else np.int64
        self._td_indices = (3 * self.reg_target[..., None] + np.arange(3)).ravel().astype(idt)
        self._td_indptr = np.arange(0, 18 * nF + 1, 3, dtype=idt if 18 * nF < 2**31 else np.int64)
        self._td_shape = (6 * nF, 3 * self.n_new)
        self._buf: dict[str, np.ndarray] = {}

    def geometry(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Position-dependent arrays for coarse positions ``X (nV, 3)``.

        Returns ``(Aco, Bco, TD, D_irr, X_next)``: ``u_{f,c} = w(c->c+1) Aco[f,c] +
        w(c->c+2) Bco[f,c]`` (``(nF, 3, 3)`` each: supplement eq. 52's Gram inverse folded with
        the edge vectors, so corner vectors are linear in omega); ``D = P - P_k`` of the regular
        samples as a sparse ``(6 nF, 3 nNew)`` matrix ``TD`` (so ``TD @ gbar.ravel()`` is the
        transport phase of every regular sample) and of the irregular ones as ``(nI, 3)``; and
        the fine positions ``S0 X``.
        """
        F = self.mesh.F
        x = X[F]
        e1 = np.roll(x, -1, axis=1) - x
        e2 = np.roll(x, -2, axis=1) - x
        g11 = np.einsum("fcd,fcd->fc", e1, e1)
        g12 = np.einsum("fcd,fcd->fc", e1, e2)
        g22 = np.einsum("fcd,fcd->fc", e2, e2)
        det = g11 * g22 - g12 * g12  # = |e1 x e2|^2, the same at the three corners
        bad = ~(det[:, 0] > 1e-30 * g11[:, 0] * g22[:, 0])
        if bad.any():
            f = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"{int(bad.sum())} degenerate (zero-area) faces in the given positions "
                f"(first: face {f} of a mesh with {F.shape[0]} faces)"
            )
        det = det[..., None]
        Aco = (g22[..., None] * e1 - g12[..., None] * e2) / det
        Bco = (g11[..., None] * e2 - g12[..., None] * e1) / det
        X_next = self.S0 @ X
        Pk = np.einsum("cfs,fcd->fsd", self.reg_b, x)
        D_reg = X_next[self.reg_target] - Pk
        D_irr = X_next[self.irr_target] - np.einsum("sc,scd->sd", self.irr_b, X[self.irr_Fv])
        # t = gbar . D as one sparse product: row (f, s) holds D_reg[f, s] at gbar[target] x/y/z.
        TD = sp.csr_matrix((D_reg.ravel(), self._td_indices, self._td_indptr), shape=self._td_shape)
        return Aco, Bco, TD, D_irr, X_next

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_buf"] = {}  # work arrays are rebuilt on first use (smaller pickles for workers)
        return state

    def _buffer(self, name: str, shape: tuple[int, ...]) -> np.ndarray:
        # Persistent work arrays: first-touch page faults of fresh 10-100 MB temporaries cost
        # more than the arithmetic at level 5.
        buf = self._buf.get(name)
        if buf is None:
            buf = self._buf[name] = np.empty(shape)
        return buf

    def upsample_z(
        self,
        omega: np.ndarray,
        z: np.ndarray,
        Aco: np.ndarray,
        Bco: np.ndarray,
        TD: sp.csr_matrix,
        D_irr: np.ndarray,
    ) -> np.ndarray:
        """supplement §3 for one level: ``(nV + nE,) complex128`` fine z from coarse ``omega``, ``z``."""
        mesh = self.mesh
        nF = mesh.nF
        # Same as mesh.corner_edge_omega (tested against it), without np.roll's overhead.
        w = omega[mesh.FE] * mesh.FE_sign  # CCW value of the edge opposite each corner
        oij = w[:, [2, 0, 1]]  # w(c -> c+1): the edge opposite c+2
        oik = -w[:, [1, 2, 0]]  # w(c -> c+2): minus the CCW edge opposite c+1
        u = oij[..., None] * Aco + oik[..., None] * Bco  # corner vectors (nF, 3, 3)
        gbar = self.Gavg @ u.reshape(-1, 3)  # (nNew, 3) sample-averaged cotangent vectors
        t = (TD @ gbar.ravel()).reshape(nF, 6)  # transport phases gbar . (P - P_k)
        zc = z[mesh.F]  # (nF, 3)
        re = np.empty((nF, 6))
        im = np.empty((nF, 6))
        # Blocks of faces keep every temporary in cache (a plain whole-array version is
        # memory-bound at level 5 and about 25% slower).
        ch = min(_CHUNK, nF)
        th_b, c_b, p_b, q_b, x_b = (self._buffer(k, (3, ch, 6)) for k in ("th", "cos", "p", "q", "x"))
        B1, B2, BW = self.reg_B1, self.reg_B2, self.reg_bw
        for a in range(0, nF, ch):
            b = min(a + ch, nF)
            n = b - a
            T, C, P, Q, X = th_b[:, :n], c_b[:, :n], p_b[:, :n], q_b[:, :n], x_b[:, :n]
            np.multiply(B1[:, a:b], oij[a:b].T[:, :, None], out=T)
            np.multiply(B2[:, a:b], oik[a:b].T[:, :, None], out=X)
            T += X
            T += t[None, a:b]
            np.cos(T, out=C)
            S = np.sin(T, out=T)
            zz = zc[a:b].T
            np.multiply(BW[:, a:b], zz.real[:, :, None], out=P)  # b_c / K * Re z_c
            np.multiply(BW[:, a:b], zz.imag[:, :, None], out=Q)
            r = re[a:b]
            i = im[a:b]
            np.sum(np.multiply(P, C, out=X), axis=0, out=r)
            r -= np.multiply(Q, S, out=X).sum(axis=0)
            np.sum(np.multiply(P, S, out=X), axis=0, out=i)
            i += np.multiply(Q, C, out=X).sum(axis=0)
        nn = self.n_new
        zr_new = np.bincount(self.reg_tflat, weights=re.ravel(), minlength=nn)
        zi_new = np.bincount(self.reg_tflat, weights=im.ravel(), minlength=nn)
        if self.irr_target.size:
            fi = self.irr_face
            th = self.irr_b[:, [1, 2, 0]] * oij[fi] + self.irr_b[:, [2, 0, 1]] * oik[fi]
            th += np.einsum("sd,sd->s", gbar[self.irr_target], D_irr)[:, None]
            val = (self.irr_bw * z[self.irr_Fv] * np.exp(1j * th)).sum(axis=1)
            zr_new += np.bincount(self.irr_target, weights=val.real, minlength=nn)
            zi_new += np.bincount(self.irr_target, weights=val.imag, minlength=nn)
        return zr_new + 1j * zi_new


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
    ) -> None:
        levels = _as_int_levels(levels)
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
        self._geom: list[tuple[np.ndarray, ...]] = []
        mesh = self.base
        X = mesh.V
        faces = mesh.F
        for lv in range(levels):
            L = _Level(mesh, boundary, need_S1=lv < levels - 1)
            *geo, X = L.geometry(mesh.V)
            self._levels.append(L)
            self._geom.append(tuple(geo))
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

    def _run(self, omega: np.ndarray, z: np.ndarray, V: np.ndarray | None):
        with self._lock:
            return self._run_unlocked(omega, z, V)

    def _run_unlocked(self, omega: np.ndarray, z: np.ndarray, V: np.ndarray | None):
        X = V
        for lv, L in enumerate(self._levels):
            if V is None:
                geo = self._geom[lv]
            else:
                *geo, X = L.geometry(X)
            z = L.upsample_z(omega, z, *geo)
            if L.S1 is not None:
                omega = L.S1 @ omega
        return z, X

    def frame(self, omega: np.ndarray, z: np.ndarray, V: np.ndarray | None = None) -> UpsampledFrame:
        """Upsample one frame.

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
