#!/usr/bin/env python3
"""Keyframes from the cloth (issue 21): generating Compression keyframes, and solving their pairs in
parallel worker processes.  Prints one JSON line per measurement, with the yardstick ``Y``.

- ``keyframes``: ``--keys`` Compression keyframes (``api.keyframes_from_deformation``, no solve)
  on a falling ``--n`` x ``--n`` vertex sheet (Blender Cloth, pinned at two corners) of
  ``--frames`` frames.  The simulation is baked once and saved in ``--out`` (its baking is not
  counted; the file is reused by later runs).  Target: at most 5 Y for 6 keyframes at 10,000
  vertices.
- ``pairs``: the solve of the ``--pair-keys - 1`` pairs of such keyframes on a smaller sheet
  (``--pair-n``), with 1 and with 2 worker processes (``pipeline.pair_pool``), alternating,
  ``--repeat`` times each; the results must be the same bit for bit.  Target: 2 workers at least
  1.6x faster than 1 (5 pairs: 5/3 = 1.67x at best, two rounds of two and one of one).

    .venv/bin/python bench/cloth_keyframes.py            # both
    .venv/bin/python bench/cloth_keyframes.py --only pairs --repeat 3

The machine's load (``os.getloadavg``) is printed before and after each measurement: timings
taken while others load the machine are noisy, and two workers need two free cores.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))
sys.path.insert(0, str(REPO / "tests"))

import numpy as np  # noqa: E402
from _cloth_helpers import falling_sheet  # noqa: E402  (tests/: the test's own shot)
from scale import yardstick_runs  # noqa: E402

import cwf_cli  # noqa: E402


def _load() -> float:
    return round(os.getloadavg()[0], 2)


def sheet_blend(bpy, path: Path, n: int, frames: int) -> float:
    """Build, bake and save the falling sheet (``n`` x ``n`` vertices) unless ``path`` exists;
    returns the seconds the bake took (0 when reused)."""
    if path.is_file():
        return 0.0
    bpy.ops.wm.read_factory_settings(use_empty=True)
    cwf_cli.load_extension()
    t = time.perf_counter()
    falling_sheet(bpy, n - 1, frames)
    dt = time.perf_counter() - t
    path.parent.mkdir(parents=True, exist_ok=True)
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    return dt


def _open(bpy, path: Path):
    bpy.ops.wm.open_mainfile(filepath=str(path))
    ext = cwf_cli.load_extension()
    import importlib

    return bpy.data.objects["Sheet"], importlib.import_module(f"{ext.__name__}.cwf_addon.api")


def bench_keyframes(bpy, args) -> dict:
    path = Path(args.out) / f"sheet{args.n}x{args.n}_{args.frames}f.blend"
    bake_s = sheet_blend(bpy, path, args.n, args.frames)
    obj, api = _open(bpy, path)
    every = (args.frames - args.first) // (args.keys - 1)
    times, cpu, info = [], [], {}
    y0, load0 = yardstick_runs(), _load()
    for _ in range(args.repeat):
        api.clear(obj)
        t, c = time.perf_counter(), time.process_time()
        kfs = api.keyframes_from_deformation(obj, frames=(args.first, args.frames), every=every, auto_size=True,
                                             solve=False, info=info)
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    y = y0 + yardstick_runs()
    Y = statistics.median(y) if y else None
    sec = statistics.median(times)
    return {"case": "keyframes", "vertices": len(obj.data.vertices), "frames": args.frames,
            "keyframes": [k.frame for k in kfs], "empty": info["empty"], "seconds": [round(t, 3) for t in times],
            "cpu_seconds": [round(t, 3) for t in cpu],
            "median_s": round(sec, 3), "Y": Y, "Y_runs": y, "in_Y": round(sec / Y, 2) if Y else None, "target_Y": 5,
            "bake_s_not_counted": round(bake_s, 1), "load_before": load0, "load_after": _load()}


def bench_pairs(bpy, args) -> dict:
    path = Path(args.out) / f"sheet{args.pair_n}x{args.pair_n}_{args.frames}f.blend"
    sheet_blend(bpy, path, args.pair_n, args.frames)
    obj, api = _open(bpy, path)
    every = (args.frames - args.first) // (args.pair_keys - 1)
    api.keyframes_from_deformation(obj, frames=(args.first, args.frames), every=every, auto_size=True, solve=False)
    from importlib import import_module

    ext = cwf_cli.load_extension()
    jobs = import_module(f"{ext.__name__}.pipeline.solve_jobs")
    payload = api.prepare_solve(obj, args.guide_frames).payload
    import resource

    runs: dict[int, list[float]] = {1: [], 2: []}
    cpu: dict[int, list[float]] = {1: [], 2: []}  # the workers' CPU seconds (reaped children)
    loads, ref = [], None
    y = yardstick_runs()
    for _ in range(args.repeat):
        for w in (1, 2):
            loads.append(_load())
            r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            t = time.perf_counter()
            res = jobs.RUNNER.run_blocking(payload, workers=w)
            runs[w].append(time.perf_counter() - t)
            r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu[w].append(r1.ru_utime + r1.ru_stime - r0.ru_utime - r0.ru_stime)
            if ref is None:
                ref = res
            same = all(np.array_equal(res[k], ref[k]) for k in ref)
            if not same:
                raise SystemExit(f"workers={w}: the result differs from the first run's")
    loads.append(_load())
    y += yardstick_runs()
    Y = statistics.median(y) if y else None
    one, two = statistics.median(runs[1]), statistics.median(runs[2])
    return {"case": "pairs", "vertices": len(obj.data.vertices), "pairs": int(payload["omega"].shape[0]) - 1,
            "guide_frames": args.guide_frames, "iterations": ref["iterations"].tolist(),
            "one_worker_s": [round(t, 2) for t in runs[1]], "two_workers_s": [round(t, 2) for t in runs[2]],
            "one_worker_cpu_s": [round(t, 2) for t in cpu[1]], "two_workers_cpu_s": [round(t, 2) for t in cpu[2]],
            # CPU seconds per wall second of the two workers: 2 on two free cores
            "two_workers_cores_used": [round(c / t, 2) for c, t in zip(cpu[2], runs[2], strict=True)],
            "speedup": round(one / two, 3), "target": 1.6, "bit_identical": True, "Y": Y, "Y_runs": y,
            "one_worker_in_Y": round(one / Y, 1) if Y else None, "loads": loads, "cpu_count": os.cpu_count()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", choices=("keyframes", "pairs"))
    ap.add_argument("--n", type=int, default=100, help="sheet vertices per side (100: 10,000 vertices)")
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--first", type=int, default=20, help="first keyframe (the sheet falls from rest)")
    ap.add_argument("--keys", type=int, default=6)
    ap.add_argument("--pair-n", type=int, default=40)
    ap.add_argument("--pair-keys", type=int, default=6)
    ap.add_argument("--guide-frames", type=int, default=9)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--out", default=str(REPO / "out" / "bench_cloth"))
    args = ap.parse_args(argv)
    import bpy

    for case in ("keyframes", "pairs"):
        if args.only in (None, case):
            res = (bench_keyframes if case == "keyframes" else bench_pairs)(bpy, args)
            print(json.dumps(res), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
