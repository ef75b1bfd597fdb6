"""Wrinkle keyframes from the compression of a deformed surface (cloth, skinning, shape keys).

Real cloth wrinkles where it is compressed, with crests across the direction of compression.
Given the rest shape ``X`` and the deformed shape ``x`` of one triangle mesh (same faces), per face:

- **Deformation gradient.**  Each face gets its own orthonormal 2D frame on the rest and on the
  deformed triangle (first axis along its first edge, second axis ``n x a1``); with the edge
  matrices ``D_m`` (rest) and ``D_s`` (deformed) in those frames, ``G = D_s D_m^-1`` (2 x 2) maps
  rest tangent vectors to deformed ones.  Both ``D`` are upper triangular with a positive
  diagonal, so ``det G > 0``: a triangle folded over in 3D carries its own normal and is no
  inverted element.
- **Principal stretches** ``s1 >= s2 > 0`` are the singular values of ``G``, the square roots
  of the eigenvalues of the right Cauchy-Green tensor ``C = G^T G`` (the polar decomposition's
  stretch): the material fibre along ``C``'s smallest eigenvector ``v`` is shortened most, to
  ``s2`` times its rest length, and lies along ``G v`` on the deformed surface.  On a mesh of
  quads (n-gons) ``C`` is averaged over each face's triangles (:func:`compression_field`'s
  ``groups``).  The face's **compression** is ``c = 1 - s2`` (the share of its rest length that
  fibre lost; 0 where nothing shortens, negative where the face is stretched in every direction).
- **Wave vector** along ``G v`` (deformed space): the crests run across the compression.
  Pulled back to the rest as a covector (``G^T k``, what ``solver.deforming`` does with keyframe
  1-forms) it lies along ``v``: the crests are the same material lines on either surface.
- **Amplitude** ``a_f = amplitude * clip(gain * (c_f - threshold), 0, 1)``: zero where the face
  is stretched, unchanged or compressed less than ``threshold``, the full amplitude from
  ``threshold + 1/gain`` on (the tension-map convention of a threshold and a gain); per vertex the
  area-weighted mean of its faces'.

The compression direction is a line field (``v`` has no sign) and is noisy from face to face on
a simulated cloth.  It is smoothed as a line field with the same connection-Laplacian
machinery as the picked directions (``solver.design``): a tangent line at angle ``phi`` in a
vertex frame is the complex number ``y = exp(2 i phi)`` (doubling the angle removes the sign), the
Levi-Civita transport along an edge multiplies it by ``exp(2 i rho_e)``
(``design.transport_angles``), and

    E(y) = sum_e 1/2 w_e |y_i exp(2 i rho_e) - y_j|^2 + mu sum_v m_v |y_v - t_v|^2 + eps mu sum_v A_v |y_v|^2

is minimised (one sparse Hermitian solve): ``w_e`` the positive cotan weights of
``design.smooth_direction_field``, ``t_v`` the faces' doubled directions averaged at the vertex
with the weights ``A_f r_f`` (area times amplitude response), ``m_v = sum_f A_f r_f / 3`` their
total, ``mu = 1 / length^2`` with the smoothing ``length`` (a share of the wavelength), and a
tiny ``eps`` term that makes the form definite
on pieces of the mesh without compression (the field is zero there; so is the amplitude).  Away
from the compressed faces the field is the smooth (harmonic) extension of theirs, so the 1-form
a keyframe carries there, which the interpolation blends in time where a later keyframe has
wrinkles, turns smoothly too.  The default length, 0.05 wavelengths (``pipeline.settings``
``compression_smoothing``), was measured on Blender cloth (a falling sheet, three bending
sleeves; ``docs/performance.md``, Compression keyframes): the field must follow the compression closely for the crests
to run across it face by face, and longer lengths (0.5 wavelengths) lost up to a third of the
faces on the sleeves while the analytic noise test below still gains a factor four at 0.05.
The vertex lines ``exp(i arg(y) / 2)`` are then oriented (:func:`orient_line_field`: signs
propagated along a spanning tree of the best-aligned edges, or synchronised with the keyframe
before in time; the half angle alone flips sign wherever ``arg y`` crosses its branch cut, the
per-edge alignment of the next step cannot repair a face whose three vertices disagree, and two
keyframes of opposite signs would be interpolated through a half turn) and give the edge 1-form by
``design.edge_omega_from_line_field`` (the sign aligned per edge, as for curvature
directions) and the phase by the Knöppel eigenproblem on the amplitude's support
(``knoppel.round_phase_global``: vertices of zero amplitude drop out, so the phase outside the
compressed region does not matter); a half-turn singularity of the line field becomes a phase
singularity there.

Nothing here imports bpy; every step is vectorised over faces, corners and vertices.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from .design import edge_omega_from_line_field, transport_angles
from .keyframe import Keyframe
from .knoppel import knoppel_hermitian, real_form, round_phase_global
from .linsolve import SPDSolver
from .mesh import TriMesh

__all__ = [
    "Compression",
    "CompressionKeyframe",
    "DegenerateFaceError",
    "NotCompressedError",
    "MIN_AREA_RATIO",
    "compression_field",
    "compression_keyframe",
    "compression_response",
    "deformation_gradients",
    "face_wave_vectors",
    "orient_line_field",
    "vertex_wave_vectors",
    "smooth_line_field",
    "vertex_mean",
]

#: a face whose area is below this share of the median face area is degenerate (the rule of
#: ``pipeline.mesh_checks``): its deformation gradient would be meaningless
MIN_AREA_RATIO = 1e-6
#: relative weight of the term that keeps the line-field form definite on uncompressed pieces
_EPS = 1e-6


class DegenerateFaceError(ValueError):
    """A rest or deformed triangle has (near) zero area: ``face`` the smallest one's index, ``area``
    its area, ``count`` how many there are, ``which`` ``"rest"`` or ``"deformed"``."""

    def __init__(self, message: str, face: int, which: str, area: float = 0.0, count: int = 1) -> None:
        super().__init__(message)
        self.face, self.which, self.area, self.count = int(face), which, float(area), int(count)


class NotCompressedError(ValueError):
    """No face is compressed by more than the threshold: there are no wrinkles to make.
    ``largest`` is the largest compression found (a share of the rest length; < 0: stretched)."""

    def __init__(self, message: str, largest: float) -> None:
        super().__init__(message)
        self.largest = float(largest)


def _face_frames(V: np.ndarray, F: np.ndarray, which: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-face edge matrix ``D (nF, 2, 2)`` in the face's own frame ``(a1, a2)`` (each ``(nF, 3)``).

    ``D = [[e1.a1, e2.a1], [0, e2.a2]]`` with ``e1 = x1 - x0``, ``e2 = x2 - x0``, ``a1 = e1/|e1|``,
    ``a2 = n x a1``.  Raises :class:`DegenerateFaceError` for a face of area below
    :data:`MIN_AREA_RATIO` times the median (``which`` names the shape in the message)."""
    x = V[F]
    e1, e2 = x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]
    nrm = np.cross(e1, e2)
    dbl = np.linalg.norm(nrm, axis=1)
    med = float(np.median(dbl))
    bad = np.flatnonzero(~(dbl > MIN_AREA_RATIO * med) | ~np.isfinite(dbl))
    if bad.size or not med > 0:
        f = int(bad[np.argmin(dbl[bad])]) if bad.size else 0
        raise DegenerateFaceError(
            f"{bad.size} {which} faces are degenerate (area below {MIN_AREA_RATIO:g} x the median "
            f"{0.5 * med:.3g}; smallest: face {f}, area {0.5 * dbl[f]:.3g})", f, which, 0.5 * dbl[f], max(bad.size, 1))
    l1 = np.linalg.norm(e1, axis=1)
    a1 = e1 / l1[:, None]
    a2 = np.cross(nrm / dbl[:, None], a1)
    D = np.zeros((F.shape[0], 2, 2))
    D[:, 0, 0] = l1
    D[:, 0, 1] = np.einsum("fd,fd->f", e2, a1)
    D[:, 1, 1] = np.einsum("fd,fd->f", e2, a2)
    return D, a1, a2


def deformation_gradients(rest: np.ndarray, V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """In-plane deformation gradients ``G (nF, 2, 2)`` from ``rest (nV, 3)`` to ``V (nV, 3)``.

    ``G`` maps the rest face frame's coordinates to the deformed face frame's, whose axes
    ``a1, a2 (nF, 3)`` (deformed space, unit) are returned with it.  Raises
    :class:`DegenerateFaceError` naming the first degenerate rest (or deformed) face.
    """
    G, _, (a1, a2) = _gradients(rest, V, F)
    return G, a1, a2


def _gradients(rest: np.ndarray, V: np.ndarray, F: np.ndarray):
    """``G``, the rest frames ``(r1, r2)`` and the deformed frames ``(a1, a2)`` (each ``(nF, 3)``)."""
    rest = np.asarray(rest, dtype=np.float64)
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    if rest.shape != V.shape:
        raise ValueError(f"rest positions have shape {rest.shape}, the deformed ones {V.shape}: the same vertices are needed")
    Dm, r1, r2 = _face_frames(rest, F, "rest")
    Ds, a1, a2 = _face_frames(V, F, "deformed")
    # Dm is upper triangular [[p, q], [0, r]]: its inverse in closed form
    p, q, r = Dm[:, 0, 0], Dm[:, 0, 1], Dm[:, 1, 1]
    inv = np.zeros_like(Dm)
    inv[:, 0, 0], inv[:, 0, 1], inv[:, 1, 1] = 1.0 / p, -q / (p * r), 1.0 / r
    return Ds @ inv, (r1, r2), (a1, a2)


@dataclass(frozen=True)
class Compression:
    """Principal stretches of every face: ``stretch (nF, 2)`` largest first, ``direction (nF, 3)``
    the unit deformed-space direction of the smallest stretch (a line: its sign is arbitrary)."""

    stretch: np.ndarray
    direction: np.ndarray

    @property
    def compression(self) -> np.ndarray:
        """``(nF,)`` ``1 - s2``: > 0 compressed, < 0 stretched in every direction."""
        return 1.0 - self.stretch[:, 1]


def compression_field(rest: np.ndarray, V: np.ndarray, F: np.ndarray, groups: np.ndarray | None = None) -> Compression:
    """:class:`Compression` of the deformation ``rest (nV, 3) -> V (nV, 3)`` of faces ``F (nF, 3)``.

    The principal stretches are the square roots of the eigenvalues of the right Cauchy-Green
    tensor ``C = G^T G`` (rest space; the squared singular values of
    :func:`deformation_gradients`' ``G``); the most compressed material fibre is its smallest
    eigenvector ``v``, which lies along ``G v`` on the deformed face.  ``groups (nF,) int``: the
    mesh face (quad, n-gon) each triangle belongs to: ``C`` is averaged over each group (as a
    3 x 3 rest-space tensor, weighted by rest area) and seen in each triangle's rest plane, so a
    quad has one compression (a cloth solver's springs run along a quad's edges and both
    diagonals), not two triangles whose piecewise-linear strains differ where the quad is not
    deformed affinely (on an analytic bent tube: 5.4 deg median error per triangle, 1.1 per
    quad).  Averaging in rest space, not deformed: a folded quad's triangles lie in different
    deformed planes, and their embedded tensors would not add up.
    """
    G, (r1, r2), (a1, a2) = _gradients(rest, V, F)
    C = np.transpose(G, (0, 2, 1)) @ G
    if groups is not None:
        g = np.asarray(groups, dtype=np.int64)
        if g.shape != (F.shape[0],):
            raise ValueError(f"groups must have one entry per face ({F.shape[0]}), got shape {g.shape}")
        R = np.stack([r1, r2], axis=2)  # (nF, 3, 2): the rest face frames
        x = np.asarray(rest, dtype=np.float64)[F]
        w = 0.5 * np.linalg.norm(np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]), axis=1)
        nG = int(g.max()) + 1
        Cw = (w[:, None, None] * (R @ C @ np.transpose(R, (0, 2, 1)))).reshape(-1, 9)
        C3 = np.stack([np.bincount(g, weights=Cw[:, k], minlength=nG) for k in range(9)], axis=1).reshape(nG, 3, 3)
        C3 /= np.maximum(np.bincount(g, weights=w, minlength=nG), 1e-300)[:, None, None]
        C = np.transpose(R, (0, 2, 1)) @ C3[g] @ R  # the group's tensor in each triangle's rest plane
    # the symmetric 2 x 2 eigenproblem in closed form (numpy's batched eigh: 3x slower here)
    a, b, c = C[:, 0, 0], 0.5 * (C[:, 0, 1] + C[:, 1, 0]), C[:, 1, 1]
    mid, rad = 0.5 * (a + c), np.hypot(0.5 * (a - c), b)
    s = np.sqrt(np.maximum(np.stack([mid + rad, mid - rad], axis=1), 0.0))
    th = 0.5 * np.arctan2(2.0 * b, a - c)  # the largest eigenvalue's eigenvector is at th
    v = np.stack([-np.sin(th), np.cos(th)], axis=1)  # the smallest's
    u = np.einsum("fij,fj->fi", G, v)  # the fibre on the deformed face (its frame's coordinates)
    d = u[:, 0, None] * a1 + u[:, 1, None] * a2
    return Compression(stretch=s, direction=d / np.linalg.norm(d, axis=1, keepdims=True))


def compression_response(compression: np.ndarray, threshold: float, gain: float) -> np.ndarray:
    """``clip(gain * (compression - threshold), 0, 1)``: the share of the amplitude per face."""
    if not (np.isfinite(threshold) and 0.0 <= threshold < 1.0):
        raise ValueError(f"compression threshold must be in [0, 1), got {threshold!r}")
    if not (np.isfinite(gain) and gain > 0.0):
        raise ValueError(f"compression gain must be > 0, got {gain!r}")
    return np.clip(gain * (np.asarray(compression, dtype=np.float64) - threshold), 0.0, 1.0)


#: the last few ``SPDSolver`` by sparsity pattern: the keyframes of one mesh share their systems'
#: patterns, so each keyframe after the first reuses the symbolic analysis
_SOLVERS: dict[bytes, SPDSolver] = {}


def _spd_solve(A: sp.spmatrix, b: np.ndarray) -> np.ndarray:
    """``A^-1 b`` for a sparse symmetric positive-definite ``A`` (``linsolve.SPDSolver``: CHOLMOD when
    cvxopt is there; scipy's ``spsolve`` took 5.8 s on a 10,000-vertex smoothing system, CHOLMOD a
    few ms)."""
    import hashlib

    L = sp.tril(A).tocsc()
    L.sum_duplicates()
    L.sort_indices()
    key = hashlib.sha1(np.r_[L.shape[0], L.indptr, L.indices].astype(np.int64).tobytes()).digest()
    solver = _SOLVERS.get(key)
    if solver is None:
        solver = SPDSolver(L.indptr, L.indices, L.shape[0])
        if len(_SOLVERS) >= 4:
            _SOLVERS.pop(next(iter(_SOLVERS)))
        _SOLVERS[key] = solver
    solver.factor(L.data)
    return solver.solve(b)


def vertex_mean(mesh: TriMesh, per_face: np.ndarray) -> np.ndarray:
    """``(nV,)`` area-weighted mean of ``per_face (nF,)`` over each vertex's faces."""
    w = np.repeat(mesh.face_area, 3)
    num = np.bincount(mesh.F.ravel(), weights=w * np.repeat(per_face, 3), minlength=mesh.nV)
    den = np.bincount(mesh.F.ravel(), weights=w, minlength=mesh.nV)
    return num / np.maximum(den, 1e-300)


def smooth_line_field(mesh: TriMesh, face_dir: np.ndarray, face_weight: np.ndarray, length: float) -> np.ndarray:
    """Smooth unit tangent line field ``(nV, 3)`` (sign arbitrary) fitted to per-face lines.

    ``face_dir (nF, 3)``: unit lines in the faces' planes; ``face_weight (nF,) >= 0``: their
    weights (area units, e.g. area x amplitude response); ``length``: smoothing length (mesh
    units).  See the module doc for the energy.  Vertices of a piece without weight get zero.
    """
    if not (np.isfinite(length) and length > 0):
        raise ValueError(f"smoothing length must be > 0, got {length!r}")
    w_f = np.asarray(face_weight, dtype=np.float64)
    b1, b2, _, rho = transport_angles(mesh)
    corner = mesh.F.ravel()
    u = np.repeat(np.asarray(face_dir, dtype=np.float64), 3, axis=0)
    c = np.einsum("kd,kd->k", u, b1[corner]) + 1j * np.einsum("kd,kd->k", u, b2[corner])
    r = np.abs(c)
    c2 = np.divide(c * c, r * r, out=np.zeros_like(c), where=r > 1e-12)  # the doubled angle
    wc = np.repeat(w_f, 3)
    num = np.bincount(corner, weights=wc * c2.real, minlength=mesh.nV) \
        + 1j * np.bincount(corner, weights=wc * c2.imag, minlength=mesh.nV)
    tot = np.bincount(corner, weights=wc, minlength=mesh.nV)
    target = np.divide(num, tot, out=np.zeros_like(num), where=tot > 0)
    mu = 1.0 / (length * length)
    cot = mesh.cotan_weights
    w_e = np.maximum(cot, 1e-3 * np.abs(cot).mean())  # positive: the form stays definite
    H = knoppel_hermitian(mesh, 2.0 * rho, None, weights=w_e)
    m = tot / 3.0
    rhs = mu * m * target
    x = _spd_solve(real_form(H + sp.diags(mu * m + _EPS * mu * mesh.vertex_area)), np.c_[rhs.real, rhs.imag].ravel())
    y = x[0::2] + 1j * x[1::2]
    mag = np.abs(y)
    half = np.angle(y) / 2.0
    keep = (mag > 1e-9 * max(float(mag.max(initial=0.0)), 1e-300))[:, None]
    return np.where(keep, np.cos(half)[:, None] * b1 + np.sin(half)[:, None] * b2, 0.0)


def orient_line_field(mesh: TriMesh, d: np.ndarray, reference: np.ndarray | None = None) -> np.ndarray:
    """``d (nV, 3)`` with signs flipped so neighbouring vertices agree wherever the field allows.

    Without ``reference`` the signs are propagated from a root per connected piece along the
    minimum spanning tree of the edge weights ``1 - |d_i . d_j|`` (the best-aligned edges first,
    so the tree avoids the field's singularities); a vertex's sign is the product of the relative
    signs on its tree path, computed by pointer jumping (``log2(depth)`` vectorised rounds).

    With ``reference (nV, 3)`` (the wave vectors of the keyframe before, on this surface) the
    signs also agree with it wherever it is clear: a wave vector that flips sign between two
    keyframes would be turned through 180 degrees by the interpolation, crossing the compression at
    the pair's middle.  That is a sign synchronisation, relaxed to one sparse solve:
    ``(L_s + C) s = C p`` with ``L_s`` the signed graph Laplacian of the weights ``w_e (d_i . d_j)``
    (``w_e`` the positive cotan weights), ``p_v = sign(d_v . r_v)`` and ``C`` its confidence
    ``|d_v . r_v| |r_v| / max |r|``; the signs are those of ``s``.
    """
    if reference is not None:
        return _orient_to(mesh, d, np.asarray(reference, dtype=np.float64))
    E = mesh.E
    dot = np.einsum("ed,ed->e", d[E[:, 0]], d[E[:, 1]])
    w = 1.0 - np.abs(dot) + 1e-9  # > 0: the spanning tree ignores zero weights
    T = csgraph.minimum_spanning_tree(sp.coo_matrix((w, (E[:, 0], E[:, 1])), shape=(mesh.nV, mesh.nV)).tocsr())
    T = (T + T.T).tocsr()
    ncomp, label = csgraph.connected_components(T, directed=False)
    parent = np.arange(mesh.nV)
    roots = np.unique(label, return_index=True)[1]
    for r in roots:  # one breadth-first pass per connected piece of the mesh (not per vertex)
        order, pred = csgraph.breadth_first_order(T, int(r), directed=False, return_predecessors=True)
        parent[order[1:]] = pred[order[1:]]
    rel = np.where(np.einsum("vd,vd->v", d, d[parent]) < 0, -1.0, 1.0)
    while True:  # rel[v]: the sign product from v up to (not including) parent[v]
        up = parent[parent]
        if np.array_equal(up, parent):
            break
        rel = rel * rel[parent]
        parent = up
    return d * (rel * rel[parent])[:, None]


def _orient_to(mesh: TriMesh, d: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """:func:`orient_line_field` against a reference field (see there)."""
    i, j = mesh.E[:, 0], mesh.E[:, 1]
    cot = mesh.cotan_weights
    w = np.maximum(cot, 1e-3 * np.abs(cot).mean()) * np.einsum("ed,ed->e", d[i], d[j])
    n = mesh.nV
    lap = sp.coo_matrix((np.r_[-w, -w], (np.r_[i, j], np.r_[j, i])), shape=(n, n)).tocsr()
    lap = lap + sp.diags(np.bincount(np.r_[i, j], weights=np.r_[np.abs(w), np.abs(w)], minlength=n))
    dr = np.einsum("vd,vd->v", d, ref)
    rn = np.linalg.norm(ref, axis=1)
    conf = np.abs(dr) / max(float(rn.max(initial=0.0)), 1e-300)
    if not (conf > 1e-9).any():
        return orient_line_field(mesh, d)
    sgn = _spd_solve(lap + sp.diags(conf + 1e-9 * float(np.abs(w).mean())), conf * np.sign(dr))
    return d * np.where(sgn < 0, -1.0, 1.0)[:, None]


def vertex_wave_vectors(mesh: TriMesh, omega: np.ndarray) -> np.ndarray:
    """``(nV, 3)`` area-weighted vertex means of :func:`face_wave_vectors` (a reference field)."""
    k = face_wave_vectors(mesh, omega) * mesh.face_area[:, None]
    out = np.stack([np.bincount(mesh.F.ravel(), weights=np.repeat(k[:, c], 3), minlength=mesh.nV) for c in range(3)], axis=1)
    return out / np.maximum(np.bincount(mesh.F.ravel(), weights=np.repeat(mesh.face_area, 3), minlength=mesh.nV), 1e-300)[:, None]


@dataclass(frozen=True)
class CompressionKeyframe:
    """A keyframe designed from a deformation: ``key`` (on the deformed surface), the per-face
    :class:`Compression`, the amplitude ``response (nF,)`` in [0, 1] and its vertex mean
    ``vertex_response (nV,)``."""

    key: Keyframe
    compression: Compression
    response: np.ndarray
    vertex_response: np.ndarray


def compression_keyframe(
    rest: np.ndarray,
    V: np.ndarray,
    F: np.ndarray,
    wavelength: float,
    amplitude: float,
    *,
    threshold: float,
    gain: float,
    smoothing: float,
    mask: np.ndarray | None = None,
    reference: np.ndarray | None = None,
    groups: np.ndarray | None = None,
    topology: TriMesh | None = None,
) -> CompressionKeyframe:
    """Keyframe of wrinkles across the compression of ``rest (nV, 3) -> V (nV, 3)`` (module doc).

    ``wavelength`` and ``amplitude`` in mesh units (measured on the deformed surface ``V``),
    ``threshold`` and ``gain`` the amplitude response (:func:`compression_response`),
    ``smoothing`` the line-field smoothing length in wavelengths, ``mask (nV,)`` in [0, 1] a
    factor of the amplitude, ``reference (nE,)`` the 1-form of the keyframe before (or after) it in
    time, whose wave vectors the new ones agree with in sign where they can (:func:`orient_line_field`),
    ``groups (nF,)`` the mesh face of each triangle (:func:`compression_field`), ``topology`` a
    ``TriMesh`` of faces ``F`` whose checked topology the deformed mesh shares (``with_positions``).
    The keyframe's 1-form and phase live on the deformed surface (the frame it is made for); they
    are intrinsic (per edge and vertex), so they can be stored on the rest mesh.  Raises :class:`NotCompressedError` when no face is compressed by more than
    ``threshold`` (nothing to make), :class:`DegenerateFaceError` for a degenerate rest or
    deformed face, ``ValueError`` for bad settings.
    """
    wl = float(wavelength)
    if not (np.isfinite(wl) and wl > 0):
        raise ValueError(f"wavelength must be a positive length, got {wavelength!r}")
    if not (np.isfinite(amplitude) and amplitude >= 0):
        raise ValueError(f"amplitude must be finite and >= 0, got {amplitude!r}")
    if not (np.isfinite(smoothing) and smoothing > 0):
        raise ValueError(f"compression smoothing must be > 0 wavelengths, got {smoothing!r}")
    comp = compression_field(rest, V, F, groups)
    resp = compression_response(comp.compression, threshold, gain)
    if not (resp > 0).any():
        big = float(comp.compression.max())
        raise NotCompressedError(
            f"no face is compressed by more than the threshold {100 * threshold:g}% (the most compressed face: "
            f"{100 * big:.1f}%{', every face is stretched' if big < 0 else ''})", big)
    mesh = TriMesh(V, F) if topology is None else topology.with_positions(V)
    ref = None if reference is None else vertex_wave_vectors(mesh, reference)
    d = orient_line_field(mesh, smooth_line_field(mesh, comp.direction, mesh.face_area * resp, smoothing * wl), ref)
    omega = edge_omega_from_line_field(mesh, d, 2.0 * np.pi / wl)
    rv = vertex_mean(mesh, resp)
    amp = float(amplitude) * rv
    if mask is not None:
        amp = amp * np.asarray(mask, dtype=np.float64)
    if not (amp > 0).any():
        raise NotCompressedError("the mask leaves no compressed vertex: no wrinkles to make", float(comp.compression.max()))
    z = round_phase_global(mesh, omega, amp)
    return CompressionKeyframe(Keyframe(omega=omega, amp=amp, z=z), comp, resp, rv)


def face_wave_vectors(mesh: TriMesh, omega: np.ndarray) -> np.ndarray:
    """``(nF, 3)`` per-face wave vector of a 1-form ``omega (nE,)``: the mean of the face's three
    corner vectors (``TriMesh.corner_vectors``, supplement eqs. 50-52; equal for a closed 1-form)."""
    return mesh.corner_vectors(np.asarray(omega, dtype=np.float64)).mean(axis=1)
