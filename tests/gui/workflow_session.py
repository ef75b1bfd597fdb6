"""Scripted real-UI session of the artist workflow (Blender 4.3 under Xvfb, real event loop).

Run with ``/work/shared/tools/real-blender/run.sh`` (GUI=1) after installing the extension zip:
generate -> patch -> edit -> preview -> modal solve with its progress bar (INVOKE_DEFAULT, timers,
worker process) -> visualise; a second modal solve cancelled with the Cancel button and a third
with Esc (both must leave the data unchanged); undo through the window's own undo stack.
Screenshots of the whole X screen go to OUT_DIR.  Exit code 0 = all checks passed.

    blender --factory-startup --enable-event-simulate --python-exit-code 3 \
        --addons bl_ext.user_default.complex_wrinkle_fields --python workflow_session.py -- OUT_DIR
"""

import os
import subprocess
import sys
import time
import traceback

import bpy

argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
OUT = argv[0] if argv else "/tmp"
SEG = int(argv[1]) if len(argv) > 1 else 40
bpy.context.preferences.view.show_splash = False
S = {"step": "setup", "t": 0.0, "rc": 0, "cycles": 0, "fractions": [], "log": []}


def log(*a):
    print("CWF_GUI:", *a, flush=True)


def check(cond, what):
    log(("OK   " if cond else "FAIL ") + what)
    if not cond:
        S["rc"] = 1


def view3d():
    win = bpy.context.window_manager.windows[0]
    for area in win.screen.areas:
        if area.type == "VIEW_3D":
            region = next(r for r in area.regions if r.type == "WINDOW")
            ui = next(r for r in area.regions if r.type == "UI")
            return win, area, region, ui
    raise RuntimeError("no 3D viewport")


def ctx():
    win, area, region, _ = view3d()
    return bpy.context.temp_override(window=win, area=area, region=region)


def shot(name):
    path = os.path.join(OUT, name)
    p = subprocess.run(["import", "-window", "root", path], capture_output=True, text=True)
    log("screenshot", path, "rc", p.returncode, p.stderr.strip()[:200])


def obj():
    return bpy.data.objects[S["name"]]


def kf_count():
    return len(obj().cwf.keyframes)


def step():
    try:
        return _step()
    except Exception:
        traceback.print_exc()
        sys.stdout.flush()
        os._exit(3)


def _step():
    st = S["step"]
    win, area, region, ui = view3d()
    if st == "setup":
        with ctx():
            for o in list(bpy.data.objects):
                bpy.data.objects.remove(o)
            bpy.ops.mesh.primitive_uv_sphere_add(segments=SEG, ring_count=SEG // 2, radius=1.0)
            try:
                r = bpy.ops.cwf.generate()
            except RuntimeError as exc:  # report({'ERROR'}) from a script call raises
                r = str(exc)
            log("generate on quads ->", r)
        check(len(bpy.context.active_object.cwf.keyframes) == 0, "generate on a quad mesh is refused, mesh unchanged")
        with ctx():
            src = bpy.context.active_object
            check(bpy.ops.cwf.make_working_copy() == {"FINISHED"}, "triangulated working copy")
            src.hide_set(True)  # the untouched original would hide the preview's troughs
        S["name"] = bpy.context.active_object.name
        with ctx():
            check(bpy.ops.cwf.generate("INVOKE_DEFAULT", direction="AXIS", axis=(0, 0, 1), wavelength=0.35, amplitude=0.04, frame=1) == {"FINISHED"}, "generate")
        bpy.ops.ed.undo_push(message="generate")
        import numpy as np

        me = obj().data
        c = np.empty(len(me.polygons) * 3)
        me.polygons.foreach_get("center", c)
        d = np.linalg.norm(c.reshape(-1, 3) - [0, -1, 0], axis=1)  # facing the front view
        sel = d < 0.35
        me.polygons.foreach_set("select", sel)
        with ctx():
            check(bpy.ops.cwf.patch_from_selection("INVOKE_DEFAULT", rotate_deg=90, radius=0, interface=2) == {"FINISHED"}, f"patch from {sel.sum()} selected faces")
            check(bpy.ops.cwf.edit_keyframe("INVOKE_DEFAULT", frame=25) == {"FINISHED"}, "edit keyframe (rotate 90) at frame 25")
            bpy.context.scene.frame_end = 25
            bpy.context.scene.frame_set(25)
            check(bpy.ops.cwf.preview_update("INVOKE_DEFAULT") == {"FINISHED"}, "preview of the edited keyframe (frame 25)")
            obj().display_type = "WIRE"  # look at the preview through the coarse mesh
            area.spaces.active.shading.type = "SOLID"
            area.spaces.active.show_region_ui = True
            bpy.ops.view3d.view_axis(type="FRONT")
            bpy.ops.view3d.view_all()
        bpy.context.view_layer.objects.active = obj()
        S["step"] = "tab"
        return 0.5
    if st == "tab":
        if ui.active_panel_category == "Wrinkles" or S["cycles"] > 14:
            check(ui.active_panel_category == "Wrinkles", "sidebar tab 'Wrinkles'")
            S["step"] = "shot1"
            return 1.0
        x, y = ui.x + ui.width - 6, ui.y + ui.height // 2
        win.event_simulate(type="MOUSEMOVE", value="NOTHING", x=x, y=y)
        win.event_simulate(type="WHEELDOWNMOUSE", value="PRESS", x=x, y=y, ctrl=True)
        S["cycles"] += 1
        return 0.3
    if st == "shot1":
        shot("workflow_edit_preview.png")
        from bl_ext.user_default.complex_wrinkle_fields.cwf_addon import state as cstate

        S["before_solve"] = cstate.SOLVE_KEY in obj().data
        with ctx():
            r = bpy.ops.cwf.solve("INVOKE_DEFAULT", frames=11, worker="PROCESS")
        check(r == {"RUNNING_MODAL"}, f"modal solve started ({r})")
        S["t"] = time.perf_counter()
        S["step"] = "solving"
        return 0.1
    if st == "solving":
        job = bpy.context.window_manager.cwf_job
        if job.running:
            S["fractions"].append(job.progress)
            if job.progress > 0.1 and "shot2" not in S:
                S["shot2"] = True
                shot("workflow_solving_progress.png")
                log("progress at screenshot", job.progress, job.message)
            return 0.1
        dt = time.perf_counter() - S["t"]
        from bl_ext.user_default.complex_wrinkle_fields.cwf_addon import state as cstate

        check(cstate.SOLVE_KEY in obj().data and cstate.solution_is_current(obj()), f"modal solve finished and stored ({dt:.1f} s)")
        fr = S["fractions"]
        check(len(fr) > 3 and fr == sorted(fr), f"progress polled {len(fr)} times, monotone, last {fr[-1] if fr else None:.2f}; UI kept running")
        with ctx():
            bpy.context.scene.frame_set(13)
            check(bpy.ops.cwf.visualize("INVOKE_DEFAULT", kind="cwf_phase") == {"FINISHED"}, "visualise phase at frame 13")
        S["step"] = "shot3"
        return 1.0
    if st == "hide":
        obj().hide_set(False)
        S["step"] = "after_shot3"
        return 0.2
    if st == "shot3":
        obj().hide_set(True)  # screenshot of the preview alone
        S["step"] = "shot3b"
        return 1.0
    if st == "shot3b":
        shot("workflow_solved_phase.png")
        obj().hide_set(False)
        bpy.context.view_layer.objects.active = obj()
        S["step"] = "after_shot3"
        return 0.3
    if st == "after_shot3":
        from bl_ext.user_default.complex_wrinkle_fields.cwf_addon import state as cstate

        S["sol"] = cstate.read_solution(obj())
        obj().cwf.keyframes[1].frame = 24  # make the solve stale so a re-solve would change data
        S["digest_before"] = obj().data["_cwf_solve"]["digest"]
        with ctx():
            r = bpy.ops.cwf.solve("INVOKE_DEFAULT", frames=11, worker="PROCESS")
            try:
                r2 = bpy.ops.cwf.solve("INVOKE_DEFAULT", frames=11)
            except RuntimeError as exc:
                r2 = str(exc)
        check(r == {"RUNNING_MODAL"} and "already running" in str(r2), f"second solve while one runs is refused ({r2})")
        S["step"] = "cancel_button"
        S["t"] = time.perf_counter()
        return 0.4
    if st == "cancel_button":
        with ctx():
            check(bpy.ops.cwf.solve_cancel() == {"FINISHED"}, "Cancel button operator")
        S["step"] = "after_cancel"
        return 0.5
    if st == "after_cancel":
        job = bpy.context.window_manager.cwf_job
        check(not job.running, "cancelled solve stopped")
        check(obj().data["_cwf_solve"]["digest"] == S["digest_before"], "cancel left the stored solve unchanged")
        with ctx():
            r = bpy.ops.cwf.solve("INVOKE_DEFAULT", frames=11, worker="THREAD")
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
        check(obj().data["_cwf_solve"]["digest"] == S["digest_before"], "Esc left the stored solve unchanged")
        n = kf_count()
        with ctx():
            check(bpy.ops.cwf.keyframe_add("INVOKE_DEFAULT", frame=40) == {"FINISHED"}, "add keyframe at 40")
        n_after = kf_count()
        S["n"] = n
        # Operators called from a script push no undo step (the window's handler does that for
        # clicks); push it as the UI would, then undo with a real Ctrl+Z key event.
        bpy.ops.ed.undo_push(message="Add Wrinkle Keyframe")
        check(n_after == n + 1, "keyframe added")
        x, y = region.x + region.width // 2, region.y + region.height // 2
        win.event_simulate(type="MOUSEMOVE", value="NOTHING", x=x, y=y)
        win.event_simulate(type="Z", value="PRESS", x=x, y=y, ctrl=True)
        win.event_simulate(type="Z", value="RELEASE", x=x, y=y, ctrl=True)
        S["step"] = "after_undo"
        return 0.8
    if st == "after_undo":
        n = S["n"]
        check(kf_count() == n, f"Ctrl+Z undid the added keyframe ({kf_count()} keyframes, expected {n})")
        x, y = region.x + region.width // 2, region.y + region.height // 2
        win.event_simulate(type="Z", value="PRESS", x=x, y=y, ctrl=True, shift=True)
        win.event_simulate(type="Z", value="RELEASE", x=x, y=y, ctrl=True, shift=True)
        S["step"] = "after_redo"
        return 0.8
    if st == "after_redo":
        check(kf_count() == S["n"] + 1, "Ctrl+Shift+Z redid it")
        S["step"] = "quit"
        return 0.5
    if st == "quit":
        log("rc", S["rc"])
        sys.stdout.flush()
        os._exit(S["rc"])
    return None


bpy.app.timers.register(step, first_interval=2.0)
