"""Editing tools: building the second keyframe from the first (the authors' editing tools).

A :class:`Region` is a patch of the surface plus the operation applied there.  A patch is
given in one of four ways:

- ``face_id`` + ``radius`` R + ``dilation`` D (the authors' JSON): the selected faces S are
  ``{face_id}`` dilated R times, one step adding every face sharing an *edge* with the set; the
  interface faces I are S dilated D more times, minus S.
- ``faces (nF,) bool`` (a face mask, e.g. Blender's selected faces), dilated R times for S and D
  more for I.
- ``weights (nV,)`` in [0, 1] (a painted vertex group).  The operation is applied per vertex with
  strength ``w``: rotation angle * w, frequency scale ** w, amplitude scale ** w.  Faces whose three
  vertices have ``w >= 1 - eps`` are selected; faces with any other vertex of ``w > 0`` (the
  falloff band, and hard mask borders) are interface faces, plus D more edge-dilation rings.
  Note that the authors' interface blend then re-solves the falloff band's 1-form smoothly.
- ``select_all=True``: a global edit (every vertex gets the operation, no S or I faces).

Operations: ``rotate_deg`` (right-hand rotation about each face normal, degrees),
``freq_scale`` (the authors' "Enlarge"), ``amp_scale``, and ``couple_amp_freq`` (amplitude
``a <- a / freq_scale``, keeping ``a |omega|``; the authors then ignore ``amp_scale``, we multiply
it in, which is the same for the authors' files where it is 1).

:func:`edit_keyframe` does the raw edit (the authors' ``edgeBasedWrinkleEdition``), the interface blends of omega
and a (their ``computeCombinedRefOmega/Amp``) and the phase z of the edited keyframe (the Knöppel
eigenproblem, global or local).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .keyframe import Keyframe
from .knoppel import round_phase_global, round_phase_local
from .mesh import rotate_about

__all__ = ["Region", "EditResult", "edit_keyframe", "face_adjacency", "dilate_faces", "resolve_patch"]

#: Weight of the Tikhonov term ``(reg/2) ||x - x_orig||^2`` of both interface solves (the authors' interface blend).
INTERFACE_REG = 1e-3


@dataclass
class Region:
    """A patch and its operation (see the module docstring for the patch forms).

    Attributes:
        face_id: seed face index, with ``radius``/``dilation``.
        radius: R, edge-dilation steps from the seed (or ``faces`` mask) to the selected set.
        dilation: D, further steps giving the interface ring.
        faces: ``(nF,) bool`` selected-face mask (alternative to ``face_id``).
        weights: ``(nV,) float`` painted strengths in [0, 1] (alternative to the above).
        select_all: global edit.
        rotate_deg: rotation of the wrinkle direction, degrees, right-hand about the normal.
        freq_scale: multiplies the frequency (``> 0``).
        amp_scale: multiplies the amplitude (``>= 0``).
        couple_amp_freq: also divide the amplitude by ``freq_scale``.
        weight_eps: tolerance for "fully selected" in the ``weights`` form.
    """

    face_id: int | None = None
    radius: int = 0
    dilation: int = 0
    faces: np.ndarray | None = None
    weights: np.ndarray | None = None
    select_all: bool = False
    rotate_deg: float = 0.0
    freq_scale: float = 1.0
    amp_scale: float = 1.0
    couple_amp_freq: bool = False
    weight_eps: float = 1e-6

    def describe(self) -> str:
        if self.select_all:
            patch = "global"
        elif self.weights is not None:
            patch = "painted weights"
        elif self.faces is not None:
            patch = f"face mask, R={self.radius}, D={self.dilation}"
        else:
            patch = f"face {self.face_id}, R={self.radius}, D={self.dilation}"
        return (
            f"Region({patch}; rotate {self.rotate_deg} deg, freq x{self.freq_scale}, amp x{self.amp_scale}"
            f"{', coupled' if self.couple_amp_freq else ''})"
        )


@dataclass(eq=False)
class EditResult:
    """Output of :func:`edit_keyframe`.

    Attributes:
        key: the edited keyframe (blended omega, blended amplitude, z from the Knöppel eigenproblem).
        face_flag: ``(nF,) int8``: 1 selected, -1 interface, 0 untouched.
        is_global: True for a ``select_all`` edit (or a selection covering the whole mesh).
        selected_vertices / interface_vertices / unselected_vertices: ``(nV,) bool`` partition
            (the authors' region selection: selected = on an S face; unselected = otherwise on a 0-face; interface = the
            rest, touching only I faces).  ``interface_vertices`` are the free amplitude unknowns.
        selected_edges / interface_edges / unselected_edges: ``(nE,) bool`` partition, same rule.
        raw_omega, raw_amp: the raw edit before the interface blend.
        strength: ``(nV,)`` per-vertex operation strength (1 inside, painted weight, 0 outside).
        mixed_edges_outside_interface: number of edges with one edited and one unedited endpoint
            that are not re-solved by the interface blend (normally 0; see ``_raw_edit``).
    """

    key: Keyframe
    face_flag: np.ndarray
    is_global: bool
    selected_vertices: np.ndarray
    interface_vertices: np.ndarray
    unselected_vertices: np.ndarray
    selected_edges: np.ndarray
    interface_edges: np.ndarray
    unselected_edges: np.ndarray
    raw_omega: np.ndarray
    raw_amp: np.ndarray
    strength: np.ndarray
    mixed_edges_outside_interface: int = 0
    info: dict = field(default_factory=dict)


# --- patches --------------------------------------------------------------------------------
def face_adjacency(mesh) -> sp.csr_matrix:
    """``(nF, nF)`` boolean-valued matrix of faces sharing an edge (cached on the mesh)."""
    cache = mesh._topo
    if "face_adj" not in cache:
        EF = mesh.EF
        inner = EF[:, 1] >= 0
        a, b = EF[inner, 0], EF[inner, 1]
        cache["face_adj"] = sp.coo_matrix(
            (np.ones(2 * a.size), (np.concatenate([a, b]), np.concatenate([b, a]))), shape=(mesh.nF, mesh.nF)
        ).tocsr()
    return cache["face_adj"]


def dilate_faces(mesh, mask: np.ndarray, steps: int) -> np.ndarray:
    """Dilate a ``(nF,) bool`` face set ``steps`` times by edge neighbours (the authors' region selection)."""
    A = face_adjacency(mesh)
    m = np.asarray(mask, dtype=bool).copy()
    for _ in range(int(steps)):  # loop over dilation steps, each a sparse product
        m |= (A @ m.astype(np.float64)) > 0
    return m


def _check_int(name: str, v, lo: int = 0) -> int:
    if isinstance(v, bool) or not float(v).is_integer() or int(v) < lo:
        raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
    return int(v)


def resolve_patch(mesh, region: Region, index: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Selected faces, interface faces and per-vertex strength of one (non-global) region.

    Returns:
        ``(sel (nF,) bool, iface (nF,) bool, strength (nV,) float64)``.
    Raises:
        ValueError for an empty patch or malformed input, naming the region ``index``.
    """
    where = f"region {index}"
    R = _check_int(f"{where}: radius", region.radius)
    D = _check_int(f"{where}: dilation", region.dilation)
    given = [region.face_id is not None, region.faces is not None, region.weights is not None]
    if sum(given) != 1:
        raise ValueError(
            f"{where}: give exactly one of face_id, faces or weights (or select_all=True), got {sum(given)}"
        )
    if region.weights is not None:
        w = np.asarray(region.weights, dtype=np.float64)
        if w.shape != (mesh.nV,):
            raise ValueError(f"{where}: weights must have shape ({mesh.nV},) (one per vertex), got {w.shape}")
        bad = ~np.isfinite(w)
        if bad.any():
            raise ValueError(f"{where}: weights have {bad.sum()} NaN/inf values (first: vertex {np.flatnonzero(bad)[0]})")
        out = (w < 0) | (w > 1)
        if out.any():
            i = np.flatnonzero(out)[0]
            raise ValueError(f"{where}: weights must lie in [0, 1]; {out.sum()} do not (first: vertex {i} = {w[i]:.3g})")
        if not (w > 0).any():
            raise ValueError(f"{where}: the painted weights are all zero: empty region")
        wf = w[mesh.F]
        sel = (wf >= 1.0 - region.weight_eps).all(axis=1)
        touched = (wf > 0).any(axis=1)
        sel = dilate_faces(mesh, sel, R) if R else sel
        band = touched & ~sel
        iface = (dilate_faces(mesh, sel | band, D) | band) & ~sel
        strength = np.where(w >= 1.0 - region.weight_eps, 1.0, w)
        return sel, iface, strength
    if region.faces is not None:
        m = np.asarray(region.faces)
        if m.shape != (mesh.nF,):
            raise ValueError(f"{where}: faces mask must have shape ({mesh.nF},), got {m.shape}")
        seed = m.astype(bool)
        if not seed.any():
            raise ValueError(f"{where}: the face mask selects no faces: empty region")
    else:
        fid = _check_int(f"{where}: face_id", region.face_id)
        if fid >= mesh.nF:
            raise ValueError(f"{where}: face_id {fid} out of range (mesh has {mesh.nF} faces)")
        seed = np.zeros(mesh.nF, dtype=bool)
        seed[fid] = True
    sel = dilate_faces(mesh, seed, R)
    iface = dilate_faces(mesh, sel, D) & ~sel
    strength = np.zeros(mesh.nV)
    strength[np.unique(mesh.F[sel])] = 1.0
    return sel, iface, strength


def _check_op(region: Region, index: int) -> None:
    for name in ("rotate_deg", "freq_scale", "amp_scale"):
        v = float(getattr(region, name))
        if not np.isfinite(v):
            raise ValueError(f"region {index}: {name} must be finite, got {v}")
    if region.freq_scale <= 0:
        raise ValueError(f"region {index}: freq_scale must be > 0, got {region.freq_scale}")
    if region.amp_scale < 0:
        raise ValueError(f"region {index}: amp_scale must be >= 0, got {region.amp_scale}")


# --- raw edit (the authors' edgeBasedWrinkleEdition) --------------------------------------------------------------
def _raw_edit(mesh, key: Keyframe, angle: np.ndarray, scale: np.ndarray, amp_fac: np.ndarray):
    """Transform every corner vector by its vertex's operation; average per edge (the authors' edgeBasedWrinkleEdition).

    Args:
        angle: ``(nV,)`` radians; scale: ``(nV,)`` frequency factors; amp_fac: ``(nV,)``.
    Returns:
        ``(omega_new (nE,), amp_new (nV,))``.  Edges with no edited endpoint keep ``omega``
        bit-for-bit; elsewhere an edge gets the mean of its (up to 4) corner contributions,
        unedited corners contributing their own (untransformed) corner vector, i.e. ``omega_e``.
    """
    F, V = mesh.F, mesh.V
    edited_v = (angle != 0) | (scale != 1)
    u = mesh.corner_vectors(key.omega)  # (nF, 3, 3)
    ang_c = angle[F]
    n = np.broadcast_to(mesh.face_normals[:, None, :], u.shape)
    u = rotate_about(u, n, ang_c) * scale[F][..., None]
    x = V[F]
    e1 = np.roll(x, -1, axis=1) - x  # x_j - x_i
    e2 = np.roll(x, -2, axis=1) - x  # x_k - x_i
    c_ij = np.einsum("fcd,fcd->fc", u, e1)
    c_ik = np.einsum("fcd,fcd->fc", u, e2)
    # edge i->j is opposite corner c+2; i->k opposite c+1 (traversed k->i CCW there)
    eid_ij = np.roll(mesh.FE, -2, axis=1)
    sgn_ij = np.roll(mesh.FE_sign, -2, axis=1)
    eid_ik = np.roll(mesh.FE, -1, axis=1)
    sgn_ik = -np.roll(mesh.FE_sign, -1, axis=1)
    eids = np.concatenate([eid_ij.ravel(), eid_ik.ravel()])
    vals = np.concatenate([(c_ij * sgn_ij).ravel(), (c_ik * sgn_ik).ravel()])
    acc = np.bincount(eids, weights=vals, minlength=mesh.nE)
    omega_new = acc / (2.0 * mesh.edge_face_count)
    touched = edited_v[mesh.E].any(axis=1)
    omega_new = np.where(touched, omega_new, key.omega)
    return omega_new, key.amp * amp_fac, edited_v


# --- interface blends (the authors' computeCombinedRefOmega/Amp) ------------------------------------------------------
def _solve_reduced(H: sp.csr_matrix, x_full: np.ndarray, free: np.ndarray, x_orig: np.ndarray, reg: float) -> np.ndarray:
    """Minimise ``1/2 x^T H x + reg/2 ||x_F - x_orig_F||^2`` over the entries ``free``."""
    fi = np.flatnonzero(free)
    if fi.size == 0:
        return x_full
    fx = np.flatnonzero(~free)
    H = H.tocsr()
    Hff = H[fi][:, fi] + reg * sp.identity(fi.size, format="csr")
    rhs = reg * x_orig[fi] - H[fi][:, fx] @ x_full[fx]
    out = x_full.copy()
    out[fi] = spla.spsolve(Hff.tocsc(), rhs)
    return out


def interface_omega_hessian(mesh, iface_faces: np.ndarray) -> sp.csr_matrix:
    """Hessian of ``sum_{f in I} 1/2 (d omega)_f^2 + sum_{v in verts(I)} 1/2 (sum_e w_e omega(v->.))^2``."""
    d1 = mesh.d1[np.flatnonzero(iface_faces)]
    verts = np.unique(mesh.F[iface_faces])
    G = (mesh.d0.T.tocsr()[verts]) @ sp.diags(mesh.cotan_weights)
    return (d1.T @ d1 + G.T @ G).tocsr()


def interface_amp_hessian(mesh, iface_faces: np.ndarray, omega: np.ndarray) -> sp.csr_matrix:
    """Hessian of ``1/2 a^T (-L) a + sum_{f in I} sum_{i in f} a_i^2/6 * 1/2 (d omega)_f^2``."""
    curl = mesh.d1 @ omega
    cf = np.where(iface_faces, curl * curl / 12.0, 0.0)
    c = np.bincount(mesh.F.ravel(), weights=np.repeat(cf, 3), minlength=mesh.nV)
    return (-mesh.cotmatrix + sp.diags(2.0 * c)).tocsr()


# --- driver -----------------------------------------------------------------------------------
def edit_keyframe(
    mesh,
    key: Keyframe,
    regions: Region | list[Region],
    *,
    phase_convention: str = "align",
    reg: float = INTERFACE_REG,
) -> EditResult:
    """Apply the regions' operations to ``key`` and build the edited keyframe (the authors' editing tools).

    Args:
        mesh: ``TriMesh``.  key: the first keyframe.
        regions: one or several non-overlapping :class:`Region` (a global one must be alone).
        phase_convention: global edits only, the free global phase of the eigenvector:
            ``"authors"`` reproduces the authors' data, ``"align"`` aligns with ``key.z``.
        reg: weight of the interface solves' pull towards the first keyframe (1e-3).
    Returns:
        :class:`EditResult`.
    Raises:
        ValueError: no region, an empty or malformed region, overlapping regions, or a keyframe
            whose sizes do not match the mesh.
    """
    key.check(mesh, "key")
    regions = _check_regions(regions)
    ops = _region_operations(mesh, regions)
    raw_omega, raw_amp, edited_v = _raw_edit(mesh, key, ops.angle, ops.scale, ops.amp_fac)
    part = _partition(mesh, ops.face_sel, ops.face_if, ops.is_global)
    mixed = edited_v[mesh.E].any(axis=1) & ~edited_v[mesh.E].all(axis=1) & ~part["interface_edges"]
    omega_b, amp_b = _blend_interface(mesh, key, raw_omega, raw_amp, ops.face_if, part, reg)
    unsel_v = part["unselected_vertices"]
    is_global_solve = ops.is_global or not unsel_v.any()
    if is_global_solve:
        z = round_phase_global(mesh, omega_b, amp_b, phase_convention=phase_convention, reference=key.z)
    else:
        z = round_phase_local(mesh, omega_b, amp_b, key.z, unsel_v)
    return EditResult(
        key=Keyframe(omega=omega_b, amp=amp_b, z=z),
        face_flag=part.pop("face_flag"),
        is_global=bool(is_global_solve),
        **part,
        raw_omega=raw_omega,
        raw_amp=raw_amp,
        strength=ops.strength,
        mixed_edges_outside_interface=int(mixed.sum()),
        info={"global_phase_solve": is_global_solve, "phase_convention": phase_convention},
    )


def _check_regions(regions: Region | list[Region]) -> list[Region]:
    """The regions as a non-empty list of well-formed :class:`Region` (``ValueError`` otherwise)."""
    if isinstance(regions, Region):
        regions = [regions]
    regions = list(regions)
    if not regions:
        raise ValueError("edit_keyframe needs at least one Region")
    for k, r in enumerate(regions):
        if not isinstance(r, Region):
            raise ValueError(f"region {k} is a {type(r).__name__}, expected Region")
        _check_op(r, k)
    if any(r.select_all for r in regions) and len(regions) > 1:
        raise ValueError(f"a global (select_all) region must be the only region, got {len(regions)} regions")
    return regions


@dataclass
class _Operations:
    """Per-vertex operation of the regions (the authors' edgeBasedWrinkleEdition) and the selected / interface faces (the authors' region selection)."""

    angle: np.ndarray  # (nV,) radians
    scale: np.ndarray  # (nV,) frequency factor
    amp_fac: np.ndarray  # (nV,) amplitude factor
    strength: np.ndarray  # (nV,) in [0, 1]
    face_sel: np.ndarray  # (nF,) bool
    face_if: np.ndarray  # (nF,) bool, disjoint from face_sel
    is_global: bool


def _region_operations(mesh, regions: list[Region]) -> _Operations:
    """Resolve every region's patch and spread its operation over its vertices (refusing
    overlaps: a vertex gets one region's operation)."""
    nV, nF = mesh.nV, mesh.nF
    face_sel = np.zeros(nF, dtype=bool)
    face_if = np.zeros(nF, dtype=bool)
    strength = np.zeros(nV)
    is_global = regions[0].select_all
    if is_global:
        strength[:] = 1.0
        owner = np.zeros(nV, dtype=np.int64)
    else:
        owner = -np.ones(nV, dtype=np.int64)
        for k, r in enumerate(regions):
            sel, iface, s = resolve_patch(mesh, r, k)
            act = s > 0
            clash = act & (owner >= 0)
            if clash.any():
                v = np.flatnonzero(clash)[0]
                raise ValueError(
                    f"regions {owner[v]} and {k} overlap: {clash.sum()} vertices would get both "
                    f"operations (first: vertex {v})"
                )
            if (sel & face_sel).any():
                f = np.flatnonzero(sel & face_sel)[0]
                raise ValueError(f"regions overlap: face {f} is selected by region {k} and an earlier one")
            owner[act] = k
            strength[act] = s[act]
            face_sel |= sel
            face_if |= iface
        face_if &= ~face_sel
    angle = np.zeros(nV)
    scale = np.ones(nV)
    amp_fac = np.ones(nV)
    for k, r in enumerate(regions):
        m = owner == k
        w = strength[m]
        angle[m] = np.deg2rad(r.rotate_deg) * w
        scale[m] = float(r.freq_scale) ** w
        fac = float(r.amp_scale) ** w if r.amp_scale > 0 else np.where(w > 0, 0.0, 1.0)
        if r.couple_amp_freq:
            fac = fac / scale[m]
        amp_fac[m] = fac
    return _Operations(angle, scale, amp_fac, strength, face_sel, face_if, is_global)


def _partition(mesh, face_sel: np.ndarray, face_if: np.ndarray, is_global: bool) -> dict[str, np.ndarray]:
    """``face_flag`` and the selected / interface / unselected vertex and edge partitions (the authors' region selection),
    named as the :class:`EditResult` fields."""
    nV, nE = mesh.nV, mesh.nE
    F, FE = mesh.F, mesh.FE
    face_flag = np.zeros(mesh.nF, dtype=np.int8)
    face_flag[face_if] = -1
    face_flag[face_sel] = 1
    zero_f = face_flag == 0
    sel_v = np.zeros(nV, dtype=bool)
    sel_v[F[face_sel].ravel()] = True
    zero_v = np.zeros(nV, dtype=bool)
    zero_v[F[zero_f].ravel()] = True
    sel_e = np.zeros(nE, dtype=bool)
    sel_e[FE[face_sel].ravel()] = True
    zero_e = np.zeros(nE, dtype=bool)
    zero_e[FE[zero_f].ravel()] = True
    if is_global:
        sel_v[:] = True
        sel_e[:] = True
        unsel_v, iface_v = np.zeros(nV, dtype=bool), np.zeros(nV, dtype=bool)
        unsel_e, iface_e = np.zeros(nE, dtype=bool), np.zeros(nE, dtype=bool)
    else:
        unsel_v = ~sel_v & zero_v
        iface_v = ~sel_v & ~unsel_v
        unsel_e = ~sel_e & zero_e
        iface_e = ~sel_e & ~unsel_e
    return {
        "face_flag": face_flag,
        "selected_vertices": sel_v,
        "interface_vertices": iface_v,
        "unselected_vertices": unsel_v,
        "selected_edges": sel_e,
        "interface_edges": iface_e,
        "unselected_edges": unsel_e,
    }


def _blend_interface(mesh, key: Keyframe, raw_omega, raw_amp, face_if, part: dict, reg: float):
    """The interface blends: omega, then the amplitude, re-solved smoothly on the interface."""
    omega_b, amp_b = raw_omega, raw_amp
    if not face_if.any():
        return omega_b, amp_b
    iface_e, iface_v = part["interface_edges"], part["interface_vertices"]
    Hw = interface_omega_hessian(mesh, face_if)
    omega_b = _solve_reduced(Hw, raw_omega, iface_e, key.omega, reg)
    if iface_v.any():
        Ha = interface_amp_hessian(mesh, face_if, omega_b)
        amp_b = _solve_reduced(Ha, raw_amp, iface_v, key.amp, reg)
        # the blend is unconstrained: clip round-off negatives (the amplitude is >= 0)
        amp_b = np.maximum(amp_b, 0.0)
    return omega_b, amp_b
