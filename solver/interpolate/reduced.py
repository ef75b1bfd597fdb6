"""The energy of one time level as a function of its free vertices (supplement §1.3's energy
with the vertices a local edit freezes held at their values): what every Newton solve of the
fast schedule minimises."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..energy import CWFEnergy, to_complex, to_real
from .problem import InterpolationProblem

__all__ = ["Reduced", "sub_energy", "unit_pairs"]


class Reduced:
    """The energy as a function of the vertices not in ``frozen``; those keep their values in
    the base frames (:meth:`set_base`).

    Vertices with a large local-edit distance weight move by O(1/kappa) in the full problem;
    holding them fixed removes most of a local edit's unknowns.  The energy is evaluated on the
    free vertices and their frozen neighbours only (the edges that touch a free vertex): the
    other terms are constant, ``offset`` adds them back (docs/tuning.md#frozen-vertices).
    """

    def __init__(self, prob: InterpolationProblem, frozen: np.ndarray) -> None:
        mesh = prob.mesh
        self.prob = prob
        self.free_v = np.flatnonzero(~frozen)
        self.frozen = frozen
        free = ~frozen
        e_keep = free[mesh.E[:, 0]] | free[mesh.E[:, 1]]
        v_keep = free.copy()
        v_keep[mesh.E[e_keep].ravel()] = True
        #: ``(nS,)`` the full index of each vertex of the sub-problem (increasing)
        self.sub_v = np.flatnonzero(v_keep)
        self._full = prob.energy()  # for the constant offset
        self.energy = sub_energy(self._full, prob.mesh.E, v_keep, e_keep)
        M, nS = self.energy.M, self.sub_v.size
        # free real indices in the sub-problem's layout
        free_sub = np.flatnonzero(free[self.sub_v])
        base = (np.arange(M) * 2 * nS)[:, None]
        self.idx = np.stack([base + 2 * free_sub[None], base + 2 * free_sub[None] + 1], axis=-1).ravel()
        self.n = self.idx.size
        # the reduced pattern: the sub-problem's entries between free unknowns, in their order
        # (``idx`` is increasing, so renumbering keeps each column's rows sorted)
        pat = self.energy._pattern()
        n_sub = self.energy.n_unknowns
        new_index = np.full(n_sub, -1, dtype=np.int64)
        new_index[self.idx] = np.arange(self.n)
        cols = np.repeat(np.arange(n_sub), np.diff(pat["indptr"]))
        keep = (new_index[cols] >= 0) & (new_index[pat["indices"]] >= 0)
        #: ``(nnz_reduced,)`` the sub-problem's CSC slot of each reduced one
        self.slot = np.flatnonzero(keep)
        self.indices = new_index[pat["indices"][keep]]
        self.indptr = np.concatenate([[0], np.cumsum(np.bincount(new_index[cols[keep]], minlength=self.n))]).astype(np.int64)
        self._X = None  # (M, nV) complex: the base frames
        self._x_sub = None  # their sub-problem part, real layout
        self.offset = 0.0
        self._unit1 = (self._full, self.energy)  # the energies at the problem's own lam_u

    def scale_unit(self, s: float) -> None:
        """Use ``s * lam_u`` as the unit term's weight from now on (``s = 1``: the problem's own).

        The Hessian pattern does not depend on ``lam_u``, so the scaled energies share it."""
        full1, sub1 = self._unit1
        if s == 1.0:
            self._full, self.energy = full1, sub1
        else:
            self._full = replace(full1, lam_u=full1.lam_u * s, _cache=full1._cache)
            self.energy = self._full if sub1 is full1 else replace(sub1, lam_u=sub1.lam_u * s, _cache=sub1._cache)
        if self._X is not None:
            self.offset = self._offset(self._full, self.energy)

    def set_base(self, X: np.ndarray) -> np.ndarray:
        """Hold the frozen vertices at their values in ``X (M, nV)``; returns the free unknowns
        ``y (n,)`` of ``X``."""
        self._X = np.array(X, dtype=complex)
        self._x_sub = to_real(self._X[:, self.sub_v])
        self.offset = self._offset(self._full, self.energy)
        self._offset1 = self.offset if self._unit1[1] is self.energy else self._offset(*self._unit1)
        return self._x_sub[self.idx].copy()

    def _offset(self, full: CWFEnergy, sub: CWFEnergy) -> float:
        """The terms of ``full`` at the base frames that ``sub`` (on the free vertices and their
        neighbours) leaves out: constant while only free vertices move."""
        return full.value(self._X) - sub.value(self._X[:, self.sub_v])

    def full_X(self, y: np.ndarray) -> np.ndarray:
        """``(M, nV)`` complex frames with the free unknowns ``y``."""
        X = self._X.copy()
        X[:, self.sub_v] = to_complex(self.expand(y), self.sub_v.size)
        return X

    def within_frame(self) -> np.ndarray:
        """``(nnz,) bool`` the pattern's entries that couple unknowns of one frame."""
        return self._couples(self.idx // (2 * self.sub_v.size))

    def same_vertex(self) -> np.ndarray:
        """``(nnz,) bool`` the pattern's entries that couple unknowns of one vertex (its 2x2
        blocks in every frame and the kinetic coupling between frames)."""
        return self._couples((self.idx % (2 * self.sub_v.size)) // 2)

    def _couples(self, label: np.ndarray) -> np.ndarray:
        """``(nnz,) bool`` the pattern's entries whose row and column unknowns share ``label (n,)``."""
        cols = np.repeat(np.arange(self.n), np.diff(self.indptr))
        return label[cols] == label[self.indices]

    def expand(self, y: np.ndarray) -> np.ndarray:
        """The sub-problem's real unknowns with the free ones ``y``."""
        x = self._x_sub.copy()
        x[self.idx] = y
        return x

    def fun(self, y: np.ndarray) -> tuple[float, np.ndarray]:
        f, g = self.energy.value_and_gradient(self.expand(y))
        return f + self.offset, g[self.idx]

    def value(self, y: np.ndarray) -> float:
        return self.energy.value(to_complex(self.expand(y), self.sub_v.size)) + self.offset

    def own_value(self, y: np.ndarray) -> float:
        """The energy at ``y`` with the problem's own unit weight (whatever ``scale_unit`` set)."""
        return self._unit1[1].value(to_complex(self.expand(y), self.sub_v.size)) + self._offset1

    def hess_data(self, y: np.ndarray, project: bool) -> np.ndarray:
        X = to_complex(self.expand(y), self.sub_v.size)
        return self.energy.hessian_data(X, project)[self.slot]


def sub_energy(full: CWFEnergy, E: np.ndarray, v_keep: np.ndarray, e_keep: np.ndarray) -> CWFEnergy:
    """``full`` (on the edges ``E``) restricted to the vertices ``v_keep`` and the edges ``e_keep``
    (both ``bool``)."""
    if v_keep.all() and e_keep.all():
        return full
    renum = np.cumsum(v_keep) - 1
    return CWFEnergy(
        renum[E[e_keep]],
        full.omega[:, e_keep],
        np.asarray(full.kappa)[..., v_keep],
        np.asarray(full.vert_area)[..., v_keep],
        np.asarray(full.edge_area)[..., e_keep],
        full.x0[v_keep],
        full.x1[v_keep],
        full.dt,
        full.lam_u,
        full.lam_c,
    )



def unit_pairs(y: np.ndarray) -> np.ndarray:
    """Real unknowns ``(2k,)`` (pairs re, im) scaled to unit modulus per pair (0 -> phase 1)."""
    p = y.reshape(-1, 2)
    mag = np.hypot(p[:, 0], p[:, 1])
    out = np.where(mag[:, None] > 0, p / np.where(mag > 0, mag, 1.0)[:, None], np.array([1.0, 0.0]))
    return out.ravel()

