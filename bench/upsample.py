"""Benchmark CWF upsampling (solver/upsample.py) on an example folder in the authors' format.

    python bench/upsample.py [EXAMPLE_DIR] [--levels 2 3 4 5] [--frames N] [--out DIR]
        [--boundary free|fixed] [--processes P] [--threads T] [--only frame|heights] [--yardstick]

EXAMPLE_DIR (default ``../shared/data/bunny_localRotation`` next to the repository) holds
``mesh.obj``, ``omega.txt``, ``zvals.txt``.  The keyframe is upsampled N times per level and one
JSON line per level is printed: levels, fine vertices/faces, precompute seconds (the constructor,
then ``prepare`` of the float64 and of the float32 arrays), median and min seconds per frame
(wall; and CPU seconds of this process) of ``Upsampler.frame`` (float64, complex z) and of
``Upsampler.heights`` (float32 ``Re z'``, what a static bake computes), the authors' C++ seconds
per frame where known (the figures the README quotes: 0.26 s, 1.46 s, about 8 s at levels 3, 4,
5) and the ratio, peak RSS of the process so far (MB; ru_maxrss, monotone over the
run, so run one level per process to isolate a level's peak; ``--only`` prepares and times one
of the two paths, for its own peak).  ``--yardstick`` runs
``../shared/tools/yardstick.py`` before and after each level and reports its median as ``Y``
(seconds) and the per-frame times in Y.  ``--out DIR`` writes ``DIR/wrinkled_L<l>.obj``
(displaced fine mesh, scale 1) and ``DIR/z_L<l>.txt`` ("re im" per fine vertex).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import resource
import statistics
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from solver.io import read_obj, read_omega, read_zvals, write_obj, write_zvals  # noqa: E402
from solver.upsample import Upsampler  # noqa: E402

CPP_SECONDS = {3: 0.26, 4: 1.46, 5: 8.0}  # the authors' C++ per frame, as the README quotes them


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def yardstick() -> float:
    from bench.scale import yardstick_runs  # one runner of the shared yardstick for every bench

    return yardstick_runs(1)[0]


def timed(fn, n: int) -> tuple[list[float], list[float]]:
    wall, cpu = [], []
    for _ in range(n):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return wall, cpu


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("example", nargs="?", default=str(REPO.parent / "shared" / "data" / "bunny_localRotation"))
    ap.add_argument("--levels", type=int, nargs="+", default=[2, 3, 4, 5])
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--boundary", choices=["free", "fixed"], default="free")
    ap.add_argument("--processes", type=int, default=1)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--only", choices=["frame", "heights"], default=None, help="time one path only")
    ap.add_argument("--yardstick", action="store_true", help="measure Y around each level")
    return ap


def _r(x: float | None, digits: int = 4) -> float | None:
    return round(x, digits) if x is not None else None


def _time_level(a: argparse.Namespace, V: np.ndarray, F: np.ndarray, omega: np.ndarray, z: np.ndarray, lv: int):
    """One level's timings: ``(upsampler, last frame or None, {times})``."""
    t0 = time.perf_counter()
    up = Upsampler(V, F, lv, a.boundary, threads=a.threads)
    t = {"init": time.perf_counter() - t0, "p64": None, "p32": None}
    for dtype, key, skip in ((np.float64, "p64", "heights"), (np.float32, "p32", "frame")):
        if a.only != skip:
            t0 = time.perf_counter()
            up.prepare(dtype)
            t[key] = time.perf_counter() - t0
    fr = None
    w64 = c64 = w32 = c32 = []
    if a.processes <= 1:
        if a.only != "heights":
            w64, c64 = timed(lambda: up.frame(omega, z), a.frames)
            fr = up.frame(omega, z)
        if a.only != "frame":
            w32, c32 = timed(lambda: up.heights(omega, z), a.frames)
    else:
        t0 = time.perf_counter()
        frames = up.iter_frames([omega] * a.frames, [z] * a.frames, processes=a.processes)
        fr = collections.deque(frames, maxlen=1)[0]  # stream, keep only the last frame
        w64, c64, w32, c32 = [(time.perf_counter() - t0) / a.frames], [], [], []
    t.update(w64=w64, c64=c64, w32=w32, c32=c32)
    return up, fr, t


def _record(a: argparse.Namespace, name: str, lv: int, up, t: dict, y: float | None) -> dict:
    """The JSON line of one level (``t``: :func:`_time_level`'s times; ``y``: the yardstick)."""
    w64, c64, w32, c32 = t["w64"], t["c64"], t["w32"], t["c32"]
    med64 = statistics.median(w64) if w64 else None
    med32 = statistics.median(w32) if w32 else None
    cpp = CPP_SECONDS.get(lv)
    return {
        "example": name, "levels": lv, "boundary": a.boundary, "fine_vertices": up.n_vertices,
        "fine_faces": int(up.faces.shape[0]), "frames": a.frames, "processes": a.processes, "threads": a.threads,
        "precompute_s": _r(t["init"]), "prepare_float64_s": _r(t["p64"]), "prepare_float32_s": _r(t["p32"]),
        "median_frame_s": _r(med64), "min_frame_s": _r(min(w64)) if w64 else None,
        # CPU seconds of this process: less sensitive to other jobs on a shared machine
        "median_frame_cpu_s": _r(statistics.median(c64)) if c64 else None,
        "median_heights32_s": _r(med32), "median_heights32_cpu_s": _r(statistics.median(c32)) if c32 else None,
        "cpp_frame_s": cpp,
        "cpp_ratio_frame": round(cpp / med64, 1) if cpp and med64 else None,
        "cpp_ratio_heights32": round(cpp / med32, 1) if cpp and med32 else None,
        "Y_s": round(y, 3) if y else None,
        "frame_Y": round(med64 / y, 4) if y and med64 else None,
        "heights32_Y": round(med32 / y, 4) if y and med32 else None,
        "peak_rss_mb": round(peak_rss_mb(), 1),
        "load_average": [round(x, 2) for x in os.getloadavg()],
    }


def main(argv: list[str] | None = None) -> int:
    a = _parser().parse_args(argv)
    ex = Path(a.example)
    V, F = read_obj(ex / "mesh.obj")
    omega = read_omega(ex / "omega.txt")
    z = read_zvals(ex / "zvals.txt", V.shape[0])
    if a.out is not None:
        a.out.mkdir(parents=True, exist_ok=True)
    for lv in a.levels:
        ys = [yardstick()] if a.yardstick else []
        up, fr, t = _time_level(a, V, F, omega, z, lv)
        if a.yardstick:
            ys.append(yardstick())
        y = statistics.median(ys) if ys else None
        print(json.dumps(_record(a, ex.name, lv, up, t, y)), flush=True)
        if a.out is not None and fr is not None:
            write_obj(a.out / f"wrinkled_L{lv}.obj", fr.displaced(1.0), up.faces)
            write_zvals(a.out / f"z_L{lv}.txt", fr.z)
        del up, fr
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
