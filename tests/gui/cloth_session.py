"""Scripted real-UI session of the cloth shot (issue 21 item 4; Blender 4.3 under Xvfb, real event loop).

A 40 x 40 quad sheet pinned at two corners with a Cloth modifier falls and drapes over 60 frames;
its cache is baked (``ptcache.bake_all``).  Then, as the artist clicks it in the sidebar's
Wrinkles tab: Deforming Base on, **1. Generate** with the direction Compression on one frame,
**Keyframes from Cloth** every 20 frames (its background solve), one edit (a global frequency
scale from one keyframe), **Solve** in the background with its progress, **Update Preview**,
save and reopen (the keyframes and their record: rest, frames, settings), **Bake** (PC2, in the
background), save and reopen again.  After each step that the UI makes an undo step, undo
(``ed.undo``) must bring back the state before it and redo the state after it.  Screenshots of
the 3D viewport with the sidebar at a few frames go to OUT_DIR (full size, and ``*_small.png``
about 800 px wide); a JSON summary of the checks and the measured times to
OUT_DIR/cloth_session.json.  Exit code 0 = all checks passed.

Run with ``tests/gui/run_cloth_session.sh OUT_DIR`` (builds and installs the extension from the
worktree into a throw-away Blender user folder), or by hand:

    blender --factory-startup --enable-event-simulate --python-exit-code 3 \
        --addons bl_ext.user_default.complex_wrinkle_fields --python cloth_session.py -- OUT_DIR [N]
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
N = int(argv[1]) if len(argv) > 1 else 40  # grid subdivisions (N x N quads)
FRAMES = (1, 60)
EVERY = 20
GENERATE_FRAME = 21  # the artist first tries Generate on one frame of the shot
EDIT_FROM = 41  # the keyframe edited (a global frequency scale)
SHOT_FRAMES = (15, 30, 50)  # folds forming, draped, settled
bpy.context.preferences.view.show_splash = False
S = {"step": "setup", "rc": 0, "cycles": 0, "checks": [], "times": {}, "undo": {}, "messages": {},
     "load": [os.getloadavg()]}


_LOG = Log("CWF_CLOTH:", S)
log, check = _LOG.log, _LOG.check


def shot(name):
    """The whole X screen, and the 3D viewport (with its sidebar) cropped and scaled to 800 px wide."""
    win, area, _, _ = view3d()
    full = os.path.join(OUT, name + ".png")
    p = subprocess.run(["import", "-window", "root", full], capture_output=True, text=True)
    top = win.height - area.y - area.height
    small = os.path.join(OUT, name + "_small.png")
    q = subprocess.run(["convert", full, "-crop", f"{area.width}x{area.height}+{area.x}+{top}", "+repage",
                        "-resize", "800x", "-strip", small], capture_output=True, text=True)
    log("screenshot", full, small, "rc", p.returncode, q.returncode, (p.stderr + q.stderr).strip()[:200])


def obj():
    return bpy.data.objects["Sheet"]



def looks():
    """What an undo must bring back: the keyframes (name, frame, uid, source, record, edit), the
    stored solve's digest, Deforming Base and the cloth cache."""
    o = bpy.data.objects.get("Sheet")
    if o is None:
        return None
    kfs = []
    for k in o.cwf.keyframes:
        g = k.generated
        kfs.append((k.name, k.frame, k.uid, k.source_uid, g.direction, g.frame, g.rest, round(g.threshold, 6),
                    round(g.gain, 6), round(g.smoothing, 6), g.empty, g.direction_frame,
                    round(g.max_compression, 6), round(k.edit_freq_scale, 6)))
    sol = o.data.get("_cwf_solve")
    cloth = o.modifiers.get("Cloth")
    return {"keyframes": kfs, "solve": sol["digest"] if sol is not None else None, "deforming": o.cwf.deforming,
            "cloth_baked": bool(cloth and cloth.point_cache.is_baked)}


def undo_redo(label, before, after, steps=1):
    """``steps`` x ed.undo must give ``before``, as many ed.redo ``after``; recorded in S['undo']."""
    for _ in range(steps):
        op(bpy.ops.ed.undo)
    undone = looks()
    for _ in range(steps):
        op(bpy.ops.ed.redo)
    redone = looks()
    ok_u, ok_r = undone == before, redone == after
    S["undo"][label] = {"undo_steps": steps, "undo_restores_before": ok_u, "redo_restores_after": ok_r,
                        "before": summary(before), "after_undo": summary(undone), "after": summary(after)}
    check(ok_u and ok_r, f"undo ({steps} step(s)) / redo of {label}: before {summary(before)}, undone "
          f"{summary(undone)}, redone {summary(redone)}")


def summary(lk):
    if lk is None:
        return "no sheet"
    return (f"{len(lk['keyframes'])} keyframes at {[k[1] for k in lk['keyframes']]}, solve "
            f"{'yes' if lk['solve'] else 'none'}, deforming {lk['deforming']}, cloth baked {lk['cloth_baked']}")


def job():
    return bpy.context.window_manager.cwf_job


def crests_across_compression(frames, limit=20.0, least=0.05):
    """Per frame ``(share, n)``: of the ``n`` faces compressed by more than ``least``, the share whose
    solved wave vector is within ``limit`` degrees of that frame's compression direction (crests
    within ``limit`` of perpendicular to it); the measure of tests/blender/test_cloth.py."""
    bridge, deform = mod("cwf_addon.bridge"), mod("cwf_addon.deform")
    comp_mod, mesh_mod = mod("solver.compression"), mod("solver.mesh")
    o = obj()
    src = mod("cwf_addon.bake_scene").load_solved(o)
    first, last = FRAMES
    omegas = {first + i: om for i, (om, _) in enumerate(mod("pipeline.timeline").Timeline(src.segments, first, last))}
    snap = bridge.snapshot(o)
    out = {}
    for f, V in zip(frames, deform.sample_positions(o, [float(f) for f in frames], require_motion=False), strict=True):
        comp = comp_mod.compression_field(snap.mesh.V, V, snap.mesh.F, snap.tri_poly)
        sel = comp.compression > least
        k = comp_mod.face_wave_vectors(mesh_mod.TriMesh(V, snap.mesh.F), omegas[f])[sel]
        cos = np.abs(np.sum(k * comp.direction[sel], axis=1)) / np.maximum(np.linalg.norm(k, axis=1), 1e-300)
        ok = np.degrees(np.arccos(np.clip(cos, 0.0, 1.0))) <= limit
        out[f] = (round(float(ok.mean()), 3) if sel.any() else None, int(sel.sum()))
    return out


#: (view location, distance, rotation): the hanging sheet from the front and a little to the side
#: (its pins at (+-1, 1, 1)), and a close-up of the folds under the pin at (-1, 1, 1)
WHOLE = ((0.0, 0.9, 0.1), 4.6, (1.32, 0.0, 0.3))
CLOSE = ((-0.75, 1.0, 0.72), 1.3, (1.3, 0.0, 0.35))


def set_view(view):
    from mathutils import Euler

    loc, dist, rot = view
    _, area, _, _ = view3d()
    r3d = area.spaces.active.region_3d
    r3d.view_perspective = "PERSP"
    r3d.view_location, r3d.view_distance = loc, dist
    r3d.view_rotation = Euler(rot).to_quaternion()


def tag_redraw():
    for area in bpy.context.window_manager.windows[0].screen.areas:
        area.tag_redraw()



def _setup():
    for o in list(bpy.data.objects):
        bpy.data.objects.remove(o)
    with ctx():
        bpy.ops.mesh.primitive_grid_add(x_subdivisions=N, y_subdivisions=N, size=2.0, location=(0, 0, 1))
    o = bpy.context.active_object
    o.name = "Sheet"
    co = np.empty(len(o.data.vertices) * 3)
    o.data.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3)
    pins = [int(np.argmin(np.linalg.norm(co[:, :2] - c, axis=1))) for c in ((-1, 1), (1, 1))]
    o.vertex_groups.new(name="pin").add(pins, 1.0, "REPLACE")
    cloth = o.modifiers.new("Cloth", "CLOTH")
    cloth.settings.vertex_group_mass = "pin"
    cloth.settings.compression_stiffness = 1.0  # the coarse cloth compresses where real cloth wrinkles
    cloth.point_cache.frame_start, cloth.point_cache.frame_end = FRAMES
    sc = bpy.context.scene
    sc.frame_start, sc.frame_end = FRAMES
    sc.frame_set(FRAMES[0])
    t = time.perf_counter()
    with ctx():
        r = bpy.ops.ptcache.bake_all(bake=True)
    S["times"]["cloth_bake_s"] = time.perf_counter() - t
    check(r == {"FINISHED"} and cloth.point_cache.is_baked,
          f"cloth of {len(o.data.vertices)} vertices baked over frames {FRAMES} in {S['times']['cloth_bake_s']:.1f} s")
    win, area, region, ui = view3d()
    space = area.spaces.active
    space.shading.type = "SOLID"
    space.show_region_ui = True
    set_view(WHOLE)
    bpy.context.view_layer.objects.active = o
    o.select_set(True)
    bpy.ops.ed.undo_push(message="cloth sheet")


def _step():  # noqa: C901, PLR0911, PLR0912, PLR0915 (one scripted session, step by step)
    st = S["step"]
    win, area, region, ui = view3d()
    sc = bpy.context.scene
    if st == "setup":
        _setup()
        S["step"] = "tab"
        return 0.5
    if st == "tab":
        return open_wrinkles_tab(S, check, "generate", 0.5)
    if st == "generate":
        o = obj()
        o.cwf.deforming = True  # 4. Solve's Deforming Base (the panel hints it for the Cloth)
        g = sc.cwf_generate
        g.direction = "COMPRESSION"
        g.keyframe_every = EVERY
        sc.frame_set(GENERATE_FRAME)
        bpy.ops.ed.undo_push(message="Deforming Base, Compression")  # as the UI does after each property edit
        before = looks()
        t = time.perf_counter()
        r = op(bpy.ops.cwf.generate, "INVOKE_DEFAULT", True)
        S["times"]["generate_s"] = time.perf_counter() - t
        after = looks()
        kf = obj().cwf.keyframes[0] if len(obj().cwf.keyframes) else None
        check(r == {"FINISHED"} and kf is not None and kf.generated.direction == "COMPRESSION"
              and kf.frame == GENERATE_FRAME,
              f"Generate (Compression) at frame {GENERATE_FRAME}: {r}, {S['times']['generate_s']:.2f} s, "
              f"largest compression {kf.generated.max_compression if kf else -1:.3f}")
        undo_redo("Generate", before, after)
        S["step"] = "shot_generate"
        return 1.0
    if st == "shot_generate":
        if not S.get("redrawn"):  # the panels below the grown Generate panel move into place first
            S["redrawn"] = True
            tag_redraw()
            return 1.5
        shot("cloth_ui_generate")
        S["step"] = "from_cloth"
        return 0.2
    if st == "from_cloth":
        before = looks()
        # a plain Keyframes from Cloth over Generate's keyframe (frame 21) is refused; the panel's
        # button then reads Regenerate from Cloth and sets replace (hints.cloth_frames_taken)
        r = op(bpy.ops.cwf.keyframes_from_cloth, "INVOKE_DEFAULT", True)
        S["messages"]["keyframes_from_cloth_over_generate"] = str(r)
        check(r != {"FINISHED"} and looks() == before, f"Keyframes from Cloth over Generate's keyframe: {r!r}")
        taken = mod("cwf_addon.hints").cloth_frames_taken(obj(), sc.cwf_generate.keyframe_every)
        check(taken == [GENERATE_FRAME], f"the panel's button regenerates the generated keyframes on its frames {taken}")
        t = time.perf_counter()
        r = op(bpy.ops.cwf.keyframes_from_cloth, "INVOKE_DEFAULT", True, replace=bool(taken))
        S["times"]["keyframes_from_cloth_s"] = time.perf_counter() - t
        S["after_kfc"] = looks()
        S["before_kfc"] = before
        frames = [k.frame for k in obj().cwf.keyframes]
        check(r == {"FINISHED"} and sorted(frames) == [1, 21, 41, 60] and job().running,
              f"Keyframes from Cloth every {EVERY} (replace): {r}, keyframes at {sorted(frames)} in "
              f"{S['times']['keyframes_from_cloth_s']:.2f} s, solve started in the background")
        S["t"], S["fractions"] = time.perf_counter(), []
        S["step"] = "kfc_solving"
        return 0.1
    if st in ("kfc_solving", "solving"):
        if job().running:
            S["fractions"].append(round(job().progress, 3))
            if st == "solving" and job().progress > 0.3 and "shot_progress" not in S:
                S["shot_progress"] = True
                shot("cloth_ui_solving")
            return 0.2
        dt = time.perf_counter() - S["t"]
        state = mod("cwf_addon.state")
        fr = S["fractions"]
        label = "keyframes_from_cloth_solve_s" if st == "kfc_solving" else "solve_s"
        S["times"][label] = dt
        S["times"][label[:-2] + "_progress"] = fr
        check(state.solution_is_current(obj()) and fr == sorted(fr) and len(fr) >= 2,
              f"background solve finished ({dt:.1f} s), current, progress polled {len(fr)} times, monotone")
        if st == "kfc_solving":
            after = looks()
            # the keyframes and the solve are two undo steps (the solve is its own job)
            undo_redo("Keyframes from Cloth + its solve", S["before_kfc"], after, steps=2)
            undo_redo("the solve after Keyframes from Cloth", S["after_kfc"], after, steps=1)
            S["step"] = "edit"
        else:
            undo_redo("Solve", S["before_solve"], looks())
            S["step"] = "preview"
        return 0.3
    if st == "edit":
        o = obj()
        idx = next(i for i, k in enumerate(o.cwf.keyframes) if k.frame == EDIT_FROM)
        o.cwf.active_keyframe = idx  # selecting it in the list jumps the playhead there
        check(sc.frame_current == EDIT_FROM, f"selecting 'Cloth @{EDIT_FROM}' jumped to frame {sc.frame_current}")
        o.cwf.keyframes[idx].edit_freq_scale = 1.5
        bpy.ops.ed.undo_push(message="Frequency Scale")
        before = looks()
        r = op(bpy.ops.cwf.edit_keyframe, "INVOKE_DEFAULT", True)
        after = looks()
        o = obj()
        new = o.cwf.keyframes[o.cwf.active_keyframe]
        check(r == {"FINISHED"} and new.source_uid >= 0 and new.frame == EDIT_FROM + o.cwf.edit_frame_offset,
              f"Create Edited Keyframe (frequency x1.5 from 'Cloth @{EDIT_FROM}'): {r}, '{new.name}'")
        check(not o.cwf.solve_current, "the solve is out of date after the edit")
        undo_redo("Create Edited Keyframe", before, after)
        S["step"] = "solve"
        return 0.3
    if st == "solve":
        S["before_solve"] = looks()
        t = time.perf_counter()
        r = op(bpy.ops.cwf.solve, "INVOKE_DEFAULT", True)
        check(r == {"RUNNING_MODAL"}, f"Solve started in the background ({r}) in {time.perf_counter() - t:.2f} s")
        S["t"], S["fractions"] = time.perf_counter(), []
        S["step"] = "solving"
        return 0.1
    if st == "preview":
        o = obj()
        o.display_type = "BOUNDS"  # the preview, not the coarse sheet over it
        o.select_set(False)  # still the active object: the sidebar shows its panels
        sc.frame_set(SHOT_FRAMES[0])
        t = time.perf_counter()
        r = op(bpy.ops.cwf.preview_update, "INVOKE_DEFAULT", True)
        S["times"]["preview_s"] = time.perf_counter() - t
        check(r == {"FINISHED"} and o.cwf.preview_object is not None,
              f"Update Preview: {r} in {S['times']['preview_s']:.2f} s")
        r = op(bpy.ops.cwf.visualize, "INVOKE_DEFAULT", True, kind="cwf_phase")
        check(r == {"FINISHED"}, f"Phase colours on the preview: {r}")
        S["crests"] = crests_across_compression(list(range(FRAMES[0], FRAMES[1] + 1)))
        n = sum(c[1] for c in S["crests"].values())
        pooled = sum((c[0] or 0) * c[1] for c in S["crests"].values()) / max(n, 1)
        S["crests_pooled"] = (round(pooled, 3), n)
        check(pooled >= 0.8, f"crests within 20 deg of across the compression on {pooled:.3f} of {n} compressed faces "
              f"(all frames pooled); at the shots {[(f, S['crests'][f]) for f in SHOT_FRAMES]}")
        set_view(WHOLE)
        S["shots"] = list(SHOT_FRAMES)
        S["step"] = "preview_shots"
        return 1.0
    if st == "preview_shots":
        if S.get("pending"):
            shot(S.pop("pending"))
            return 0.3
        if not S["shots"]:
            if not S.get("height"):  # the same preview coloured by the wrinkles' height (amplitude)
                S["height"] = True
                r = op(bpy.ops.cwf.visualize, "INVOKE_DEFAULT", True, kind="cwf_amplitude")
                check(r == {"FINISHED"}, f"Height colours on the preview: {r}")
                sc.frame_set(SHOT_FRAMES[1])
                tag_redraw()
                S["pending"] = f"cloth_ui_height_{SHOT_FRAMES[1]:02d}"
                return 2.0
            S["step"] = "save"
            return 0.3
        f = S["shots"].pop(0)
        t = time.perf_counter()
        sc.frame_set(f)
        S["times"][f"preview_frame_change_{f}_s"] = time.perf_counter() - t
        tag_redraw()
        S["pending"] = f"cloth_ui_preview_{f:02d}"
        return 2.0
    if st == "save":
        path = os.path.join(OUT, "cloth_session.blend")
        S["saved"] = looks()
        with ctx():
            bpy.ops.wm.save_as_mainfile(filepath=path)
            bpy.ops.wm.open_mainfile(filepath=path)
        S["step"] = "reopened"
        return 1.0
    if st == "reopened":
        state = mod("cwf_addon.state")
        lk = looks()
        check(lk == S["saved"], f"after save and reopen: keyframes, records and solve the same ({summary(lk)})")
        o = obj()
        recs = [(k.name, k.generated.direction, k.generated.rest, k.generated.frame, k.generated.empty)
                for k in o.cwf.keyframes]
        log("records after reopen", recs)
        check(all(k.generated.direction == "COMPRESSION" and k.generated.rest == "MESH" for k in o.cwf.keyframes
                  if k.source_uid < 0) and state.solution_is_current(o),
              "after reopen: every generated keyframe remembers Compression, rest Mesh, its frame; solve current")
        bpy.context.view_layer.objects.active = o
        o.select_set(True)
        o.cwf_bake.levels = 2
        S["t"], S["fractions"] = time.perf_counter(), []
        r = op(bpy.ops.cwf.bake_pc2, "INVOKE_DEFAULT", True)
        check(r == {"RUNNING_MODAL"}, f"Bake (PC2) started in the background ({r})")
        S["step"] = "baking"
        return 0.2
    if st == "baking":
        if job().running:
            S["fractions"].append(round(job().progress, 3))
            return 0.2
        dt = time.perf_counter() - S["t"]
        S["times"]["bake_s"] = dt
        S["times"]["bake_progress"] = S["fractions"]
        res = bpy.data.objects.get("Sheet_CWF")
        check(res is not None and res.cwf_bake.is_result,
              f"bake finished ({dt:.1f} s): {res.cwf_bake.baked_vertices if res else 0} vertices, frames "
              f"{res.cwf_bake.baked_frame_start if res else '?'}..{res.cwf_bake.baked_frame_end if res else '?'}")
        with ctx():
            area.spaces.active.shading.show_cavity = True  # the fine relief of the crests, lit
        bpy.data.objects["Sheet_CWF"].select_set(False)
        set_view(CLOSE)
        S["shots"] = [SHOT_FRAMES[1], SHOT_FRAMES[2]]
        S["step"] = "baked_shots"
        return 0.5
    if st == "baked_shots":
        if S.get("pending"):
            shot(S.pop("pending"))
            return 0.3
        if not S["shots"]:
            S["step"] = "save2"
            return 0.3
        f = S["shots"].pop(0)
        sc.frame_set(f)
        tag_redraw()
        S["pending"] = f"cloth_ui_baked_{f:02d}"
        return 2.0
    if st == "save2":
        res = bpy.data.objects["Sheet_CWF"]
        sc.frame_set(SHOT_FRAMES[1])
        me = res.evaluated_get(bpy.context.evaluated_depsgraph_get()).data
        S["co"] = np.array([v.co[:] for v in me.vertices])
        path = os.path.join(OUT, "cloth_session.blend")
        with ctx():
            bpy.ops.wm.save_mainfile(filepath=path)
            bpy.ops.wm.open_mainfile(filepath=path)
        S["step"] = "reopened2"
        return 1.0
    if st == "reopened2":
        res = bpy.data.objects.get("Sheet_CWF")
        sc.frame_set(SHOT_FRAMES[1])
        me = res.evaluated_get(bpy.context.evaluated_depsgraph_get()).data
        co = np.array([v.co[:] for v in me.vertices])
        check(co.shape == S["co"].shape and np.allclose(co, S["co"], atol=1e-6),
              f"after the second reopen the bake plays the same positions at frame {SHOT_FRAMES[1]}")
        src = res.cwf_bake.source
        check(src is not None and len(src.cwf.keyframes) == len(S["saved"]["keyframes"]),
              "after the second reopen: the source keeps its keyframes")
        S["load"].append(os.getloadavg())
        out = {k: S[k] for k in ("checks", "times", "undo", "messages", "load", "crests", "crests_pooled", "rc")}
        with open(os.path.join(OUT, "cloth_session.json"), "w") as fh:
            json.dump(out, fh, indent=1, default=str)
        log("times", json.dumps(S["times"], default=str))
        log("rc", S["rc"])
        sys.stdout.flush()
        os._exit(S["rc"])
    return None


bpy.app.timers.register(guarded(_step), first_interval=2.0, persistent=True)
