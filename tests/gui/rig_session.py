"""Scripted real-UI session, second pass (issue 24 item 6): Blender 4.3 under Xvfb, real event loop.

1. The usual character stack: a quad sleeve on a two-bone armature, Armature then Subdivision,
   Deforming Base: the Solve panel's stack line, a modal solve (the stack sampled up to the
   Subdivision, the Subdivision left switched on), its preview, a background PC2 bake that plays
   in place of the whole stack, then Remove Bake (its confirmation dialog) + Ctrl+Z + Ctrl+Shift+Z
   with the cache file checked after each.
2. Two same-topology Suzannes of 1 cm and 100 m: each one's preview against a fresh upsampling of
   its own mesh (1e-6 of the bounding box).
3. A 10,242-vertex ball with its preview shown: Update Preview (cold, again), frame changes with
   the preview, and a modal solve during which the UI timers' rate and the preview's main-thread
   cost per provisional result are recorded.

Screenshots (the X screen, resized to 1000 px wide) and ``rig_session.json`` go to OUT_DIR.
Run it with ``tests/gui/run_session.sh OUT_DIR [ZIP]`` and ``SESSION=rig_session.py``.
Exit code 0 = every check passed.
"""

import json
import os
import subprocess
import sys
import time

import bpy
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # session_kit beside this file
from session_kit import Log, ctx, guarded, mod, op, open_wrinkles_tab, view3d  # noqa: E402

argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
OUT = argv[0] if argv else "/tmp"
HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, ".."))  # tests/: the rigs of the headless tests
import _rigs  # noqa: E402

bpy.context.preferences.view.show_splash = False
S = {"step": "tab", "rc": 0, "cycles": 0, "numbers": {"load_start": os.getloadavg()}}


_LOG = Log("CWF_GUI:", S)
log, check = _LOG.log, _LOG.check


def shot(name):
    path = os.path.join(OUT, name)
    p = subprocess.run(["import", "-window", "root", "-resize", "1000x", path], capture_output=True, text=True)
    log("screenshot", path, "rc", p.returncode, p.stderr.strip()[:200])



def key(win, region, k, **mods):
    x, y = region.x + region.width // 2, region.y + region.height // 2
    win.event_simulate(type="MOUSEMOVE", value="NOTHING", x=x, y=y)
    win.event_simulate(type=k, value="PRESS", x=x, y=y, **mods)
    win.event_simulate(type=k, value="RELEASE", x=x, y=y, **mods)


def frame_view(objs, rot=None):
    _, area, _, _ = view3d()
    for o in bpy.context.view_layer.objects:
        o.select_set(o in objs)
    bpy.context.view_layer.objects.active = objs[0]  # the sidebar shows its panels
    with ctx():
        area.spaces.active.show_region_ui = True
        r3d = area.spaces.active.region_3d
        r3d.view_perspective = "PERSP"
        if rot is not None:
            from mathutils import Euler

            r3d.view_rotation = Euler(rot).to_quaternion()
        bpy.ops.view3d.view_selected()


def evaluated_co(o):
    me = o.evaluated_get(bpy.context.evaluated_depsgraph_get()).data
    co = np.empty(len(me.vertices) * 3, dtype=np.float32)
    me.vertices.foreach_get("co", co)
    return co.reshape(-1, 3)


def preview_error(o):
    """Largest distance of ``o``'s shown preview from a fresh upsampling of its mesh now, over the
    size of its bounding box (as tests/test_preview.py), and that size."""
    preview, bridge = mod("cwf_addon.preview"), mod("cwf_addon.bridge")
    upsampler = mod("solver.upsample").Upsampler
    snap = bridge.snapshot(o)
    om, z, _label = preview.state_at_frame(o, snap, bpy.context.scene.frame_current)
    want = upsampler(snap.mesh.V, snap.mesh.F, preview.preview_info(o)["levels"]).frame(om, z).displaced(o.cwf.preview_scale)
    me = o.cwf.preview_object.data
    got = np.empty(3 * len(me.vertices), dtype=np.float32)
    me.vertices.foreach_get("co", got)
    size = float(np.ptp(want, axis=0).max())
    return float(np.abs(got.reshape(-1, 3) - want).max()) / size, size


def clear_scene():
    for o in list(bpy.data.objects):
        bpy.data.objects.remove(o)
    for me in list(bpy.data.meshes):
        if me.users == 0:
            bpy.data.meshes.remove(me)


def intervals(ts):
    d = np.diff(np.asarray(ts))
    if not d.size:
        return {"n": 0}
    return {"n": int(d.size), "per_s": float(d.size / (ts[-1] - ts[0])), "mean_s": float(d.mean()),
            "p95_s": float(np.percentile(d, 95)), "max_s": float(d.max())}



def s_tab():
    """Open the sidebar on the Wrinkles tab (Ctrl+wheel over the tabs, as a user would)."""
    return open_wrinkles_tab(S, check, "sleeve", 0.5)


# ---- 1. the sleeve on Armature + Subdivision ---------------------------------------------------
def s_sleeve():
    clear_scene()
    o, rig = _rigs.sleeve(bpy)
    S["sleeve"] = o.name
    bpy.context.view_layer.objects.active = o
    o.cwf.deforming = True
    split = mod("cwf_addon.deform").stack_split(o)
    S["numbers"]["sleeve_stack_line"] = split.describe()
    check(not split.problem and "Armature" in split.describe() and "Subdivision" in split.describe(),
          f"Solve panel's stack line: {split.describe()!r}")
    r = op(bpy.ops.cwf.generate, "INVOKE_DEFAULT", True, direction="AXIS", axis=(1, 0, 0), auto_size=True, frame=1)
    check(r == {"FINISHED"}, f"generate along the sleeve, Size from Mesh ({r})")
    g = o.cwf.keyframes[0]
    S["numbers"]["sleeve_wavelength_amplitude"] = [round(g.generated.wavelength, 4), round(g.generated.amplitude, 4)]
    g.edit_rotate_deg = 45.0
    r = op(bpy.ops.cwf.edit_keyframe, "INVOKE_DEFAULT", True, frame=25)
    check(r == {"FINISHED"} and len(o.cwf.keyframes) == 2, f"edited keyframe at 25 ({r})")
    S["t"] = time.perf_counter()
    r = op(bpy.ops.cwf.solve, "INVOKE_DEFAULT", True, frames=9)
    check(r == {"RUNNING_MODAL"}, f"modal solve of the sleeve on its armature ({r})")
    S["fr"] = []
    S["step"] = "sleeve_solving"
    return 0.1


def s_sleeve_solving():
    job = bpy.context.window_manager.cwf_job
    if job.running:
        S["fr"].append(job.progress)
        return 0.1
    o = bpy.data.objects[S["sleeve"]]
    dt = time.perf_counter() - S["t"]
    check(mod("cwf_addon.state").solution_is_current(o), f"sleeve solved ({dt:.1f} s, bar {len(S['fr'])} polls)")
    sub = o.modifiers["Subdivision"]
    check(sub.show_viewport and o.modifiers["Armature"].show_viewport, "the Subdivision is switched on again after sampling")
    S["numbers"]["sleeve_solve"] = {"seconds": dt, "fractions": [round(f, 3) for f in S["fr"]],
                                    "largest_step": float(np.diff([0.0, *S["fr"], 1.0]).max())}
    bpy.context.scene.frame_set(18)
    r = op(bpy.ops.cwf.preview_update, "INVOKE_DEFAULT", True)
    info = mod("cwf_addon.preview").preview_info(o)
    check(r == {"FINISHED"} and info is not None, f"sleeve preview at frame 18: {info}")
    S["numbers"]["sleeve_preview"] = info
    o.display_type = "WIRE"
    frame_view([o], rot=(1.2, 0.0, 0.6))
    S["step"] = "sleeve_shot"
    return 1.0


def s_sleeve_shot():
    shot("rig_sleeve_preview.png")
    o = bpy.data.objects[S["sleeve"]]
    bpy.context.view_layer.objects.active = o
    with ctx():
        bpy.ops.wm.save_as_mainfile(filepath=os.path.join(OUT, "rig_session.blend"))
    o.cwf_bake.levels = 2
    S["t"] = time.perf_counter()
    r = op(bpy.ops.cwf.bake_pc2, "INVOKE_DEFAULT", True)
    check(r == {"RUNNING_MODAL"}, f"background bake of the sleeve ({r})")
    S["step"] = "sleeve_baking"
    return 0.1


def s_sleeve_baking():
    if bpy.context.window_manager.cwf_job.running:
        return 0.1
    dt = time.perf_counter() - S["t"]
    o = bpy.data.objects[S["sleeve"]]
    res = o.cwf_bake.result
    check(res is not None, f"sleeve baked ({dt:.1f} s)")
    S["numbers"]["sleeve_bake_s"] = dt
    sc = bpy.context.scene
    sc.frame_set(1)
    c1 = evaluated_co(res)
    sc.frame_set(25)
    c25 = evaluated_co(res)
    check(o.hide_viewport and not res.hide_viewport, "the bake plays in place of the whole stack (source hidden)")
    bend = float(np.linalg.norm(c25 - c1, axis=1).max())
    check(bend > 0.3, f"the baked sleeve follows the armature (largest move 1 -> 25: {bend:.2f} m)")
    S["numbers"]["sleeve_bake_vertices"] = len(c1)
    S["cache"] = json.loads(o.cwf_bake.baked_files)[0]
    S["c25"] = c25
    bpy.context.view_layer.objects.active = res
    frame_view([res])
    S["step"] = "sleeve_baked_shot"
    return 1.0


def s_sleeve_baked_shot():
    shot("rig_sleeve_baked.png")
    win, area, region, ui = view3d()
    res = bpy.data.objects[S["sleeve"]].cwf_bake.result
    bpy.context.view_layer.objects.active = res
    r = op(bpy.ops.cwf.remove_bake, "INVOKE_DEFAULT", True)  # its confirmation dialog
    check(r == {"RUNNING_MODAL"} or r == {"INTERFACE"} or "FINISHED" not in str(r), f"Remove Bake asks first ({r})")
    S["step"] = "remove_dialog"
    return 1.0


def s_remove_dialog():
    shot("rig_remove_bake_dialog.png")
    win, area, region, ui = view3d()
    x, y = win.width // 2, win.height // 2
    win.event_simulate(type="RET", value="PRESS", x=x, y=y)
    win.event_simulate(type="RET", value="RELEASE", x=x, y=y)
    S["step"] = "after_remove"
    return 1.0


def s_after_remove():
    o = bpy.data.objects[S["sleeve"]]
    path = bpy.path.abspath(S["cache"])
    if o.cwf_bake.result is not None:  # the dialog did not take the key: as the button would
        log("the dialog did not take Return; Remove Bake executed directly")
        bpy.context.view_layer.objects.active = o.cwf_bake.result
        op(bpy.ops.cwf.remove_bake, "EXEC_DEFAULT", True)
    check(o.cwf_bake.result is None and not os.path.exists(path) and not o.hide_viewport,
          "Remove Bake: no baked object, the cache file moved aside, the source shown")
    win, area, region, ui = view3d()
    key(win, region, "Z", ctrl=True)
    S["step"] = "after_undo"
    return 1.0


def s_after_undo():
    o = bpy.data.objects[S["sleeve"]]
    path = bpy.path.abspath(S["cache"])
    res = o.cwf_bake.result
    problem = mod("cwf_addon.bake_undo").cache_problem(o)
    check(res is not None and os.path.exists(path) and problem == "", f"Ctrl+Z: the bake and its cache file are back (problem {problem!r})")
    if res is not None:
        bpy.context.scene.frame_set(25)
        co = evaluated_co(res)
        check(co.shape == S["c25"].shape and np.allclose(co, S["c25"], atol=1e-6), "after undo the bake plays frame 25 as before")
        frame_view([res])
    S["step"] = "undo_shot"
    return 1.0


def s_undo_shot():
    shot("rig_remove_bake_undone.png")
    win, area, region, ui = view3d()
    key(win, region, "Z", ctrl=True, shift=True)
    S["step"] = "after_redo"
    return 1.0


def s_after_redo():
    o = bpy.data.objects[S["sleeve"]]
    path = bpy.path.abspath(S["cache"])
    check(o.cwf_bake.result is None and not os.path.exists(path) and mod("cwf_addon.bake_undo").cache_problem(o) == "",
          "Ctrl+Shift+Z: removed again, the file aside again, no problem flagged")
    S["step"] = "suzannes"
    return 0.3


# ---- 2. two same-topology meshes of different sizes --------------------------------------------
def s_suzannes():
    clear_scene()
    bpy.context.scene.frame_set(1)
    names = []
    for name, size, loc in (("Small", 0.01, (0.0, 0.0, 0.0)), ("Big", 100.0, (300.0, 0.0, 0.0))):
        with ctx():
            bpy.ops.mesh.primitive_monkey_add(size=size, location=loc)
        o = bpy.context.active_object
        o.name = name
        names.append(o.name)
        r = op(bpy.ops.cwf.generate, "INVOKE_DEFAULT", True, direction="AXIS", axis=(1, 0, 0), auto_size=True, frame=1)
        check(r == {"FINISHED"}, f"{name} ({size} m): generate, Size from Mesh ({r})")
    out = {}
    for name in (*names, names[0]):  # small, big, small again: each Update Preview of its own object
        o = bpy.data.objects[name]
        bpy.context.view_layer.objects.active = o
        op(bpy.ops.cwf.preview_update, "INVOKE_DEFAULT", True)
    for name in names:
        err, size = preview_error(bpy.data.objects[name])
        out[name] = {"preview_size_m": size, "error_over_size": err}
        check(err <= 1e-6, f"{name}'s preview is its own mesh's upsampling: {size:.4g} m, error {err:.1e} of it")
    check(out["Big"]["preview_size_m"] > 5000 * out["Small"]["preview_size_m"], "not one shape for both")
    S["numbers"]["suzannes"] = out
    for name in names:
        bpy.data.objects[name].display_type = "WIRE"
    S["names"] = names
    frame_view([bpy.data.objects["Big"]], rot=(1.3, 0.0, 0.4))
    S["step"] = "big_shot"
    return 1.0


def s_big_shot():
    shot("rig_suzanne_100m.png")
    frame_view([bpy.data.objects["Small"]], rot=(1.3, 0.0, 0.4))
    S["step"] = "small_shot"
    return 1.0


def s_small_shot():
    shot("rig_suzanne_1cm.png")
    S["step"] = "ball"
    return 0.3


# ---- 3. a 10,242-vertex ball with a preview during its solve -----------------------------------
def s_ball():
    clear_scene()
    sc = bpy.context.scene
    sc.frame_start, sc.frame_end = 1, 30
    sc.frame_set(1)
    with ctx():
        bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=6, radius=1.0)  # 10,242 vertices
    o = bpy.context.active_object
    o.name = "Ball"
    S["ball"] = o.name
    check(len(o.data.vertices) == 10242, f"ball of {len(o.data.vertices)} vertices")
    op(bpy.ops.cwf.generate, "INVOKE_DEFAULT", True, direction="AXIS", axis=(0, 0, 1), auto_size=True, frame=1)
    o.cwf.keyframes[0].edit_rotate_deg = 60.0
    r = op(bpy.ops.cwf.edit_keyframe, "INVOKE_DEFAULT", True, frame=30)
    check(r == {"FINISHED"} and len(o.cwf.keyframes) == 2, f"ball: two keyframes ({r})")
    o.cwf.preview_mode = "TIMELINE"
    sc.frame_set(15)
    n = {}
    for what in ("cold", "again"):
        t, c = time.perf_counter(), time.thread_time()
        r = op(bpy.ops.cwf.preview_update, "INVOKE_DEFAULT", True)
        n[f"update_preview_{what}_s"] = [time.perf_counter() - t, time.thread_time() - c]
    n["preview"] = mod("cwf_addon.preview").preview_info(o)
    check(r == {"FINISHED"} and n["preview"] is not None, f"ball preview: {n['preview']}")
    wall, cpu = [], []
    for f in (10, 11, 12, 13, 14, 16, 17, 18, 19, 20):
        t, c = time.perf_counter(), time.thread_time()
        sc.frame_set(f)
        wall.append(time.perf_counter() - t)
        cpu.append(time.thread_time() - c)
    n["frame_change_s"] = {"wall_median": float(np.median(wall)), "wall_max": float(np.max(wall)),
                           "cpu_median": float(np.median(cpu)), "cpu_max": float(np.max(cpu))}
    sc.frame_set(15)
    o.display_type = "WIRE"
    frame_view([o], rot=(1.1, 0.0, 0.5))
    S["numbers"]["ball"] = n
    log("ball numbers", json.dumps(n))
    S["step"] = "ball_idle"
    S["ticks"], S["t"] = [], time.perf_counter()
    return 0.5


def s_ball_idle():  # this script's 0.1 s timer with no job: the machine's baseline
    S["ticks"].append(time.perf_counter())
    if time.perf_counter() - S["t"] < 5.0:
        return 0.1
    S["numbers"]["ball"]["idle_script_timer"] = intervals(S["ticks"])
    modal = mod("operators.modal")
    S["tick0"], S["ticks"], S["costs"] = len(modal.TIMER_TIMES), [], []
    S["t"] = time.perf_counter()
    r = op(bpy.ops.cwf.solve, "INVOKE_DEFAULT", True, frames=9)
    check(r == {"RUNNING_MODAL"}, f"modal solve of the ball with its preview shown ({r})")
    S["task"] = mod("cwf_addon.jobs").current().task
    S["step"] = "ball_solving"
    return 0.1


def s_ball_solving():
    job = bpy.context.window_manager.cwf_job
    preview = mod("cwf_addon.preview")
    if job.running:
        S["ticks"].append(time.perf_counter())
        S["costs"].append((preview.LAST_COST["request_s"], preview.LAST_COST["apply_s"]))
        if job.progress > 0.3 and "shot" not in S:
            S["shot"] = True
            shot("rig_ball_solving.png")
        return 0.1
    dt = time.perf_counter() - S["t"]
    o = bpy.data.objects[S["ball"]]
    check(mod("cwf_addon.state").solution_is_current(o), f"ball solved ({dt:.1f} s)")
    modal = mod("operators.modal")
    ticks = list(modal.TIMER_TIMES)[S["tick0"]:]
    ses = S["task"].s
    costs = np.array(S["costs"]) if S["costs"] else np.zeros((1, 2))
    n = S["numbers"]["ball"]
    n["solve"] = {"seconds": dt, "modal_timer": intervals(ticks), "script_timer": intervals(S["ticks"]),
                  "provisional_applied": ses.provisional_applied, "preview_rebuilds": ses.previews_rebuilt,
                  "preview_request_s_max": float(costs[:, 0].max()), "preview_apply_s_max": float(costs[:, 1].max())}
    rate = n["solve"]["modal_timer"].get("per_s", 0.0)
    idle = n["idle_script_timer"].get("per_s", 0.0)
    if idle >= 5.0:
        check(rate >= 5.0, f"the UI timer fired {rate:.1f} times a second during the solve (at least 5; idle {idle:.1f})")
    else:  # the machine's own event loop is slower than the target: judge the solve's share of it
        log(f"NOTE the idle UI timer fires {idle:.1f} times a second on this machine now (load "
            f"{os.getloadavg()[0]:.1f}): the target of 5 cannot be judged here")
        check(rate >= 0.8 * idle, f"the UI timer fired {rate:.1f} times a second during the solve, idle {idle:.1f}")
    err, _size = preview_error(o)
    check(err <= 1e-6, f"after the solve the preview is the current mesh's (error {err:.1e})")
    S["numbers"]["load_end"] = os.getloadavg()
    with open(os.path.join(OUT, "rig_session.json"), "w") as fh:
        json.dump(S["numbers"], fh, indent=1)
    log("numbers", json.dumps(S["numbers"]))
    S["step"] = "quit"
    return 0.5


def s_quit():
    log("rc", S["rc"])
    sys.stdout.flush()
    os._exit(S["rc"])


STEPS = {
    "tab": s_tab, "sleeve": s_sleeve, "sleeve_solving": s_sleeve_solving, "sleeve_shot": s_sleeve_shot,
    "sleeve_baking": s_sleeve_baking, "sleeve_baked_shot": s_sleeve_baked_shot, "remove_dialog": s_remove_dialog,
    "after_remove": s_after_remove, "after_undo": s_after_undo, "undo_shot": s_undo_shot,
    "after_redo": s_after_redo, "suzannes": s_suzannes, "big_shot": s_big_shot, "small_shot": s_small_shot,
    "ball": s_ball, "ball_idle": s_ball_idle, "ball_solving": s_ball_solving, "quit": s_quit,
}
bpy.app.timers.register(guarded(lambda: STEPS[S["step"]]()), first_interval=2.0, persistent=True)
