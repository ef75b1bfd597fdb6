"""The numerics-facing halves of the workflow steps, on (object, arrays): what ``api`` calls.

Generate (first keyframe from a direction field), picked directions, patch checks, the edit of a
keyframe from its patches, the solve payload and applying a solve result.  bpy is used only to
read the object's settings and data; the numerics are ``solver``'s, and its ``ValueError`` for
bad input is re-raised here as a ``CWFError`` subclass.
"""

from __future__ import annotations

import numpy as np

from ..pipeline import settings
from ..pipeline.errors import (
    DeformError,
    MeshError,
    SelectionError,
    SettingError,
    SolveError,
    StaleDataError,
    user_errors,
)
from ..solver.keyframe import Keyframe
from ..solver.mesh import TriMesh
from ..solver.upsample import MAX_LEVELS
from . import bridge, state

GENERATE_DIRECTIONS = ("AXIS", "VIEW", "CURVATURE", "PICKED", "COMPRESSION")
#: "Size from Mesh": a wavelength of this many median edges (the upsampler resolves it well),
#: and an amplitude of AUTO_AMPLITUDE wavelengths (``pipeline.settings.AMPLITUDE_PER_WAVELENGTH``:
#: why a twentieth)
AUTO_EDGES_PER_WAVE = 4.0
AUTO_AMPLITUDE = settings.AMPLITUDE_PER_WAVELENGTH
#: a wave vector shorter than this share of its length (direction nearly along the normal)
#: gives crests more than 4x the wavelength apart: no visible wrinkles there
FLAT_SHARE = 0.25
#: the shortest wavelength a mesh can show, in its median edges: two edges (Nyquist: the phase of a
#: shorter wave aliases into another pattern) of the finest bake (``MAX_LEVELS`` upsampling levels,
#: each halving the edges).  Not two edges of the coarse mesh: complex wrinkle fields carry the
#: frequency on the edges and are made for wrinkles finer than the mesh (the authors' bunny has
#: about 6 rad per edge, about one edge per wave; the coarse meshes of this suite about 1.2)
MIN_EDGES_PER_WAVE = 2.0 / 2**MAX_LEVELS
#: the largest value a keyframe's float32 attributes hold
FLOAT32_MAX = float(np.finfo(np.float32).max)
#: scales differing by less than this share count as uniform
UNIFORM_SCALE_TOL = 1e-6


# --- generate ---------------------------------------------------------------------------------
def _tangent_unit(mesh: TriMesh, d: np.ndarray) -> np.ndarray:
    """Project per-vertex vectors ``(nV, 3)`` onto the tangent planes and normalise (0 stays 0)."""
    n = mesh.vertex_normals
    t = d - np.sum(d * n, axis=1, keepdims=True) * n
    ln = np.linalg.norm(t, axis=1, keepdims=True)
    return np.where(ln > 1e-12, t / np.maximum(ln, 1e-300), 0.0)


def omega_from_line_field(mesh: TriMesh, d: np.ndarray, k: float) -> np.ndarray:
    """``(nE,)`` 1-form of a per-vertex unit line field (``solver.design.edge_omega_from_line_field``:
    curvature directions have no sign, so ``d_j`` is flipped to agree with ``d_i`` on each edge)."""
    from ..solver.design import edge_omega_from_line_field

    return edge_omega_from_line_field(mesh, d, k)


def curvature_directions(mesh: TriMesh) -> np.ndarray:
    """``(nV, 3)`` maximal principal curvature directions (libigl ``principal_curvature``).

    Wrinkles whose crests follow the minimal-curvature lines have their wave vector along the
    maximal direction (folds across a cylinder's bend).
    """
    import igl

    out = igl.principal_curvature(mesh.V, mesh.F)
    pd1 = np.asarray(out[0], dtype=np.float64)  # max direction (libigl: PD1 = maximal)
    return pd1


def generate_keyframe(
    mesh: TriMesh,
    direction: str,
    wavelength: float,
    amplitude: float,
    *,
    axis: np.ndarray | None = None,
    mask: np.ndarray | None = None,
    picks: tuple[np.ndarray, np.ndarray] | None = None,
) -> Keyframe:
    """First keyframe: a wave field of ``wavelength`` (object units) and ``amplitude``.

    ``direction``: ``AXIS``/``VIEW`` (``solver.design.plane_wave_keyframe`` along ``axis``),
    ``CURVATURE`` (max principal direction, libigl) or ``PICKED`` (``design`` smooth field,
    (``picks = (vertex ids, (n, 3) directions)``).  ``mask (nV,)`` in [0, 1] multiplies the
    amplitude.  The phase z is the Knoeppel eigenvector of (omega, a) (Knöppel et al. 2015, as the paper rounds its keyframes), so
    the keyframe is compatible.
    """
    from ..solver import design, knoppel

    if not wavelength > 0:
        raise SettingError(f"wavelength must be positive, got {wavelength}")
    if not amplitude >= 0:
        raise SettingError(f"amplitude must be >= 0, got {amplitude}")
    if mask is not None:
        mask = np.asarray(mask, dtype=np.float64)
        if not (np.isfinite(mask).all() and mask.min(initial=0.0) >= 0.0 and mask.max(initial=0.0) <= 1.0):
            raise SettingError("mask weights must be finite and in 0..1 (vertex-group weights), "
                               f"got {np.nanmin(mask):g}..{np.nanmax(mask):g}")
        if not (mask > 0).any():
            raise SelectionError("the mask vertex group has no weights above 0: nothing to generate")
    if direction in ("AXIS", "VIEW"):
        with user_errors(SettingError):
            return design.plane_wave_keyframe(mesh, np.asarray(axis, dtype=np.float64), wavelength, amplitude, mask)
    if direction == "PICKED":
        if picks is None:
            raise SelectionError("PICKED needs picked directions")
        cons = list(zip(picks[0].tolist(), picks[1], strict=True))
        with user_errors(SelectionError):
            return design.constrained_direction_keyframe(mesh, cons, wavelength, amplitude, mask)
    if direction != "CURVATURE":  # COMPRESSION: compression_keyframes (it needs the object)
        raise SettingError(f"unknown direction {direction!r}, expected one of {GENERATE_DIRECTIONS[:4]}")
    # Principal directions are a line field (no sign): design's vector-field formula would
    # cancel across sign flips, so the edge 1-form aligns signs per edge here.
    omega = omega_from_line_field(mesh, _tangent_unit(mesh, curvature_directions(mesh)), 2.0 * np.pi / wavelength)
    amp = np.full(mesh.nV, float(amplitude)) * (mask if mask is not None else 1.0)
    z = knoppel.round_phase_global(mesh, omega, amp)
    return Keyframe(omega=omega, amp=amp, z=z)


def compression_rest(obj, snap: bridge.MeshSnapshot, rest) -> tuple[np.ndarray, str]:
    """Rest positions ``(nV, 3)`` for the Compression direction and how to name them.

    ``rest``: ``"MESH"`` (the mesh before modifiers), a scene frame (``int``: the evaluated shape
    there) or a mesh object (its mesh before modifiers: same vertices and faces in the same order).
    """
    from . import deform

    if isinstance(rest, str) and rest == "MESH":
        return snap.mesh.V, "the mesh before modifiers"
    if isinstance(rest, (int, np.integer)) and not isinstance(rest, bool):
        deform.check_simulations_baked(obj, [float(rest)])
        return deform.sample_positions(obj, [float(rest)], require_motion=False)[0], f"the shape at frame {int(rest)}"
    if getattr(rest, "type", None) != "MESH":
        raise SettingError(f"Rest (rest) must be 'MESH', a scene frame or a mesh object, got {rest!r}")
    why = deform.same_topology(obj, rest.data)
    if why:
        raise MeshError(
            f"The mesh of '{rest.name}' cannot be the rest shape of '{obj.name}': {why}. The rest (rest) must have "
            "the same vertices in the same order and the same faces (a copy of the mesh, e.g. its flat pattern)"
        )
    return bridge.read_positions(rest.data), f"the mesh of '{rest.name}'"


def compression_keyframes(obj, snap: bridge.MeshSnapshot, frames: list[int], rest, wavelength: float, amplitude: float,
                          *, threshold: float, gain: float, smoothing: float, mask: np.ndarray | None = None,
                          reference: np.ndarray | None = None) -> list:
    """Compression keyframes of ``obj`` at scene ``frames`` (``solver.compression``), one item per
    frame: a ``CompressionKeyframe``, or the ``NotCompressedError`` of a frame where nothing is
    compressed (the caller decides).  ``wavelength``/``amplitude`` in object units; ``rest`` as
    :func:`compression_rest`.  Each keyframe's wave vectors agree in sign with those of the one
    before it in ``frames`` (the first: with ``reference (nE,)``, a neighbouring keyframe's 1-form),
    so the solve between them does not turn them through 180 degrees.  The evaluated shapes are read from a baked simulation only
    (``deform.check_simulations_baked``); raises :class:`MeshError` / :class:`DeformError` naming
    a degenerate rest or evaluated face (the mesh's polygon), nothing changed.
    """
    from ..solver import compression
    from . import deform

    rest_V, rest_what = compression_rest(obj, snap, rest)
    deform.check_simulations_baked(obj, frames)
    P = deform.sample_positions(obj, [float(f) for f in frames], require_motion=False)
    out = []
    for f, V in zip(frames, P, strict=True):  # one keyframe per frame: a handful, each vectorised
        try:
            res = compression.compression_keyframe(rest_V, V, snap.mesh.F, wavelength, amplitude, threshold=threshold,
                                                   gain=gain, smoothing=smoothing, mask=mask, reference=reference,
                                                   groups=snap.tri_poly if snap.is_triangulated else None,
                                                   topology=snap.mesh)
            out.append(res)
            reference = res.key.omega
        except compression.NotCompressedError as exc:
            out.append(exc)
        except compression.DegenerateFaceError as exc:
            poly = int(snap.tri_poly[exc.face])
            where = f"in the rest shape ({rest_what})" if exc.which == "rest" else f"in its evaluated shape at frame {f}"
            kind = MeshError if exc.which == "rest" else DeformError
            raise kind(
                f"Face {poly} of '{obj.name}' is degenerate {where}: area {exc.area:.3g}, below "
                f"{compression.MIN_AREA_RATIO:g} x the median face area ({exc.count} such faces): the compression "
                "there is undefined. Fix the face (Mesh > Clean Up > Degenerate Dissolve) or pick another rest"
            ) from exc
        except ValueError as exc:
            raise SettingError(f"Compression: {exc}") from exc
    return out


def picked_directions(V: np.ndarray, E_picked: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-vertex unit directions ``(vertex ids (k,), (k, 3))`` from picked edges ``E_picked (m, 2)``.

    Each picked edge gives its direction to both its vertices; a vertex on several picked edges
    gets their mean, each sign-aligned to the first (edges have no meaningful sign).
    """
    if len(E_picked) == 0:
        raise SelectionError("'Picked Directions': select a few edges in Edit Mode along the wave direction")
    d = V[E_picked[:, 1]] - V[E_picked[:, 0]]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    vids = E_picked.ravel()
    dirs = np.repeat(d, 2, axis=0)
    uniq, inv = np.unique(vids, return_inverse=True)
    acc = np.zeros((uniq.size, 3))
    ref = np.zeros((uniq.size, 3))
    ref[inv[::-1]] = dirs[::-1]  # the first direction seen at each vertex
    sgn = np.where(np.sum(dirs * ref[inv], axis=1) < 0, -1.0, 1.0)
    np.add.at(acc, inv, dirs * sgn[:, None])
    acc /= np.linalg.norm(acc, axis=1, keepdims=True)
    return uniq, acc


def median_edge_length(mesh: TriMesh, matrix: np.ndarray | None = None) -> float:
    """Median edge length of ``mesh`` (object units; with ``matrix (3, 3)``, the object's linear
    transform, in world units)."""
    e = mesh.V[mesh.E[:, 1]] - mesh.V[mesh.E[:, 0]]
    return float(np.median(np.linalg.norm(e if matrix is None else e @ np.asarray(matrix).T, axis=1)))


def auto_size(mesh: TriMesh, scale: float = 1.0, matrix: np.ndarray | None = None) -> tuple[float, float]:
    """``(wavelength, amplitude)`` in scene units for a mesh whose object scale is ``scale``
    (``matrix (3, 3)``: the object's linear transform, for a non-uniform scale: world edges)."""
    wl = AUTO_EDGES_PER_WAVE * (median_edge_length(mesh) * scale if matrix is None else median_edge_length(mesh, matrix))
    return wl, AUTO_AMPLITUDE * wl


def is_uniform(matrix: np.ndarray) -> bool:
    """Whether the linear transform ``matrix (3, 3)`` scales every direction alike (a rotation
    times a scale): then object units are world units over one number."""
    M = np.asarray(matrix, dtype=np.float64)
    s = np.linalg.svd(M, compute_uv=False)
    return bool(s[-1] > 0 and s[0] - s[-1] <= UNIFORM_SCALE_TOL * s[0])


def check_wavelength(mesh: TriMesh, wavelength: float, matrix: np.ndarray, name: str) -> float:
    """Refuse a ``wavelength`` (world units) the mesh cannot show: below
    :data:`MIN_EDGES_PER_WAVE` median edges, or longer than the mesh is across (no crest on it).
    ``matrix (3, 3)``: the object's linear transform.  Returns the wavelength in median edges."""
    M = np.asarray(matrix, dtype=np.float64)
    edge = median_edge_length(mesh, M)
    edges = wavelength / edge
    if edges < MIN_EDGES_PER_WAVE:
        raise SettingError(
            f"Wavelength (wavelength) {wavelength:g} is {edges:.3g} edges of '{name}' (median edge {edge:.3g}): even the "
            f"finest bake ({MAX_LEVELS} levels, {2**MAX_LEVELS} fine edges per edge) cannot show wrinkles shorter than "
            f"about 2 of its edges ({MIN_EDGES_PER_WAVE:.3g} edges of this mesh); use a wavelength of at least "
            f"{MIN_EDGES_PER_WAVE * edge:.3g}"
        )
    W = mesh.V @ M.T
    size = float(np.linalg.norm(W.max(axis=0) - W.min(axis=0)))
    if wavelength > size:
        raise SettingError(
            f"Wavelength (wavelength) {wavelength:g} is longer than '{name}' is across ({size:.3g}; {edges:.3g} edges): "
            f"it would make no wrinkles; use a wavelength below {size:.3g}"
        )
    return edges


def check_storable(key: Keyframe, what: str) -> None:
    """Refuse a keyframe whose amplitude or frequency the float32 storage cannot hold (it would
    read back as infinity): ``what`` names the step and the setting."""
    amp = float(np.max(np.abs(key.amp), initial=0.0))
    om = float(np.max(np.abs(key.omega), initial=0.0))
    if not (np.isfinite(amp) and amp <= FLOAT32_MAX and np.isfinite(om) and om <= FLOAT32_MAX):
        raise SettingError(
            f"{what}: the amplitude reaches {amp:.3g} (frequency {om:.3g}), more than keyframes hold (32-bit floats, at "
            f"most {FLOAT32_MAX:.3g} in the mesh's units): use a smaller amplitude"
        )


def world_plane_wave(
    mesh: TriMesh, matrix: np.ndarray, axis: np.ndarray, wavelength: float, amplitude: float, mask: np.ndarray | None,
) -> Keyframe:
    """A plane-wave keyframe whose wavelength and height are ``wavelength``/``amplitude`` in world
    units along the world ``axis (3,)``, on an object whose linear transform ``matrix (3, 3)`` may
    scale the axes differently.

    The world wave vector ``k`` (``axis`` on each vertex's world tangent plane, length
    ``2 pi / wavelength``) is pulled back to object space as ``M^T k`` (the phase along an object
    edge ``e`` is ``k . M e``), and the object amplitude is ``amplitude |M^-T n|`` (an object
    displacement ``a n`` has the world normal component ``a / |M^-T n|``).  For a uniform scale
    ``s`` this is ``design.plane_wave_keyframe`` of ``wavelength / s`` and ``amplitude / s``.
    """
    from ..solver import design

    M = np.asarray(matrix, dtype=np.float64)
    Minv = np.linalg.inv(M)
    nw = mesh.vertex_normals @ Minv  # rows: M^-T n (world normals, unnormalised)
    stretch = np.linalg.norm(nw, axis=1)
    nw = nw / np.maximum(stretch, 1e-300)[:, None]
    a = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    t = a[None, :] - (nw @ a)[:, None] * nw
    ln = np.linalg.norm(t, axis=1, keepdims=True)
    k = np.divide(t, ln, out=np.zeros_like(t), where=ln > 1e-12) * (2.0 * np.pi / wavelength)
    height = amplitude * stretch * (1.0 if mask is None else mask)
    top = float(height.max(initial=0.0))
    with user_errors(SettingError):
        return design.direction_field_keyframe(mesh, k @ M, amplitude=top, mask=height / top if top > 0 else None)


def no_wrinkle_share(mesh: TriMesh, axis: np.ndarray, matrix: np.ndarray | None = None) -> float:
    """Share of the surface area (0..1) where the direction ``axis (3,)`` (object space; world
    space with ``matrix (3, 3)``, the object's linear transform) is so close to the normal that a
    plane wave along it gives no visible wrinkles.

    The wave vector is the axis projected on the tangent plane (``design.plane_wave_keyframe``);
    where it is shorter than :data:`FLAT_SHARE` of the axis the crests are more than 4
    wavelengths apart (a flat XY grid and the Z axis: everywhere).
    """
    a = np.asarray(axis, dtype=np.float64)
    a = a / max(float(np.linalg.norm(a)), 1e-300)
    n = mesh.face_normals
    if matrix is not None:
        n = n @ np.linalg.inv(np.asarray(matrix, dtype=np.float64))  # world normals M^-T n
        n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    tangential = np.sqrt(np.maximum(1.0 - (n @ a) ** 2, 0.0))
    area = mesh.face_area
    return float(area[tangential < FLAT_SHARE].sum() / max(float(area.sum()), 1e-300))


# --- edit -------------------------------------------------------------------------------------
def _operation(what: str, rotate_deg: float, freq_scale: float, amp_scale: float, keep: bool, rotate_key: str) -> dict:
    """An edit operation as ``Region`` keywords, each value checked against its setting's domain
    (stored values can come from the panel, where only soft limits apply)."""
    try:
        return dict(
            rotate_deg=settings.check(rotate_key, rotate_deg),
            freq_scale=settings.check("freq_scale", freq_scale),
            amp_scale=settings.check("amp_scale", amp_scale),
            couple_amp_freq=bool(keep),
        )
    except SettingError as exc:
        raise SettingError(f"{what}: {exc}") from None


def patch_regions(obj, snap: bridge.MeshSnapshot, kf) -> list:
    """The keyframe's patches as ``solver.editing.Region`` (one global region if none)."""
    from ..solver.editing import Region

    if len(kf.patches) == 0:
        op = _operation(f"Global edit of keyframe '{kf.name}'", kf.edit_rotate_deg, kf.edit_freq_scale,
                        kf.edit_amp_scale, kf.edit_keep_amp_freq, "global_rotate_deg")
        return [Region(select_all=True, **op)]
    regions = []
    n_poly = snap.tri_poly.size and int(snap.tri_poly.max()) + 1
    for i, p in enumerate(kf.patches):
        what = f"Patch {i + 1} ('{p.name}')"
        op = _operation(what, p.rotate_deg, p.freq_scale, p.amp_scale, p.keep_amp_freq, "rotate_deg")
        try:
            radius, interface = settings.check("radius", p.radius), settings.check("interface", p.interface)
        except SettingError as exc:
            raise SettingError(f"{what}: {exc}") from None
        if p.source == "VERTEX_GROUP":
            w = bridge.vertex_group_weights(obj, p.vertex_group)
            check_patch_weights(w, f"Patch {i + 1} ('{p.name}'): vertex group '{p.vertex_group}'")
            regions.append(Region(weights=w, radius=radius, dilation=interface, **op))
        else:
            a = obj.data.attributes.get(p.face_attribute)
            if a is None or a.domain != "FACE" or len(a.data) != n_poly:
                raise StaleDataError(f"Patch {i + 1} ('{p.name}'): its face selection is missing or stale")
            m = np.zeros(n_poly, dtype=bool)  # seeds are the mesh's faces; the solver's are triangles
            a.data.foreach_get("value", m)
            regions.append(Region(faces=snap.to_triangles(m), radius=radius, dilation=interface, **op))
    return regions


def check_patch_weights(w: np.ndarray, what: str) -> None:
    """Refuse patch weights ``w (nV,)`` that are all zero or cover the whole mesh at full weight."""
    if not (w > 0).any():
        raise SelectionError(f"{what} has no weights above 0: paint the patch first")
    if (w >= 1.0 - 1e-6).all():
        raise SelectionError(f"{what} covers the whole mesh at full weight: use a global edit (no patches) instead")


def check_patch_faces(snap: bridge.MeshSnapshot, faces: np.ndarray, radius: int) -> None:
    """Refuse an empty patch, or one that (after growing by ``radius``) covers the whole mesh.

    ``faces (nPoly,) bool``: the selected faces of the mesh (quads and n-gons as they are).
    """
    from ..solver.editing import dilate_faces

    faces = snap.to_triangles(faces)
    if not faces.any():
        raise SelectionError("No faces are selected: select the faces of the patch in Edit Mode first")
    grown = dilate_faces(snap.mesh, faces, radius) if radius else faces
    if grown.all():
        raise SelectionError(
            "The patch covers the whole mesh (all faces selected): a patch needs untouched faces around it. "
            "For a whole-mesh edit use no patches (global edit)"
        )


def compute_edit(obj, snap: bridge.MeshSnapshot, kf):
    """``solver.editing.EditResult`` of keyframe ``kf`` with its patches' operations."""
    from ..solver.editing import edit_keyframe

    key = state.read_keyframe(obj, snap, kf.uid)
    regions = patch_regions(obj, snap, kf)
    with user_errors(SelectionError, f"Edit of '{kf.name}': "):
        return edit_keyframe(snap.mesh, key, regions)


# --- solve ------------------------------------------------------------------------------------
def solve_keyframes(obj) -> list:
    """``obj``'s keyframes in timeline order; :class:`SolveError` with fewer than two."""
    kfs = state.sorted_keyframes(obj)
    if len(kfs) < 2:
        raise SolveError(
            f"A solve needs at least two keyframes, '{obj.name}' has {len(kfs)}: generate wrinkles, then add an "
            "edited keyframe"
        )
    return kfs


def _local_pair(k0, k1) -> bool:
    """Whether the pair ``k0 -> k1`` can be a local edit: ``k1`` made from ``k0`` by patches."""
    return k1.source_uid == k0.uid and not k1.is_global


def local_pairs(obj) -> list[bool]:
    """Per keyframe pair of a solve of ``obj``, whether it is a local edit (its patches' edit
    flags are stored), without reading the flags (for the solve's cost estimate)."""
    kfs = solve_keyframes(obj)
    return [_local_pair(a, b) and state.has_face_flag(obj, b.uid) for a, b in zip(kfs, kfs[1:], strict=False)]


def build_payload(obj, snap: bridge.MeshSnapshot, n_frames: int, scene=None, sampled=None) -> tuple[dict, list]:
    """Solve input for all consecutive keyframe pairs (see ``solver.worker``), and the keyframes.

    With ``obj.cwf.deforming`` the payload carries the evaluated base positions at every guide
    frame (``deform.sample_guide_positions``; ``scene`` defaults to the context's; ``sampled``:
    the positions at ``deform.guide_sample_times``, when the caller sampled them already).

    Raises :class:`SolveError` with fewer than two keyframes, :class:`StaleDataError` on stale
    data and :class:`DeformError` when the animated base cannot be sampled.
    """
    state.check_fingerprint(obj, snap)
    kfs = solve_keyframes(obj)
    keys = [state.read_keyframe(obj, snap, k.uid) for k in kfs]
    nF = snap.mesh.nF
    flags = np.zeros((len(kfs) - 1, nF), dtype=np.int8)
    has = np.zeros(len(kfs) - 1, dtype=bool)
    for s in range(len(kfs) - 1):
        if _local_pair(kfs[s], kfs[s + 1]):
            f = state.read_face_flag(obj, kfs[s + 1].uid)
            if f is not None:
                flags[s], has[s] = f, True
    payload = {
        "task": np.array("interpolate"),
        "V": snap.mesh.V,
        "F": snap.mesh.F,
        "omega": np.stack([k.omega for k in keys]),
        "amp": np.stack([k.amp for k in keys]),
        "z": np.stack([k.z for k in keys]),
        "face_flag": flags,
        "has_flag": has,
        "n_frames": np.array(int(n_frames)),
    }
    if getattr(obj.cwf, "deforming", False):
        from . import deform

        payload["positions"] = deform.sample_guide_positions(obj, [k.frame for k in kfs], int(n_frames), scene, sampled)
    return payload, kfs


def apply_result(obj, snap: bridge.MeshSnapshot, kfs: list, result: dict, *, deforming: bool | None = None,
                 provisional: bool = False) -> state.Solution:
    """Store a solve result on ``obj`` (main thread only).

    ``deforming``: whether the payload carried per-frame positions (default: the object's setting).
    ``provisional``: the best result so far of a solve still running (flagged as such: the bake
    refuses it unless asked); a complete result (the default) clears the flag.
    """
    z = np.asarray(result["z"])
    om = np.asarray(result["omega"])
    nseg = len(kfs) - 1
    if z.shape[0] != nseg or z.shape[2] != snap.mesh.nV or om.shape[2] != snap.mesh.nE:
        raise ValueError(f"solve result has shape z {z.shape}, omega {om.shape}; expected {nseg} segments")
    sol = state.Solution(
        key_uids=[k.uid for k in kfs],
        key_frames=[k.frame for k in kfs],
        z=z,
        omega=om,
        times=np.asarray(result.get("times", np.tile(np.linspace(0, 1, z.shape[1]), (nseg, 1)))),
        digest=state.keyframes_digest(obj, kfs),
        fingerprint=snap.fingerprint,
        provisional=provisional,
    )
    state.write_solution(obj, sol)
    # the bake must use the geometry the solve used: record whether it was on a deforming base
    if deforming is None:
        deforming = bool(getattr(obj.cwf, "deforming", False))
    obj.data[state.SOLVE_KEY]["deforming"] = int(deforming)
    return sol
