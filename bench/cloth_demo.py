#!/usr/bin/env python3
"""Wrinkles on a twisting cylinder (the paper's twisted-cylinder example), headless (issue 7).

An open cylinder of quads (triangulated inside CWF, the mesh unchanged) is twisted
about its axis by a Simple Deform modifier whose angle is animated 0 -> ``--twist`` degrees over
frames 1..``--frames``.  Two CWF keyframes sit inside the animation (``--keys``): axial wrinkles,
then the same wrinkles rotated by ``--rotate`` degrees.  The object is a Deforming Base, so the
solve and the PC2 bake run on the twisted shape of every frame, and the wrinkles ride on it.
Renders every ``--every``-th frame (Workbench when EGL works, else Cycles CPU) to ``out/cloth/``.
``--maps``: also bakes wrinkle maps (``--maps-resolution``) of the same frames and renders the
tube itself with them on its live Simple Deform modifier (no vertex cache) to ``out/cloth/maps/``
with Cycles (the same frames; the PC2 bake hidden).

    .venv/bin/python bench/cloth_demo.py            # or: blender -b --python bench/cloth_demo.py --

Prints the timings and a JSON summary last; exit status 0 on success.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

import cwf_cli  # noqa: E402


def build(bpy, args) -> None:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, args.frames
    # an open tube of quads: --segments around, --rings + 1 rows along the height
    nu, nv = args.segments, args.rings + 2
    th = 2 * math.pi * np.arange(nu) / nu
    zz = np.linspace(-1.0, 1.0, nv)
    V = np.stack([np.tile(0.5 * np.cos(th), nv), np.tile(0.5 * np.sin(th), nv), np.repeat(zz, nu)], axis=1)
    i, j = np.meshgrid(np.arange(nu), np.arange(nv - 1))
    a = (j * nu + i).ravel()
    b = (j * nu + (i + 1) % nu).ravel()
    quads = np.stack([a, b, b + nu, a + nu], axis=1)
    me = bpy.data.meshes.new("Tube")
    me.from_pydata(V.tolist(), [], quads.tolist())
    # hand-made UVs for --maps: u around (a seam where the tube closes), v along, inside 0.02..0.98
    col = np.stack([i.ravel(), i.ravel() + 1, i.ravel() + 1, i.ravel()], axis=1)  # i + 1 = nu at the seam
    row = np.stack([j.ravel(), j.ravel(), j.ravel() + 1, j.ravel() + 1], axis=1)
    uv = np.stack([0.02 + 0.96 * col / nu, 0.02 + 0.96 * row / (nv - 1)], axis=-1)
    me.uv_layers.new(name="UVMap").data.foreach_set("uv", uv.reshape(-1).astype(np.float32))
    me.shade_smooth()  # (the PC2 bake is smooth anyway; --maps' true displacement needs it: see material_maps)
    obj = bpy.data.objects.new("Tube", me)
    scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)
    mod = obj.modifiers.new("Twist", "SIMPLE_DEFORM")
    mod.deform_method = "TWIST"
    mod.deform_axis = "Z"
    for f, a in ((1, 0.0), (args.frames, math.radians(args.twist))):
        mod.angle = a
        obj.keyframe_insert('modifiers["Twist"].angle', frame=f)
    mat = bpy.data.materials.new("Cloth")
    mat.diffuse_color = (0.75, 0.35, 0.3, 1.0)
    obj.data.materials.append(mat)
    obj.cwf.frames_per_segment = args.guide_frames


def render_with_maps(bpy, ext, args, out: Path) -> dict:
    """Bake maps of the tube (they replace its PC2 bake) and render it with them on its live
    modifier stack (Cycles)."""
    api = ext.cwf_addon.api
    tube = bpy.data.objects["Tube"]
    t = time.perf_counter()
    res = api.bake(tube, mode="MAPS", resolution=args.maps_resolution, levels=args.levels, frames=(1, args.frames),
                   out="//cwf_maps", use_maps=True)
    t_bake = time.perf_counter() - t
    frames = list(range(1, args.frames + 1, args.every))
    files = api.render(frames, out=str(out / "maps"), engine="CYCLES", resolution=(480, 360), samples=8)
    return {"bake_s": round(t_bake, 2), "sidecar": res.files[-1], "renders": [str(f) for f in files]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=48)
    ap.add_argument("--keys", type=lambda s: tuple(int(x) for x in s.split(",")), default=(8, 40))
    ap.add_argument("--twist", type=float, default=150.0, help="twist angle at the last frame (degrees)")
    ap.add_argument("--rotate", type=float, default=60.0, help="rotation of the wrinkles at the second keyframe")
    ap.add_argument("--segments", type=int, default=32)
    ap.add_argument("--rings", type=int, default=15)
    ap.add_argument("--guide-frames", type=int, default=17)
    ap.add_argument("--levels", type=int, default=2)
    ap.add_argument("--every", type=int, default=8)
    ap.add_argument("--engine", default="auto")
    ap.add_argument("--out", default=str(REPO / "out" / "cloth"))
    ap.add_argument("--maps", action="store_true", help="also bake wrinkle maps and render the live tube with them")
    ap.add_argument("--maps-resolution", type=int, default=1024)
    args = ap.parse_args(cwf_cli._argv(argv))
    import bpy

    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    ext = cwf_cli.load_extension()
    build(bpy, args)
    bpy.ops.wm.save_as_mainfile(filepath=str(out / "cloth.blend"))
    t_build = time.perf_counter() - t0
    cli = cwf_cli.build_parser().parse_args([
        "--object", "Tube", "--generate", "--axis", "0,0,1", "--wavelength", "0.25", "--amplitude", "0.02",
        "--key-frame", str(args.keys[0]), "--edit-rotate", str(args.rotate), "--edit-frame", str(args.keys[1]),
        "--deforming", "--mode", "pc2", "--levels", str(args.levels), "--frames", f"1-{args.frames}",
        "--out", "//cwf_cache", "--render", args.engine, "--render-out", str(out), "--render-every", str(args.every),
        "--render-resolution", "480x360", "--samples", "8", "--add-camera", "--save", "--quiet",
    ])
    summary = cwf_cli.run(cli, log=print)
    if args.maps:
        summary["maps"] = render_with_maps(bpy, ext, args, out)
    summary.update(build_s=round(t_build, 2), total_s=round(time.perf_counter() - t0, 2), extension=ext.__name__)
    print(json.dumps(summary, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
