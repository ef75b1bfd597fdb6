"""Fit and check ``pipeline.solve_cost``'s model: one JSON line per case, then the fit.

    python bench/solve_cost.py [--cases PATTERN[,PATTERN...]] [--fit]
    python bench/solve_cost.py --ratio [N]

Each case of ``bench/scale.py`` (default: the 642- and 2,562-vertex ones, 9 and 25 guide frames,
local and global; ``--cases`` as there) runs in a fresh child process with one BLAS thread: it
times ``pipeline.solve_cost.probe_seconds`` (this machine's speed), then the edit and solve as
``bench/scale.py`` does, and prints ``case, kind, vertices, frames, unknowns, seconds, probe_s,
in_probe`` (seconds / probe) and ``predicted_s`` (the model in ``pipeline/solve_cost.py`` as it
is now) with ``ratio`` (predicted / measured).  ``--fit`` then fits ``log(in_probe) = log C +
P log(unknowns)`` per kind by least squares and prints the constants for ``MODEL`` and each
case's ratio under them.  ``--ratio N`` runs the probe and ``../shared/tools/yardstick.py``
side by side N times (fresh processes) and prints each ``Y / probe`` and their median: the factor
that turns a fit in ``Y`` (``bench/scale.py``'s figures) into the model's probe units.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

DEFAULT_CASES = "ico642-*,ico2562-*"


def _child(name: str) -> dict:
    from bench import scale
    from pipeline import solve_cost

    probe = solve_cost.probe_seconds()
    body = scale._run_generated(name, "fast")
    kind = name.rsplit("-", 1)[1]
    cost = solve_cost.estimate(body["vertices"], body["frames"], [kind == "local"], probe=probe)
    return {"case": name, "kind": kind, "vertices": body["vertices"], "frames": body["frames"],
            "unknowns": body["vertices"] * (body["frames"] - 2), "seconds": round(body["seconds"], 3),
            "iterations": body["iterations"], "probe_s": round(probe, 4),
            "in_probe": round(body["seconds"] / probe, 2), "predicted_s": round(cost.seconds, 3),
            "ratio": round(cost.seconds / body["seconds"], 2)}


def _ratio(runs: int) -> int:
    from bench import scale

    code = "import sys; sys.path.insert(0, sys.argv[1]); from pipeline import solve_cost; print(solve_cost.probe_seconds())"
    pairs = []
    for _ in range(runs):
        probe = float(subprocess.run([sys.executable, "-c", code, ROOT], capture_output=True, text=True,
                                     check=True).stdout.split()[-1])
        y = scale.yardstick_runs(1)
        if not y:
            raise SystemExit("error: --ratio needs ../shared/tools/yardstick.py")
        pairs.append({"probe_s": round(probe, 4), "Y_s": y[0], "Y_per_probe": round(y[0] / probe, 1)})
        print(json.dumps(pairs[-1]), flush=True)
    ratios = sorted(p["Y_per_probe"] for p in pairs)
    print(json.dumps({"median_Y_per_probe": ratios[len(ratios) // 2] if len(ratios) % 2 else
                      round((ratios[len(ratios) // 2 - 1] + ratios[len(ratios) // 2]) / 2, 1),
                      "load_average": [round(x, 2) for x in os.getloadavg()]}))
    return 0


def fit(rows: list[dict]) -> dict:
    """``kind -> (C, P)`` by least squares on ``log(in_probe)`` against ``log(unknowns)``, and the
    ratios predicted / measured under them."""
    import numpy as np

    out = {}
    for kind in sorted({r["kind"] for r in rows}):
        sel = [r for r in rows if r["kind"] == kind]
        x = np.log([r["unknowns"] for r in sel])
        y = np.log([r["seconds"] / r["probe_s"] for r in sel])
        P, logC = np.polyfit(x, y, 1) if len(sel) > 1 else (1.0, float(y[0] - x[0]))
        ratios = [round(math.exp(logC + P * xi - yi), 2) for xi, yi in zip(x, y, strict=True)]
        out[kind] = {"C": float(f"{math.exp(logC):.3g}"), "P": round(float(P), 3),
                     "ratios": dict(zip([r["case"] for r in sel], ratios, strict=True))}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", default=DEFAULT_CASES, help="case names or patterns of bench/scale.py")
    ap.add_argument("--fit", action="store_true", help="fit the model's constants to the cases")
    ap.add_argument("--ratio", type=int, nargs="?", const=6, help="measure Y / probe N times (default 6)")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.ratio:
        return _ratio(a.ratio)
    if a.child:
        print(json.dumps(_child(a.child)), flush=True)
        return 0
    from bench import scale

    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    rows = []
    for name in scale.select(a.cases):
        if name in scale.SHARED_EXAMPLES:
            continue  # the model is fitted on the generated cases (their kind is in the name)
        res = subprocess.run([sys.executable, __file__, "--child", name], capture_output=True, text=True,
                             env=env, check=True)
        rows.append(json.loads(res.stdout.strip().splitlines()[-1]))
        print(json.dumps(rows[-1]), flush=True)
    if a.fit:
        print(json.dumps({"fit": fit(rows), "load_average": [round(x, 2) for x in os.getloadavg()]}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
