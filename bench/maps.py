#!/usr/bin/env python3
"""Benchmark the wrinkle-map bake (pipeline/maps): time per frame, peak memory, bytes per frame.

    .venv/bin/python bench/maps.py [--resolution 2048] [--levels 3] [--frames 8] [--subdivisions 5]
        [--memory-resolution 4096] [--workers 2] [--out DIR]

The shot: an icosphere of 2,562 vertices (``--subdivisions 5``, bmesh's count) with a cube-map
unwrap (6 islands, seams everywhere a face changes its dominant axis), wrinkles of a travelling
plane wave, upsampled ``--levels`` levels (163,842 fine vertices at 3).  No bpy: the tangent
frames are the UV-gradient frames orthogonalised against the vertex normals (the cost of the
bake is the same for any frames).  Prints one JSON object:

- ``setup_s``: building the baker once (rasterisation, margin, weights, frames);
- ``maps_s``: median wall seconds per frame of ``MapBaker.write_frame`` (height EXR + normal PNG
  computed and written), ``upsample_s`` the frame's CWF upsampling (which a PC2 bake of the same
  shot spends too), ``frame_s`` both; each also in yardstick units (``*_Y``);
- ``bytes_per_frame`` of the two maps against ``pc2_bytes_per_frame`` (12 bytes per fine vertex);
- ``memory``: the peak RSS of a child process doing the same at ``--memory-resolution``;
- ``loop_1_s`` / ``loop_<W>_s``: wall seconds per frame of the bake loop (``write_frames``:
  upsampling, maps, files) in one process and with ``--workers`` W worker processes (the headless
  bake pool: the workers inherit the baker and write their frames), and their ratio ``speedup``;
  ``cpu_1_s`` / ``cpu_<W>_s``: the CPU seconds per frame of both (parent and workers): on a
  machine without free cores the wall time cannot scale, the CPU figure shows what the pool costs;
- ``Y``: median of ``../shared/tools/yardstick.py`` run before and after, and the load average.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def _package():
    """The repository as package ``complex_wrinkle_fields`` (pipeline's relative imports need it)."""
    link_dir = Path(tempfile.mkdtemp(prefix="cwf_bench_"))
    (link_dir / "complex_wrinkle_fields").symlink_to(REPO, target_is_directory=True)
    sys.path.insert(0, str(link_dir))
    # the root __init__ registers bpy classes: load the sub-packages without running it
    import types

    pkg = types.ModuleType("complex_wrinkle_fields")
    pkg.__path__ = [str(REPO)]
    sys.modules["complex_wrinkle_fields"] = pkg


def icosphere(subdivisions: int):
    """``V (nV, 3)``, ``F (nF, 3)``: the unit icosphere (bmesh counts the icosahedron as 1)."""
    import numpy as np
    from complex_wrinkle_fields.solver.loop_stencils import fine_faces
    from complex_wrinkle_fields.solver.mesh import TriMesh, icosahedron

    V, F = icosahedron()
    V = V / np.linalg.norm(V, axis=1, keepdims=True)
    for _ in range(subdivisions - 1):
        m = TriMesh(V, F)
        V = np.concatenate([V, 0.5 * (V[m.E[:, 0]] + V[m.E[:, 1]])])
        V /= np.linalg.norm(V, axis=1, keepdims=True)
        F = fine_faces(m)
    return V, F


def cube_unwrap(V, F):
    """Per-corner UVs ``(nF, 3, 2)``: each face projected along its dominant axis into one of six
    cells of a 3 x 2 atlas (seams between the cells), and UV-gradient tangent frames."""
    import numpy as np

    c = V[F].mean(axis=1)
    axis = np.argmax(np.abs(c), axis=1)
    side = (c[np.arange(len(F)), axis] > 0).astype(int)
    cell = 2 * axis + side  # 0..5
    P = V[F]  # (nF, 3, 3)
    uv = np.empty(F.shape + (2,))
    for a in range(3):
        u_ax, v_ax = [(1, 2), (2, 0), (0, 1)][a]
        sel = axis == a
        uv[sel, :, 0] = P[sel][..., u_ax]
        uv[sel, :, 1] = P[sel][..., v_ax]
    uv = (uv / 0.8 + 1.0) / 2.0  # a cube face's cap has |coordinates| < 0.8 (0.71 at its edges)
    cx, cy = cell % 3, cell // 3
    uv = (uv * 0.96 + 0.02 + np.stack([cx, cy], 1)[:, None, :]) / np.array([3.0, 2.0])
    # tangents: dP/du of each face, orthogonalised against the vertex normals (unit sphere: N = V)
    e1, e2 = P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]
    d1, d2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    det = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    T = (e1 * d2[:, 1:2] - e2 * d1[:, 1:2]) / det[:, None]
    N = V[F]
    Tc = T[:, None, :] - np.einsum("fd,fcd->fc", T, N)[..., None] * N
    Tc /= np.linalg.norm(Tc, axis=-1, keepdims=True)
    sign = np.repeat(np.sign(det)[:, None], 3, axis=1)
    return uv, Tc, sign, N


def run(args) -> dict:
    import numpy as np
    from complex_wrinkle_fields.pipeline.maps import CornerFrames, MapBaker, MapInputs, MapSpec
    from complex_wrinkle_fields.solver import TriMesh, Upsampler, plane_wave_keyframe

    V, F = icosphere(args.subdivisions)
    uv, T, sign, N = cube_unwrap(V, F)
    key = plane_wave_keyframe(TriMesh(V, F), direction=(0.2, 0.1, 1.0), wavelength=0.25, amplitude=0.012)
    up = Upsampler(V, F, args.levels)
    spec = MapSpec(resolution=args.resolution)
    inputs = MapInputs("Ball", spec, "UVMap", uv, args.levels, frames=CornerFrames(T, sign, N))
    out = Path(args.out)
    t0 = time.perf_counter()
    baker = MapBaker(inputs, up.faces, out)
    setup = time.perf_counter() - t0
    t_up, t_maps, sizes = [], [], []
    for f in range(1, args.frames + 1):
        t0 = time.perf_counter()
        fr = up.frame(key.omega, key.z * np.exp(0.7j * f))
        t1 = time.perf_counter()
        files = baker.write_frame(f, fr)
        t2 = time.perf_counter()
        t_up.append(t1 - t0)
        t_maps.append(t2 - t1)
        sizes.append(sum(p.stat().st_size for p in files))
    baker.discard()
    loop = _loop_per_frame(baker, up, key, args) if args.workers > 1 else {}
    return {**loop,
        "resolution": args.resolution, "levels": args.levels, "base_vertices": int(V.shape[0]),
        "fine_vertices": int(up.n_vertices), "frames": args.frames, "setup_s": round(setup, 3),
        "maps_s": round(statistics.median(t_maps), 4), "upsample_s": round(statistics.median(t_up), 4),
        "frame_s": round(statistics.median(np.add(t_maps, t_up)), 4),
        "bytes_per_frame": int(statistics.median(sizes)), "pc2_bytes_per_frame": int(up.n_vertices) * 12,
        "coverage_share": round(baker.report["coverage_share"], 3),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1),
    }


def _loop_per_frame(baker, up, key, args) -> dict:
    """The bake loop itself (``pipeline.maps.bake.write_frames``: upsample + maps + files per frame)
    over ``--frames`` frames in one process and with ``--workers`` worker processes (the headless
    bake pool, which forks after the baker is built): wall seconds per frame of each."""
    import numpy as np
    from complex_wrinkle_fields.pipeline.maps.bake import write_frames

    def cpu() -> float:  # this process and its ended children (the pool's workers, joined when it stops)
        me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime

    coarse = [(key.omega, key.z * np.exp(0.7j * f)) for f in range(1, args.frames + 1)]
    wall, used = {}, {}
    for workers in (1, args.workers):
        baker.files.staging.mkdir(parents=True, exist_ok=True)  # discarded by the run before
        t0, c0 = time.perf_counter(), cpu()
        write_frames(baker, up, coarse, range(1, args.frames + 1), workers=workers)
        wall[workers], used[workers] = (time.perf_counter() - t0) / args.frames, (cpu() - c0) / args.frames
        baker.discard()
    w = args.workers
    return {"loop_1_s": round(wall[1], 4), f"loop_{w}_s": round(wall[w], 4), "workers": w,
            "speedup": round(wall[1] / wall[w], 2), "cpu_1_s": round(used[1], 4), f"cpu_{w}_s": round(used[w], 4)}


def yardstick() -> float:
    if str(REPO) not in sys.path:
        sys.path.insert(0, str(REPO))
    from bench.scale import yardstick_runs  # one runner of the shared yardstick for every bench

    return yardstick_runs(1)[0]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--resolution", type=int, default=2048)
    ap.add_argument("--levels", type=int, default=3)
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--subdivisions", type=int, default=5)
    ap.add_argument("--memory-resolution", type=int, default=4096, help="0: skip the memory run")
    ap.add_argument("--workers", type=int, default=2, help="worker processes of the loop figure (1: skip it)")
    ap.add_argument("--out", default=None)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    _package()
    with tempfile.TemporaryDirectory(prefix="cwf_maps_") as tmp:
        args.out = args.out or tmp
        if args.child:
            print(json.dumps(run(args)))
            return 0
        load = os.getloadavg()[0]
        ys = [yardstick()]
        res = run(args)
        if args.memory_resolution:
            cmd = [sys.executable, __file__, "--child", "--resolution", str(args.memory_resolution), "--levels",
                   str(args.levels), "--frames", "2", "--subdivisions", str(args.subdivisions), "--memory-resolution", "0",
                   "--workers", "1"]
            child = json.loads(subprocess.run(cmd, capture_output=True, text=True, check=True).stdout.splitlines()[-1])
            res["memory"] = {k: child[k] for k in ("resolution", "peak_rss_mb", "setup_s", "maps_s", "bytes_per_frame")}
        ys.append(yardstick())
    y = statistics.median(ys)
    res.update(Y=round(y, 3), Y_runs=ys, load_before=round(load, 2), load_after=round(os.getloadavg()[0], 2))
    for k in ("maps_s", "upsample_s", "frame_s", "loop_1_s", f"loop_{args.workers}_s"):
        if k in res:
            res[k.replace("_s", "_Y")] = round(res[k] / y, 2)
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
