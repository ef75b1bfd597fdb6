#!/usr/bin/env python3
"""The headless main job (``./dev demo``): wrinkles designed, evolved, upsampled and baked.

The full job will run inside headless Blender through the add-on (scene, bake, render). Until
that exists this runs, honestly, the end-to-end part that exists today and says what it skipped:

1. a procedural coarse mesh (a curved sheet; no external data needed);
2. two plane-wave keyframes (``solver.design``) at different directions;
3. the CWF interpolation between them (``solver.interpolate``), if that module is present;
4. Loop upsampling of every guide frame and the wrinkled fine surface (``solver.upsample``);
5. a PC2 point cache plus the fine rest mesh as OBJ (``cwf_addon.pc2``, pure numpy), read back
   to check its header.

Outputs go to ``out/demo/`` (ignored by git). Exit status: 0 when every available stage ran,
1 when one failed. The last line says ``PARTIAL`` while stages are missing.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
import time
import traceback
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

NOT_YET = [
    "inside headless Blender through the add-on: the coarse object, CWF state, bake onto a fine object",
    "render of the baked animation",
]


def sheet(n: int, size: float = 2.0, bend: float = 0.6) -> tuple[np.ndarray, np.ndarray]:
    """A curved ``n x n``-vertex sheet: ``V (n*n, 3) float64`` metres, ``F (2(n-1)^2, 3) int64`` CCW."""
    u = np.linspace(-size / 2, size / 2, n)
    X, Y = np.meshgrid(u, u, indexing="xy")
    Z = bend * (X**2) / size  # a gentle cylinder-like bend so normals vary
    V = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="xy")
    a = (j * n + i).ravel()
    b, c, d = a + 1, a + n, a + n + 1
    F = np.concatenate([np.column_stack([a, b, d]), np.column_stack([a, d, c])]).astype(np.int64)
    return V, F


def load_pc2_module():
    """``cwf_addon/pc2.py`` by path: it is numpy-only, while importing the ``cwf_addon`` package
    would import bpy."""
    path = REPO / "cwf_addon" / "pc2.py"
    spec = importlib.util.spec_from_file_location("cwf_pc2_standalone", path)
    if spec is None or not path.is_file():
        raise ModuleNotFoundError(f"{path} not found", name="cwf_addon.pc2")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look the module up while the class is built
    spec.loader.exec_module(mod)
    return mod


class Stages:
    def __init__(self) -> None:
        self.rows: list[tuple[str, str, float, str]] = []

    def run(self, name: str, fn, *args, **kwargs):
        t = time.perf_counter()
        try:
            out = fn(*args, **kwargs)
        except ModuleNotFoundError as ex:
            if not (ex.name or "").startswith(("solver", "cwf_addon")):
                raise  # a third-party import failing is an error, not a stage still to come
            self.rows.append((name, "missing", time.perf_counter() - t, f"{ex.name} does not exist yet"))
            print(f"[demo] {name}: not available yet ({ex.name} does not exist)", flush=True)
            return None
        except Exception as ex:
            self.rows.append((name, "FAILED", time.perf_counter() - t, f"{type(ex).__name__}: {ex}"))
            traceback.print_exc()
            return None
        dt = time.perf_counter() - t
        note = out[1] if isinstance(out, tuple) and len(out) == 2 and isinstance(out[1], str) else ""
        self.rows.append((name, "ok", dt, note))
        print(f"[demo] {name}: ok in {dt:.2f} s {note}", flush=True)
        return out[0] if note else out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="CWF headless main job (partial: see the module docstring)")
    ap.add_argument("--n", type=int, default=21, help="coarse sheet: n x n vertices (default 21)")
    ap.add_argument("--frames", type=int, default=12, help="guide frames, keyframes included (default 12)")
    ap.add_argument("--levels", type=int, default=2, help="Loop upsampling levels (default 2)")
    ap.add_argument("--wavelength", type=float, default=0.25, help="wrinkle wavelength, metres")
    ap.add_argument("--amplitude", type=float, default=0.01, help="wrinkle amplitude, metres")
    ap.add_argument("--out", type=Path, default=REPO / "out" / "demo")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    st = Stages()
    t0 = time.perf_counter()

    def make_mesh():
        from solver.mesh import TriMesh

        V, F = sheet(args.n)
        mesh = TriMesh(V, F)
        return mesh, f"({mesh.nV} vertices, {mesh.nE} edges, {mesh.nF} faces)"

    mesh = st.run("coarse mesh", make_mesh)

    def make_keys():
        design = importlib.import_module("solver.design")
        k0 = design.plane_wave_keyframe(mesh, np.array([1.0, 0.0, 0.0]), args.wavelength, args.amplitude)
        d1 = np.array([np.cos(np.pi / 3), np.sin(np.pi / 3), 0.0])
        k1 = design.plane_wave_keyframe(mesh, d1, args.wavelength, args.amplitude)
        return (k0, k1), "(plane waves at 0 and 60 degrees)"

    keys = st.run("keyframes", make_keys) if mesh is not None else None

    def run_interpolation():
        interp = importlib.import_module("solver.interpolate")
        frames = interp.interpolate(mesh, keys[0], keys[1], args.frames)
        info = frames.info
        return frames, (
            f"({frames.n_frames} frames, {info.get('iterations', '?')} iterations, "
            f"energy {info.get('energy', float('nan')):.4g}, stop: {info.get('stop_reason', '?')})"
        )

    guides = st.run("interpolation", run_interpolation) if keys is not None else None
    if guides is not None:
        omegas, zs = guides.omega, guides.z
    elif keys is not None:
        # No interpolation yet: upsample the two keyframes only (not an animation).
        omegas = np.stack([keys[0].omega, keys[1].omega])
        zs = np.stack([keys[0].z, keys[1].z])
    else:
        omegas = zs = None

    def run_upsampling():
        from solver.upsample import Upsampler

        up = Upsampler(mesh.V, mesh.F, args.levels)
        fine = [f.displaced(1.0).astype(np.float32) for f in up.iter_frames(omegas, zs)]
        amp = max(float(np.abs(f.z).max()) for f in up.iter_frames(omegas[:1], zs[:1]))
        return (up, fine), f"({len(fine)} frames of {up.n_vertices} fine vertices, max |z| {amp:.4g} m)"

    upsampled = st.run("upsampling", run_upsampling) if omegas is not None else None

    def write_outputs():
        up, fine = upsampled
        pc2 = load_pc2_module()
        cache = args.out / "wrinkles.pc2"
        pc2.write_pc2(cache, fine)
        header = pc2.read_pc2_header(cache)
        if (header.n_verts, header.n_frames) != (up.n_vertices, len(fine)):
            raise RuntimeError(f"PC2 read back {header}, expected {up.n_vertices} verts x {len(fine)} frames")
        obj = args.out / "fine_rest.obj"
        with open(obj, "w", encoding="utf-8") as fh:
            np.savetxt(fh, up.positions, fmt="v %.6f %.6f %.6f")
            np.savetxt(fh, up.faces + 1, fmt="f %d %d %d")
        return None, f"({cache.name} {cache.stat().st_size / 1e6:.1f} MB, {obj.name}, in {args.out})"

    if upsampled is not None:
        st.run("bake files", write_outputs)

    print("\n[demo] stage            status     seconds  notes")
    for name, status, dt, note in st.rows:
        print(f"[demo] {name:<16} {status:<9} {dt:8.2f}  {note}")
    failed = [r for r in st.rows if r[1] == "FAILED"]
    missing = [r[0] for r in st.rows if r[1] == "missing"]
    print(f"[demo] total {time.perf_counter() - t0:.2f} s")
    todo = missing + NOT_YET
    if failed:
        print(f"[demo] FAILED: {', '.join(r[0] for r in failed)}")
        return 1
    print("[demo] PARTIAL: this is not yet the full main job; not run: " + "; ".join(todo))
    return 0


if __name__ == "__main__":
    sys.exit(main())
