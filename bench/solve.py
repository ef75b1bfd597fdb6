"""Benchmark the CWF solve on examples in the authors' format.

    python bench/solve.py [EXAMPLE_DIR ...] [--method fast|authors|exact] [--out DIR]

With no folder, runs the three examples of ``../shared/data`` (bunny local/global rotation,
torus global rotation).  Prints one JSON line per example: frames, unknowns, iterations,
factorisations, seconds (edit + solve), final energy, final gradient norm, singularities
per frame, peak memory (and linear solves and CG iterations).  A broken folder (missing
files, NaN values, a non-triangle face, ...) ends the run with exit code 1 and one line
``error: <folder>: <what is wrong>`` on stderr.  ``--out DIR`` writes each guide frame in the
authors' text format: ``DIR/<example>/zvals_<n>.txt`` ("re im" per vertex) and ``omega_<n>.txt`` (one value per
edge, their lexicographic edge order).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

from solver.editing import edit_keyframe  # noqa: E402
from solver.interpolate import SolveOptions, interpolate  # noqa: E402
from solver.io import load_example, write_omega, write_zvals  # noqa: E402

DEFAULT = ["bunny_localRotation", "bunny_globalRotation", "torus_globalRotation"]


def run(folder: str, method: str, out: str | None) -> dict:
    """Edit and solve one example folder; ``ValueError``/``OSError`` on a broken input."""
    if not os.path.isdir(folder):
        raise FileNotFoundError(f"no such example folder: {folder}")
    t0 = time.perf_counter()
    ex = load_example(folder)
    # the authors' global phase for the edited keyframe (their eigenvector phase), to compare with their numbers
    res = edit_keyframe(ex.mesh, ex.key, ex.regions, phase_convention="authors")
    n_frames = ex.settings.num_frame
    frames = interpolate(
        ex.mesh,
        ex.key,
        res.key,
        n_frames,
        None if res.is_global else res.face_flag,
        method=method,
        options=SolveOptions(lam_u=ex.settings.amp_ratio, lam_c=ex.settings.knoppel_ratio),
    )
    secs = time.perf_counter() - t0
    info = frames.info
    name = os.path.basename(os.path.normpath(folder))
    if out:
        d = os.path.join(out, name)
        os.makedirs(d, exist_ok=True)
        for n in range(frames.n_frames):
            write_zvals(os.path.join(d, f"zvals_{n}.txt"), frames.z[n])
            write_omega(os.path.join(d, f"omega_{n}.txt"), frames.omega[n])
    return {
        "example": name,
        "method": method,
        "frames": n_frames,
        "unknowns": 2 * ex.mesh.nV * (n_frames - 2),
        "iterations": info["iterations"],
        "factorizations": info["factorizations"],
        "linear_solves": info.get("linear_solves"),
        "cg_iterations": info.get("cg_iterations"),
        "seconds": round(secs, 3),
        "initial_energy": info["initial_energy"],
        "energy": info["energy"],
        "grad_norm": info["grad_norm"],
        "stop_reason": info["stop_reason"],
        "singularities_per_frame": info["diagnostics"]["singularities"].tolist(),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[1])
    ap.add_argument("examples", nargs="*", help="example folders (authors' format)")
    ap.add_argument("--method", default="fast", choices=["fast", "authors", "exact"])
    ap.add_argument("--out", help="write guide frames here")
    args = ap.parse_args(argv)
    folders = args.examples
    if not folders:
        shared = os.environ.get("CWF_SHARED_DIR", os.path.join(ROOT, "..", "shared"))
        folders = [os.path.join(shared, "data", n) for n in DEFAULT]
        missing = [f for f in folders if not os.path.isdir(f)]
        if missing:
            print(f"error: example folders not found: {missing}; pass folders explicitly", file=sys.stderr)
            return 2
    for f in folders:
        try:
            line = run(f, args.method, args.out)
        except (ValueError, OSError) as exc:  # bad input: one line naming the folder, no traceback
            msg = " ".join(str(exc).split())
            print(f"error: {f}: {type(exc).__name__}: {msg}", file=sys.stderr)
            return 1
        print(json.dumps(line), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
