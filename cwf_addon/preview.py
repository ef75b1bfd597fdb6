"""Viewport preview: an upsampled copy of the coarse object showing the wrinkles.

The preview object ``<name>_CWF_Preview`` (parented to the coarse object) shows the wrinkles of
the current frame: the solved guide frames blended to the frame (between consecutive keyframes),
or, before a solve, the keyframe at or before the frame; in ``EDIT`` mode the active keyframe
with its patches' edits applied.  A ``frame_change_post`` handler updates it on every frame
change.

Always the current mesh (issue 24, item 1): the upsampler is cached by everything the preview
depends on: the mesh's topology (fingerprint), its positions and triangulation (a digest of the
solver's arrays), and the level.  Each frame change reads the coarse positions, corners and edges
(attribute copies, ~0.05 ms at 10K vertices) and compares them with those the cached snapshot was
made from, so an Edit Mode edit, a sculpt or a script's change is seen at the next refresh, and
two objects share an upsampler only when all of that is equal.  The wrinkle scale, the solve and
the frame are applied per refresh; nothing is cached across them.  A ``depsgraph_update_post``
handler refreshes a preview whose object's mesh changed outside Edit Mode (e.g. on leaving it).

Light (issue 24, item 4): the level follows a vertex budget (the add-on preference *Preview
Vertices*, ``pipeline.settings``; default 50,000): the most levels whose mesh stays within it
(``pipeline.preview_budget``; a third of it on a moving base, whose geometry is upsampled anew
every frame).  The preview object records what it shows in its ID property
``cwf_preview`` (``levels``, ``vertices``, ``budget``) for the panel.  A solve's provisional
results go through :func:`refresh_in_background`: the frame's positions and colours are computed
in a worker thread (numpy only) and written on the main thread (:func:`apply_pending`).  While a
solve or bake samples a moving base (``deform.is_sampling``) the handlers do nothing.

Colour attributes on the preview (float colours, point/corner domain):
``cwf_amplitude`` (|z| / max |z|, dark blue -> yellow), ``cwf_phase`` (hue = arg z), and
``cwf_singularities`` (red corners on faces around which the phase winds by a nonzero
multiple of 2 pi, grey elsewhere).
"""

from __future__ import annotations

import hashlib
import logging
import time
from collections import OrderedDict
from concurrent import futures
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import bpy
import numpy as np
from bpy.app.handlers import persistent

from ..pipeline import settings
from ..pipeline.errors import CWFError, KeyframeError, MeshError, user_errors
from ..pipeline.preview_budget import levels_for_budget
from ..solver.deforming import lerp_in_time
from ..solver.upsample import Upsampler
from . import bridge, deform, events, state
from .bake_writers import fill_mesh

log = logging.getLogger(__name__)

PREVIEW_SUFFIX = "_CWF_Preview"
#: ID property of the preview object: what it shows (``levels``, ``vertices``, ``budget``)
INFO_KEY = "cwf_preview"
COLOURS = (("cwf_amplitude", "POINT"), ("cwf_phase", "POINT"), ("cwf_singularities", "CORNER"))


# --------------------------------------------------------------------------- the coarse mesh
@dataclass(eq=False)
class Base:
    """The coarse mesh a preview is made from and the arrays it was read from.

    ``co (nV*3,) float32``, ``corners (nLoops,) int32``, ``edges (nE*2,) int32`` as Blender stores
    them, ``tris`` the stored triangulation (``bridge.TRIS_KEY``) or None; ``key`` the fingerprint
    and a SHA-1 of the solver's ``V``/``F``: two bases with the same key upsample alike.
    """

    co: np.ndarray
    corners: np.ndarray
    edges: np.ndarray
    tris: np.ndarray | None
    snap: bridge.MeshSnapshot
    key: str

    def matches(self, co: np.ndarray, corners: np.ndarray, edges: np.ndarray, tris: np.ndarray | None) -> bool:
        return (
            np.array_equal(self.co, co) and np.array_equal(self.corners, corners)
            and np.array_equal(self.edges, edges)
            and (self.tris is None) == (tris is None) and (tris is None or np.array_equal(self.tris, tris))
        )


_BASES: dict[int, Base] = {}  # by Mesh.session_uid


def _stored_tris(me: bpy.types.Mesh) -> np.ndarray | None:
    g = me.get(bridge.TRIS_KEY)
    return None if g is None else np.asarray(g["faces"], dtype=np.int32)


def base(obj: bpy.types.Object) -> Base:
    """The coarse snapshot of ``obj`` as it is now (cached while its mesh is unchanged).

    Raises ``bridge.MeshError`` for a mesh CWF cannot use.  In Edit Mode the edit-mesh is
    flushed first (as ``bridge.snapshot`` does)."""
    if obj.mode == "EDIT":
        obj.update_from_editmode()
    me = obj.data
    arrays = (bridge.read_positions_f32(me), bridge.read_corner_verts(me), bridge.read_edges_i32(me), _stored_tris(me))
    hit = _BASES.get(me.session_uid)
    if hit is not None and hit.matches(*arrays):
        return hit
    snap = bridge.snapshot(obj)
    h = hashlib.sha1(snap.fingerprint.encode())
    h.update(np.ascontiguousarray(snap.mesh.V, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(snap.mesh.F, dtype=np.int64).tobytes())
    b = Base(*arrays, snap=snap, key=h.hexdigest())
    if len(_BASES) >= 64:
        _BASES.clear()
    _BASES[me.session_uid] = b
    return b


# --------------------------------------------------------------------------- the fine mesh
@dataclass(eq=False)
class Fine:
    """A cached upsampling: ``up`` (``solver.upsample.Upsampler``, thread-safe per call) and its
    fine ``faces (nF', 3) int64``."""

    up: Upsampler
    levels: int

    @property
    def faces(self) -> np.ndarray:
        return self.up.faces

    @property
    def n_vertices(self) -> int:
        return int(self.up.n_vertices)


_FINE: OrderedDict[tuple[str, int], Fine] = OrderedDict()
#: fine vertices kept in :data:`_FINE` at most (about 2 KB each, ``solver.upsample``); the newest stays
FINE_CACHE_VERTICES = 1_000_000


def fine_mesh(b: Base, levels: int) -> Fine:
    """The upsampling of ``b`` by ``levels`` (cached by ``(b.key, levels)``, least recently used out)."""
    key = (b.key, int(levels))
    hit = _FINE.get(key)
    if hit is not None:
        _FINE.move_to_end(key)
        return hit
    with user_errors(MeshError, "Cannot preview: "):  # the upsampler's refusal (a non-manifold vertex, memory)
        fine = Fine(Upsampler(b.snap.mesh.V, b.snap.mesh.F, int(levels)), int(levels))  # levels 0: the coarse mesh
    _FINE[key] = fine
    while len(_FINE) > 1 and sum(f.n_vertices for f in _FINE.values()) > FINE_CACHE_VERTICES:
        _FINE.popitem(last=False)
    return fine


# --------------------------------------------------------------------------- the level
def preview_budget(context: bpy.types.Context | None = None) -> int:
    """The preview's vertex budget (add-on preference ``preview_vertices``), checked."""
    from .preferences import get_preferences

    return int(settings.check("preview_vertices", get_preferences(context).preview_vertices))


def levels_for(snap: bridge.MeshSnapshot, budget: int | None = None, *, moving: bool = False) -> int:
    """The preview's level for ``snap`` under ``budget`` vertices (default: the preference);
    ``moving``: on a moving base (a third of the budget, ``pipeline.preview_budget``)."""
    budget = preview_budget() if budget is None else int(settings.check("preview_vertices", budget))
    m = snap.mesh
    return levels_for_budget(m.nV, m.nE, m.nF, budget, moving=moving)


def preview_info(obj: bpy.types.Object) -> dict | None:
    """What ``obj``'s preview shows, ``{"levels", "vertices", "budget"}`` (ints), or None (no
    preview yet).  Reads one ID property: cheap enough for a panel's ``draw()``."""
    prev = obj.cwf.preview_object
    g = prev.get(INFO_KEY) if prev is not None else None
    return None if g is None else {k: int(g[k]) for k in ("levels", "vertices", "budget")}


# --------------------------------------------------------------------------- the frame's state
def solved_state(key_frames, z: np.ndarray, omega: np.ndarray, times: np.ndarray, frame: int):
    """``(omega (nE,), z (nV,), shown_frame)`` of a solve (``z (n_seg, n, nV)``, ``omega (n_seg,
    n, nE)``, ``times (n_seg, n)``, ``key_frames (n_seg + 1,)``) at scene ``frame``: the guide
    frames blended to the frame as the bake's ``pipeline.timeline`` does (``resample``: linear in
    time), held at the first/last keyframe outside the solved span."""
    frames = [int(f) for f in key_frames]
    fc = min(max(int(frame), frames[0]), frames[-1])
    seg = min(int(np.searchsorted(frames, fc, side="right")) - 1, len(frames) - 2)
    f0, f1 = frames[seg], frames[seg + 1]
    tau = np.linspace(0.0, 1.0, f1 - f0 + 1)[fc - f0 : fc - f0 + 1]
    zs = lerp_in_time(times[seg], z[seg], tau)[0]
    om = lerp_in_time(times[seg], omega[seg], tau)[0]
    return om, zs, fc


def _current_solution(obj: bpy.types.Object, snap: bridge.MeshSnapshot) -> tuple[state.Solution | None, bool]:
    """The stored solve and whether it is current (the keyframes and topology it was made for)."""
    sol = state.read_solution(obj)
    return sol, sol is not None and sol.fingerprint == snap.fingerprint and sol.digest == state.keyframes_digest(obj)


def state_at_frame(obj: bpy.types.Object, snap: bridge.MeshSnapshot, frame: int) -> tuple[np.ndarray, np.ndarray, str]:
    """``(omega (nE,), z (nV,), label)`` to show at timeline ``frame`` (solver edge order)."""
    sol, current = _current_solution(obj, snap)
    if current:
        om, z, fc = solved_state(sol.key_frames, sol.z, sol.omega, sol.times, frame)
        return om, z, f"solved frame {fc}"
    kfs = state.sorted_keyframes(obj)
    if not kfs:
        raise KeyframeError("No keyframes: generate wrinkles first")
    before = [k for k in kfs if k.frame <= frame]
    kf = before[-1] if before else kfs[0]
    key = state.read_keyframe(obj, snap, kf.uid)
    return key.omega, key.z, f"keyframe '{kf.name}'" + (" (not solved)" if sol is None else " (solve out of date)")


# --------------------------------------------------------------------------- colours
_RAMP_X = np.array([0.0, 0.5, 1.0])
_RAMP_RGB = np.array([[0.05, 0.03, 0.35], [0.1, 0.55, 0.55], [0.98, 0.9, 0.15]])  # dark blue, teal, yellow
_GREY, _RED = (0.35, 0.35, 0.35, 1.0), (1.0, 0.05, 0.05, 1.0)


def _ramp(t: np.ndarray) -> np.ndarray:
    """Dark blue -> teal -> yellow ramp, ``(n, 4) float32`` RGBA from ``t`` in [0, 1]."""
    out = np.ones((t.size, 4), dtype=np.float32)
    for c in range(3):
        out[:, c] = np.interp(t, _RAMP_X, _RAMP_RGB[:, c])
    return out


def _hue(phase: np.ndarray) -> np.ndarray:
    """Hue wheel (full saturation and value) of ``phase`` radians, ``(n, 4) float32`` RGBA: hue
    ``h = 6 phase / 2 pi`` in [0, 6), ``r = |h - 3| - 1``, ``g = 2 - |h - 2|``, ``b = 2 - |h - 4|``
    clipped to [0, 1] (HSV to RGB at s = v = 1)."""
    h = np.asarray(phase, dtype=np.float32) * np.float32(3.0 / np.pi)
    h += np.float32(6.0) * (h < 0)
    out = np.ones((h.size, 4), dtype=np.float32)
    out[:, 0] = np.abs(h - np.float32(3.0)) - np.float32(1.0)
    out[:, 1] = np.float32(2.0) - np.abs(h - np.float32(2.0))
    out[:, 2] = np.float32(2.0) - np.abs(h - np.float32(4.0))
    np.clip(out[:, :3], 0.0, 1.0, out=out[:, :3])
    return out


def face_winding(faces: np.ndarray, z: np.ndarray, phase: np.ndarray | None = None) -> np.ndarray:
    """``(nF,) int64`` winding number of arg ``z`` around each CCW face ``faces (nF, 3)`` (what
    ``solver.interpolate.singularity_count`` gives without a 1-form, without its edge tables).

    Each edge's phase difference ``d = arg z_b - arg z_a`` lies in (-2 pi, 2 pi); wrapped to
    (-pi, pi] it is ``d - 2 pi k`` with ``k = [d > pi] - [d <= -pi]``.  The unwrapped differences
    around a face sum to zero, so the winding ``sum(wrapped) / 2 pi`` is ``-sum(k)``: integers,
    no division or rounding.  ``phase``: ``np.angle(z)`` if already computed."""
    ph = np.angle(z) if phase is None else phase
    p = ph[np.asarray(faces).T]  # (3, nF)
    d = p[[1, 2, 0]] - p
    return (np.count_nonzero(d <= -np.pi, axis=0) - np.count_nonzero(d > np.pi, axis=0)).astype(np.int64)


def colour_arrays(mesh, z: np.ndarray) -> dict[str, np.ndarray]:
    """Per-point amplitude/phase colours and per-corner singularity colours (float32, flattened)
    of ``z (nV,) complex`` on the fine mesh (``faces (nF, 3)`` or anything with ``.F``; corners
    in face order); ``_n_singular`` the number of singular faces."""
    faces = np.asarray(getattr(mesh, "F", mesh))
    z = np.asarray(z)
    r = np.abs(z)
    ph = np.angle(z)
    hot = face_winding(faces, z, ph) != 0
    corners = np.empty((faces.shape[0], 12), dtype=np.float32)  # a face's 3 corners, RGBA each
    corners[:] = np.tile(np.float32(_GREY), 3)
    corners[hot] = np.tile(np.float32(_RED), 3)
    return {
        "cwf_amplitude": _ramp(r / max(float(r.max()), 1e-30)).ravel(),
        "cwf_phase": _hue(ph).ravel(),
        "cwf_singularities": corners.ravel(),
        "_n_singular": np.array([int(np.count_nonzero(hot))]),
    }


# --------------------------------------------------------------------------- compute and write
@dataclass(eq=False)
class Shown:
    """One computed preview frame: ``positions (nV'*3,) float32`` and :func:`colour_arrays`."""

    positions: np.ndarray
    colours: dict[str, np.ndarray]

    @property
    def n_singular(self) -> int:
        return int(self.colours["_n_singular"][0])


def compute(fine: Fine, omega: np.ndarray, z: np.ndarray, V: np.ndarray | None = None, scale: float = 1.0) -> Shown:
    """Upsample, displace and colour one frame (numpy only: safe in a worker thread).
    ``V (nV, 3)``: this frame's base positions (a deforming base), else the rest mesh."""
    fr = fine.up.frame(omega, z, V=V)
    return Shown(fr.displaced(scale).astype(np.float32).ravel(), colour_arrays(fine.faces, fr.z))


def ensure_preview_object(context_scene: bpy.types.Scene, obj: bpy.types.Object) -> bpy.types.Object:
    prev = obj.cwf.preview_object
    if prev is not None and prev.name in bpy.data.objects and prev.type == "MESH":
        return prev
    me = bpy.data.meshes.new(obj.name + PREVIEW_SUFFIX)
    prev = bpy.data.objects.new(obj.name + PREVIEW_SUFFIX, me)
    colls = obj.users_collection or (context_scene.collection,)
    for c in colls:
        c.objects.link(prev)
    prev.parent = obj
    prev.matrix_parent_inverse.identity()
    prev.hide_select = True  # editing happens on the coarse object
    obj.cwf.preview_object = prev
    return prev


def _set_positions(me: bpy.types.Mesh, pos: np.ndarray) -> None:
    a = me.attributes.get("position")
    if a is not None and len(a.data) * 3 == pos.size:
        a.data.foreach_set("vector", pos)  # a plain copy (``vertices.co`` converts item by item)
    else:
        me.vertices.foreach_set("co", pos)


def write(obj: bpy.types.Object, scene: bpy.types.Scene, fine: Fine, shown: Shown, budget: int) -> bpy.types.Object:
    """Write ``shown`` into ``obj``'s preview object (created if needed; main thread only)."""
    prev = ensure_preview_object(scene, obj)
    me = prev.data
    faces = fine.faces
    if len(me.vertices) != fine.n_vertices or len(me.polygons) != faces.shape[0]:
        fill_mesh(me, shown.positions.reshape(-1, 3), faces, smooth=False)
    else:
        _set_positions(me, shown.positions)
    for name, domain in COLOURS:
        a = me.color_attributes.get(name)
        if a is None:
            a = me.color_attributes.new(name, "FLOAT_COLOR", domain)
        a.data.foreach_set("color", shown.colours[name])
    active = me.color_attributes.get(obj.cwf.preview_color)
    if active is not None and me.color_attributes.active_color != active:
        me.color_attributes.active_color = active
    me.update()
    info = {"levels": fine.levels, "vertices": fine.n_vertices, "budget": int(budget)}
    if preview_info(obj) != info:
        prev[INFO_KEY] = info
    return prev


# --------------------------------------------------------------------------- update
_SEQ: dict[str, int] = {}  # per object name: bumped by every preview write (stale background results lose)


def _inputs(obj: bpy.types.Object, scene: bpy.types.Scene, mode: str | None, edit, budget: int | None):
    """What a refresh shows: ``(base, fine, omega, z, label, V_t, budget)`` (main thread)."""
    b = base(obj)
    state.check_fingerprint(obj, b.snap)
    mode = mode or obj.cwf.preview_mode
    if edit is None and mode == "EDIT" and len(obj.cwf.keyframes):
        from .workflow import compute_edit

        edit = compute_edit(obj, b.snap, obj.cwf.keyframes[obj.cwf.active_keyframe])
    if edit is not None:
        omega, z, label = edit.key.omega, edit.key.z, "edit preview"
    else:
        omega, z, label = state_at_frame(obj, b.snap, scene.frame_current)
    budget = preview_budget() if budget is None else int(settings.check("preview_vertices", budget))
    moving = bool(getattr(obj.cwf, "deforming", False))
    fine = fine_mesh(b, levels_for(b.snap, budget, moving=moving))
    # a deforming base: the wrinkles ride on this frame's sampled stack, as in the bake
    V_t = deform.evaluated_base(obj) if moving else None
    return b, fine, omega, z, label, V_t, budget


def update_preview(
    obj: bpy.types.Object, scene: bpy.types.Scene, *, mode: str | None = None, edit=None, depsgraph=None,
    budget: int | None = None,
) -> dict:
    """Show ``obj``'s wrinkles for ``scene.frame_current`` (or an edit) on its preview object.

    ``edit``: an ``EditResult`` to show instead (live edit preview).  ``budget``: preview
    vertices (default: the preference).  Returns ``{"label", "n_vertices", "n_singular",
    "levels"}``.  Raises a ``CWFError`` (``MeshError``, ``KeyframeError``...) with a readable message.
    ``depsgraph`` is accepted for the handlers' calls (the base is read from the context's).
    """
    b, fine, omega, z, label, V_t, budget = _inputs(obj, scene, mode, edit, budget)
    shown = compute(fine, omega, z, V_t, obj.cwf.preview_scale)
    write(obj, scene, fine, shown, budget)
    _SEQ[obj.name] = _SEQ.get(obj.name, 0) + 1
    return {"label": label, "n_vertices": fine.n_vertices, "n_singular": shown.n_singular, "levels": fine.levels}


def refresh_safely(obj: bpy.types.Object, scene: bpy.types.Scene, depsgraph=None) -> None:
    """Update the preview if the object has one; log errors (called from UI callbacks)."""
    if obj.cwf.preview_object is None or not len(obj.cwf.keyframes):
        return
    try:
        update_preview(obj, scene, depsgraph=depsgraph)
    except CWFError as exc:  # a mesh or setting the preview refuses: the panel shows the state (a bug raises)
        log.warning("CWF preview of '%s': %s", obj.name, exc)


def refresh_all(scene: bpy.types.Scene | None = None) -> int:
    """Refresh every shown preview of ``scene`` (default: the context's); returns how many."""
    scene = scene or bpy.context.scene
    n = 0
    for obj in _previewed(scene, "TIMELINE", "EDIT"):
        refresh_safely(obj, scene)
        n += 1
    return n


# --------------------------------------------------------------------------- in the background
@dataclass(eq=False)
class _Request:
    obj_name: str
    scene_name: str
    frame: int
    base: Base
    fine: Fine
    budget: int
    seq: int
    future: Future


_EXECUTOR: ThreadPoolExecutor | None = None
_PENDING: dict[str, _Request] = {}
#: seconds of main-thread work of the last :func:`refresh_in_background` and :func:`apply_pending`
LAST_COST = {"request_s": 0.0, "apply_s": 0.0}


def refresh_in_background(obj: bpy.types.Object, scene: bpy.types.Scene) -> bool:
    """Refresh ``obj``'s timeline preview without blocking the UI (for a solve's provisional results).

    Main thread, cheap (about 2 ms at 10K coarse vertices): reads the frame's state from the
    stored solve and submits the upsampling, displacement and colours to a worker thread;
    :func:`apply_pending` (run by a timer, or called directly) writes the result on the main
    thread.  A result is dropped if the preview was written since, the frame changed or the
    mesh changed.  Returns False (nothing done) if ``obj`` shows no timeline preview or its
    inputs cannot be read (logged)."""
    global _EXECUTOR
    t0 = time.perf_counter()
    if obj.cwf.preview_object is None or obj.cwf.preview_mode != "TIMELINE" or not len(obj.cwf.keyframes):
        return False
    try:
        b, fine, omega, z, _label, V_t, budget = _inputs(obj, scene, "TIMELINE", None, None)
    except CWFError as exc:
        log.warning("CWF preview of '%s': %s", obj.name, exc)
        return False
    if _EXECUTOR is None:
        _EXECUTOR = ThreadPoolExecutor(max_workers=1, thread_name_prefix="cwf-preview")
    old = _PENDING.pop(obj.name, None)
    if old is not None:
        old.future.cancel()  # a newer result replaces one not started yet
    fut = _EXECUTOR.submit(compute, fine, omega, z, V_t, float(obj.cwf.preview_scale))
    _PENDING[obj.name] = _Request(obj.name, scene.name, scene.frame_current, b, fine, budget, _SEQ.get(obj.name, 0), fut)
    if not bpy.app.timers.is_registered(_poll):
        bpy.app.timers.register(_poll, first_interval=0.02)
    LAST_COST["request_s"] = time.perf_counter() - t0
    return True


def apply_pending(wait: bool = False) -> int:
    """Write the finished background results (main thread); ``wait``: wait for the running ones
    first (tests, headless).  Returns how many previews were written."""
    t0 = time.perf_counter()
    written = 0
    for name, req in list(_PENDING.items()):
        if wait:
            futures.wait([req.future])  # never raises (a failure is reported below)
        if not req.future.done():
            continue
        del _PENDING[name]
        obj = bpy.data.objects.get(name)
        if req.future.cancelled() or obj is None or obj.cwf.preview_object is None:
            continue
        exc = req.future.exception()
        if isinstance(exc, CWFError):
            log.warning("CWF preview of '%s': %s", name, exc)
            continue
        if exc is not None:  # a bug in the worker thread: its traceback, here on the main thread
            log.error("CWF preview of '%s' failed in the background", name, exc_info=exc)
            continue
        scene = bpy.data.scenes.get(req.scene_name)
        if _SEQ.get(name, 0) != req.seq or scene is None or scene.frame_current != req.frame:
            continue  # the preview was written since (a frame change, an edit): that one is newer
        try:
            if base(obj) is not req.base:
                continue  # the mesh changed meanwhile
        except CWFError:  # the mesh changed into one the preview refuses: the next refresh says so
            continue
        write(obj, scene, req.fine, req.future.result(), req.budget)
        _SEQ[name] = req.seq + 1
        written += 1
    LAST_COST["apply_s"] = time.perf_counter() - t0
    return written


def _poll() -> float | None:
    try:
        apply_pending()
    except BaseException:  # a bug: Blender prints it and stops this timer; nothing is left pending
        _PENDING.clear()
        raise
    return 0.02 if _PENDING else None


# --------------------------------------------------------------------------- handlers
def _previewed(scene: bpy.types.Scene, *modes: str, among=None):
    """Objects of ``scene`` (or of ``among``) whose visible preview shows one of ``modes``."""
    view_layer = bpy.context.view_layer
    for obj in scene.objects if among is None else among:
        if obj.type != "MESH" or not hasattr(obj, "cwf"):
            continue
        cwf = obj.cwf
        if cwf.preview_object is None or cwf.preview_mode not in modes or not len(cwf.keyframes):
            continue
        prev = cwf.preview_object
        if prev.hide_viewport or prev.name not in scene.objects or (view_layer is not None and not prev.visible_get()):
            continue  # nobody sees it: don't rebuild a hidden preview
        yield obj


@persistent
def _on_frame_change(scene: bpy.types.Scene, depsgraph=None) -> None:
    if deform.is_sampling():
        return  # a solve or bake moves the frame to sample a moving base: it puts it back
    for obj in list(_previewed(scene, "TIMELINE")):
        refresh_safely(obj, scene, depsgraph)


@persistent
def _on_depsgraph_update(scene: bpy.types.Scene, depsgraph: bpy.types.Depsgraph) -> None:
    """A previewed object's mesh changed (outside Edit Mode): refresh its preview once."""
    if deform.is_sampling():
        return
    changed = {}
    for update in depsgraph.updates:
        if update.is_updated_geometry and isinstance(update.id, bpy.types.Object):
            obj = update.id.original
            changed[obj.name] = obj
    for obj in list(_previewed(scene, "TIMELINE", "EDIT", among=changed.values())):
        if obj.mode == "EDIT":
            continue
        me = obj.data
        hit = _BASES.get(me.session_uid)
        arrays = (bridge.read_positions_f32(me), bridge.read_corner_verts(me), bridge.read_edges_i32(me), _stored_tris(me))
        if hit is None or not hit.matches(*arrays):
            refresh_safely(obj, scene)


_HANDLERS = (
    (bpy.app.handlers.frame_change_post, _on_frame_change),
    (bpy.app.handlers.depsgraph_update_post, _on_depsgraph_update),
)


def register() -> None:
    for handlers, fn in _HANDLERS:
        if fn not in handlers:
            handlers.append(fn)
    events.subscribe(events.PREVIEW_SETTING_CHANGED, refresh_safely)
    events.subscribe(events.PREVIEW_BUDGET_CHANGED, refresh_all)


def unregister() -> None:
    global _EXECUTOR
    events.unsubscribe(events.PREVIEW_SETTING_CHANGED, refresh_safely)
    events.unsubscribe(events.PREVIEW_BUDGET_CHANGED, refresh_all)
    for handlers, fn in _HANDLERS:
        if fn in handlers:
            handlers.remove(fn)
    if bpy.app.timers.is_registered(_poll):
        bpy.app.timers.unregister(_poll)
    if _EXECUTOR is not None:
        _EXECUTOR.shutdown(wait=True, cancel_futures=True)
        _EXECUTOR = None
    _PENDING.clear()
    _SEQ.clear()
    _BASES.clear()
    _FINE.clear()
