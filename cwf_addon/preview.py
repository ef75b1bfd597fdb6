"""Viewport preview: a low-level upsampled copy of the coarse object showing the wrinkles.

The preview object ``<name>_CWF_Preview`` (parented to the coarse object) is rebuilt from the
solver's ``Upsampler`` at the add-on's preview level.  A ``frame_change_post`` handler updates
its vertex positions for the current frame: the solved guide frames resampled to one state per
timeline frame between consecutive keyframes, or, before a solve, the keyframe at or before the
frame.  In ``EDIT`` mode it shows the active keyframe with its patches' edits applied.

Colour attributes on the preview (float colours, point/corner domain):
``cwf_amplitude`` (|z| / max |z|, dark blue -> yellow), ``cwf_phase`` (hue = arg z), and
``cwf_singularities`` (red corners on faces around which the phase winds by a nonzero
multiple of 2 pi, grey elsewhere).
"""

from __future__ import annotations

import hashlib

import bpy
import numpy as np
from bpy.app.handlers import persistent

from ..pipeline.errors import KeyframeError
from ..solver.interpolate import singularity_count
from ..solver.mesh import TriMesh
from ..solver.upsample import Upsampler
from . import bridge, state
from .bake_writers import fill_mesh, read_evaluated_positions

PREVIEW_SUFFIX = "_CWF_Preview"
_UPSAMPLERS: dict[tuple, tuple[Upsampler, TriMesh]] = {}
_RESAMPLED: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}


def upsampler(snap: bridge.MeshSnapshot, levels: int):
    """Cached ``solver.upsample.Upsampler`` for this topology and level."""
    return _cached(snap, levels)[0]


def _cached(snap: bridge.MeshSnapshot, levels: int) -> tuple[Upsampler, TriMesh]:
    """``(Upsampler, fine TriMesh)`` for this topology and level; the fine mesh gives the
    edges/face-edge tables that ``singularity_count`` needs, built once per topology."""
    key = (snap.fingerprint, int(levels))
    hit = _UPSAMPLERS.get(key)
    if hit is None:
        up = Upsampler(snap.mesh.V, snap.mesh.F, levels)  # levels 0: the coarse mesh itself
        hit = (up, TriMesh(up.positions, up.faces))
        if len(_UPSAMPLERS) > 8:
            _UPSAMPLERS.clear()
        _UPSAMPLERS[key] = hit
    return hit


def preview_levels(context: bpy.types.Context | None = None) -> int:
    from .preferences import get_preferences

    return int(get_preferences(context).preview_levels)


def _segment_states(sol: state.Solution, seg: int) -> tuple[np.ndarray, np.ndarray]:
    """``(z (n_out, nV), omega (n_out, nE))``: one state per timeline frame of segment ``seg``."""
    f0, f1 = sol.key_frames[seg], sol.key_frames[seg + 1]
    n_out = f1 - f0 + 1
    # keyed by the frames' content, not only the keyframes' digest: a solve's provisional results
    # and its final one share the digest (about 1 ms for 2,562 vertices x 9 frames)
    h = hashlib.blake2b(np.ascontiguousarray(sol.z[seg]).tobytes(), digest_size=12)
    h.update(np.ascontiguousarray(sol.times[seg]).tobytes())
    key = (sol.digest, seg, n_out, h.hexdigest())
    hit = _RESAMPLED.get(key)
    if hit is not None:
        return hit
    z, om = sol.z[seg], sol.omega[seg]
    n_in = z.shape[0]
    if n_out == n_in and np.allclose(sol.times[seg], np.linspace(0.0, 1.0, n_in)):
        out = (z, om)
    else:
        from ..solver.interpolate import GuideFrames, resample

        gf = GuideFrames(times=sol.times[seg], z=z, omega=om, amp=np.abs(z))
        r = resample(gf, n_out)
        out = (np.asarray(r.z), np.asarray(r.omega))
    if len(_RESAMPLED) > 16:
        _RESAMPLED.clear()
    _RESAMPLED[key] = out
    return out


def state_at_frame(obj: bpy.types.Object, snap: bridge.MeshSnapshot, frame: int) -> tuple[np.ndarray, np.ndarray, str]:
    """``(omega (nE,), z (nV,), label)`` to show at timeline ``frame`` (solver edge order)."""
    sol = state.read_solution(obj)
    if sol is not None and state.solution_is_current(obj, sol):
        frames = sol.key_frames
        fc = min(max(frame, frames[0]), frames[-1])
        seg = min(int(np.searchsorted(frames, fc, side="right")) - 1, sol.n_segments - 1)
        zs, oms = _segment_states(sol, seg)
        i = fc - frames[seg]
        return oms[i], zs[i], f"solved frame {fc}"
    kfs = state.sorted_keyframes(obj)
    if not kfs:
        raise KeyframeError("No keyframes: generate wrinkles first")
    before = [k for k in kfs if k.frame <= frame]
    kf = before[-1] if before else kfs[0]
    key = state.read_keyframe(obj, snap, kf.uid)
    return key.omega, key.z, f"keyframe '{kf.name}'" + (" (not solved)" if sol is None else " (solve out of date)")


def _ramp(t: np.ndarray) -> np.ndarray:
    """Dark blue -> teal -> yellow ramp, ``(n, 4)`` RGBA from ``t`` in [0, 1]."""
    t = np.clip(t, 0.0, 1.0)[:, None]
    lo = np.array([0.05, 0.03, 0.35])
    mid = np.array([0.1, 0.55, 0.55])
    hi = np.array([0.98, 0.9, 0.15])
    rgb = np.where(t < 0.5, lo + (mid - lo) * (t / 0.5), mid + (hi - mid) * ((t - 0.5) / 0.5))
    return np.concatenate([rgb, np.ones_like(t)], axis=1)


def _hue(phase: np.ndarray) -> np.ndarray:
    """Hue wheel (full saturation) of ``phase`` radians, ``(n, 4)`` RGBA."""
    h = (phase / (2 * np.pi)) % 1.0
    k = (np.array([5.0, 3.0, 1.0])[None, :] + h[:, None] * 6.0) % 6.0
    rgb = 1.0 - np.clip(np.minimum(k, 4.0 - k), 0.0, 1.0)
    return np.concatenate([rgb, np.ones((h.size, 1))], axis=1)


def colour_arrays(mesh: TriMesh, z: np.ndarray) -> dict[str, np.ndarray]:
    """Per-point amplitude/phase colours and per-corner singularity colours (float32, flattened)
    of ``z (nV,) complex`` on the fine ``mesh`` (corners in ``mesh.F`` order)."""
    r = np.abs(z)
    amp = _ramp(r / max(float(r.max()), 1e-30))
    ph = _hue(np.angle(z))
    w = singularity_count(mesh, None, z)  # phase winding number per face (0: no singularity)
    corner = np.tile(np.array([0.35, 0.35, 0.35, 1.0]), (mesh.F.size, 1))
    hot = np.repeat(w != 0, 3)
    corner[hot] = np.array([1.0, 0.05, 0.05, 1.0])
    return {
        "cwf_amplitude": amp.astype(np.float32).ravel(),
        "cwf_phase": ph.astype(np.float32).ravel(),
        "cwf_singularities": corner.astype(np.float32).ravel(),
        "_n_singular": np.array([int(np.count_nonzero(w))]),
    }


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


def _deformed_base(obj: bpy.types.Object, depsgraph, n_vertices: int) -> np.ndarray | None:
    """``(nV, 3) float64`` evaluated positions of ``obj`` at the current frame, or None when the
    evaluated mesh does not keep the coarse topology (then the preview rides on the rest mesh)."""
    co = read_evaluated_positions(obj, depsgraph)
    return co.astype(np.float64) if co.shape[0] == n_vertices else None


def update_preview(
    obj: bpy.types.Object, scene: bpy.types.Scene, *, mode: str | None = None, edit=None, depsgraph=None
) -> dict:
    """Show ``obj``'s wrinkles for ``scene.frame_current`` (or an edit) on its preview object.

    ``edit``: an ``EditResult`` to show instead (live edit preview).  Returns a small report
    ``{"label", "n_vertices", "n_singular"}``.  Raises ``bridge.MeshError``/``ValueError`` with
    a readable message.
    """
    snap = bridge.snapshot(obj)
    state.check_fingerprint(obj, snap)
    mode = mode or obj.cwf.preview_mode
    if edit is None and mode == "EDIT" and len(obj.cwf.keyframes):
        from .workflow import compute_edit

        kf = obj.cwf.keyframes[obj.cwf.active_keyframe]
        edit = compute_edit(obj, snap, kf)
    if edit is not None:
        omega, z, label = edit.key.omega, edit.key.z, "edit preview"
    else:
        omega, z, label = state_at_frame(obj, snap, scene.frame_current)
    up, fine = _cached(snap, preview_levels())
    # a deforming base: the wrinkles ride on this frame's evaluated surface, as in the bake
    V_t = _deformed_base(obj, depsgraph, snap.mesh.nV) if getattr(obj.cwf, "deforming", False) else None
    fr = up.frame(omega, z, V=V_t)
    pos = fr.displaced(obj.cwf.preview_scale)
    prev = ensure_preview_object(scene, obj)
    me = prev.data
    faces = np.asarray(up.faces)
    if len(me.vertices) != pos.shape[0] or len(me.polygons) != faces.shape[0]:
        fill_mesh(me, pos, faces, smooth=False)
    else:
        me.vertices.foreach_set("co", pos.astype(np.float32).ravel())
    cols = colour_arrays(fine, np.asarray(fr.z))
    for name, domain in (("cwf_amplitude", "POINT"), ("cwf_phase", "POINT"), ("cwf_singularities", "CORNER")):
        a = me.color_attributes.get(name)
        if a is None:
            a = me.color_attributes.new(name, "FLOAT_COLOR", domain)
        a.data.foreach_set("color", cols[name])
    active = me.color_attributes.get(obj.cwf.preview_color)
    if active is not None:
        me.color_attributes.active_color = active
    me.update()
    return {"label": label, "n_vertices": int(pos.shape[0]), "n_singular": int(cols["_n_singular"][0])}


def refresh_safely(obj: bpy.types.Object, scene: bpy.types.Scene, depsgraph=None) -> None:
    """Update the preview if the object has one; swallow errors (called from UI callbacks)."""
    if obj.cwf.preview_object is None or not len(obj.cwf.keyframes):
        return
    try:
        update_preview(obj, scene, depsgraph=depsgraph)
    except Exception as exc:  # a half-edited setting must not break the UI; the panel shows state
        print(f"CWF preview: {exc}")


@persistent
def _on_frame_change(scene: bpy.types.Scene, depsgraph=None) -> None:
    for obj in scene.objects:
        if obj.type != "MESH" or not hasattr(obj, "cwf"):
            continue
        cwf = obj.cwf
        if cwf.preview_object is None or cwf.preview_mode != "TIMELINE" or not len(cwf.keyframes):
            continue
        prev = cwf.preview_object
        if prev.hide_viewport or prev.name not in scene.objects or (
            bpy.context.view_layer is not None and not prev.visible_get()
        ):
            continue  # nobody sees it: don't rebuild a hidden preview on every frame change
        refresh_safely(obj, scene, depsgraph)


def register() -> None:
    if _on_frame_change not in bpy.app.handlers.frame_change_post:
        bpy.app.handlers.frame_change_post.append(_on_frame_change)


def unregister() -> None:
    if _on_frame_change in bpy.app.handlers.frame_change_post:
        bpy.app.handlers.frame_change_post.remove(_on_frame_change)
    _UPSAMPLERS.clear()
    _RESAMPLED.clear()
