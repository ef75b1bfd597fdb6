"""Scripted real-UI session of the artist's loop (Blender 4.3 under Xvfb, real event loop).

A quad grid pinned at two corners with a Cloth modifier (the artist's mesh as it is, no copy):
generate (the default Z axis on the flat grid is refused first) -> patch -> edit -> Timeline/Edit
toggle -> modal solve with the progress in the status bar (worker process; the UI's timer
intervals are measured; its provisional results shown on the preview and marked before the
final one) -> a solve cancelled with the Cancel button and one with Esc -> undo /
redo -> background bake (PC2, deforming base) with its progress in the status bar -> the scene
after the bake (preview gone, baked object selected and active, its record, no authoring
panels) -> play (frame-change time) -> save -> reopen.  Screenshots of the whole X screen go to
OUT_DIR; a JSON summary of the measured numbers to OUT_DIR/session.json.  Exit code 0 = all
checks passed.

    blender --factory-startup --enable-event-simulate --python-exit-code 3 \
        --addons bl_ext.user_default.complex_wrinkle_fields --python workflow_session.py -- OUT_DIR [N]
"""

import json
import math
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
N = int(argv[1]) if len(argv) > 1 else 32  # grid subdivisions (N x N quads)
FRAMES = (1, 30)
bpy.context.preferences.view.show_splash = False
S = {"step": "setup", "t": 0.0, "rc": 0, "cycles": 0, "fractions": [], "ticks": [], "numbers": {}}
DRAWS = {"WINDOW": 0, "UI": 0}  # redraws of the 3D viewport and of its sidebar


def _count(kind):
    DRAWS[kind] += 1


for _kind in DRAWS:
    bpy.types.SpaceView3D.draw_handler_add(_count, (_kind,), _kind, "POST_PIXEL")


def draws_since(mark):
    return {k: DRAWS[k] - mark[k] for k in DRAWS}


_LOG = Log("CWF_GUI:", S)
log, check = _LOG.log, _LOG.check


def shot(name):
    path = os.path.join(OUT, name)
    p = subprocess.run(["import", "-window", "root", path], capture_output=True, text=True)
    log("screenshot", path, "rc", p.returncode, p.stderr.strip()[:200])


def shot_next_tick(key, due, name, label, *info):
    """Screenshot ``name`` one UI tick after ``due`` first holds (by then the status bar has been
    redrawn); ``S[key]`` keeps the state: unset, "next", then True."""
    if S.get(key) == "next":
        S[key] = True
        shot(name)
        log(f"{label} at screenshot", *info)
    elif due and key not in S:
        S[key] = "next"


def obj():
    return bpy.data.objects[S["name"]]


def kf_count():
    return len(obj().cwf.keyframes)



def mesh_look(o):
    me = o.data
    tot = np.empty(len(me.polygons), dtype=np.int64)
    me.polygons.foreach_get("loop_total", tot)
    return (len(me.vertices), len(me.edges), tot.tobytes(), [(m.name, m.type) for m in o.modifiers], o.hide_render)


def preview_co():
    me = obj().cwf.preview_object.data
    co = np.empty(len(me.vertices) * 3, dtype=np.float32)
    me.vertices.foreach_get("co", co)
    return co


def intervals(ts):
    d = np.diff(np.asarray(ts))
    return {"n": int(d.size), "mean_s": float(d.mean()) if d.size else None, "max_s": float(d.max()) if d.size else None,
            "p95_s": float(np.percentile(d, 95)) if d.size else None}



def _setup():
    for o in list(bpy.data.objects):
        bpy.data.objects.remove(o)
    with ctx():
        bpy.ops.mesh.primitive_grid_add(x_subdivisions=N, y_subdivisions=N, size=2.0, location=(0, 0, 1))
    o = bpy.context.active_object
    o.name = "Sheet"
    S["name"] = o.name
    me = o.data
    co = np.empty(len(me.vertices) * 3)
    me.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3)
    pins = [int(np.argmin(np.linalg.norm(co[:, :2] - c, axis=1))) for c in ((-1, 1), (1, 1))]
    vg = o.vertex_groups.new(name="pin")
    vg.add(pins, 1.0, "REPLACE")
    cloth = o.modifiers.new("Cloth", "CLOTH")
    cloth.settings.vertex_group_mass = "pin"
    cloth.point_cache.frame_start, cloth.point_cache.frame_end = FRAMES
    sc = bpy.context.scene
    sc.frame_start, sc.frame_end = FRAMES
    sc.frame_set(FRAMES[0])
    o.cwf.deforming = True
    S["look"] = mesh_look(o)
    check(all(len(p.vertices) == 4 for p in me.polygons), f"the artist's mesh: {len(me.polygons)} quads, Cloth modifier, pinned")


def _step():  # noqa: C901, PLR0911, PLR0912, PLR0915 (one scripted session, step by step)
    st = S["step"]
    win, area, region, ui = view3d()
    if st == "setup":
        _setup()
        g = bpy.context.scene.cwf_generate
        check(g.direction == "AXIS" and tuple(g.axis) == (0.0, 0.0, 1.0) and g.auto_size, "defaults: World Axis Z, size from mesh")
        r = op(bpy.ops.cwf.generate, "INVOKE_DEFAULT", frame=1)
        check(kf_count() == 0 and "perpendicular to the surface" in str(r), f"Z on the flat sheet refused: {r!r}")
        g.axis = (1.0, 0.0, 0.0)
        r = op(bpy.ops.cwf.generate, "INVOKE_DEFAULT", frame=1)
        check(r == {"FINISHED"} and kf_count() == 1, f"generate along X on the quad mesh ({r})")
        r = op(bpy.ops.cwf.generate, "INVOKE_DEFAULT", frame=1, replace=True)
        check(r == {"FINISHED"} and kf_count() == 1, "Regenerate on the keyframe's frame replaces it")
        check(mesh_look(obj()) == S["look"], "mesh, modifiers and render visibility unchanged")
        bpy.ops.ed.undo_push(message="generate")
        me = obj().data
        c = np.empty(len(me.polygons) * 3)
        me.polygons.foreach_get("center", c)
        sel = np.linalg.norm(c.reshape(-1, 3)[:, :2] - (0.0, -0.2), axis=1) < 0.35
        me.polygons.foreach_set("select", sel)
        r = op(bpy.ops.cwf.patch_from_selection, "INVOKE_DEFAULT", rotate_deg=90, radius=0, interface=2)
        check(r == {"FINISHED"}, f"patch from {sel.sum()} selected quads")
        o = obj()
        o.cwf.preview_mode = "EDIT"  # the Timeline/Edit toggle (its update callback)
        r = op(bpy.ops.cwf.preview_update, "INVOKE_DEFAULT")
        check(r == {"FINISHED"} and o.cwf.preview_object is not None, "edit preview")
        co_edit = preview_co()
        o.cwf.preview_mode = "TIMELINE"
        check(not np.array_equal(co_edit, preview_co()), "Timeline/Edit toggle refreshes the preview")
        o.cwf.preview_mode = "EDIT"
        r = op(bpy.ops.cwf.edit_keyframe, "INVOKE_DEFAULT", frame=FRAMES[1])
        check(r == {"FINISHED"} and kf_count() == 2, f"edited keyframe at frame {FRAMES[1]}")
        k1 = o.cwf.keyframes[o.cwf.active_keyframe]
        check(not k1.has_pending_edit() and k1.edit_rotate_deg == 0.0, "the new keyframe shows no pending edit")
        check([k.name for k in o.cwf.keyframes] == ["Wrinkles @1", f"Edit @{FRAMES[1]}"], "short keyframe names")
        o.display_type = "WIRE"  # look at the preview through the coarse mesh
        with ctx():
            area.spaces.active.shading.type = "SOLID"
            area.spaces.active.show_region_ui = True
            bpy.ops.view3d.view_axis(type="TOP")
            bpy.ops.view3d.view_all()
        bpy.context.view_layer.objects.active = o
        o.cwf.jump_on_select = False
        o.cwf.active_keyframe = 0  # show the patch panel of the source keyframe
        o.cwf.jump_on_select = True
        S["step"] = "tab"
        return 0.5
    if st == "tab":
        return open_wrinkles_tab(S, check, "shot1", 1.0)
    if st == "shot1":
        shot("workflow_edit_preview.png")
        S["numbers"]["sidebar_width_px"] = ui.width
        obj().cwf.preview_mode = "TIMELINE"
        bpy.context.scene.frame_set(15)  # between the keyframes: there a provisional result shows as a change
        S["ticks"], S["draw0"], S["t"] = [], dict(DRAWS), time.perf_counter()
        S["step"] = "idle"
        return 0.1
    if st == "idle":  # the same script timer with no job running: the machine's baseline
        S["ticks"].append(time.perf_counter())
        if time.perf_counter() - S["t"] < 6.0:
            return 0.1
        S["numbers"]["idle"] = {"script_timer": intervals(S["ticks"]), "draws": draws_since(S["draw0"]),
                                "seconds": time.perf_counter() - S["t"]}
        log("idle numbers", json.dumps(S["numbers"]["idle"]))
        S["ticks"] = []
        t = time.perf_counter()
        r = op(bpy.ops.cwf.solve, "INVOKE_DEFAULT", frames=17, worker="PROCESS")
        S["numbers"]["solve_start_s"] = time.perf_counter() - t  # the deforming base is sampled here
        check(r == {"RUNNING_MODAL"} and S["numbers"]["solve_start_s"] < 0.5, f"modal solve started ({r}) in {S['numbers']['solve_start_s']:.2f} s (the moving base is sampled in the background)")
        S["t"] = time.perf_counter()
        S["draw0"] = dict(DRAWS)
        S["tick0"] = len(mod("operators.modal").TIMER_TIMES)
        task = mod("cwf_addon.jobs").current().task
        S["session_trace"] = lambda: list(task.s.trace)
        S["solve_task"] = task
        S["t_op"] = t  # the operator's start: the first provisional preview is timed from here
        S["co_before_solve"] = preview_co()
        S["step"] = "solving"
        return 0.1
    if st == "solving":
        job = bpy.context.window_manager.cwf_job
        S["ticks"].append(time.perf_counter())
        task = S["solve_task"]
        if job.running and getattr(task, "provisional", 0) and "prov" not in S:
            # the first provisional result applied: on the preview, flagged, said in the status bar
            state = mod("cwf_addon.state")
            S["prov"] = {"after_s": task.s.t_first_provisional - S["t_op"], "flagged": state.is_provisional(obj()),
                         "status_bar": job.provisional > 0,
                         "preview_changed": not np.array_equal(preview_co(), S["co_before_solve"])}
        elif job.running and "prov" in S and not S["prov"]["preview_changed"]:
            # the preview of a provisional result is computed in a worker thread and written at a
            # later tick (preview.refresh_in_background / apply_pending): look again while it runs
            S["prov"]["preview_changed"] = not np.array_equal(preview_co(), S["co_before_solve"])
        if job.running:
            # the provisional preview and the status bar's text
            shot_next_tick("shot_prov", "prov" in S, "workflow_provisional.png", "provisional",
                           job.provisional, job.progress, job.message)
            S["fractions"].append(job.progress)
            shot_next_tick("shot2", job.progress > 0.2, "workflow_solving_progress.png", "progress",
                           job.progress, job.message)
            return 0.1
        dt = time.perf_counter() - S["t"]
        state = mod("cwf_addon.state")
        check(state.SOLVE_KEY in obj().data and state.solution_is_current(obj()), f"modal solve finished and stored ({dt:.1f} s)")
        fr = S["fractions"]
        jumps = np.diff([0.0, *fr, 1.0])
        check(len(fr) >= 2 and fr == sorted(fr), f"progress polled {len(fr)} times, monotone, last {fr[-1] if fr else -1:.2f}")
        modal_ticks = list(mod("operators.modal").TIMER_TIMES)[S["tick0"]:]
        S["numbers"]["solve"] = {"seconds": dt, "polls": len(fr), "fractions": [round(f, 3) for f in fr],
                                 "largest_step": float(jumps.max()), "modal_timer": intervals(modal_ticks),
                                 "script_timer": intervals(S["ticks"]), "draws": draws_since(S["draw0"])}
        log("solve numbers", json.dumps(S["numbers"]["solve"]))
        tr = S["session_trace"]() if "session_trace" in S else []
        S["numbers"]["solve"]["estimate_after_each_report"] = [round(f, 3) for f in tr]
        check(bool(tr) and tr == sorted(tr) and 1.0 - tr[-1] <= 0.3,
              f"the estimate moves steadily to done: {len(tr)} solver reports, last {tr[-1] if tr else -1:.2f} "
              f"(the bar shows it at each UI tick; last shown {fr[-1] if fr else -1:.2f})")
        prov = S.get("prov")
        ses = S["solve_task"].s
        S["numbers"]["solve"]["provisional"] = {
            "first_applied_after_s": prov and prov["after_s"], "applied": ses.provisional_applied,
            "preview_rebuilds": ses.previews_rebuilt, "reported_by_worker": ses.job.provisional_received}
        check(prov is not None and ses.t_first_provisional < ses.job.finished,
              f"a provisional preview before the final result ({S['numbers']['solve']['provisional']})")
        check(bool(prov) and prov["flagged"] and prov["status_bar"] and prov["preview_changed"],
              f"the provisional preview was marked (stored flag, status bar) and shown ({prov})")
        check(not state.is_provisional(obj()), "the final result cleared the provisional flag")
        d = S["numbers"]["solve"]["draws"]
        idle = S["numbers"]["idle"]
        idle_rate = idle["draws"]["WINDOW"] / idle["seconds"]
        # what the design redraws the viewport for: its idle rate over the solve, one per provisional
        # preview rebuild, the final preview and the start and end of the modal job (3, as before)
        allowed = math.ceil(idle_rate * dt) + ses.previews_rebuilt + 3
        S["numbers"]["solve"]["viewport_redraws_allowed"] = allowed
        check(d["WINDOW"] <= allowed, f"the viewport is redrawn only for the previews ({d}; allowed {allowed}: idle rate "
              f"{idle_rate:.2f}/s x {dt:.1f} s + {ses.previews_rebuilt} provisional previews + 3)")
        bpy.context.scene.frame_set(15)
        with ctx():
            r3d = area.spaces.active.region_3d
            r3d.view_perspective = "PERSP"
            from mathutils import Euler

            r3d.view_rotation = Euler((1.05, 0.0, 0.5)).to_quaternion()  # a three-quarter view of the hanging cloth
            bpy.ops.view3d.view_all()
        r = op(bpy.ops.cwf.visualize, "INVOKE_DEFAULT", kind="cwf_phase")
        check(r == {"FINISHED"}, "visualise the solved phase at frame 15")
        S["step"] = "shot3"
        return 1.0
    if st == "shot3":  # the coarse sheet stays visible in wireframe, so its panels show
        S["step"] = "shot3b"
        return 1.0
    if st == "shot3b":
        shot("workflow_solved_phase.png")
        bpy.context.view_layer.objects.active = obj()
        S["step"] = "cancel_start"
        return 0.3
    if st == "cancel_start":
        obj().cwf.keyframes[1].frame = FRAMES[1] - 1  # make the solve stale so a re-solve would change data
        S["digest_before"] = obj().data["_cwf_solve"]["digest"]
        r = op(bpy.ops.cwf.solve, "INVOKE_DEFAULT", frames=9, worker="PROCESS")
        r2 = op(bpy.ops.cwf.solve, "INVOKE_DEFAULT", frames=9)
        check(r == {"RUNNING_MODAL"} and "already running" in str(r2), f"second solve while one runs is refused ({r2})")
        S["step"] = "cancel_button"
        return 0.4
    if st == "cancel_button":
        check(op(bpy.ops.cwf.job_cancel) == {"FINISHED"}, "Cancel button (status bar / panel)")
        S["step"] = "after_cancel"
        return 0.5
    if st == "after_cancel":
        job = bpy.context.window_manager.cwf_job
        check(not job.running, "cancelled solve stopped")
        check(obj().data["_cwf_solve"]["digest"] == S["digest_before"] and not mod("cwf_addon.state").is_provisional(obj()),
              "cancel left the stored solve unchanged (no provisional result left)")
        r = op(bpy.ops.cwf.solve, "INVOKE_DEFAULT", frames=9, worker="THREAD")
        check(r == {"RUNNING_MODAL"}, "third solve (thread worker) started")
        S["step"] = "esc"
        return 0.4
    if st == "esc":
        x, y = region.x + region.width // 2, region.y + region.height // 2
        win.event_simulate(type="MOUSEMOVE", value="NOTHING", x=x, y=y)
        win.event_simulate(type="ESC", value="PRESS", x=x, y=y)
        S["step"] = "after_esc"
        return 0.8
    if st == "after_esc":
        job = bpy.context.window_manager.cwf_job
        check(not job.running, "Esc stopped the solve")
        check(obj().data["_cwf_solve"]["digest"] == S["digest_before"] and not mod("cwf_addon.state").is_provisional(obj()),
              "Esc left the stored solve unchanged (no provisional result left)")
        obj().cwf.keyframes[1].frame = FRAMES[1]  # back to the solved keyframes
        check(mod("cwf_addon.state").solution_is_current(obj()), "solve current again")
        n = kf_count()
        check(op(bpy.ops.cwf.keyframe_add, "INVOKE_DEFAULT", frame=20) == {"FINISHED"}, "add keyframe at 20")
        S["n"] = n
        bpy.ops.ed.undo_push(message="Add Wrinkle Keyframe")  # as the UI does after a click
        x, y = region.x + region.width // 2, region.y + region.height // 2
        win.event_simulate(type="MOUSEMOVE", value="NOTHING", x=x, y=y)
        win.event_simulate(type="Z", value="PRESS", x=x, y=y, ctrl=True)
        win.event_simulate(type="Z", value="RELEASE", x=x, y=y, ctrl=True)
        S["step"] = "after_undo"
        return 0.8
    if st == "after_undo":
        check(kf_count() == S["n"], f"Ctrl+Z undid the added keyframe ({kf_count()} keyframes)")
        path = os.path.join(OUT, "session.blend")
        with ctx():
            bpy.ops.wm.save_as_mainfile(filepath=path)
        o = obj()
        bpy.context.view_layer.objects.active = o
        o.cwf_bake.levels = 2
        S["t"] = time.perf_counter()
        S["ticks"] = []
        S["fractions"] = []
        S["draw0"] = dict(DRAWS)
        S["tick0"] = len(mod("operators.modal").TIMER_TIMES)
        r = op(bpy.ops.cwf.bake_pc2, "INVOKE_DEFAULT")
        check(r == {"RUNNING_MODAL"}, f"bake started in the background ({r})")
        S["step"] = "baking"
        return 0.1
    if st == "baking":
        job = bpy.context.window_manager.cwf_job
        S["ticks"].append(time.perf_counter())
        if job.running:
            S["fractions"].append(job.progress)
            shot_next_tick("shot4", job.progress > 0.3, "workflow_baking_progress.png", "bake progress",
                           job.progress, job.message)
            return 0.1
        dt = time.perf_counter() - S["t"]
        fr = S["fractions"]
        res = bpy.data.objects.get(f"{S['name']}_CWF")
        check(res is not None, f"bake finished ({dt:.1f} s)")
        check(len(fr) >= 2 and fr == sorted(fr), f"bake progress polled {len(fr)} times, monotone")
        modal_ticks = list(mod("operators.modal").TIMER_TIMES)[S["tick0"]:]
        S["numbers"]["bake"] = {"seconds": dt, "polls": len(fr), "modal_timer": intervals(modal_ticks),
                                "script_timer": intervals(S["ticks"]), "draws": draws_since(S["draw0"]),
                                "vertices": res.cwf_bake.baked_vertices if res else None}
        log("bake numbers", json.dumps(S["numbers"]["bake"]))
        ctx_ = bpy.context
        check(ctx_.active_object == res and res.select_get(), "the baked object is selected and active")
        check(obj().cwf.preview_object is None and not any(o.name.endswith("_Preview") for o in bpy.data.objects), "the preview is gone")
        check(obj().hide_viewport and obj().hide_render, "the source is hidden")
        panels = mod("ui.panels")
        check(not panels.CWF_PT_generate.poll(ctx_) and not panels.CWF_PT_solve.poll(ctx_), "no authoring panels on the bake")
        check(mesh_look(obj())[:4] == S["look"][:4], "the source's mesh and modifiers unchanged (Cloth kept)")
        bpy.context.scene.frame_set(20)
        S["step"] = "shot5"
        return 1.0
    if st == "shot5":
        shot("workflow_baked.png")
        # play: frame changes with the baked object (the preview is gone: nothing rebuilt)
        res = bpy.data.objects[f"{S['name']}_CWF"]
        sc = bpy.context.scene
        times, cos = [], []
        for f in range(FRAMES[0], FRAMES[1] + 1, 3):
            t = time.perf_counter()
            sc.frame_set(f)
            dg = bpy.context.evaluated_depsgraph_get()
            me = res.evaluated_get(dg).data
            co = np.empty(len(me.vertices) * 3, dtype=np.float32)
            me.vertices.foreach_get("co", co)
            times.append(time.perf_counter() - t)
            cos.append(co)
        S["numbers"]["frame_change_ms"] = {"mean": 1000 * float(np.mean(times)), "max": 1000 * float(np.max(times))}
        check(not np.array_equal(cos[0], cos[-1]), "the bake plays (positions change over frames)")
        S["co_mid"] = cos[len(cos) // 2]
        S["mid_frame"] = FRAMES[0] + 3 * (len(cos) // 2)
        path = os.path.join(OUT, "session.blend")
        with ctx():
            bpy.ops.wm.save_mainfile(filepath=path)
            bpy.ops.wm.open_mainfile(filepath=path)
        S["step"] = "reopened"
        return 1.0
    if st == "reopened":
        res = bpy.data.objects.get(f"{S['name']}_CWF")
        check(res is not None and res.cwf_bake.is_result and res.cwf_bake.source is not None, "after reopen: the bake and its record")
        sc = bpy.context.scene
        sc.frame_set(S["mid_frame"])
        me = res.evaluated_get(bpy.context.evaluated_depsgraph_get()).data
        co = np.empty(len(me.vertices) * 3, dtype=np.float32)
        me.vertices.foreach_get("co", co)
        check(np.allclose(co, S["co_mid"], atol=1e-6), "after reopen: the same frame plays the same positions")
        src = res.cwf_bake.source
        check(len(src.cwf.keyframes) == 2 and mod("cwf_addon.state").solution_is_current(src), "after reopen: keyframes and solve")
        with open(os.path.join(OUT, "session.json"), "w") as fh:
            json.dump(S["numbers"], fh, indent=1)
        log("numbers", json.dumps(S["numbers"]))
        S["step"] = "quit"
        return 0.5
    if st == "quit":
        log("rc", S["rc"])
        sys.stdout.flush()
        os._exit(S["rc"])
    return None


bpy.app.timers.register(guarded(_step), first_interval=2.0, persistent=True)
