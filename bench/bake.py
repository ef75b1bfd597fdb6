#!/usr/bin/env python3
"""Bake benchmark: end-to-end bake (upsample + write) of a synthetic solved animation.

Prints one JSON object: mode, frames, fine vertices, seconds (total, setup, frames), peak RSS.

    .venv/bin/python bench/bake.py --mode PC2 --frames 200 --fine 512000
    .venv/bin/python bench/bake.py --mode SHAPE_KEYS --frames 200 --fine 100000

The coarse mesh is a grid sized so that ``levels`` CWF upsampling levels give about ``--fine``
vertices; the guide frames are a turning plane wave (the bake does not depend on how they were
solved).  The bake goes through ``cwf_addon.bake.bake`` on a real object, as the operators do.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(REPO), str(REPO / "tests")]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mode", choices=("PC2", "SHAPE_KEYS"), default="PC2")
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--fine", type=int, default=512_000, help="target fine vertex count")
    ap.add_argument("--levels", type=int, default=3)
    ap.add_argument("--workers", type=int, default=1, help="upsampling processes")
    ap.add_argument("--out", type=Path, help="cache folder (default: a temporary one, deleted)")
    args = ap.parse_args()

    import bpy
    import numpy as np
    from _bake_helpers import grid, plane_wave_segments

    sys.path.insert(0, str(REPO / "tests"))
    from conftest import load_extension

    link = Path(tempfile.mkdtemp(prefix="cwf_bench_link_"))
    ext = load_extension(link)
    ext.register()
    from complex_wrinkle_fields.cwf_addon import bake

    # n x n grid -> (2^L (n-1) + 1)^2 fine vertices
    side = int(round((np.sqrt(args.fine) - 1) / 2 ** args.levels)) + 1
    V, F = grid(side)
    segs = plane_wave_segments(V, F, [1, args.frames], amp=0.01, wavelength=0.2, n_per_segment=9)
    me = bake.new_mesh("Bench", V, F)
    obj = bpy.data.objects.new("Bench", me)
    bpy.context.scene.collection.objects.link(obj)
    src = bake.SolvedSource(V, F, [bake.Segment(a, b, bake.guide_frames(z, om)) for a, b, z, om in segs])
    with tempfile.TemporaryDirectory(prefix="cwf_bench_") as tmp:
        out = args.out or Path(tmp)
        t0 = time.perf_counter()
        res = bake.bake(obj, mode=args.mode, levels=args.levels, out=str(out), source=src, workers=args.workers)
        seconds = time.perf_counter() - t0
        size = sum(Path(f).stat().st_size for f in res.files)
    # RSS of this process and of finished children (the upsampling workers), in MB
    peak = max(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)
    print(json.dumps({
        "mode": args.mode,
        "frames": res.n_frames,
        "coarse_vertices": int(V.shape[0]),
        "levels": args.levels,
        "fine_vertices": res.n_vertices,
        "workers": args.workers,
        "seconds": round(seconds, 2),
        "setup_seconds": round(res.info["setup_s"], 2),
        "frames_seconds": round(res.info["frames_s"], 2),
        "cache_bytes": size,
        "peak_rss_mb": round(peak / 1024, 1),
    }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
