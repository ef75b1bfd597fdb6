"""The farm commands of ``cwf_cli.py``: chunked bakes and per-pair solves any render farm can run.

::

    cwf_cli.py bake-prepare  --blend shot.blend --object Shirt --levels 3 --frames 1-200 --out //cwf_cache
    cwf_cli.py bake-prepare  --blend shot.blend --object Shirt --mode maps --resolution 2048 --maps height,normal
    cwf_cli.py bake-chunk    --job /shared/shot/cwf_cache/Shirt.cwfbake --frames 101-200   # any order, in parallel
    cwf_cli.py bake-finish   --blend shot.blend --job /shared/shot/cwf_cache/Shirt.cwfbake  # verifies, attaches, saves
    cwf_cli.py solve-prepare --blend shot.blend --object Shirt --guide-frames 30 --job /shared/shot/Shirt.cwfsolve
    cwf_cli.py solve-pair    --job /shared/shot/Shirt.cwfsolve --pair 2                  # one keyframe pair
    cwf_cli.py solve-apply   --blend shot.blend --job /shared/shot/Shirt.cwfsolve        # stores all pairs, saves

``bake-chunk`` and ``solve-pair`` need no .blend and no Blender: plain Python with numpy, scipy
and libigl runs them (``python cwf_cli.py bake-chunk ...``), as does ``blender -b --python
cwf_cli.py -- bake-chunk ...``.  The others open the .blend (under the bpy module or Blender).
``bake-finish`` and ``solve-apply`` save the .blend in place (or to ``--save PATH``), verified, and
keep their job (staging cache, chunks, job folder) until the save is done and read back: a failed
save leaves everything as it was, so the same command can simply be run again.

Exit codes as ``cwf_cli.py``: 0 done, 1 with one ``cwf: error: ...`` line (nothing changed;
``bake-finish`` names the missing frames), 130/143 after SIGINT/SIGTERM, 2 for bad arguments;
``--verbose``/``--quiet`` as there (``pipeline.command_line``).  No bpy and no Blender layer here:
the commands that need the scene get it through ``open_scene`` (given by ``cwf_cli.py``).
"""

from __future__ import annotations

import argparse
import logging
import shlex
import time
from collections.abc import Callable
from typing import Any

from . import chunks
from .command_line import add_verbosity, configure_logging, frame_range, glue_values, log_level
from .command_line import run as run_command
from .guards import interruptible
from .settings import default

__all__ = ["COMMANDS", "build_parser", "main"]

COMMANDS = ("bake-prepare", "bake-chunk", "bake-finish", "solve-prepare", "solve-pair", "solve-apply")

#: ``(blend, pick an object?, its name) -> scene`` with ``scene.farm`` (``cwf_addon.farm``),
#: ``scene.api`` (``cwf_addon.api``), ``scene.obj`` (the object or None),
#: ``scene.check_save(path or None) -> path`` (refuses a path a save would fail on) and
#: ``scene.save(path or None) -> path`` (a verified save)
OpenScene = Callable[[str, bool, str | None], Any]

log = logging.getLogger(__name__)


def _positive(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {v}")
    return v


#: ``bake-prepare``'s map options (``cwf_cli.py``'s): the bake request's MAPS fields
MAP_OPTIONS = (
    ("--resolution", int, f"map width and height in pixels (default {default('map_resolution')})"),
    ("--maps", str, "which maps, comma-separated (default: height,normal)"),
    ("--uv-map", str, "the UV map (default: the active one)"),
    ("--margin", int, f"pixels filled around the UV islands (default {default('map_margin')})"),
    ("--normal-convention", str, "opengl (default) or directx"),
    ("--normal-depth", int, "8 (default) or 16"),
    ("--height-precision", str, "half (default) or full"),
)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cwf_cli.py", description="CWF farm commands (chunked bakes, per-pair solves).")
    sub = p.add_subparsers(dest="command", required=True)
    bp = sub.add_parser("bake-prepare", help="snapshot the solve, allocate the cache, write the bake job")
    bp.add_argument("--blend", required=True)
    bp.add_argument("--object", help="coarse object (default: as cwf_cli.py picks it)")
    bp.add_argument("--mode", choices=("pc2", "maps"), default="pc2", help="a point cache or wrinkle maps")
    bp.add_argument("--levels", type=int, default=default("levels"))
    bp.add_argument("--frames", type=frame_range, help="scene frames A-B (default: first to last keyframe)")
    bp.add_argument("--out", help="PC2 or maps folder shared with the chunk machines ('//' = next to the .blend; "
                                  f"default {default('out')} or {default('maps_out')})")
    bp.add_argument("--scale", type=float, default=default("scale"))
    for opt, kind, what in MAP_OPTIONS:
        bp.add_argument(opt, type=kind, help=f"--mode maps: {what}")
    bp.add_argument("--allow-provisional", action="store_true",
                    help="bake a provisional solve (saved while a UI solve was still refining) instead of refusing it")
    bc = sub.add_parser("bake-chunk", help="bake frames A-B of a prepared job into its cache (no Blender needed)")
    bc.add_argument("--job", required=True, help="the .cwfbake folder bake-prepare printed")
    bc.add_argument("--frames", type=frame_range, required=True)
    bc.add_argument("--workers", type=_positive, help="upsampling processes on this machine (default: the prepared bake's)")
    bf = sub.add_parser("bake-finish", help="verify every frame, attach the Mesh Cache, save the .blend")
    bf.add_argument("--blend", required=True)
    bf.add_argument("--job", required=True)
    bf.add_argument("--save", default="", help="save to this path (default: the .blend in place)")
    sp = sub.add_parser("solve-prepare", help="write the solve input of every keyframe pair")
    sp.add_argument("--blend", required=True)
    sp.add_argument("--object")
    sp.add_argument("--guide-frames", type=int, help="solver frames per pair (default: the object's setting)")
    sp.add_argument("--job", help="job folder (default: <Name>.cwfsolve next to the .blend)")
    sq = sub.add_parser("solve-pair", help="solve one keyframe pair of a prepared solve (no Blender needed)")
    sq.add_argument("--job", required=True)
    sq.add_argument("--pair", type=_positive, required=True, help="1-based pair number")
    sa = sub.add_parser("solve-apply", help="store every pair's result on the object, save the .blend")
    sa.add_argument("--blend", required=True)
    sa.add_argument("--job", required=True)
    sa.add_argument("--save", default="")
    for s in (bp, bc, bf, sp, sq, sa):
        add_verbosity(s)
    return p


def run(args: argparse.Namespace, open_scene: OpenScene, say: Callable[[str], None] | None = None) -> dict:
    """Run one farm command; returns a summary.  Raises ``CWFError`` subclasses for user errors.
    ``say(line)`` gets the progress lines (default: this module's logger at INFO)."""
    say = say or log.info
    t0 = time.perf_counter()
    cmd = args.command
    if cmd == "bake-chunk":
        first, last = args.frames

        def progress(i: int, n: int) -> None:
            if i == n or i % 25 == 0:
                say(f"chunk {first}-{last}: frame {i}/{n}")

        with interruptible("bake chunk", deferred=True) as intr:  # taken at the next frame
            marker = chunks.bake_chunk(args.job, first, last, workers=args.workers, progress=progress, cancel=intr.check)
        say(f"baked frames {first}-{last} ({marker['bytes']:,} bytes) into {chunks.BakeJob.open(args.job).staging} "
            f"in {time.perf_counter() - t0:.1f} s")
        return marker
    if cmd == "solve-pair":
        with interruptible("solve", deferred=True) as intr:  # taken at the next Newton iteration
            res = chunks.solve_pair(args.job, args.pair, cancel=intr.check)
        say(f"solved keyframe pair {args.pair}: {res['iterations']} iterations, energy {res['energy']:.6g}, "
            f"in {time.perf_counter() - t0:.1f} s")
        return res
    scene = open_scene(args.blend, cmd.endswith("prepare"), getattr(args, "object", None))
    farm, obj = scene.farm, scene.obj
    if cmd == "bake-prepare":
        maps = {o[2:].replace("-", "_"): getattr(args, o[2:].replace("-", "_")) for o, _, _ in MAP_OPTIONS}
        request = scene.api.bake_request(obj, mode=args.mode.upper(), levels=args.levels, frames=args.frames,
                                         out=args.out, scale=args.scale, allow_provisional=args.allow_provisional,
                                         **{k: v for k, v in maps.items() if v is not None})
        job = farm.prepare_bake(obj, request)
        size = "staged maps" if job.maps else f"{job.header.file_size:,} bytes of cache"
        say(f"prepared {job.path} (frames {job.frame_start}-{job.frame_end}, {job.n_verts:,} fine vertices, "
            f"{size}); next: bake-chunk --job {shlex.quote(str(job.path))} --frames A-B, then bake-finish")
        return {"job": str(job.path), "frames": [job.frame_start, job.frame_end], "n_verts": job.n_verts}
    if cmd == "bake-finish":
        target = scene.check_save(args.save or None)  # a folder, a missing or read-only folder: before any work
        with farm.finishing_bake(args.job) as res:  # the job stays until the .blend is saved and read back
            saved = str(scene.save(target))
        shown = ' '.join(res.files) if res.mode != "MAPS" else f"{len(res.files) - 1} maps and {res.files[-1]}"
        say(f"finished {res.n_frames} frames x {res.n_vertices:,} vertices -> {res.object.name} {shown}; "
            f"saved {saved}")
        return {"object": res.object.name, "files": res.files, "saved": saved}
    if cmd == "solve-prepare":
        job = farm.prepare_solve(obj, farm.job_folder_for_solve(obj, args.job), n_frames=args.guide_frames)
        say(f"prepared {job.path} ({job.n_pairs} keyframe pairs); next: solve-pair --job {shlex.quote(str(job.path))} --pair K "
            f"for K in 1..{job.n_pairs}, then solve-apply")
        return {"job": str(job.path), "pairs": job.n_pairs}
    assert cmd == "solve-apply"
    target = scene.check_save(args.save or None)
    sol = farm.apply_solve(args.job)
    saved = str(scene.save(target))
    chunks.discard_solve(chunks.SolveJob.open(args.job))  # only once the .blend is saved and read back
    say(f"applied {sol.n_segments} keyframe pairs; saved {saved}")
    return {"pairs": sol.n_segments, "saved": saved}


def main(argv: list[str], open_scene: OpenScene) -> int:
    """Parse and run one farm command (``open_scene``: see :data:`OpenScene`); the exit code."""
    args = build_parser().parse_args(glue_values(argv, ("--frames",)))
    configure_logging(log_level(args), [__name__.rsplit(".", 2)[0]])  # the package this copy is part of
    return run_command(lambda: run(args, open_scene), log, args.command)
