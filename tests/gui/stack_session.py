"""Scripted real-UI session of a mirrored stack (Blender 4.3 under Xvfb, real event loop).

Half a cylinder (its cut on the Mirror plane x = 0) with a Mirror modifier, then a Subdivision
Surface.  In the sidebar's Wrinkles tab: **1. Generate** with the panel's defaults (World Axis Z,
along the cylinder), a global edit (Frequency Scale 1.5) and **Create Edited Keyframe**, the
**4. Solve** panel's stack line with Deforming Base off and on (``deform.describe_kept`` /
``describe``: Mirror is kept on the baked object), **Solve** in the background, then **Bake**
(PC2).  Checks: the baked object ``Tube_CWF`` carries a copy of the Mirror evaluated on top of
its Mesh Cache, and its evaluated vertex count is twice the fine mesh's, less the seam vertices
the Mirror merges; and that it merges every seam vertex (the baked half stays on the plane).  Screenshots (full size, cropped): the sidebar at its default width with Deforming Base
off and on, the viewport after the bake.  Exit code 0 = all checks passed.

Run with ``tests/gui/run_stack_session.sh OUT_DIR`` (builds and installs the worktree's extension).
"""

import math
import os
import sys
import time

import bpy
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # session_kit beside this file
from session_kit import Log, grab, guarded, mod, op, open_wrinkles_tab, view3d  # noqa: E402

argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
OUT = argv[0] if argv else "/tmp"
COLS, RINGS = 13, 9  # vertices around the half circle (both ends at x = 0) and along z
FRAMES = (1, 20)
bpy.context.preferences.view.show_splash = False
S = {"step": "setup", "rc": 0, "cycles": 0, "t": 0.0}
_LOG = Log("CWF_STACK:", S)
log, check = _LOG.log, _LOG.check


def obj():
    return bpy.data.objects["Tube"]


def job():
    return bpy.context.window_manager.cwf_job


def redraw():
    for area in bpy.context.window_manager.windows[0].screen.areas:
        area.tag_redraw()


def set_view(loc, dist, rot):
    from mathutils import Euler

    r3d = view3d()[1].spaces.active.region_3d
    r3d.view_perspective = "PERSP"
    r3d.view_location, r3d.view_distance, r3d.view_rotation = loc, dist, Euler(rot).to_quaternion()


def _setup():
    for o in list(bpy.data.objects):
        bpy.data.objects.remove(o)
    th = np.linspace(-math.pi / 2, math.pi / 2, COLS)
    z = np.linspace(0.0, 2.0, RINGS)
    V = [(max(math.cos(t), 0.0), math.sin(t), h) for h in z for t in th]  # cos(+-pi/2) exactly 0
    F = [(r * COLS + c, r * COLS + c + 1, (r + 1) * COLS + c + 1, (r + 1) * COLS + c)
         for r in range(RINGS - 1) for c in range(COLS - 1)]
    me = bpy.data.meshes.new("Tube")
    me.from_pydata(V, [], F)
    o = bpy.data.objects.new("Tube", me)
    bpy.context.scene.collection.objects.link(o)
    o.modifiers.new("Mirror", "MIRROR")  # about x = 0, merging the seam (Blender's defaults)
    o.modifiers.new("Subdivision", "SUBSURF")
    sc = bpy.context.scene
    sc.frame_start, sc.frame_end = FRAMES
    sc.frame_set(FRAMES[0])
    bpy.context.view_layer.objects.active = o
    o.select_set(True)
    _, area, _, _ = view3d()
    area.spaces.active.shading.type = "SOLID"
    bpy.ops.wm.save_as_mainfile(filepath=os.path.join(OUT, "stack_session.blend"))


def panel_shot(name, deforming):
    """Set Deforming Base, let the sidebar redraw twice (the panels below the grown one move into
    place on the second), then screenshot it at its default width.  None when done."""
    n = S.setdefault(name, 0)
    S[name] += 1
    if n == 0:
        obj().cwf.deforming = deforming
    if n < 2:
        redraw()
        return 1.0
    split = mod("cwf_addon.deform").stack_split(obj())
    line = split.describe() if deforming else split.describe_kept()
    ui = view3d()[3]
    log("Solve panel line:", repr(line), "sidebar", ui.width, "px wide")
    check("Mirror is kept on the baked object" in line and (not deforming or "Subdivision is replaced" in line),
          f"Deforming Base {'on' if deforming else 'off'}: the Solve panel says Mirror is kept")
    log("screenshot", grab(os.path.join(OUT, name + ".png"), ui))
    return None


def _step():  # noqa: C901, PLR0911 (one scripted session, step by step)
    st = S["step"]
    if st == "setup":
        _setup()
        S["step"] = "tab"
        return 0.5
    if st == "tab":
        return open_wrinkles_tab(S, check, "generate", 0.5)
    if st == "generate":
        r = op(bpy.ops.cwf.generate, "INVOKE_DEFAULT", True)
        check(r == {"FINISHED"} and len(obj().cwf.keyframes) == 1, f"Generate with the panel's defaults: {r}")
        kf = obj().cwf.keyframes[0]
        kf.edit_freq_scale = 1.5  # a global edit (no patch)
        r = op(bpy.ops.cwf.edit_keyframe, "INVOKE_DEFAULT", True)
        check(r == {"FINISHED"} and len(obj().cwf.keyframes) == 2,
              f"Create Edited Keyframe (frequency x1.5): {r}, keyframes at {[k.frame for k in obj().cwf.keyframes]}")
        S["step"] = "shot_off"
        return 0.5
    if st in ("shot_off", "shot_on"):
        dt = panel_shot("stack_ui_solve_" + st[5:], st == "shot_on")
        if dt is None:
            S["step"] = "shot_on" if st == "shot_off" else "solve"
            return 0.3
        return dt
    if st == "solve":
        obj().cwf.deforming = False  # nothing moves the tube: a static solve
        r = op(bpy.ops.cwf.solve, "INVOKE_DEFAULT", True)
        check(r == {"RUNNING_MODAL"}, f"Solve started in the background: {r}")
        S["t"], S["step"] = time.perf_counter(), "solving"
        return 0.2
    if st in ("solving", "baking"):
        if job().running:
            return 0.2
        log(f"{st[:-3]}e finished in {time.perf_counter() - S['t']:.1f} s")
        if st == "baking":
            S["step"] = "baked"
            return 0.5
        check(mod("cwf_addon.state").solution_is_current(obj()), "the solve is current")
        bpy.ops.wm.save_mainfile()
        r = op(bpy.ops.cwf.bake_pc2, "INVOKE_DEFAULT", True)
        check(r == {"RUNNING_MODAL"}, f"Bake (PC2, the Bake panel's button) started in the background: {r}")
        S["t"], S["step"] = time.perf_counter(), "baking"
        return 0.2
    if st == "baked":
        _check_baked()
        S["step"] = "shot_baked"
        return 1.5
    if st == "shot_baked":
        log("screenshot", grab(os.path.join(OUT, "stack_ui_baked.png"), view3d()[1], 800))
        set_view((0.0, -1.0, 1.6), 1.6, (1.15, 0.0, 0.0))  # the seam at (0, -1), from the front
        S["step"] = "shot_seam"
        return 1.5
    if st == "shot_seam":
        log("screenshot", grab(os.path.join(OUT, "stack_ui_baked_seam.png"), view3d()[1], 800))
        log("rc", S["rc"])
        sys.stdout.flush()
        os._exit(S["rc"])
    return None


def _check_baked():
    res = bpy.data.objects.get("Tube_CWF")
    check(res is not None and res.cwf_bake.is_result, f"bake result {res.name if res else None}")
    mods = [(m.name, m.type) for m in res.modifiers]
    types = [t for _, t in mods]
    check("MESH_CACHE" in types and "MIRROR" in types and types.index("MIRROR") > types.index("MESH_CACHE"),
          f"the baked object carries a Mirror on top of its Mesh Cache: {mods}")
    bpy.context.scene.frame_set(FRAMES[1])
    fine, mirror = len(res.data.vertices), res.modifiers["Mirror"]
    rest = np.array([v.co[:] for v in res.data.vertices])
    on_plane = np.abs(rest[:, 0]) < 1e-6  # the fine seam vertices, on the Mirror plane at rest
    mirror.show_viewport = False  # the cache alone: where the bake put the seam vertices
    co = np.array([v.co[:] for v in res.evaluated_get(bpy.context.evaluated_depsgraph_get()).data.vertices])
    mirror.show_viewport = True
    merged = int((2 * np.abs(co[:, 0]) <= mirror.merge_threshold).sum()) if mirror.use_mirror_merge else 0
    n = len(res.evaluated_get(bpy.context.evaluated_depsgraph_get()).data.vertices)
    check(fine == res.cwf_bake.baked_vertices and n == 2 * fine - merged,
          f"evaluated {n} vertices = 2 x {fine} fine - {merged} the Mirror merged (frame {FRAMES[1]})")
    off = float(np.abs(co[on_plane, 0]).max())
    check(merged == on_plane.sum(), f"the Mirror closes the seam: {merged} of its {on_plane.sum()} vertices merged "
          f"(threshold {mirror.merge_threshold} m); the bake moved them up to {off * 1000:.1f} mm off the plane x = 0")
    obj().hide_set(True)  # the baked tube alone in the viewport
    bpy.context.view_layer.objects.active = res
    res.select_set(False)
    _, area, _, _ = view3d()
    area.spaces.active.shading.show_cavity = True
    set_view((0.0, 0.0, 1.0), 5.0, (1.1, 0.0, 0.5))



bpy.app.timers.register(guarded(_step), first_interval=2.0, persistent=True)
