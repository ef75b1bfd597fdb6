#!/usr/bin/env python3
"""Bake benchmark: end-to-end bake (upsample + write) of a synthetic solved animation.

Prints one JSON object: mode, frames, fine vertices, seconds (total, setup, frames), peak memory.

``cpu_seconds`` (this process + the joined workers) is less sensitive than ``seconds`` to other
jobs on a shared machine; ``load_average_before`` says how busy the machine was.

Memory: ``peak_rss_mb`` is this process's own peak (``ru_maxrss``); with ``--workers > 1`` the
upsampling workers are forked children, so a sampler thread also reads ``/proc`` every 0.1 s and
reports the peak *sum* over this process and its live children, both as PSS
(``peak_total_pss_mb``: shared copy-on-write pages split between the processes, i.e. the
physical memory the bake really holds) and as RSS (``peak_total_rss_mb``: shared pages counted
once per process, an upper bound).  ``peak_child_rss_mb`` is the largest finished child
process (a worker, or a helper process the extension started).

    .venv/bin/python bench/bake.py --mode PC2 --frames 200 --fine 512000 --workers 2
    .venv/bin/python bench/bake.py --mode SHAPE_KEYS --frames 200 --fine 100000
    .venv/bin/python bench/bake.py --profile 10     # where a frame's time goes (no bake)

The coarse mesh is a grid sized so that ``levels`` CWF upsampling levels give about ``--fine``
vertices; the guide frames are a turning plane wave (the bake does not depend on how they were
solved).  The bake goes through ``cwf_addon.bake_scene.bake`` on a real object, as the operators do.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(REPO), str(REPO / "tests")]

from bench.scale import yardstick_runs  # noqa: E402  (the shared yardstick, as every bench runs it)


def _cpu_seconds() -> float:
    """User + system CPU seconds of this process and its finished (joined) children."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _descendants(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        try:
            for task in os.listdir(f"/proc/{p}/task"):
                with open(f"/proc/{p}/task/{task}/children") as fh:
                    kids = [int(c) for c in fh.read().split()]
                out += kids
                todo += kids
        except OSError:  # the process ended meanwhile
            pass
    return out


def _rss_pss_kb(pid: int) -> tuple[int, int]:
    rss = pss = 0
    try:
        with open(f"/proc/{pid}/smaps_rollup") as fh:
            for line in fh:
                if line.startswith("Rss:"):
                    rss = int(line.split()[1])
                elif line.startswith("Pss:"):
                    pss = int(line.split()[1])
    except OSError:
        pass
    return rss, pss


class MemorySampler(threading.Thread):
    """Peak summed RSS and PSS (kB) of this process and all its descendants, sampled."""

    def __init__(self, interval: float = 0.1) -> None:
        super().__init__(daemon=True)
        self.interval = interval
        self.peak_rss = self.peak_pss = 0
        self.max_processes = 1
        self._halt = threading.Event()
        self.available = os.path.exists(f"/proc/{os.getpid()}/smaps_rollup")

    def run(self) -> None:
        me = os.getpid()
        while not self._halt.is_set():
            pids = [me, *_descendants(me)]
            rp = [_rss_pss_kb(p) for p in pids]
            self.peak_rss = max(self.peak_rss, sum(r for r, _ in rp))
            self.peak_pss = max(self.peak_pss, sum(p for _, p in rp))
            self.max_processes = max(self.max_processes, len(pids))
            self._halt.wait(self.interval)

    def stop(self) -> None:
        self._halt.set()
        self.join()


def profile(src, levels: int, n: int) -> dict:
    """Median seconds per frame of each stage of the PC2 bake loop, over ``n`` frames: the CWF
    upsampling as the bake runs it (``Upsampler.heights``, float32), the float32 displacement,
    the writer's finite check and the write itself (into a temporary file); and, for comparison,
    the float64 ``Upsampler.frame``.  ``upsampler_setup_s`` includes ``prepare(float32)``."""
    import statistics

    import numpy as np
    from complex_wrinkle_fields.pipeline import timeline

    from solver.upsample import Upsampler

    t0 = time.perf_counter()
    up = Upsampler(src.V, src.F, levels).prepare(np.float32)
    setup = time.perf_counter() - t0
    frames = timeline.Timeline(list(src.segments), src.segments[0].frame_a, src.segments[-1].frame_b)
    P32, N32 = up.positions.astype(np.float32), up.normals.astype(np.float32)
    stages: dict[str, list[float]] = {"upsample": [], "displace_float32": [], "finite_check": [], "write": []}
    f64: list[float] = []
    with tempfile.TemporaryFile() as fh:
        for k, (omega, z) in enumerate(frames):
            if k == n:
                break
            t = [time.perf_counter()]
            h = up.heights(omega, z)
            t.append(time.perf_counter())
            P = np.multiply(N32, h[:, None])
            P += P32
            t.append(time.perf_counter())
            np.isfinite(P).all()
            t.append(time.perf_counter())
            fh.write(memoryview(P).cast("B"))
            t.append(time.perf_counter())
            for i, name in enumerate(stages):
                stages[name].append(t[i + 1] - t[i])
            if k < 3:
                t0 = time.perf_counter()
                up.frame(omega, z)
                f64.append(time.perf_counter() - t0)
    return {
        "profile_frames": len(stages["upsample"]),
        "fine_vertices": up.n_vertices,
        "upsampler_setup_s": round(setup, 3),
        **{f"{name}_s": round(statistics.median(v), 4) for name, v in stages.items()},
        "frame_float64_s": round(statistics.median(f64[1:] or f64), 4),
        "load_average": [round(x, 2) for x in os.getloadavg()],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mode", choices=("PC2", "SHAPE_KEYS"), default="PC2")
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--fine", type=int, default=512_000, help="target fine vertex count")
    ap.add_argument("--levels", type=int, default=3)
    ap.add_argument("--workers", type=int, default=1, help="upsampling processes")
    ap.add_argument("--out", type=Path, help="cache folder (default: a temporary one, deleted)")
    ap.add_argument("--profile", type=int, default=0, metavar="N",
                    help="instead of baking, time N frames of the bake loop stage by stage (one process)")
    args = ap.parse_args()
    load_before = os.getloadavg()  # other jobs on the machine (the bench's own load comes later)

    import bpy
    import numpy as np
    from _bake_helpers import grid, plane_wave_segments

    sys.path.insert(0, str(REPO / "tests"))
    from conftest import load_extension

    link = Path(tempfile.mkdtemp(prefix="cwf_bench_link_"))
    ext = load_extension(link)
    ext.register()
    from complex_wrinkle_fields.cwf_addon import bake_scene, bake_writers
    from complex_wrinkle_fields.pipeline import timeline

    # n x n grid -> (2^L (n-1) + 1)^2 fine vertices
    side = int(round((np.sqrt(args.fine) - 1) / 2 ** args.levels)) + 1
    V, F = grid(side)
    segs = plane_wave_segments(V, F, [1, args.frames], amp=0.01, wavelength=0.2, n_per_segment=9)
    me = bake_writers.new_mesh("Bench", V, F)
    obj = bpy.data.objects.new("Bench", me)
    bpy.context.scene.collection.objects.link(obj)
    src = timeline.SolvedSource(V, F, [timeline.Segment(a, b, timeline.guide_frames(z, om)) for a, b, z, om in segs])
    if args.profile > 0:
        print(json.dumps(profile(src, args.levels, args.profile)))
        return 0
    with tempfile.TemporaryDirectory(prefix="cwf_bench_") as tmp:
        out = args.out or Path(tmp)
        sampler = MemorySampler()
        if sampler.available:
            sampler.start()
        cpu0 = _cpu_seconds()
        ys = yardstick_runs(3)  # the machine's speed before and after the bake, outside its clock
        t0 = time.perf_counter()
        folder = {"out": str(out)} if args.mode == "PC2" else {}
        request = bake_scene.BakeRequest(mode=args.mode, levels=args.levels, workers=args.workers, **folder)
        res = bake_scene.bake(obj, request, source=src)
        seconds = time.perf_counter() - t0
        cpu = _cpu_seconds() - cpu0
        if sampler.available:
            sampler.stop()
        size = sum(Path(f).stat().st_size for f in res.files)
        ys += yardstick_runs(3)
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # kB on Linux
    child = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    print(json.dumps({
        "mode": args.mode,
        "frames": res.n_frames,
        "coarse_vertices": int(V.shape[0]),
        "levels": args.levels,
        "fine_vertices": res.n_vertices,
        "workers": args.workers,
        "seconds": round(seconds, 2),
        "cpu_seconds": round(cpu, 2),
        "setup_seconds": round(res.info["setup_s"], 2),
        "frames_seconds": round(res.info["frames_s"], 2),
        "cache_bytes": size,
        "peak_rss_mb": round(own / 1024, 1),
        "peak_child_rss_mb": round(child / 1024, 1) if child else None,
        "peak_total_pss_mb": round(sampler.peak_pss / 1024, 1) if sampler.available else None,
        "peak_total_rss_mb": round(sampler.peak_rss / 1024, 1) if sampler.available else None,
        "processes": sampler.max_processes,
        "load_average_before": [round(x, 2) for x in load_before],
        "Y": round(statistics.median(ys), 3) if ys else None,
        "in_Y": round(seconds / statistics.median(ys), 1) if ys else None,
    }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
