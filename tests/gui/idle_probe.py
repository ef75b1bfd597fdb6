"""The UI event loop's own rate in the real Blender (Xvfb): a 0.1 s script timer's firings per
second and the viewport's redraws over 4 s each, in an empty scene, with a plain 10,242-vertex
icosphere, then with the CWF ball and its preview (shown, hidden, the ball solid, the ball
hidden, nothing selected).  The baseline for the rig session's timer figures
(docs/performance.md, In the real UI).  Prints ``PROBE:`` lines.

    GUI=1 run.sh --factory-startup --enable-event-simulate --python-exit-code 3 \
        --addons bl_ext.user_default.complex_wrinkle_fields --python idle_probe.py
"""

import os
import sys
import time
import traceback

import bpy
import numpy as np

S = {"i": -1, "ticks": [], "draws": 0, "t": 0.0, "d0": 0}


def _count():
    S["draws"] += 1


bpy.types.SpaceView3D.draw_handler_add(_count, (), "WINDOW", "POST_PIXEL")


def ctx():
    win = bpy.context.window_manager.windows[0]
    area = next(a for a in win.screen.areas if a.type == "VIEW_3D")
    region = next(r for r in area.regions if r.type == "WINDOW")
    return bpy.context.temp_override(window=win, area=area, region=region)


def empty():
    for o in list(bpy.data.objects):
        bpy.data.objects.remove(o)


def plain_ball():
    with ctx():
        bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=6)
    bpy.context.active_object.name = "Ball0"


def cwf_ball():
    bpy.data.objects.remove(bpy.data.objects["Ball0"])
    with ctx():
        bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=6)
        o = bpy.context.active_object
        o.name = "Ball"
        bpy.ops.cwf.generate(direction="AXIS", axis=(0, 0, 1), auto_size=True, frame=1)
        o.cwf.keyframes[0].edit_rotate_deg = 60.0
        bpy.ops.cwf.edit_keyframe(frame=30)
        bpy.context.scene.frame_set(15)
        bpy.ops.cwf.preview_update()
        o.display_type = "WIRE"
        bpy.ops.view3d.view_all()


def ball():
    return bpy.data.objects["Ball"]


def deselect():
    ball().hide_viewport = False
    with ctx():
        bpy.ops.object.select_all(action="DESELECT")
    bpy.context.view_layer.objects.active = None


CONF = [
    ("empty scene", empty),
    ("10K ball, no CWF data", plain_ball),
    ("idle, preview + wire", cwf_ball),
    ("preview hidden", lambda: setattr(ball().cwf.preview_object, "hide_viewport", True)),
    ("preview shown, ball solid", lambda: (setattr(ball().cwf.preview_object, "hide_viewport", False),
                                           setattr(ball(), "display_type", "SOLID"))),
    ("ball hidden, preview shown", lambda: setattr(ball(), "hide_viewport", True)),
    ("nothing selected/active", deselect),
]


def step():
    try:
        if S["i"] >= 0:
            S["ticks"].append(time.perf_counter())
            if time.perf_counter() - S["t"] < 4.0:
                return 0.1
            ts = S["ticks"]
            d = np.diff(ts)
            print(f"PROBE: {CONF[S['i']][0]}: timer {d.size / (ts[-1] - ts[0]):.2f}/s, max interval {d.max():.2f} s, "
                  f"viewport draws {S['draws'] - S['d0']}, load {os.getloadavg()[0]:.1f}", flush=True)
        S["i"] += 1
        if S["i"] >= len(CONF):
            os._exit(0)
        CONF[S["i"]][1]()
        S["t"], S["ticks"], S["d0"] = time.perf_counter(), [], S["draws"]
        return 0.3
    except Exception:
        traceback.print_exc()
        sys.stdout.flush()
        os._exit(3)


bpy.context.preferences.view.show_splash = False
bpy.app.timers.register(step, first_interval=2.0, persistent=True)
