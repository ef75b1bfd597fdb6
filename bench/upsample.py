"""Benchmark CWF upsampling (solver/upsample.py) on an example folder in the authors' format.

    python bench/upsample.py [EXAMPLE_DIR] [--levels 2 3 4 5] [--frames N] [--out DIR]
        [--boundary free|fixed] [--processes P]

EXAMPLE_DIR (default ``../shared/data/bunny_localRotation`` next to the repository) holds
``mesh.obj``, ``omega.txt``, ``zvals.txt``.  The keyframe is upsampled N times per level and one
JSON line per level is printed: levels, fine vertices/faces, precompute seconds, median and min
seconds per frame (wall; and CPU seconds of this process), peak RSS of the process so far (MB; ru_maxrss, monotone over the run, so run
one level per process to isolate a level's peak).  ``--out DIR`` writes ``DIR/wrinkled_L<l>.obj``
(displaced fine mesh, scale 1) and ``DIR/z_L<l>.txt`` ("re im" per fine vertex).
"""

from __future__ import annotations

import argparse
import collections
import json
import resource
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from solver.io import read_obj, read_omega, read_zvals, write_obj, write_zvals  # noqa: E402
from solver.upsample import Upsampler  # noqa: E402


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("example", nargs="?", default=str(REPO.parent / "shared" / "data" / "bunny_localRotation"))
    ap.add_argument("--levels", type=int, nargs="+", default=[2, 3, 4, 5])
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--boundary", choices=["free", "fixed"], default="free")
    ap.add_argument("--processes", type=int, default=1)
    a = ap.parse_args(argv)
    ex = Path(a.example)
    V, F = read_obj(ex / "mesh.obj")
    omega = read_omega(ex / "omega.txt")
    z = read_zvals(ex / "zvals.txt", V.shape[0])
    if a.out is not None:
        a.out.mkdir(parents=True, exist_ok=True)
    for lv in a.levels:
        t0 = time.perf_counter()
        up = Upsampler(V, F, lv, a.boundary)
        t_pre = time.perf_counter() - t0
        times, cpu = [], []
        fr = None
        if a.processes <= 1:
            for _ in range(a.frames):
                t0, c0 = time.perf_counter(), time.process_time()
                fr = up.frame(omega, z)
                times.append(time.perf_counter() - t0)
                cpu.append(time.process_time() - c0)
        else:
            t0 = time.perf_counter()
            frames = up.iter_frames([omega] * a.frames, [z] * a.frames, processes=a.processes)
            fr = collections.deque(frames, maxlen=1)[0]  # stream, keep only the last frame
            times.append((time.perf_counter() - t0) / a.frames)
        rec = {
            "example": ex.name,
            "levels": lv,
            "boundary": a.boundary,
            "fine_vertices": up.n_vertices,
            "fine_faces": int(up.faces.shape[0]),
            "frames": a.frames,
            "processes": a.processes,
            "precompute_s": round(t_pre, 4),
            "median_frame_s": round(statistics.median(times), 4),
            "min_frame_s": round(min(times), 4),
            # CPU seconds of this process: less sensitive to other jobs on a shared machine
            "median_frame_cpu_s": round(statistics.median(cpu), 4) if cpu else None,
            "peak_rss_mb": round(peak_rss_mb(), 1),
        }
        print(json.dumps(rec), flush=True)
        if a.out is not None and fr is not None:
            write_obj(a.out / f"wrinkled_L{lv}.obj", fr.displaced(1.0), up.faces)
            write_zvals(a.out / f"z_L{lv}.txt", fr.z)
        del up, fr
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
