#!/usr/bin/env python3
"""The headless main job (``./dev demo``): a whole CWF shot, end to end, in headless Blender.

1. builds a scene: an icosphere (Blender's primitive via bmesh: a triangle mesh), a camera, a
   sun and a material;
2. generates wrinkles (a plane-wave keyframe, ``cwf.generate``);
3. edits a patch facing the camera: its wrinkles rotate 90 degrees (``cwf.patch_from_selection``
   + ``cwf.edit_keyframe``), as a second keyframe;
4. solves the CWF evolution between the two keyframes (``cwf.solve``);
5. bakes it to a PC2 point cache on an upsampled object (``cwf_addon.bake``);
6. renders a handful of frames (Workbench when EGL works, else Cycles CPU) and an MP4 preview
   (Blender's FFmpeg, from the PNGs through the sequencer).

Writes ``out/demo.blend`` (+ ``out/cwf_cache/``), ``out/frames/*.png`` and ``out/preview.mp4``;
prints a JSON summary last.  Exit status 0 on success, 1 (with the error) otherwise.
Runs under the bpy module (``./dev demo``) or inside Blender
(``blender -b --python tools/demo.py -- [args]``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import cwf_cli  # noqa: E402  (the CLI's pipeline, from the repository root)


def build_scene(bpy, subdivisions: int) -> bpy.types.Object:
    import bmesh

    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    me = bpy.data.meshes.new("Ball")
    bm = bmesh.new()
    bmesh.ops.create_icosphere(bm, subdivisions=subdivisions, radius=1.0)
    bm.to_mesh(me)
    bm.free()
    obj = bpy.data.objects.new("Ball", me)
    scene.collection.objects.link(obj)
    mat = bpy.data.materials.new("Clay")
    mat.diffuse_color = (0.80, 0.55, 0.42, 1.0)
    mat.use_nodes = True
    bsdf = mat.node_tree.nodes.get("Principled BSDF")
    if bsdf is not None:
        bsdf.inputs["Base Color"].default_value = (0.80, 0.55, 0.42, 1.0)
        bsdf.inputs["Roughness"].default_value = 0.55
    me.materials.append(mat)
    me.shade_smooth()
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)

    from mathutils import Vector

    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    cam.location = (0.0, -4.6, 1.4)
    cam.rotation_euler = (Vector((0, 0, 0)) - cam.location).to_track_quat("-Z", "Y").to_euler()
    cam.data.lens = 55
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    sun.data.energy = 3.5
    sun.rotation_euler = (0.9, 0.0, -0.6)
    for ob in (cam, sun):
        scene.collection.objects.link(ob)
    scene.camera = cam
    world = bpy.data.worlds.new("World")
    world.color = (0.05, 0.05, 0.06)
    scene.world = world
    shading = scene.display.shading
    shading.light = "STUDIO"
    shading.color_type = "MATERIAL"
    shading.show_cavity = True
    return obj


def make_preview(bpy, frames: list[Path], out: Path, fps: int) -> Path | None:
    """An MP4 of ``frames`` through the sequencer and Blender's FFmpeg; ``None`` if unsupported."""
    if not bpy.app.ffmpeg.supported:
        return None
    scene = bpy.data.scenes.new("CWF Preview")
    se = scene.sequence_editor_create()
    strips = se.strips if hasattr(se, "strips") else se.sequences  # 5.0 renamed sequences -> strips
    strip = strips.new_image("frames", str(frames[0]), 1, 1)
    for f in frames[1:]:
        strip.elements.append(f.name)
    scene.frame_start, scene.frame_end = 1, len(frames)
    scene.render.fps = fps
    img = bpy.data.images.load(str(frames[0]))
    scene.render.resolution_x, scene.render.resolution_y = img.size
    scene.render.resolution_percentage = 100
    bpy.data.images.remove(img)
    settings = scene.render.image_settings
    if hasattr(settings, "media_type"):
        settings.media_type = "VIDEO"
    settings.file_format = "FFMPEG"
    ff = scene.render.ffmpeg
    ff.format = "MPEG4"
    ff.codec = "H264"
    ff.constant_rate_factor = "HIGH"
    target = out / "preview.mp4"
    scene.render.filepath = str(target)
    scene.render.use_file_extension = False
    bpy.ops.render.render(animation=True, scene=scene.name)
    bpy.data.scenes.remove(scene)
    return target if target.is_file() and target.stat().st_size > 0 else None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="CWF headless demo: scene, wrinkles, edit, solve, bake, render")
    ap.add_argument("--out", type=Path, default=REPO / "out")
    ap.add_argument("--subdivisions", type=int, default=5, help="icosphere subdivisions (bmesh counts the icosahedron as 1; 5: 2562 vertices)")
    ap.add_argument("--levels", type=int, default=2, help="CWF upsampling levels of the bake")
    ap.add_argument("--frames", type=int, default=49, help="animation length (frames)")
    ap.add_argument("--renders", type=int, default=9, help="frames to render")
    ap.add_argument("--resolution", default="480x360")
    ap.add_argument("--engine", default="auto", choices=("auto", "cycles", "workbench", "eevee"))
    ap.add_argument("--samples", type=int, default=16)
    ap.add_argument("--guide-frames", type=int, default=9)
    if argv is None:
        argv = sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else sys.argv[1:]
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    try:
        import bpy

        out = args.out.resolve()
        out.mkdir(parents=True, exist_ok=True)
        obj = build_scene(bpy, args.subdivisions)
        bpy.context.preferences.filepaths.save_version = 0  # no demo.blend1 backups
        bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, args.frames
        blend = out / "demo.blend"
        bpy.ops.wm.save_as_mainfile(filepath=str(blend))  # '//' paths need a saved file
        every = max(1, (args.frames - 1) // max(1, args.renders - 1))
        cli_args = cwf_cli.build_parser().parse_args([
            "--object", obj.name, "--generate", "--wavelength", "0.25", "--amplitude", "0.012", "--axis", "0,0,1",
            "--edit-rotate", "90", "--patch-center", "0,-1,0.2", "--patch-radius", "0.65",
            "--frames", f"1-{args.frames}", "--guide-frames", str(args.guide_frames), "--levels", str(args.levels),
            "--mode", "pc2", "--out", "//cwf_cache", "--render", args.engine, "--render-out", "//frames",
            "--render-every", str(every), "--resolution", args.resolution, "--samples", str(args.samples),
            "--save",
        ])
        summary = cwf_cli.run(cli_args)
        frames = [Path(p) for p in summary.get("renders", [])]
        preview = make_preview(bpy, frames, out, fps=4) if frames else None
        bpy.ops.wm.save_as_mainfile(filepath=str(blend))
        summary.update(blend=str(blend), preview=str(preview) if preview else None,
                       seconds=round(time.perf_counter() - t0, 1))
        print(json.dumps(summary, indent=1))
        print(f"demo: OK in {summary['seconds']} s -> {blend}, {len(frames)} frames, {preview or 'no preview (no FFmpeg)'}")
    except Exception as exc:  # noqa: BLE001 - the demo reports any failure with its type
        import traceback

        traceback.print_exc()
        print(f"demo: FAILED: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
