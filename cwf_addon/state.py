"""CWF state stored on the coarse mesh, so it is saved with the .blend and restored by undo.

Keyframe ``uid`` (see ``properties.CWF_PG_keyframe``) owns these mesh attributes:

- ``cwf_k<uid>_omega``  FLOAT  / EDGE : omega in radians along Blender's edge direction
  (``MeshEdge.vertices[0] -> [1]``), converted to and from the solver's low->high order by
  ``bridge.EdgeMap``; on a mesh with quads or n-gons the diagonals CWF's triangulation adds
  (``EdgeMap.inner``, no Blender edges) are the float32 ID-property array
  ``mesh["_cwf_k<uid>_inner"]`` (solver order);
- ``cwf_k<uid>_amp``    FLOAT  / POINT: amplitude a (scene units);
- ``cwf_k<uid>_z``      FLOAT2 / POINT: (Re z, Im z), z = a * unit phase;
- ``.cwf_k<uid>_flag``  INT8   / FACE : the edit's face flags (1 patch, -1 interface, 0 untouched),
  only on edited keyframes with patches; per solver triangle, so on a mesh with quads or n-gons
  (more triangles than faces) it is the ID-property array ``mesh["_cwf_k<uid>_flag"]`` instead.

The triangulation itself is ``mesh[bridge.TRIS_KEY]`` when CWF split quads or n-gons (see
``bridge``); all of these are part of the mesh datablock, so save/reload and undo keep them.

Attributes are float32: the stored keyframe is what the solver reads, so results are
reproducible after save/reload.

The solve result (guide frames of every consecutive keyframe pair) is one hidden float64
ID-property group ``mesh["_cwf_solve"]`` (names starting with "_" are hidden from the
Custom Properties panel): ``z`` ``(n_seg, n_frames, nV, 2)``, ``omega`` ``(n_seg, n_frames, nE)``
in solver edge order, plus the keyframe uids/frames and a digest of the keyframe data it was
solved from, so stale results are detected; ``times`` ``(n_seg, n_frames)`` the guide times;
``provisional`` (1 while a UI solve still refines it, see ``operators.solve``; 0 or absent for a
complete solve): stored with the data it describes, so save/reload and undo keep it and the bake
refuses such a result unless asked (``bake_scene.load_solved``).

``mesh["_cwf_fingerprint"]`` is the topology fingerprint (``bridge.topology_fingerprint``) of
the mesh the data was written for; readers refuse data whose fingerprint no longer matches.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import bpy
import numpy as np

from ..pipeline.errors import KeyframeError, StaleDataError
from ..solver.keyframe import Keyframe
from .bridge import MeshSnapshot, store_triangles, topology_fingerprint

FP_KEY = "_cwf_fingerprint"
SOLVE_KEY = "_cwf_solve"


def attr_names(uid: int) -> dict[str, str]:
    return {
        "omega": f"cwf_k{uid}_omega",
        "amp": f"cwf_k{uid}_amp",
        "z": f"cwf_k{uid}_z",
        "flag": f".cwf_k{uid}_flag",
    }


def prop_names(uid: int) -> dict[str, str]:
    """ID properties of keyframe ``uid`` on a triangulated (quad / n-gon) mesh."""
    return {"inner": f"_cwf_k{uid}_inner", "flag": f"_cwf_k{uid}_flag"}


def _del_prop(me: bpy.types.Mesh, key: str) -> None:
    if key in me:
        del me[key]


def _ensure_attr(me: bpy.types.Mesh, name: str, dtype: str, domain: str) -> bpy.types.Attribute:
    a = me.attributes.get(name)
    if a is not None and (a.data_type != dtype or a.domain != domain):
        me.attributes.remove(a)
        a = None
    if a is None:
        a = me.attributes.new(name, dtype, domain)
    return a


def _write(me: bpy.types.Mesh, name: str, dtype: str, domain: str, values: np.ndarray) -> None:
    a = _ensure_attr(me, name, dtype, domain)
    field = "vector" if dtype == "FLOAT2" else "value"
    np_dtype = np.int8 if dtype == "INT8" else np.float32
    a.data.foreach_set(field, np.ascontiguousarray(values, dtype=np_dtype).ravel())


def _read(me: bpy.types.Mesh, name: str, n: int, width: int = 1, dtype: type = np.float32) -> np.ndarray:
    a = me.attributes.get(name)
    if a is None:
        raise KeyError(name)
    field = "vector" if a.data_type == "FLOAT2" else "value"
    out = np.empty(n * width, dtype=dtype)
    a.data.foreach_get(field, out)
    return out.reshape(n, width) if width > 1 else out


def stored_fingerprint(me: bpy.types.Mesh) -> str:
    return str(me.get(FP_KEY, ""))


def has_data(obj: bpy.types.Object) -> bool:
    return len(obj.cwf.keyframes) > 0 or SOLVE_KEY in obj.data


def check_fingerprint(obj: bpy.types.Object, snap: MeshSnapshot | None = None) -> None:
    """Raise :class:`StaleDataError` if CWF data exists for a different topology."""
    me = obj.data
    if not has_data(obj):
        return
    stored = stored_fingerprint(me)
    current = snap.fingerprint if snap is not None else topology_fingerprint(me)
    if stored and stored != current:
        raise StaleDataError(
            f"The mesh of '{obj.name}' was edited (vertices, edges or faces added, removed or reordered) "
            "since its wrinkle keyframes were made: the stored CWF data no longer fits. "
            "Undo the mesh edit, or remove the keyframes and generate new ones"
        )


def _stamp(obj: bpy.types.Object, snap: MeshSnapshot) -> None:
    obj.data[FP_KEY] = snap.fingerprint
    obj.cwf.fingerprint = snap.fingerprint
    store_triangles(obj.data, snap)


def _write_flag(me: bpy.types.Mesh, snap: MeshSnapshot, uid: int, face_flag: np.ndarray | None) -> None:
    """Per-triangle edit flags: a FACE attribute when the triangles are the faces, else an ID property."""
    attr, prop = attr_names(uid)["flag"], prop_names(uid)["flag"]
    if me.attributes.get(attr) is not None:
        me.attributes.remove(me.attributes[attr])
    _del_prop(me, prop)
    if face_flag is None:
        return
    if np.shape(face_flag) != (snap.mesh.nF,):
        raise ValueError(f"face_flag has shape {np.shape(face_flag)}; the mesh has {snap.mesh.nF} triangles")
    if snap.is_triangulated:
        me[prop] = np.ascontiguousarray(face_flag, dtype=np.int32)
    else:
        _write(me, attr, "INT8", "FACE", face_flag)


def write_keyframe_data(
    obj: bpy.types.Object, snap: MeshSnapshot, uid: int, key: Keyframe, face_flag: np.ndarray | None = None
) -> None:
    """Store ``key`` (solver order) in the attributes of keyframe ``uid``."""
    me = obj.data
    tm = snap.mesh
    omega = np.asarray(key.omega, dtype=np.float64)
    if omega.shape != (tm.nE,) or np.shape(key.amp) != (tm.nV,) or np.shape(key.z) != (tm.nV,):
        raise ValueError(
            f"keyframe arrays have shapes omega {omega.shape}, amp {np.shape(key.amp)}, z {np.shape(key.z)}; "
            f"the mesh has {tm.nE} edges and {tm.nV} vertices"
        )
    names = attr_names(uid)
    _write(me, names["omega"], "FLOAT", "EDGE", snap.edges.to_blender(omega))
    inner = prop_names(uid)["inner"]
    if snap.edges.inner.size:  # float32 values, as the attributes: reproducible after reload
        me[inner] = omega[snap.edges.inner].astype(np.float32).astype(np.float64)
    else:
        _del_prop(me, inner)
    _write(me, names["amp"], "FLOAT", "POINT", key.amp)
    z = np.asarray(key.z, dtype=np.complex128)
    _write(me, names["z"], "FLOAT2", "POINT", np.stack([z.real, z.imag], axis=1))
    _write_flag(me, snap, uid, face_flag)
    _stamp(obj, snap)


def read_keyframe(obj: bpy.types.Object, snap: MeshSnapshot, uid: int) -> Keyframe:
    """Keyframe ``uid`` in solver order (float64 arrays); refuses stale data."""
    check_fingerprint(obj, snap)
    me = obj.data
    tm = snap.mesh
    names = attr_names(uid)
    try:
        om_b = _read(me, names["omega"], snap.edges.to_solver.size).astype(np.float64)
        amp = _read(me, names["amp"], tm.nV).astype(np.float64)
        zz = _read(me, names["z"], tm.nV, 2).astype(np.float64)
        inner = np.array(me[prop_names(uid)["inner"]], dtype=np.float64) if snap.edges.inner.size else None
    except KeyError as exc:
        raise StaleDataError(
            f"Keyframe data attribute {exc} is missing on mesh '{me.name}' (deleted in the Attributes panel?)"
        ) from None
    if inner is not None and inner.size != snap.edges.inner.size:
        raise StaleDataError(f"Keyframe data '{prop_names(uid)['inner']}' on mesh '{me.name}' does not fit its triangulation")
    return Keyframe(omega=snap.edges.from_blender(om_b, inner), amp=amp, z=zz[:, 0] + 1j * zz[:, 1])


def keyframe_omega(obj: bpy.types.Object, uid: int) -> np.ndarray:
    """``(nE,) float32`` stored omega of keyframe ``uid`` in Blender's edge order (for reports)."""
    return _read(obj.data, attr_names(uid)["omega"], len(obj.data.edges))


def has_face_flag(obj: bpy.types.Object, uid: int) -> bool:
    """Whether keyframe ``uid`` has edit flags (a local edit), without reading them."""
    me = obj.data
    return prop_names(uid)["flag"] in me or me.attributes.get(attr_names(uid)["flag"]) is not None


def read_face_flag(obj: bpy.types.Object, uid: int) -> np.ndarray | None:
    """``(nT,) int8`` edit flags of keyframe ``uid`` per solver triangle, or None."""
    me = obj.data
    prop = prop_names(uid)["flag"]
    if prop in me:
        return np.array(me[prop], dtype=np.int8)
    name = attr_names(uid)["flag"]
    if me.attributes.get(name) is None:
        return None
    return _read(me, name, len(me.polygons), dtype=np.int8)


def remove_keyframe_data(me: bpy.types.Mesh, uid: int) -> None:
    for name in attr_names(uid).values():
        a = me.attributes.get(name)
        if a is not None:
            me.attributes.remove(a)
    for key in prop_names(uid).values():
        _del_prop(me, key)


def clear_all(me: bpy.types.Mesh) -> None:
    """Remove every CWF attribute and property from ``me`` (e.g. on a copied mesh)."""
    for name in [a.name for a in me.attributes if a.name.startswith(("cwf_k", ".cwf_"))]:
        me.attributes.remove(me.attributes[name])
    for key in [k for k in me.keys() if k.startswith("_cwf")]:
        del me[key]


def clear_object(obj: bpy.types.Object) -> None:
    """Remove all keyframes, patches and the solve of ``obj`` (its data and its records)."""
    clear_all(obj.data)
    obj.cwf.keyframes.clear()
    obj.cwf.fingerprint = ""
    obj.cwf.solved_digest = ""
    refresh_flags(obj)


def add_keyframe(
    obj: bpy.types.Object,
    snap: MeshSnapshot,
    key: Keyframe,
    *,
    frame: int,
    name: str | None = None,
    source_uid: int = -1,
    face_flag: np.ndarray | None = None,
    is_global: bool = True,
) -> bpy.types.PropertyGroup:
    """Append a keyframe to ``obj.cwf.keyframes`` with its data; make it active."""
    check_fingerprint(obj, snap)
    cwf = obj.cwf
    uid = cwf.next_uid
    write_keyframe_data(obj, snap, uid, key, face_flag)
    cwf.next_uid = uid + 1
    kf = cwf.keyframes.add()
    kf.uid = uid
    kf.frame = frame
    kf.name = name or f"Key {uid}"
    kf.source_uid = source_uid
    kf.is_global = is_global
    set_active_keyframe(obj, len(cwf.keyframes) - 1)
    refresh_flags(obj)
    return kf


def set_active_keyframe(obj: bpy.types.Object, index: int) -> None:
    """Make keyframe ``index`` the active one without moving the playhead (a step adding or
    removing keyframes is not the user picking one in the list)."""
    cwf = obj.cwf
    cwf.jump_on_select, jump = False, cwf.jump_on_select
    try:
        cwf.active_keyframe = index
    finally:
        cwf.jump_on_select = jump


def remove_keyframe(obj: bpy.types.Object, index: int) -> None:
    """Remove keyframe ``index`` of ``obj``, its patches' attributes and its data."""
    cwf = obj.cwf
    kf = cwf.keyframes[index]
    for i in reversed(range(len(kf.patches))):
        remove_patch(obj, kf, i)
    remove_keyframe_data(obj.data, kf.uid)
    cwf.keyframes.remove(index)
    set_active_keyframe(obj, min(index, len(cwf.keyframes) - 1) if len(cwf.keyframes) else 0)
    refresh_flags(obj)


def _next_patch_attr(me: bpy.types.Mesh) -> str:
    i = 0
    while me.attributes.get(f".cwf_patch{i}") is not None:
        i += 1
    return f".cwf_patch{i}"


def add_patch(
    obj: bpy.types.Object,
    kf: bpy.types.PropertyGroup,
    *,
    faces: np.ndarray | None = None,
    vertex_group: str = "",
    n_seed: int,
    **ops: float | int | bool,
) -> bpy.types.PropertyGroup:
    """Append a patch to keyframe ``kf``: seed ``faces (nF,) bool`` (stored in a hidden FACE
    attribute) or a vertex group, with its operation ``ops`` (``CWF_PG_patch`` fields)."""
    p = kf.patches.add()
    if faces is not None:
        name = _next_patch_attr(obj.data)
        a = obj.data.attributes.new(name, "BOOLEAN", "FACE")
        a.data.foreach_set("value", np.ascontiguousarray(faces, dtype=bool))
        p.source, p.face_attribute, p.name = "FACES", name, f"{n_seed} faces"
    else:
        p.source, p.vertex_group, p.name = "VERTEX_GROUP", vertex_group, vertex_group
    p.n_seed_faces = n_seed
    for k, v in ops.items():
        setattr(p, k, v)
    kf.active_patch = len(kf.patches) - 1
    return p


def remove_patch(obj: bpy.types.Object, kf: bpy.types.PropertyGroup, index: int) -> None:
    """Remove patch ``index`` of keyframe ``kf`` and its face attribute."""
    p = kf.patches[index]
    a = obj.data.attributes.get(p.face_attribute) if p.face_attribute else None
    if a is not None:
        obj.data.attributes.remove(a)
    kf.patches.remove(index)
    kf.active_patch = max(0, min(kf.active_patch, len(kf.patches) - 1))


def sorted_keyframes(obj: bpy.types.Object) -> list:
    """Keyframes in timeline order; raise :class:`KeyframeError` on two keyframes at one frame."""
    kfs = sorted(obj.cwf.keyframes, key=lambda k: k.frame)
    frames = [k.frame for k in kfs]
    dup = {f for f in frames if frames.count(f) > 1}
    if dup:
        raise KeyframeError(f"Two keyframes share frame {min(dup)}: move one of them")
    return kfs


def keyframes_digest(obj: bpy.types.Object, kfs: list | None = None) -> str:
    """Hash of the keyframes' frames and data: a solve result is current iff this matches."""
    me = obj.data
    kfs = kfs if kfs is not None else sorted(obj.cwf.keyframes, key=lambda k: k.frame)
    h = hashlib.sha1(stored_fingerprint(me).encode())
    for k in kfs:
        h.update(np.array([k.uid, k.frame], dtype=np.int64).tobytes())
        for nm in attr_names(k.uid).values():
            a = me.attributes.get(nm)
            if a is None:
                continue
            width = 2 if a.data_type == "FLOAT2" else 1
            n = len(a.data)
            dt = np.int8 if a.data_type == "INT8" else np.float32
            h.update(_read(me, nm, n, width, dt).tobytes())
        for key in prop_names(k.uid).values():
            if key in me:
                h.update(np.array(me[key], dtype=np.float64).tobytes())
    return h.hexdigest()[:20]


@dataclass
class Solution:
    """Guide frames of each keyframe pair (solver edge order)."""

    key_uids: list[int]
    key_frames: list[int]
    z: np.ndarray  # (n_seg, n_frames, nV) complex128
    omega: np.ndarray  # (n_seg, n_frames, nE) float64
    times: np.ndarray  # (n_seg, n_frames) float64 in [0, 1]
    digest: str
    fingerprint: str
    #: the best result so far of a solve that is still refining (or was stopped): not a result
    provisional: bool = False

    @property
    def n_segments(self) -> int:
        return self.z.shape[0]


def write_solution(obj: bpy.types.Object, sol: Solution) -> None:
    me = obj.data
    z = np.asarray(sol.z, dtype=np.complex128)
    me[SOLVE_KEY] = {
        "key_uids": [int(u) for u in sol.key_uids],
        "key_frames": [int(f) for f in sol.key_frames],
        "shape": [int(s) for s in z.shape] + [int(sol.omega.shape[-1])],
        "z": np.ascontiguousarray(np.stack([z.real, z.imag], axis=-1), dtype=np.float64).ravel(),
        "omega": np.ascontiguousarray(sol.omega, dtype=np.float64).ravel(),
        "times": np.ascontiguousarray(sol.times, dtype=np.float64).ravel(),
        "digest": sol.digest,
        "fingerprint": sol.fingerprint,
        "provisional": int(bool(sol.provisional)),
    }
    obj.cwf.solved_digest = sol.digest
    refresh_flags(obj)


def read_solution(obj: bpy.types.Object) -> Solution | None:
    me = obj.data
    g = me.get(SOLVE_KEY)
    if g is None:
        return None
    n_seg, n_fr, nV, nE = (int(s) for s in g["shape"])
    # np.array copies: a view of the ID property's buffer would dangle once it is replaced or freed
    zz = np.array(g["z"], dtype=np.float64).reshape(n_seg, n_fr, nV, 2)
    return Solution(
        key_uids=[int(u) for u in g["key_uids"]],
        key_frames=[int(f) for f in g["key_frames"]],
        z=zz[..., 0] + 1j * zz[..., 1],
        omega=np.array(g["omega"], dtype=np.float64).reshape(n_seg, n_fr, nE),
        times=np.array(g["times"], dtype=np.float64).reshape(n_seg, n_fr),
        digest=str(g["digest"]),
        fingerprint=str(g["fingerprint"]),
        provisional=bool(g.get("provisional", 0)),
    )


def is_provisional(obj: bpy.types.Object) -> bool:
    """Whether the stored solve of ``obj`` is a provisional one (cheap: for panels too)."""
    g = obj.data.get(SOLVE_KEY)
    return g is not None and bool(g.get("provisional", 0))


@dataclass
class SolveStash:
    """A copy of the stored solve of an object (``None`` items: it had none), taken before a UI
    solve writes provisional results over it, so a cancelled or failed solve puts it back."""

    group: dict | None
    solved_digest: str


def stash_solution(obj: bpy.types.Object) -> SolveStash:
    """Copy the stored solve (arrays copied: the ID property is replaced by the next write)."""
    g = obj.data.get(SOLVE_KEY)
    group = None
    if g is not None:
        group = {k: _plain(v) for k, v in g.items()}
    return SolveStash(group, obj.cwf.solved_digest)


def _plain(v: object) -> object:
    """An ID property value as a Python/numpy value that writes back as the same type."""
    if isinstance(v, (str, int, float)):
        return v
    if getattr(v, "typecode", "") in ("f", "d"):
        return np.array(v, dtype=np.float64)  # float arrays: copied at once (a buffer)
    return v.to_list() if hasattr(v, "to_list") else v


def restore_solution(obj: bpy.types.Object, stash: SolveStash) -> None:
    """Put back what :func:`stash_solution` copied (or remove the solve if there was none)."""
    me = obj.data
    if stash.group is None:
        if SOLVE_KEY in me:
            del me[SOLVE_KEY]
    else:
        me[SOLVE_KEY] = stash.group
    obj.cwf.solved_digest = stash.solved_digest
    refresh_flags(obj)


def clear_solution(obj: bpy.types.Object) -> None:
    if SOLVE_KEY in obj.data:
        del obj.data[SOLVE_KEY]
    obj.cwf.solved_digest = ""
    refresh_flags(obj)


def solution_is_current(obj: bpy.types.Object, sol: Solution | None = None) -> bool:
    sol = sol if sol is not None else read_solution(obj)
    return sol is not None and sol.digest == keyframes_digest(obj) and sol.fingerprint == topology_fingerprint(obj.data)


def refresh_flags(obj: bpy.types.Object, *, digest: bool = True) -> bool:
    """Recompute the status flags the panels read (``Object.cwf.topology_changed``,
    ``solve_current``), so ``draw()`` never hashes or reads mesh data.

    Called by the steps that change keyframes or the solve, and by ``status``'s handlers after a
    mesh edit or a file load.  ``digest=False`` (the depsgraph handler, which may run often) skips
    hashing the keyframe data: only a topology change can make the solve stale there.  The cost
    is O(1) for a mesh without CWF data.  Writes a flag only when it changes (a write tags the
    object for a depsgraph update, which would call the handler again); True when it wrote one.
    """
    cwf, me = obj.cwf, obj.data
    fp = stored_fingerprint(me) if has_data(obj) else ""
    changed = bool(fp) and fp != topology_fingerprint(me)
    if digest:
        current = bool(cwf.solved_digest) and SOLVE_KEY in me and not changed and cwf.solved_digest == keyframes_digest(obj)
    else:
        current = cwf.solve_current and not changed
    wrote = False
    for name, value in (("topology_changed", changed), ("solve_current", current)):
        if getattr(cwf, name) != value:
            setattr(cwf, name, value)
            wrote = True
    return wrote
