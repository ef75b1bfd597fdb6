"""Cases whose solve results are pinned bit for bit (``tests/test_interpolate.py``).

Run as a child process with one BLAS thread (the thread count changes CHOLMOD's round-off):
``python -m tests._regression_cases NAME ...`` prints one JSON object ``{name: record}``; a
record has the final energy as ``float.hex``, the Newton iterations and factorisations, the
singular faces summed over the guide frames and a SHA-256 prefix of the guide frames' ``z``.

Cases: ``grid-local`` (a 12 x 12 grid, rotate-60 patch), ``grid-global`` (rotate 90, 5 frames),
``grid-deforming`` (the local edit on a grid rolling onto a cylinder), ``ico642-local`` and
``ico642-global`` (``bench/scale.py``'s 642-vertex cases, 9 frames), each with the default
(fast) schedule, ``ico642-global-authors`` with the authors' schedule; and with ``../shared``
the authors' examples ``bunny_localRotation``, ``bunny_globalRotation``, ``torus_globalRotation``.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SYNTHETIC = ["grid-local", "grid-global", "grid-deforming", "ico642-local", "ico642-global", "ico642-global-authors"]
SHARED = ["bunny_localRotation", "bunny_globalRotation", "torus_globalRotation"]


def _rolled(V: np.ndarray, angle: float, size: float = 2.0) -> np.ndarray:
    """The plane z = 0 rolled isometrically onto a cylinder about an axis parallel to y."""
    if angle == 0:
        return V.copy()
    R = size / angle
    th = (V[:, 0] - size / 2) / R
    return np.c_[size / 2 + R * np.sin(th), V[:, 1], R - R * np.cos(th)]


def _solve(name: str):
    """``(mesh, GuideFrames)`` of one case."""
    from solver.interpolate import SolveOptions, interpolate

    if name in SHARED:
        from solver.editing import edit_keyframe
        from solver.io import load_example

        shared = os.environ.get("CWF_SHARED_DIR", os.path.join(ROOT, "..", "shared"))
        ex = load_example(os.path.join(shared, "data", name))
        res = edit_keyframe(ex.mesh, ex.key, ex.regions, phase_convention="authors")
        flag = None if res.is_global else res.face_flag
        st = ex.settings
        return ex.mesh, interpolate(ex.mesh, ex.key, res.key, st.num_frame, flag,
                                    options=SolveOptions(lam_u=st.amp_ratio, lam_c=st.knoppel_ratio))
    if name.startswith("grid-"):
        if name == "grid-global":
            from tests._procedural import rotated_wave_grid

            mesh, key0, key1 = rotated_wave_grid(12, wavelength=0.8)
            return mesh, interpolate(mesh, key0, key1, 5)
        from tests._procedural import patch_edit_grid

        mesh, key0, key1, flag = patch_edit_grid()
        if name == "grid-local":
            return mesh, interpolate(mesh, key0, key1, 9, flag)
        P = np.stack([_rolled(mesh.V, a) for a in np.linspace(0.0, 1.5, 7)])
        return mesh, interpolate(mesh, key0, key1, 7, flag, positions=P)
    sys.path.insert(0, ROOT)
    from bench.scale import generated_edit, generated_keyframe

    edit = "local" if "local" in name else "global"
    mesh, key0 = generated_keyframe(3)
    key1, flag = generated_edit(mesh, key0, edit)
    return mesh, interpolate(mesh, key0, key1, 9, flag, method="authors" if name.endswith("authors") else "fast")


def record(name: str) -> dict:
    """The pinned record of one case (see the module docstring)."""
    _, gf = _solve(name)
    info = gf.info
    return {
        "energy": float(info["energy"]).hex(),
        "iterations": int(info["iterations"]),
        "factorizations": int(info["factorizations"]),
        "singular_faces": int(info["diagnostics"]["singularities"].sum()),
        "z_sha": hashlib.sha256(np.ascontiguousarray(gf.z).tobytes()).hexdigest()[:16],
    }


def child_env() -> dict:
    """The environment of the child: one BLAS thread, this repository importable."""
    return dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", PYTHONPATH=ROOT)


if __name__ == "__main__":
    print(json.dumps({n: record(n) for n in sys.argv[1:]}, indent=1))
