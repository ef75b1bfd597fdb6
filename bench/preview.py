#!/usr/bin/env python3
"""Preview benchmark (issue 24, item 4): Update Preview, a frame change, a provisional result.

Prints one JSON object.  Per case: the preview's level and vertex count, and for each operation
the median over ``--repeat`` runs of its wall seconds and its *main-thread CPU* seconds
(``time.thread_time``: the work the UI thread does, less sensitive than wall time to other jobs
on a shared machine), with ``Y`` (the shared yardstick, median of 3 runs before and 3 after)
and the load average, so targets hold as ratios.

Cases: ``ball`` (a 10,242-vertex icosphere at the default budget: 1 level, 40,962 preview
vertices), ``cloth`` (a 61 x 61 grid, 3,721 vertices, at a 60,000 budget: 2 levels, 58,081
preview vertices) and ``sleeve`` (``tests/_rigs.py``: a 192-vertex tube on a two-bone armature,
Armature + Subdivision, Deforming Base, default budget: 4 levels, 46,272 preview vertices, the
upsampling's geometry recomputed on every frame).  Operations:

- ``update_cold``: Update Preview with empty caches (snapshot, upsampler, new preview mesh);
  ``update_warm``: again with the caches;
- ``frame_change``: ``scene.frame_set`` to a new frame with the preview shown (the depsgraph's
  evaluation and the ``frame_change_post`` handler); ``frame_change_no_preview``: the same frames
  with the preview hidden (what the preview adds is the difference);
- ``provisional_sync``: a provisional result shown the old way (``refresh_safely``: all on the
  main thread); ``provisional_request`` + ``provisional_apply``: the new way
  (``refresh_in_background``: the frame's inputs read on the main thread, the upsampling and
  colours in a worker thread, ``apply_pending`` writes them), ``provisional_worker`` the worker's
  seconds; ``store_result``: ``workflow.apply_result`` (what the solve session does before the
  preview: write the provisional solve on the object);
- ``sampling`` (``--sampling``): ``deform.sample_positions`` of 48 frames of the twisting ball
  with the preview shown (handlers idle), with the handlers not told (the old behaviour), and
  with the preview hidden; ``stack``: sampling the Armature + Subdivision sleeve (its
  Subdivision switched off and on) against the same sleeve without a Subdivision, 48 frames and
  one ``deform.evaluated_base`` (the preview's).

The solve is synthetic (each keyframe pair's guide frames blended linearly, as a solve that has
not reached a pair shows it): the preview's costs do not depend on how the frames were solved.

    .venv/bin/python bench/preview.py                 # ball and cloth
    .venv/bin/python bench/preview.py --cases sleeve  # the moving base
    .venv/bin/python bench/preview.py --sampling      # and the sampling comparison
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(REPO), str(REPO / "tests")]
YARDSTICK = REPO.parent / "shared" / "tools" / "yardstick.py"


def yardstick(runs: int = 3) -> list[float]:
    if not YARDSTICK.is_file():
        return []
    out = []
    for _ in range(runs):
        res = subprocess.run([sys.executable, str(YARDSTICK)], capture_output=True, text=True, check=True)
        out.append(float(res.stdout.strip().splitlines()[-1]))
    return out


def timed(fn, repeat: int, before=None) -> dict:
    """Median wall and main-thread CPU seconds of ``fn()`` over ``repeat`` runs (``before()`` untimed)."""
    wall, cpu = [], []
    for _ in range(repeat):
        if before is not None:
            before()
        t0, c0 = time.perf_counter(), time.thread_time()
        fn()
        cpu.append(time.thread_time() - c0)
        wall.append(time.perf_counter() - t0)
    return {"wall_s": round(statistics.median(wall), 4), "cpu_s": round(statistics.median(cpu), 4)}


def authored(bpy, obj, frames=(1, 49), n_guide: int = 9) -> None:
    """Two keyframes (a wave, and it turned by 60 degrees) and a synthetic solve between them."""
    import numpy as np
    from complex_wrinkle_fields.cwf_addon import api, bridge, state, workflow
    from complex_wrinkle_fields.solver.deforming import lerp_in_time

    api.generate(obj, direction="AXIS", axis=(1.0, 0.0, 0.0), auto_size=True, frame=frames[0])
    api.edit(obj, frame=frames[1], rotate_deg=60.0)
    snap = bridge.snapshot(obj)
    kfs = workflow.solve_keyframes(obj)
    keys = [state.read_keyframe(obj, snap, k.uid) for k in kfs]
    t, ends = np.linspace(0.0, 1.0, n_guide), np.array([0.0, 1.0])
    res = {"z": lerp_in_time(ends, np.stack([k.z for k in keys]), t)[None],
           "omega": lerp_in_time(ends, np.stack([k.omega for k in keys]), t)[None], "times": t[None]}
    workflow.apply_result(obj, snap, kfs, res)


def provisional(bpy, obj):
    """``(result, store)``: a provisional result (the stored solve, its phases turned a little
    each time) and a function writing it as the solve session does."""
    import numpy as np
    from complex_wrinkle_fields.cwf_addon import bridge, state, workflow

    sol = state.read_solution(obj)
    snap = bridge.snapshot(obj)
    kfs = workflow.solve_keyframes(obj)
    turn = [0.0]

    def store():
        turn[0] += 0.05
        res = {"z": sol.z * np.exp(1j * turn[0]), "omega": sol.omega, "times": sol.times}
        workflow.apply_result(obj, snap, kfs, res, provisional=True)

    return store


def run_case(bpy, name: str, obj, budget: int, repeat: int) -> dict:
    from complex_wrinkle_fields.cwf_addon import preferences, preview

    prefs = preferences.get_preferences()
    prefs.preview_vertices = budget
    scene = bpy.context.scene
    bpy.context.view_layer.objects.active = obj
    authored(bpy, obj)
    scene.frame_set(10)
    out: dict = {"coarse_vertices": len(obj.data.vertices), "budget": budget}

    def cold():
        preview._BASES.clear()
        preview._FINE.clear()
        if obj.cwf.preview_object is not None:
            prev = obj.cwf.preview_object
            me = prev.data
            obj.cwf.preview_object = None
            bpy.data.objects.remove(prev)
            bpy.data.meshes.remove(me)

    out["update_cold"] = timed(lambda: preview.update_preview(obj, scene), max(2, repeat // 3), before=cold)
    out["update_warm"] = timed(lambda: preview.update_preview(obj, scene), repeat)
    out.update(preview.preview_info(obj))
    frames = iter(list(range(11, 48)) * 4)
    out["frame_change"] = timed(lambda: scene.frame_set(next(frames)), repeat)
    obj.cwf.preview_object.hide_viewport = True
    out["frame_change_no_preview"] = timed(lambda: scene.frame_set(next(frames)), repeat)
    obj.cwf.preview_object.hide_viewport = False
    scene.frame_set(20)
    store = provisional(bpy, obj)
    out["store_result"] = timed(store, repeat)
    out["provisional_sync"] = timed(lambda: preview.refresh_safely(obj, scene), repeat, before=store)
    req, app, work = [], [], []
    for _ in range(repeat):
        store()
        t0, c0 = time.perf_counter(), time.thread_time()
        assert preview.refresh_in_background(obj, scene)
        req.append((time.perf_counter() - t0, time.thread_time() - c0))
        t1 = time.perf_counter()
        preview._PENDING[obj.name].future.result()  # the worker's time (the UI would go on meanwhile)
        work.append(time.perf_counter() - t1)
        t0, c0 = time.perf_counter(), time.thread_time()
        assert preview.apply_pending() == 1
        app.append((time.perf_counter() - t0, time.thread_time() - c0))
    for key, rows in (("provisional_request", req), ("provisional_apply", app)):
        out[key] = {"wall_s": round(statistics.median(r[0] for r in rows), 4),
                    "cpu_s": round(statistics.median(r[1] for r in rows), 4)}
    out["provisional_worker"] = {"wall_s": round(statistics.median(work), 4)}
    return out


def sampling(bpy, repeat: int) -> dict:
    """48 frames of a twisting 2,562-vertex ball sampled with a preview shown: handlers idle
    (now), handlers rebuilding it (before), no preview."""
    import numpy as np
    from complex_wrinkle_fields.cwf_addon import deform, preview

    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=5)
    obj = bpy.context.active_object
    twist = obj.modifiers.new("Twist", "SIMPLE_DEFORM")
    for f, a in ((1, 0.0), (49, 1.5)):
        twist.angle = a
        twist.keyframe_insert("angle", frame=f)
    authored(bpy, obj)
    obj.cwf.deforming = True
    scene = bpy.context.scene
    scene.frame_set(1)
    preview.update_preview(obj, scene)
    times = np.arange(1.0, 49.0)
    out = {"coarse_vertices": len(obj.data.vertices), "preview_vertices": len(obj.cwf.preview_object.data.vertices),
           "frames": int(times.size)}
    out["with_preview"] = timed(lambda: deform.sample_positions(obj, times), repeat)
    real = deform.is_sampling
    deform.is_sampling = lambda: False
    try:
        out["with_preview_handlers_not_told"] = timed(lambda: deform.sample_positions(obj, times), max(1, repeat // 3))
    finally:
        deform.is_sampling = real
    obj.cwf.preview_object.hide_viewport = True
    out["no_preview"] = timed(lambda: deform.sample_positions(obj, times), repeat)
    out["stack"] = stack_switch(bpy, repeat)
    return out


def stack_switch(bpy, repeat: int) -> dict:
    """What switching the replaced modifiers costs: the 192-vertex sleeve (Armature +
    Subdivision, the Subdivision switched off and on) against the same sleeve without one."""
    import _rigs
    import numpy as np
    from complex_wrinkle_fields.cwf_addon import deform

    sub, _rig = _rigs.sleeve(bpy, name="Sub", frames=(1, 49))
    plain, _rig2 = _rigs.sleeve(bpy, name="Plain", frames=(1, 49), subdivision=False)
    times = np.arange(1.0, 49.0)
    out = {"sample_48_switched": timed(lambda: deform.sample_positions(sub, times), repeat),
           "sample_48_plain": timed(lambda: deform.sample_positions(plain, times), repeat)}
    bpy.context.scene.frame_set(20)
    out["evaluated_base_switched"] = timed(lambda: deform.evaluated_base(sub), 5 * repeat)
    out["evaluated_base_plain"] = timed(lambda: deform.evaluated_base(plain), 5 * repeat)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=9)
    ap.add_argument("--cases", default="ball,cloth")
    ap.add_argument("--sampling", action="store_true", help="also time sampling a moving base with a preview")
    args = ap.parse_args()
    load0 = os.getloadavg()
    y0 = yardstick()

    import bpy
    from conftest import load_extension

    ext = load_extension(Path(tempfile.mkdtemp(prefix="cwf_bench_link_")))
    ext.register()
    from complex_wrinkle_fields.cwf_addon import preferences

    def factory() -> None:
        bpy.ops.wm.read_factory_settings(use_empty=True)  # (resets the preferences too)
        if bpy.context.preferences.addons.get(preferences.ADDON_ID) is None:
            bpy.context.preferences.addons.new().module = preferences.ADDON_ID  # real, writable preferences

    cases = {}
    for name in filter(None, args.cases.split(",")):
        factory()
        if name == "ball":
            bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=6)  # 10,242 vertices
            cases[name] = run_case(bpy, name, bpy.context.active_object, 50_000, args.repeat)
        elif name == "sleeve":
            import _rigs

            obj, _rig = _rigs.sleeve(bpy, frames=(1, 49))
            obj.cwf.deforming = True
            cases[name] = run_case(bpy, name, obj, 50_000, args.repeat)
        elif name == "cloth":
            bpy.ops.mesh.primitive_grid_add(x_subdivisions=60, y_subdivisions=60, size=2.0)  # 61 x 61
            cases[name] = run_case(bpy, name, bpy.context.active_object, 60_000, args.repeat)
        else:
            raise SystemExit(f"unknown case {name!r}: ball, cloth, sleeve")
    if args.sampling:
        factory()
        cases["sampling"] = sampling(bpy, max(3, args.repeat // 3))
    ext.unregister()
    y1 = yardstick()
    ys = y0 + y1
    print(json.dumps({
        "bench": "preview", "cases": cases,
        "Y": round(statistics.median(ys), 3) if ys else None, "yardstick_runs": ys,
        "load_average_before": [round(x, 2) for x in load0],
        "load_average_after": [round(x, 2) for x in os.getloadavg()],
        "bpy": bpy.app.version_string,
    }, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
