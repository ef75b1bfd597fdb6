"""The Generate panel's hints, computed outside ``draw()``.

``(auto wavelength, auto amplitude, share of the surface without wrinkles for the axis)`` need a
mesh snapshot, too slow for every redraw of a big mesh.  :func:`refresh_generate_hints` stores
them on ``Object.cwf`` (``hint_*``) with the inputs they came from (``hint_key``); ``status``'s
handlers call it after a mesh, transform or scene-settings change and after a file load.  The
panel shows a hint only while :func:`hint_key` still matches (cheap: counts and matrices).
"""

from __future__ import annotations

import bpy
import numpy as np

from ..pipeline.errors import CWFError
from . import bridge, workflow


def hint_key(obj: bpy.types.Object, g) -> str:
    """The inputs of the hints: mesh size, transform, the scene's direction and axis."""
    me = obj.data
    return repr((len(me.vertices), len(me.edges), len(me.polygons), tuple(round(c, 6) for c in g.axis),
                 g.direction, tuple(tuple(round(c, 9) for c in r) for r in obj.matrix_world)))


def refresh_generate_hints(obj: bpy.types.Object, scene: bpy.types.Scene) -> bool:
    """Recompute ``obj.cwf.hint_*`` for ``scene.cwf_generate`` when their inputs changed; True
    when it wrote them (the panel must be redrawn).

    A mesh the snapshot refuses gets no hint (``hint_key`` empty): the step names the problem
    when the user acts.  Writes only on a change (a write tags a depsgraph update)."""
    cwf, g = obj.cwf, scene.cwf_generate
    key = hint_key(obj, g)
    if cwf.hint_key == key:
        return False
    try:
        snap = bridge.snapshot(obj)
    except CWFError:  # a mesh CWF refuses: no hint (the step names the problem when the user acts)
        if cwf.hint_key:
            cwf.hint_key = ""
            return True
        return False
    scale = float(np.abs(np.array(obj.matrix_world.to_scale())).mean()) or 1.0
    M = np.array(obj.matrix_world.to_3x3(), dtype=np.float64)
    uniform = workflow.is_uniform(M)  # else in world space, as api.generate does
    wl, amp = workflow.auto_size(snap.mesh, scale, None if uniform else M)
    flat = 0.0
    if g.direction == "AXIS" and any(g.axis):
        if uniform:
            local = np.array(obj.matrix_world.to_3x3().inverted_safe() @ g.axis.copy(), dtype=np.float64)
            flat = workflow.no_wrinkle_share(snap.mesh, local)
        else:
            flat = workflow.no_wrinkle_share(snap.mesh, np.array(g.axis, dtype=np.float64), M)
    cwf.hint_wavelength, cwf.hint_amplitude, cwf.hint_flat_share = wl, amp, flat
    cwf.hint_key = key
    return True


def generate_hints(obj: bpy.types.Object, g) -> tuple[float, float, float] | None:
    """The stored hints if they are current for ``obj`` and ``g``, else None (never computes)."""
    cwf = obj.cwf
    if not cwf.hint_key or cwf.hint_key != hint_key(obj, g):
        return None
    return cwf.hint_wavelength, cwf.hint_amplitude, cwf.hint_flat_share


def cloth_frames_taken(obj: bpy.types.Object, every: int) -> list[int]:
    """The frames of a Keyframes from Cloth run (every ``every`` frames over the simulation's range,
    :func:`deform.keyframe_frames`) that already hold a generated keyframe, e.g. one made with
    Generate on a frame of the shot: the panel's button then regenerates them (``replace``, their
    patches kept) instead of a click that can only be refused.  Edited keyframes there are not
    listed: the operator refuses them, naming them.  Empty when the range is refused (the operator
    says why).  Cheap enough for ``draw()``: the modifier stack's first cache and the keyframe list."""
    from . import deform

    try:
        frames = set(deform.keyframe_frames(obj, None, every))
    except CWFError:
        return []
    return sorted(k.frame for k in obj.cwf.keyframes if k.frame in frames and k.source_uid < 0)
