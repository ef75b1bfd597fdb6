"""Benchmark the CWF solve at artist scale (issue 13's table), one JSON line per case.

    python bench/scale.py [--cases PATTERN[,PATTERN...]] [--method fast|authors|exact]
                          [--threads N] [--list]

Cases (names for ``--cases``, shell-style patterns, e.g. ``--cases 'ico2562-*'``):

- ``ico<nV>-f<frames>-<edit>``: a unit icosphere (icosahedron Loop-subdivided 3/4/5 times and
  projected to the unit sphere: 642, 2,562, 10,242, 40,962 vertices), a plane wave along z of
  wavelength 0.3 and amplitude 1 as the first keyframe, and as the second either a local
  rotate-90 patch (the faces whose centres lie within 0.65 of (0, -1, 0.2), dilation 2) or a
  global rotate 90; 9 or 25 guide frames.
- ``bunny_localRotation``, ``bunny_globalRotation``, ``torus_globalRotation``: the authors'
  examples (``bench/solve.py``'s run), from ``$CWF_SHARED_DIR`` or ``../shared``.

Each case runs in a fresh child process (so its peak RSS is its own) with
``OMP_NUM_THREADS = OPENBLAS_NUM_THREADS = --threads`` (default 1).  Before each case the
child runs ``../shared/tools/yardstick.py`` three times, and three times after it (with this
interpreter and the same thread setting; ``Y`` is the median of the six), so ``seconds / Y``
compares across machines; ``Y`` is null without ``../shared``.  A line holds: ``case``, ``method``, ``threads``, ``vertices``,
``frames``, ``unknowns``, ``seconds`` (edit + solve, wall: the artist's wait; the mesh and its
first keyframe are made before the clock starts), ``cpu_seconds`` (user + system of the child's
whole case), ``Y``, ``in_Y``, ``energy``, ``grad_norm``, ``iterations``, ``factorizations``,
``linear_solves``, ``cg_iterations``, ``stop_reason``, ``singular_faces`` (summed over the guide
frames), ``peak_rss_mb``.  The default case list is the issue's table plus the shared examples;
``--cases all`` adds the 10,242-vertex global and the 25-frame global cases.
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import os
import resource
import statistics
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

SHARED = os.environ.get("CWF_SHARED_DIR", os.path.join(ROOT, "..", "shared"))
YARDSTICK = os.path.join(SHARED, "tools", "yardstick.py")

#: (subdivisions, frames, edit) of the generated cases, in the issue's table order
GENERATED = [
    (3, 9, "local"),
    (4, 9, "local"),
    (5, 9, "local"),
    (3, 25, "local"),
    (4, 25, "local"),
    (3, 9, "global"),
    (4, 9, "global"),
]
#: generated cases beyond the issue's table (run with ``--cases all`` or by name)
EXTRA = [(5, 9, "global"), (3, 25, "global"), (4, 25, "global"), (6, 9, "global"), (6, 9, "local"), (5, 25, "local"),
         (5, 25, "global")]
SHARED_EXAMPLES = ["bunny_localRotation", "bunny_globalRotation", "torus_globalRotation"]

WAVELENGTH = 0.3
PATCH_CENTER = (0.0, -1.0, 0.2)
PATCH_RADIUS = 0.65
PATCH_DILATION = 2
ROTATE_DEG = 90.0


def _gen_name(subdiv: int, frames: int, edit: str) -> str:
    return f"ico{10 * 4**subdiv + 2}-f{frames}-{edit}"


def case_names(include_extra: bool = False) -> list[str]:
    gen = GENERATED + (EXTRA if include_extra else [])
    return [_gen_name(*c) for c in gen] + SHARED_EXAMPLES


def icosphere(subdiv: int):
    """Unit icosphere: the icosahedron Loop-subdivided ``subdiv`` times, projected to the sphere.

    Returns ``(V (nV, 3) float64, F (nF, 3) int64)`` with ``nV = 10 * 4**subdiv + 2``.
    """
    import numpy as np

    from solver.loop_stencils import fine_faces, loop_S0
    from solver.mesh import TriMesh, icosahedron

    V, F = icosahedron()
    for _ in range(subdiv):
        m = TriMesh(V, F)
        V, F = loop_S0(m) @ V, fine_faces(m)
    return V / np.linalg.norm(V, axis=1, keepdims=True), F


def generated_problem(subdiv: int, frames: int, edit: str):
    """``(mesh, key0, key1, face_flag or None)`` of a generated case."""
    mesh, key0 = generated_keyframe(subdiv)
    return (mesh, key0, *generated_edit(mesh, key0, edit))


def generated_keyframe(subdiv: int):
    """``(mesh, key0)``: the icosphere and its plane-wave keyframe (the scene before the edit)."""
    import numpy as np

    from solver.design import plane_wave_keyframe
    from solver.mesh import TriMesh

    mesh = TriMesh(*icosphere(subdiv))
    return mesh, plane_wave_keyframe(mesh, np.array([0.0, 0.0, 1.0]), WAVELENGTH, 1.0)


def generated_edit(mesh, key0, edit: str):
    """``(key1, face_flag or None)``: the case's edit of ``key0``."""
    import numpy as np

    from solver.editing import Region, edit_keyframe

    if edit == "local":
        centres = mesh.V[mesh.F].mean(axis=1)
        faces = np.linalg.norm(centres - np.asarray(PATCH_CENTER), axis=1) <= PATCH_RADIUS
        region = Region(faces=faces, dilation=PATCH_DILATION, rotate_deg=ROTATE_DEG)
    else:
        region = Region(select_all=True, rotate_deg=ROTATE_DEG)
    res = edit_keyframe(mesh, key0, region)
    return res.key, None if res.is_global else res.face_flag


def _run_generated(name: str, method: str) -> dict:
    from solver.interpolate import interpolate

    subdiv, frames, edit = next(c for c in GENERATED + EXTRA if _gen_name(*c) == name)
    mesh, key0 = generated_keyframe(subdiv)
    t0 = time.perf_counter()  # the artist's wait: the edit and the solve (the scene exists already)
    key1, flag = generated_edit(mesh, key0, edit)
    gf = interpolate(mesh, key0, key1, frames, flag, method=method)
    info = gf.info
    return {
        "vertices": mesh.nV,
        "frames": frames,
        "unknowns": 2 * mesh.nV * (frames - 2),
        "seconds": time.perf_counter() - t0,
        "energy": info["energy"],
        "grad_norm": info["grad_norm"],
        "iterations": info["iterations"],
        "factorizations": info["factorizations"],
        "linear_solves": info.get("linear_solves"),
        "cg_iterations": info.get("cg_iterations"),
        "stop_reason": info["stop_reason"],
        "singular_faces": int(info["diagnostics"]["singularities"].sum()),
    }


def _run_shared(name: str, method: str) -> dict:
    from bench.solve import run

    folder = os.path.join(SHARED, "data", name)
    if not os.path.isdir(folder):
        raise FileNotFoundError(f"shared example not found: {folder}")
    r = run(folder, method, None)
    return {
        "vertices": r["unknowns"] // (2 * (r["frames"] - 2)),
        "frames": r["frames"],
        "unknowns": r["unknowns"],
        "seconds": r["seconds"],
        "energy": r["energy"],
        "grad_norm": r["grad_norm"],
        "iterations": r["iterations"],
        "factorizations": r["factorizations"],
        "linear_solves": r.get("linear_solves"),
        "cg_iterations": r.get("cg_iterations"),
        "stop_reason": r["stop_reason"],
        "singular_faces": int(sum(r["singularities_per_frame"])),
    }


#: yardstick runs per case; ``Y`` is their median (one run varied 0.33-0.51 s in five consecutive
#: runs on the 2-core development machine, so one run would move ``in_Y`` by a quarter)
YARDSTICK_RUNS = 3


def yardstick_runs(runs: int = YARDSTICK_RUNS) -> list[float]:
    """The shared yardstick's seconds, ``runs`` times (children with this interpreter); [] without it."""
    if not os.path.isfile(YARDSTICK):
        return []
    out = []
    for _ in range(runs):
        res = subprocess.run([sys.executable, YARDSTICK], capture_output=True, text=True, check=True, env=os.environ)
        out.append(float(res.stdout.strip().splitlines()[-1]))
    return out


def yardstick() -> float | None:
    """``Y`` in seconds: the median of :func:`yardstick_runs`, or None without the yardstick."""
    runs = yardstick_runs()
    return statistics.median(runs) if runs else None


def run_case(name: str, method: str, threads: int) -> dict:
    """One case in this process (the child's side), between two sets of yardstick runs
    (``Y`` is the median of both: the machine's speed drifts during a case)."""
    before = yardstick_runs()
    r0 = resource.getrusage(resource.RUSAGE_SELF)
    body = _run_shared(name, method) if name in SHARED_EXAMPLES else _run_generated(name, method)
    r1 = resource.getrusage(resource.RUSAGE_SELF)
    Y = statistics.median(before + yardstick_runs()) if before else None
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    out = {"case": name, "method": method, "threads": threads, **body}
    out.update(
        seconds=round(body["seconds"], 3),
        cpu_seconds=round(cpu, 3),
        Y=None if Y is None else round(Y, 4),
        in_Y=None if not Y else round(body["seconds"] / Y, 2),
        peak_rss_mb=round(r1.ru_maxrss / 1024, 1),
    )
    return out


def select(patterns: str | None) -> list[str]:
    if not patterns:
        return case_names()
    pats = [p.strip() for p in patterns.split(",") if p.strip()]
    if pats == ["all"]:
        return case_names(include_extra=True)
    known = case_names(include_extra=True)
    picked = [n for n in known if any(fnmatch.fnmatchcase(n, p) for p in pats)]
    unmatched = [p for p in pats if not any(fnmatch.fnmatchcase(n, p) for n in known)]
    if unmatched:
        raise SystemExit(f"error: --cases {','.join(unmatched)} matches no case; known: {', '.join(known)}")
    return picked


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[1])
    ap.add_argument("--cases", help="comma-separated case names or patterns ('all': every case)")
    ap.add_argument("--method", default="fast", choices=["fast", "authors", "exact"])
    ap.add_argument("--threads", type=int, default=1, help="BLAS/OpenMP threads of each case (default 1)")
    ap.add_argument("--list", action="store_true", help="print the case names and exit")
    ap.add_argument("--child", help=argparse.SUPPRESS)  # one case in this process
    args = ap.parse_args(argv)
    if args.threads < 1:
        raise SystemExit(f"error: --threads must be >= 1, got {args.threads}")
    if args.child:
        print(json.dumps(run_case(args.child, args.method, args.threads)), flush=True)
        return 0
    names = select(args.cases)
    if args.list:
        print("\n".join(names))
        return 0
    env = dict(os.environ, OMP_NUM_THREADS=str(args.threads), OPENBLAS_NUM_THREADS=str(args.threads))
    status = 0
    for name in names:
        cmd = [sys.executable, os.path.abspath(__file__), "--child", name, "--method", args.method,
               "--threads", str(args.threads)]
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
        if proc.returncode != 0:
            last = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
            print(json.dumps({"case": name, "error": last}), flush=True)
            status = 1
            continue
        sys.stdout.write(proc.stdout)
        sys.stdout.flush()
    return status


if __name__ == "__main__":
    sys.exit(main())
