#!/usr/bin/env python3
"""The headless main job (``./dev demo``): a whole CWF shot, end to end, in headless Blender.

1. builds a scene: an icosphere (Blender's primitive via bmesh: a triangle mesh), a camera, a
   sun and a material;
2. generates wrinkles (a plane-wave keyframe, ``cwf.generate``);
3. edits a patch facing the camera: its wrinkles rotate 90 degrees (``cwf.patch_from_selection``
   + ``cwf.edit_keyframe``), as a second keyframe;
4. solves the CWF evolution between the two keyframes (``cwf.solve``);
5. bakes it to a PC2 point cache on an upsampled object (``cwf_addon.api.bake``);
6. renders a handful of frames (Workbench when EGL works, else Cycles CPU), an MP4 preview
   (Blender's FFmpeg, from the PNGs through the sequencer) and an animated GIF (Pillow).

Writes ``out/demo.blend`` (+ ``out/cwf_cache/``), ``out/frames/*.png``, ``out/preview.mp4`` and
``out/preview.gif``; prints a JSON summary last.  Exit status 0 on success, 1 (with the error) otherwise.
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


def build_scene(bpy, subdivisions: int):  # -> bpy.types.Object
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
    if mat.node_tree is None:  # Blender < 5.0: a new material has no node tree until use_nodes
        mat.use_nodes = True  # (in 5.0+ it always has one and use_nodes is deprecated, gone in 6.0)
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
    # A low key light from the upper left grazes the surface, so crests and troughs read as
    # light and shadow bands; a weak cool rim from behind right keeps the silhouette.
    # (A sun shines along its local -Z: track +Z towards where the light comes from.)
    lights = []
    for name, towards, energy, color in (
        ("Key", (-1.0, -0.45, 0.55), 4.0, (1.0, 0.96, 0.9)),
        ("Rim", (1.0, 1.0, 0.3), 1.2, (0.75, 0.85, 1.0)),
    ):
        sun = bpy.data.objects.new(name, bpy.data.lights.new(name, "SUN"))
        sun.data.energy = energy
        sun.data.color = color
        sun.data.angle = 0.05  # crisp shadows in the troughs
        sun.rotation_euler = Vector(towards).to_track_quat("Z", "Y").to_euler()
        lights.append(sun)
    for ob in (cam, *lights):
        scene.collection.objects.link(ob)
    scene.camera = cam
    world = bpy.data.worlds.new("World")
    world.color = (0.03, 0.03, 0.035)
    scene.world = world
    # Workbench (the engine when EGL works): the "rim" studio light turned towards the upper
    # left, with shadows and cavity, shades the crests clearly (compared by eye against the
    # default, "studio" and "basic" lights on the same frame).
    shading = scene.display.shading
    shading.light = "STUDIO"
    shading.studio_light = "rim.sl"
    shading.use_world_space_lighting = True
    shading.studiolight_rotate_z = -0.9
    shading.color_type = "MATERIAL"
    shading.show_specular_highlight = True
    shading.show_shadows = True
    shading.shadow_intensity = 0.6
    scene.display.light_direction = Vector((-0.7, -0.35, 0.6)).normalized()
    scene.display.shadow_focus = 0.3
    shading.show_cavity = True
    shading.cavity_type = "BOTH"
    shading.cavity_ridge_factor = shading.cavity_valley_factor = 1.5
    shading.curvature_ridge_factor = shading.curvature_valley_factor = 1.5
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


def make_gif(frames: list[Path], target: Path, fps: int, width: int) -> Path | None:
    """An animated GIF of ``frames`` (scaled to ``width`` px, one shared 256-colour palette so the
    shading does not flicker, looping, ping-pong so the loop has no jump); ``None`` without Pillow
    (a dev dependency: ``tools/requirements-dev.txt``; Blender's own Python has none)."""
    try:
        from PIL import Image
    except ImportError:
        return None
    images = []
    for f in frames:
        with Image.open(f) as im:
            im = im.convert("RGB")
            if width and im.width > width:
                im = im.resize((width, round(im.height * width / im.width)), Image.Resampling.LANCZOS)
            images.append(im)
    seq = images + images[-2:0:-1]  # forth and back
    palette = seq[len(seq) // 4].quantize(colors=256, method=Image.Quantize.MEDIANCUT)
    pal = [im.quantize(palette=palette, dither=Image.Dither.FLOYDSTEINBERG) for im in seq]
    hold = 2.5  # the keyframes (first and last frame) stay a little longer
    ms = [round(1000 / fps * (hold if i in (0, len(images) - 1) else 1)) for i in range(len(pal))]
    tmp = target.with_name(target.name + ".tmp")
    pal[0].save(tmp, format="GIF", save_all=True, append_images=pal[1:], duration=ms, loop=0, optimize=True)
    tmp.replace(target)
    return target


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="CWF headless demo: scene, wrinkles, edit, solve, bake, render")
    ap.add_argument("--out", type=Path, default=REPO / "out")
    ap.add_argument("--subdivisions", type=int, default=5, help="icosphere subdivisions (bmesh counts the icosahedron as 1; 5: 2562 vertices)")
    ap.add_argument("--levels", type=int, default=2, help="CWF upsampling levels of the bake")
    ap.add_argument("--frames", type=int, default=49, help="animation length (frames)")
    ap.add_argument("--renders", type=int, default=17, help="frames to render")
    ap.add_argument("--resolution", default="640x480")
    ap.add_argument("--engine", default="auto", choices=("auto", "cycles", "workbench", "eevee"))
    ap.add_argument("--samples", type=int, default=16)
    ap.add_argument("--guide-frames", type=int, default=9)
    ap.add_argument("--fps", type=int, default=6, help="frame rate of the previews")
    ap.add_argument("--gif-width", type=int, default=400, help="GIF width in pixels (0: as rendered)")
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
            "--render-every", str(every), "--render-resolution", args.resolution, "--samples", str(args.samples),
            "--save",
        ])
        cwf_cli.configure_logging()  # the steps' progress lines, as the command line prints them
        summary = cwf_cli.run(cli_args)
        frames = [Path(p) for p in summary.get("renders", [])]
        preview = make_preview(bpy, frames, out, fps=args.fps) if frames else None
        gif = make_gif(frames, out / "preview.gif", fps=args.fps, width=args.gif_width) if frames else None
        bpy.ops.wm.save_as_mainfile(filepath=str(blend))
        summary.update(blend=str(blend), preview=str(preview) if preview else None, gif=str(gif) if gif else None,
                       seconds=round(time.perf_counter() - t0, 1))
        print(json.dumps(summary, indent=1))
        print(f"demo: OK in {summary['seconds']} s -> {blend}, {len(frames)} frames, {preview or 'no MP4 (no FFmpeg)'}, {gif or 'no GIF (no Pillow)'}")
    except Exception as exc:  # noqa: BLE001 - the demo reports any failure with its type
        import traceback

        traceback.print_exc()
        print(f"demo: FAILED: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
