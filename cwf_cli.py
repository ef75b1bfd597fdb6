"""Headless command line for Complex Wrinkle Fields: (generate, edit, solve,) bake, render.

Inside Blender::

    blender -b shot.blend --python-exit-code 1 --python cwf_cli.py -- --object Shirt \\
        --frames 1-200 --levels 3 --mode pc2 --out //cwf_cache --render auto --render-every 20

Wrinkle maps instead of a point cache, and the result as USD::

    python cwf_cli.py --blend shot.blend --object Shirt --mode maps --resolution 2048 --maps height,normal \\
        --uv-map UVMap --normal-convention directx --export //shirt.usdc --save

Under the bpy module (plain Python 3.11 with ``pip install bpy``)::

    python cwf_cli.py --blend shot.blend --object Shirt --mode pc2 --save

By default the keyframes and the solve stored in the .blend are used.  ``--generate`` makes a
first keyframe, ``--edit-rotate`` adds an edited keyframe (in a patch around ``--patch-center``
or globally), and ``--solve`` (implied by either) solves before baking.

Exit code 0 on success; 1 with a one-line ``cwf: error: ...`` message on stderr on a user
error (the extension's ``CWFError``: bad input, nothing changed); 130 or 143 when SIGINT or SIGTERM
stopped it (workers stopped, partial files removed, nothing saved); 2 for bad arguments, as
argparse does.  Anything else is a bug and ends with its traceback (exit code 1 too).  Progress
lines go to stdout, warnings and errors to stderr, all as ``cwf: ...`` (``pipeline.command_line``);
``--verbose`` adds debug lines, ``--quiet`` leaves only warnings and errors.  Uses the installed
extension when it is enabled, else the source tree this file sits in.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import logging
import re
import sys
import time
import types
from collections.abc import Callable
from pathlib import Path

PACKAGE = "complex_wrinkle_fields"
HERE = Path(__file__).resolve().parent
# chunked bakes and per-pair solves for render farms: pipeline/farm_cli.py (``cwf_cli.py bake-chunk -h``)
FARM_COMMANDS = ("bake-prepare", "bake-chunk", "bake-finish", "solve-prepare", "solve-pair", "solve-apply")
#: the bare source tree (``pipeline``, ``solver``: no bpy) this file loads before any .blend
TREE = "_cwf_cli_tree"
#: options whose value is a frame range (``--frames -10-20`` is glued to ``--frames=-10-20``)
RANGE_OPTIONS = ("--frames", "--render-frames")

log = logging.getLogger("cwf_cli")


def tree(module: str) -> types.ModuleType:
    """``pipeline.<module>`` of the source tree beside this file, loaded as a bare package (its
    ``__init__``, which needs bpy, is not run): ``--help`` and the farm's chunk commands need no bpy."""
    if TREE not in sys.modules:
        root = types.ModuleType(TREE)
        root.__path__ = [str(HERE)]
        sys.modules[TREE] = root
    return importlib.import_module(f"{TREE}.pipeline.{module}")


#: the command line's refusals are ``pipeline.errors`` classes like every other error
CLIError = tree("errors").CLIError
is_user_error = tree("errors").is_user_error
_one_line = tree("command_line").one_line


def load_extension() -> types.ModuleType:
    """The CWF package: the enabled extension if there is one, else this source tree (registered)."""
    import bpy

    for name, mod in list(sys.modules.items()):
        if name.endswith(PACKAGE) and hasattr(mod, "cwf_addon") and hasattr(bpy.types.Object, "cwf_bake"):
            return mod
    if PACKAGE in sys.modules:
        mod = sys.modules[PACKAGE]
    else:
        if not (HERE / "blender_manifest.toml").is_file():
            raise CLIError(f"cannot find the CWF extension: it is not enabled and {HERE} is not its source tree")
        spec = importlib.util.spec_from_file_location(
            PACKAGE, HERE / "__init__.py", submodule_search_locations=[str(HERE)]
        )
        mod = importlib.util.module_from_spec(spec)
        sys.modules[PACKAGE] = mod
        spec.loader.exec_module(mod)
    if not hasattr(bpy.types.Object, "cwf_bake"):
        mod.register()
    return mod


def _vec3(text: str) -> tuple[float, float, float]:
    try:
        x, y, z = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected x,y,z, got {text!r}") from None
    return x, y, z


def _resolution(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"resolution must look like 640x480, got {text!r}") from None
    return w, h


def _map_or_render_resolution(text: str) -> int | float | tuple[int, int]:
    """``--resolution``: ``N`` the maps' (``--mode maps``), ``WxH`` the render's (as before the maps;
    ``--render-resolution`` is its own name now).  ``N`` is checked by the bake request, which
    names the setting and its domain (2048.5 or 50 are refused there, not rounded here)."""
    if "x" in text.lower():
        return _resolution(text)
    try:
        return float(text) if "." in text or "e" in text.lower() else int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"resolution must be a whole number of pixels for the maps (2048) or WxH for the render (640x480), got {text!r}"
        ) from None


def setting_defaults() -> dict[str, float | int]:
    """The defaults of ``pipeline/settings.py`` beside this file (the one source the panels and the
    API use too), from the bare source tree: ``--help`` needs no .blend."""
    return {n: s.default for n, s in tree("settings").SETTINGS.items()}


def build_parser() -> argparse.ArgumentParser:
    d = setting_defaults()
    frames = tree("command_line").frame_range
    p = argparse.ArgumentParser(
        prog="cwf_cli.py",
        description="Bake (and optionally generate, edit, solve and render) CWF wrinkles headless.",
    )
    p.add_argument("--blend", help="open this .blend first (under the bpy module; in Blender pass it before --python)")
    p.add_argument("--object", help="coarse object (default: the active object, else the only one with CWF keyframes)")
    g = p.add_argument_group("keyframes and solve (default: use those stored in the file)")
    g.add_argument("--generate", action="store_true", help="generate a first keyframe (replaces existing keyframes)")
    g.add_argument("--wavelength", type=float, default=d["wavelength"], help="generated wrinkle wavelength (scene units)")
    g.add_argument("--amplitude", type=float, default=d["amplitude"], help="generated wrinkle amplitude (scene units)")
    g.add_argument("--axis", type=_vec3, default=(0.0, 0.0, 1.0), help="generated wave direction x,y,z")
    g.add_argument("--direction", choices=("axis", "compression"), default="axis",
                   help="--generate along --axis, or across the deforming mesh's compression at --key-frame")
    g.add_argument("--keyframes-every", type=int, metavar="N",
                   help="compression keyframes every N frames of --frames (default: the cloth cache's range), then solve")
    g.add_argument("--rest", default="mesh", help="compression rest: mesh (before modifiers), a frame, or a mesh object's name")
    g.add_argument("--compression-threshold", type=float, default=d["compression_threshold"])
    g.add_argument("--compression-gain", type=float, default=d["compression_gain"])
    g.add_argument("--compression-smoothing", type=float, default=d["compression_smoothing"], help="in wavelengths")
    g.add_argument("--auto-size", action="store_true", help="wavelength and amplitude from the mesh's edges")
    g.add_argument("--key-frame", type=int, help="frame of the generated keyframe (default: start of --frames)")
    g.add_argument("--edit-rotate", type=float, help="add an edited keyframe rotating the wrinkles by DEG")
    g.add_argument("--edit-frame", type=int, help="frame of the edited keyframe (default: end of --frames)")
    g.add_argument("--patch-center", type=_vec3, help="edit only faces within --patch-radius of x,y,z (object space)")
    g.add_argument("--patch-radius", type=float, default=0.5)
    g.add_argument("--solve", action="store_true", help="solve before baking (implied by --generate/--edit-rotate)")
    g.add_argument("--guide-frames", type=int, help="solver frames per keyframe pair (default: the object's setting)")
    g.add_argument("--deforming", action="store_true",
                   help="the object is animated: solve and bake on its evaluated shape per frame (sets Deforming Base)")
    b = p.add_argument_group("bake")
    b.add_argument("--mode", choices=("pc2", "shape_keys", "maps", "none"), default="pc2")
    b.add_argument("--levels", type=int, default=d["levels"], help="CWF upsampling levels (x4 faces each)")
    b.add_argument("--frames", type=frames, help="scene frame range A-B (default: first to last keyframe)")
    b.add_argument("--out", help=f"PC2 or maps folder ('//' = next to the .blend; default {d['out']} or {d['maps_out']})")
    b.add_argument("--scale", type=float, default=d["scale"], help="wrinkle displacement multiplier")
    b.add_argument("--workers", type=int, default=d["workers"], help="upsampling processes (plain Python only)")
    b.add_argument("--scheduler", help="Dask scheduler tcp://HOST:PORT: solve pairs and bake chunks on its workers")
    b.add_argument("--chunk-frames", type=int, default=d["chunk_frames"], help="frames per Dask bake task (with --scheduler)")
    b.add_argument("--worker-wait", type=float, default=d["worker_wait"],
                   help="seconds to wait while the Dask cluster has no worker before stopping (with --scheduler)")
    b.add_argument("--offset-only", action="store_true",
                   help="PC2 holds only the wrinkle offset on the rest shape (Mesh Cache in Integrate mode)")
    b.add_argument("--allow-provisional", action="store_true", default=d["allow_provisional"],
                   help="bake a provisional solve (saved while a UI solve was still refining) instead of refusing it")
    m = p.add_argument_group("wrinkle maps (--mode maps)")
    m.add_argument("--resolution", type=_map_or_render_resolution, metavar="N",
                   help=f"map width and height in pixels (default {d['map_resolution']}); WxH still sets the render's")
    m.add_argument("--maps", help="which maps, comma-separated (default: height,normal)")
    m.add_argument("--uv-map", help="the UV map to bake into (default: the active one)")
    m.add_argument("--margin", type=int, help=f"pixels filled around the UV islands (default {d['map_margin']})")
    m.add_argument("--normal-convention", help="opengl (Blender, Unity; default) or directx (Unreal)")
    m.add_argument("--normal-depth", type=int, help="8 (default) or 16 bits per channel of the normal map")
    m.add_argument("--height-precision", help="half (default) or full float height EXR")
    m.add_argument("--use-maps", action="store_true", help="wire the maps into the object's materials (Use Wrinkle Maps)")
    m.add_argument("--export", metavar="PATH", help="write the bake as USD (.usd, .usda, .usdc) or Alembic (.abc)")
    r = p.add_argument_group("render")
    r.add_argument("--render", choices=("none", "auto", "cycles", "workbench", "eevee"), default="none")
    r.add_argument("--render-out", default="//frames", help="PNG folder")
    r.add_argument("--render-frames", type=frames, help="range to render (default: the baked range)")
    r.add_argument("--render-every", type=int, default=d["render_every"], help="render every Nth frame")
    r.add_argument("--render-resolution", type=_resolution, metavar="WxH", help="render size (default: the scene's)")
    r.add_argument("--samples", type=int, default=d["samples"], help="Cycles samples")
    r.add_argument("--add-camera", action="store_true", help="add a camera and a sun aimed at the object if the scene has no camera")
    p.add_argument("--save", nargs="?", const="", default=None, help="save the .blend (to PATH, or in place)")
    tree("command_line").add_verbosity(p)
    return p


def _argv(argv: list[str] | None) -> list[str]:
    if argv is not None:
        return argv
    if "--" in sys.argv:
        return sys.argv[sys.argv.index("--") + 1 :]
    import bpy

    # plain Python: ``python cwf_cli.py ARGS``; inside Blender without '--' there are no args for us
    return [] if bpy.app.binary_path and Path(sys.argv[0]).name.lower().startswith("blender") else sys.argv[1:]


def _pick_object(bpy, name: str | None):
    if name:
        obj = bpy.data.objects.get(name)
        if obj is None:
            meshes = ", ".join(sorted(o.name for o in bpy.data.objects if o.type == "MESH" and not o.cwf_bake.is_result)[:20]) or "none"
            raise CLIError(f"no object named '{name}' (mesh objects: {meshes})")
        return obj
    obj = bpy.context.view_layer.objects.active
    if obj is not None and obj.type == "MESH" and not obj.cwf_bake.is_result:
        return obj
    cands = [o for o in bpy.data.objects if o.type == "MESH" and len(o.cwf.keyframes) > 0]
    if len(cands) == 1:
        return cands[0]
    raise CLIError(
        "no --object given and " + ("no" if not cands else f"{len(cands)}") + " objects with CWF keyframes: pass --object NAME"
    )


def _select_patch(np, obj, center, radius: float):
    """``(nF,) bool`` faces of ``obj`` whose centre is within ``radius`` of ``center`` (object space)."""
    me = obj.data
    c = np.empty(len(me.polygons) * 3, dtype=np.float64)
    me.polygons.foreach_get("center", c)
    sel = np.linalg.norm(c.reshape(-1, 3) - np.asarray(center), axis=1) <= radius
    if not sel.any():
        raise CLIError(f"no face centre within {radius} of {tuple(center)} on '{obj.name}': adjust --patch-center/--patch-radius")
    return sel


def _check_settings(api, args: argparse.Namespace) -> None:
    """Refuse out-of-domain options up front (``pipeline.settings``, as the API and operators do),
    before the file is changed or any work is done."""
    check = api.settings.check
    if args.generate or args.keyframes_every is not None:
        check("wavelength", args.wavelength)
        check("amplitude", args.amplitude)
    if args.direction == "compression" or args.keyframes_every is not None:
        check("compression_threshold", args.compression_threshold)
        check("compression_gain", args.compression_gain)
        check("compression_smoothing", args.compression_smoothing)
    if args.keyframes_every is not None:
        check("keyframe_every", args.keyframes_every)
        if args.generate:
            raise CLIError("--keyframes-every makes all the keyframes: give it or --generate, not both")
    if args.edit_rotate is not None:
        check("rotate_deg", args.edit_rotate)
        if args.patch_center is not None and not args.patch_radius > 0:
            raise CLIError(f"--patch-radius must be > 0, got {args.patch_radius}")
    if args.guide_frames is not None:
        check("guide_frames", args.guide_frames)
    if args.scheduler:
        check("worker_wait", args.worker_wait)
    if args.render != "none":
        check("samples", args.samples)
        check("render_every", args.render_every)


#: the map options and their bake request fields (given only when set: the request's defaults hold)
MAP_OPTIONS = {"resolution": "resolution", "maps": "maps", "uv_map": "uv_map", "margin": "margin",
               "normal_convention": "normal_convention", "normal_depth": "normal_depth",
               "height_precision": "height_precision", "use_maps": "use_maps"}


def _split_resolution(args: argparse.Namespace) -> None:
    """``--resolution WxH`` (the render's, before the maps had one) moves to ``--render-resolution``."""
    if isinstance(args.resolution, tuple):
        if args.render_resolution is not None:
            raise CLIError("--resolution WxH and --render-resolution both set the render's size: give one")
        args.render_resolution, args.resolution = args.resolution, None


def _bake_request(api, obj, args: argparse.Namespace):
    """The checked bake request of the bake options (refused here, before any work), or None for
    ``--mode none``; without ``--offset-only`` the object's own setting holds.  A map option with
    another mode is refused by the request (it names the option's setting)."""
    if args.mode == "none":
        return None
    maps = {field: getattr(args, opt) for opt, field in MAP_OPTIONS.items()
            if getattr(args, opt) not in (None, False)}
    return api.bake_request(
        obj, mode=args.mode.upper(), levels=args.levels, frames=args.frames, out=args.out, scale=args.scale,
        workers=args.workers, chunk_frames=args.chunk_frames, allow_provisional=args.allow_provisional,
        offset_only=True if args.offset_only else None, **maps,
    )


def _keyframes_and_solve(api, guards, np, obj, scene, args: argparse.Namespace, say) -> dict:
    """The optional generate / edit / solve steps, through ``cwf_addon.api``."""
    summary: dict = {}
    first, last = args.frames if args.frames else (None, None)
    size = dict(wavelength=args.wavelength, amplitude=args.amplitude, auto_size=args.auto_size)
    comp = dict(rest=_rest(args.rest), threshold=args.compression_threshold, gain=args.compression_gain,
                smoothing=args.compression_smoothing)
    if args.generate:
        if len(obj.cwf.keyframes):
            api.clear(obj)
        frame = args.key_frame if args.key_frame is not None else (first if first is not None else scene.frame_start)
        if args.direction == "compression":
            api.generate(obj, direction="COMPRESSION", frame=frame, **size, **comp)
        else:
            api.generate(obj, direction="AXIS", axis=args.axis, frame=frame, **size)
        say(f"generated a keyframe at frame {frame}")
    if args.keyframes_every is not None:
        if len(obj.cwf.keyframes):  # as --generate: the keyframes are made anew
            api.clear(obj)
        made: dict = {}
        kfs = api.keyframes_from_deformation(obj, frames=args.frames, every=args.keyframes_every, solve=False,
                                             info=made, **size, **comp)
        say(f"{len(kfs)} compression keyframes at frames {', '.join(str(k.frame) for k in kfs)}{_empties(made)}")
    if args.edit_rotate is not None:
        if not len(obj.cwf.keyframes):
            raise CLIError(f"'{obj.name}' has no keyframe to edit: add --generate")
        latest = max(range(len(obj.cwf.keyframes)), key=lambda i: obj.cwf.keyframes[i].frame)
        frame = args.edit_frame if args.edit_frame is not None else (last if last is not None else scene.frame_end)
        if args.patch_center is not None:
            faces = _select_patch(np, obj, args.patch_center, args.patch_radius)
            api.add_patch(obj, faces=faces, rotate_deg=args.edit_rotate, keyframe=latest)
            say(f"patch of {int(faces.sum())} faces, rotate {args.edit_rotate} deg")
            api.edit(obj, frame=frame, keyframe=latest)
        else:
            api.edit(obj, frame=frame, keyframe=latest, rotate_deg=args.edit_rotate)
        say(f"edited keyframe at frame {frame}")
    if args.solve or args.generate or args.edit_rotate is not None or args.keyframes_every is not None:
        t = time.perf_counter()
        # SIGINT/SIGTERM: taken at the next Newton iteration or look at the cluster, workers stopped
        with guards.interruptible("solve", deferred=True) as intr:
            if args.scheduler:  # one Dask task per keyframe pair
                api.solve_on_cluster(obj, args.scheduler, n_frames=args.guide_frames or None, worker_wait=args.worker_wait,
                                     progress=lambda i, n: say(f"solved keyframe pair {i}/{n}"), cancel=intr.check)
            else:
                cost = api.solve_estimate(obj, guide_frames=args.guide_frames)
                say(f"solving {cost.pairs} keyframe pair(s) of {obj.name}: {cost.describe()} on this machine")
                summary["solve_estimate_s"] = round(cost.seconds, 1)
                api.solve(obj, guide_frames=args.guide_frames, progress=_solve_progress(say), cancel=intr.check)
        summary["solve_s"] = round(time.perf_counter() - t, 2)
        say(f"solved in {summary['solve_s']} s")
    return summary


def _empties(made: dict) -> str:
    """What the keyframes-from-cloth line adds about the frames without compression (``info``)."""
    def frames(fs: list[int]) -> str:
        return f"frame{'s' if len(fs) > 1 else ''} {', '.join(map(str, fs))}"

    out = f"; {frames(made['empty'])} without compression (no wrinkles there)" if made["empty"] else ""
    if made["skipped"]:
        out += (f"; {frames(made['skipped'])} left out: no compression there either (a run of such frames gets "
                "one keyframe without wrinkles)")
    return out


def _rest(text: str):
    """``--rest``: ``mesh``, a frame number, or a mesh object's name (the API's ``rest``)."""
    if text.lower() == "mesh":
        return "MESH"
    return int(text) if re.fullmatch(r"-?\d+", text.strip()) else text


#: a solve's progress line at least every this many percent or seconds (and the first of each pair);
#: --verbose prints every iteration (a 3-pair solve printed 192 lines)
PROGRESS_STEP_PERCENT, PROGRESS_STEP_S = 5, 10.0


def _solve_progress(say):
    last = {"percent": -PROGRESS_STEP_PERCENT, "t": time.monotonic(), "pairs": set()}

    def progress(p) -> None:
        if say is _say and not log.isEnabledFor(logging.INFO):
            return
        percent, now = 100 * p.fraction, time.monotonic()
        first = p.seg not in last["pairs"]
        due = percent >= last["percent"] + PROGRESS_STEP_PERCENT or now - last["t"] >= PROGRESS_STEP_S
        if not (first or due or log.isEnabledFor(logging.DEBUG)):
            return
        last["pairs"].add(p.seg)
        last.update(percent=percent, t=now)
        say(f"solve pair {p.seg + 1}/{p.n_seg} iteration {p.iteration} energy {p.energy:.6g} "
            f"|grad| {p.gnorm:.3e} ({percent:.0f}%)")

    return progress


def _open(bpy, blend: str) -> None:
    path = Path(blend)
    if not path.is_file():
        raise CLIError(f"no such .blend: {path}")
    try:
        bpy.ops.wm.open_mainfile(filepath=str(path.resolve()))
    except RuntimeError as exc:
        raise CLIError(f"cannot open {path}: {_one_line(exc)}") from None


def _save(ext, bpy, target: str, say) -> str:
    target = target or bpy.data.filepath
    if not target:
        raise CLIError("--save without a path, but this .blend was never saved: give --save PATH")
    blend_io = importlib.import_module(f"{ext.__name__}.cwf_addon.blend_io")
    saved = blend_io.save_blend(target)  # verified, then renamed over the old file: SaveError if not
    say(f"saved {saved}")
    return str(saved)


def _say(message: str) -> None:
    log.info("%s", message)


def run(args: argparse.Namespace, log: Callable[[str], None] | None = None) -> dict:
    """Do what ``args`` say through ``cwf_addon.api``; return a summary dict.  Raises
    :class:`CLIError` or the extension's ``CWFError``.  ``log(line)`` gets each progress line
    (default: this module's logger at INFO, which :func:`main` sends to stdout)."""
    import bpy
    import numpy as np

    say = log or _say
    if args.blend:
        _open(bpy, args.blend)
    ext = load_extension()
    if _LOGGING["level"] is not None:  # main() configured the log: the installed extension's loggers too
        tree("command_line").configure_logging(_LOGGING["level"], [ext.__name__])
    api = importlib.import_module(f"{ext.__name__}.cwf_addon.api")
    _split_resolution(args)
    _check_settings(api, args)
    if args.export:  # the format, before any work
        importlib.import_module(f"{ext.__name__}.cwf_addon.export").check_path(args.export)
    if args.save is not None and (args.save or bpy.data.filepath):  # a folder or a read-only one: before any work
        importlib.import_module(f"{ext.__name__}.cwf_addon.blend_io").check_save_target(args.save or None)
    scene = bpy.context.scene
    obj = _pick_object(bpy, args.object)
    if obj.type != "MESH":
        raise CLIError(f"'{obj.name}' is {'an' if obj.type[0] in 'AEIOU' else 'a'} {obj.type.lower()}, not a mesh")
    if obj.cwf_bake.is_result:
        raise CLIError(f"'{obj.name}' is a bake result; pass its source object")
    if args.render != "none" and scene.camera is None and not args.add_camera:
        raise CLIError(f"scene '{scene.name}' has no camera to render with: add one or pass --add-camera")
    request = _bake_request(api, obj, args)
    logging.getLogger("cwf_cli").debug("object '%s', bake request %s", obj.name,  # (``log`` is the argument here)
                                       request.canonical() if request is not None else None)
    summary: dict = {"object": obj.name}
    if args.deforming:
        obj.cwf.deforming = True
    if args.offset_only:
        obj.cwf_bake.offset_only = True
    guards = importlib.import_module(f"{ext.__name__}.pipeline.guards")
    bake_undo = importlib.import_module(f"{ext.__name__}.cwf_addon.bake_undo")
    saved_bake = bake_undo.recorded(obj)  # what the .blend on disk plays, if this run is not saved
    summary.update(_keyframes_and_solve(api, guards, np, obj, scene, args, say))
    span = (scene.frame_start, scene.frame_end)
    if request is not None:
        def progress(i: int, n: int) -> None:
            if i == n or i % 25 == 0:
                say(f"baked frame {i}/{n}")

        # SIGTERM/SIGINT: workers stopped, partial files removed, exit 143/130; a bake stops at its
        # next frame or look at the cluster (never inside its process pool's bookkeeping)
        cluster = {"scheduler": args.scheduler, "worker_wait": args.worker_wait} if args.scheduler else {}
        with guards.interruptible(deferred=True) as intr:
            res = api.bake(obj, request, progress=progress, cancel=intr.check, **cluster)
        summary.update(bake_object=res.object.name, mode=res.mode, frames=[res.frame_start, res.frame_end],
                       fine_vertices=res.n_vertices, files=res.files, bake_s=round(res.seconds, 2))
        shown = ' '.join(res.files) if res.mode != "MAPS" else f"{len(res.files) - 1} maps and {res.files[-1]}"
        say(f"baked {res.n_frames} frames x {res.n_vertices:,} vertices ({res.mode}) in {res.seconds:.1f} s "
            f"-> {res.object.name} {shown}")
        span = (res.frame_start, res.frame_end)
    if args.render != "none":
        if scene.camera is None:
            api.add_camera_and_light(obj.cwf_bake.result or obj, scene)
        a, b = args.render_frames or span
        t = time.perf_counter()
        files = api.render(range(a, b + 1, args.render_every), out=args.render_out, engine=args.render.upper(),
                           resolution=args.render_resolution, samples=args.samples)
        summary.update(render_engine=scene.render.engine, renders=[str(f) for f in files],
                       render_s=round(time.perf_counter() - t, 2))
        say(f"rendered {len(files)} frame(s) with {scene.render.engine} to {files[0].parent}")
    if args.export:
        summary["exported"] = str(api.export(obj, args.export))
        say(f"exported the bake of {obj.name} to {summary['exported']}")
    if args.save is not None:
        summary["saved"] = _save(ext, bpy, args.save, say)
    elif request is not None and saved_bake:
        _put_back(bake_undo, saved_bake, bpy.path.basename(bpy.data.filepath), summary, say)
    return summary


def _put_back(bake_undo, saved_bake: list, blend: str, summary: dict, say) -> None:
    """A bake not saved (no ``--save``) must not leave the .blend on disk playing files it replaced:
    the previous bake's files go back where they were (the new ones stay where they differ)."""
    done, lost = bake_undo.put_back(saved_bake)
    summary.update(put_back=[str(p) for p in done], not_put_back=[str(p) for p in lost])
    if done:
        say(f"not saved (--save): put back {len(done)} file(s) of the bake {blend} plays: {' '.join(map(str, done))}")
    if lost:
        log.warning("not saved (--save): %s still names %d file(s) this bake replaced or removed: %s; "
                    "save with --save, or bake again", blend, len(lost), " ".join(map(str, lost)))


def _farm_main(argv: list[str]) -> int:
    """The farm commands (``pipeline/farm_cli.py``), loaded from the bare source tree so that
    ``bake-chunk`` and ``solve-pair`` run in a plain Python; the others open the .blend through
    ``open_scene``."""
    farm_cli = tree("farm_cli")

    def open_scene(blend: str, pick: bool, name: str | None):
        import bpy

        _open(bpy, blend)
        ext = load_extension()
        tree("command_line").configure_logging(farm_cli.log.getEffectiveLevel(), [ext.__name__])
        farm = importlib.import_module(f"{ext.__name__}.cwf_addon.farm")
        blend_io = importlib.import_module(f"{ext.__name__}.cwf_addon.blend_io")
        api = importlib.import_module(f"{ext.__name__}.cwf_addon.api")
        return types.SimpleNamespace(farm=farm, api=api, save=blend_io.save_blend, check_save=blend_io.check_save_target,
                                     obj=_pick_object(bpy, name) if pick else None)

    return farm_cli.main(argv, open_scene)


#: the level :func:`main` configured the log with (None: not configured, e.g. ``run()`` from a script)
_LOGGING: dict[str, int | None] = {"level": None}


def main(argv: list[str] | None = None) -> int:
    raw = argv if argv is not None else sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    if raw and raw[0] in FARM_COMMANDS:
        return _farm_main(list(raw))
    cl = tree("command_line")
    args = build_parser().parse_args(cl.glue_values(_argv(argv), RANGE_OPTIONS))
    configure_logging(cl.log_level(args))
    return cl.run(lambda: run(args), log)


def configure_logging(level: int = logging.INFO) -> None:
    """Send this command's and the package's log to stdout/stderr at ``level`` (``main`` does; a
    script calling :func:`run` may too), in the one ``cwf: ...`` format."""
    _LOGGING["level"] = level
    tree("command_line").configure_logging(level, ["cwf_cli", TREE, PACKAGE])


if __name__ == "__main__":
    # Exit only on error: inside Blender a SystemExit from a --python script ends Blender with
    # that code (pass --python-exit-code 1 too), and on success later command-line args still run.
    if code := main():
        sys.exit(code)
