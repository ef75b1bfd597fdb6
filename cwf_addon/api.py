"""Scriptable Python API: bake, remove a bake, render frames — what a TD writes in three lines.

Inside Blender (extension installed)::

    from bl_ext.user_default.complex_wrinkle_fields.cwf_addon import api as cwf
    res = cwf.bake("Shirt", mode="PC2", levels=3, frames=(1, 200), out="//cwf_cache")
    cwf.render(frames=range(1, 201, 20), out="//frames", engine="AUTO")

Objects can be given by name or as ``bpy.types.Object``.  Errors are :class:`BakeError`
(a ``ValueError``) with a message saying what and where; nothing half-written is left.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable, Iterable
from pathlib import Path

import bpy

from ..pipeline.errors import BakeCancelled, BakeError, CWFError, RenderError
from . import bake_scene
from .bake_scene import BakeResult

__all__ = [
    "bake",
    "solve_on_cluster",
    "remove_bake",
    "render",
    "egl_available",
    "pick_engine",
    "CWFError",
    "BakeError",
    "RenderError",
    "BakeCancelled",
    "BakeResult",
]

ENGINES = {"CYCLES": "CYCLES", "WORKBENCH": "BLENDER_WORKBENCH", "EEVEE": "BLENDER_EEVEE"}


def _object(obj: bpy.types.Object | str) -> bpy.types.Object:
    if isinstance(obj, str):
        found = bpy.data.objects.get(obj)
        if found is None:
            names = ", ".join(sorted(o.name for o in bpy.data.objects if o.type == "MESH")[:20]) or "none"
            raise BakeError(f"No object named '{obj}' in this .blend (mesh objects: {names})")
        return found
    if obj is None:
        raise BakeError("No object given")
    return obj


def bake(
    obj: bpy.types.Object | str,
    mode: str = "PC2",
    levels: int = 2,
    frames: tuple[int, int] | None = None,
    out: str = "//cwf_cache",
    *,
    scale: float = 1.0,
    hide_source: bool = True,
    workers: int = 1,
    progress: Callable[[int, int], None] | None = None,
    cancel: Callable[[], bool] | None = None,
    scheduler: str | None = None,
    chunk_frames: int = 10,
) -> BakeResult:
    """Bake the solved wrinkle animation of ``obj`` (see :func:`cwf_addon.bake_scene.bake`).

    ``mode``: ``'PC2'`` (point cache + Mesh Cache modifier, default) or ``'SHAPE_KEYS'``;
    ``levels``: CWF upsampling levels; ``frames``: ``(first, last)`` scene frames (default
    the keyframe range); ``out``: PC2 folder, ``//`` = next to the .blend.  ``scheduler``: a
    Dask scheduler (``tcp://HOST:PORT``, a ``Client`` or a cluster) whose workers bake
    ``chunk_frames`` frames a task into the (shared) PC2 folder (:mod:`cwf_addon.farm`).
    """
    if scheduler is not None:
        if mode.upper() != "PC2":
            raise BakeError(f"a bake on a Dask cluster writes PC2 only, got mode {mode!r}")
        from . import farm

        return farm.bake_on_cluster(_object(obj), scheduler, levels=levels, frames=frames, out=out, scale=scale,
                                    hide_source=hide_source, chunk_frames=chunk_frames, progress=progress)
    return bake_scene.bake(
        _object(obj), mode=mode, levels=levels, frames=frames, out=out, scale=scale,
        hide_source=hide_source, workers=workers, progress=progress, cancel=cancel,
    )


def solve_on_cluster(obj: bpy.types.Object | str, scheduler, *, n_frames: int | None = None,
                     progress: Callable[[int, int], None] | None = None):
    """Solve every keyframe pair of ``obj`` as one task each on a Dask cluster (``scheduler``:
    ``tcp://HOST:PORT``, a ``Client`` or a cluster) and store the solve (:mod:`cwf_addon.farm`)."""
    from . import farm

    return farm.solve_on_cluster(_object(obj), scheduler, n_frames=n_frames, progress=progress)


def remove_bake(obj: bpy.types.Object | str) -> list[str]:
    """Delete ``obj``'s bake (object, mesh, modifier, action, files); returns deleted files."""
    return bake_scene.remove_bake(_object(obj))


# --- rendering --------------------------------------------------------------------------------

_EGL_CACHE: dict[str, bool] = {}

_PROBE = r"""
import sys
try:
    import bpy
except ImportError:
    sys.exit(3)
sc = bpy.context.scene
sc.render.engine = "BLENDER_WORKBENCH"
sc.render.resolution_x = sc.render.resolution_y = 8
sc.render.filepath = sys.argv[-1]
cam = bpy.data.objects.new("c", bpy.data.cameras.new("c"))
sc.collection.objects.link(cam)
sc.camera = cam
bpy.ops.render.render(write_still=True)
"""


def egl_available(timeout: float = 120.0) -> bool:
    """Whether GPU engines (Workbench, EEVEE) can render here.

    Without a usable EGL/GL context they abort the whole process (not a Python exception), so the
    probe renders an 8x8 Workbench image in a child process and checks it exited cleanly.
    """
    if "ok" in _EGL_CACHE:
        return _EGL_CACHE["ok"]
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "probe.png")
        if _is_blender_binary():
            cmd = [bpy.app.binary_path, "-b", "--factory-startup", "--python-exit-code", "1",
                   "--python-expr", _PROBE, "--", out]
        else:
            cmd = [sys.executable, "-c", _PROBE, out]
        try:
            proc = subprocess.run(cmd, capture_output=True, timeout=timeout, check=False)
            ok = proc.returncode == 0 and os.path.isfile(out)
        except (OSError, subprocess.TimeoutExpired):
            ok = False
    _EGL_CACHE["ok"] = ok
    return ok


def _is_blender_binary() -> bool:
    # In Blender itself ``sys.executable`` is the bundled Python, ``binary_path`` Blender;
    # under the bpy module ``binary_path`` is empty.
    return bool(bpy.app.binary_path) and Path(bpy.app.binary_path).name.lower().startswith("blender")


def pick_engine(engine: str = "AUTO") -> str:
    """Blender engine id for ``engine`` in AUTO/CYCLES/WORKBENCH/EEVEE.

    AUTO is Workbench when EGL works here, else Cycles (CPU).  Asking for Workbench or EEVEE
    without EGL raises :class:`RenderError` instead of letting Blender abort.
    """
    engine = engine.upper()
    if engine == "AUTO":
        return ENGINES["WORKBENCH"] if egl_available() else ENGINES["CYCLES"]
    if engine not in ENGINES:
        raise RenderError(f"Unknown render engine '{engine}': use AUTO, CYCLES, WORKBENCH or EEVEE")
    if engine in ("WORKBENCH", "EEVEE") and not egl_available():
        raise RenderError(
            f"{engine.title()} needs an OpenGL/EGL context, which this machine does not provide "
            "(headless without Mesa EGL): use --engine CYCLES (or AUTO)"
        )
    return ENGINES[engine]


def render(
    frames: Iterable[int] | None = None,
    out: str = "//frames",
    *,
    engine: str = "AUTO",
    scene: bpy.types.Scene | None = None,
    resolution: tuple[int, int] | None = None,
    samples: int = 16,
    prefix: str = "frame_",
) -> list[Path]:
    """Render ``frames`` (default: the scene range) to ``out/<prefix>NNNN.png``; return the files.

    Cycles renders on the CPU with ``samples`` samples and the denoiser off (it may be missing in
    minimal builds).  Raises :class:`RenderError` on a missing camera or engine, :class:`BakeError`
    on a bad folder.
    """
    scene = scene or bpy.context.scene
    if scene.camera is None:
        raise RenderError(f"Scene '{scene.name}' has no camera: add one (or set scene.camera) before rendering")
    folder, _ = bake_scene.resolve_output_dir(out)
    bake_scene.ensure_folder(folder)
    frames = list(frames) if frames is not None else list(range(scene.frame_start, scene.frame_end + 1))
    if not frames:
        raise RenderError("No frames to render")
    r = scene.render
    r.engine = pick_engine(engine)
    if r.engine == "CYCLES":
        scene.cycles.device = "CPU"
        scene.cycles.samples = int(samples)
        scene.cycles.use_denoising = False
    if resolution is not None:
        r.resolution_x, r.resolution_y = (int(v) for v in resolution)
        r.resolution_percentage = 100
    r.image_settings.file_format = "PNG"
    written = []
    old_path, old_frame = r.filepath, scene.frame_current
    try:
        for f in frames:
            scene.frame_set(int(f))
            path = folder / f"{prefix}{int(f):04d}.png"
            r.filepath = str(path)
            try:
                bpy.ops.render.render(write_still=True, scene=scene.name)
            except RuntimeError as exc:  # Blender reports a failed render as an operator error
                raise RenderError(f"Rendering frame {f} failed: {str(exc).removeprefix('Error: ').strip()}") from exc
            if not path.is_file():
                raise RenderError(f"Rendering frame {f} wrote no image at {path}")
            written.append(path)
    finally:
        r.filepath = old_path
        scene.frame_set(old_frame)
    return written


def add_camera_and_light(target: bpy.types.Object, scene: bpy.types.Scene | None = None) -> bpy.types.Object:
    """A camera aimed at ``target`` from above-front (fitting its bounds) plus a sun; returns the camera.

    For headless renders of files that have none; the objects are named ``CWF Camera``/``CWF Sun``.
    """
    from mathutils import Vector

    scene = scene or bpy.context.scene
    corners = [target.matrix_world @ Vector(c) for c in target.bound_box]
    center = sum(corners, Vector()) / 8.0
    radius = max((c - center).length for c in corners) or 1.0
    cam = bpy.data.objects.new("CWF Camera", bpy.data.cameras.new("CWF Camera"))
    cam.data.lens = 50.0
    cam.location = center + Vector((0.0, -2.2, 1.6)).normalized() * radius * 3.2
    cam.rotation_euler = (center - cam.location).to_track_quat("-Z", "Y").to_euler()
    sun = bpy.data.objects.new("CWF Sun", bpy.data.lights.new("CWF Sun", "SUN"))
    sun.data.energy = 3.0
    sun.rotation_euler = (0.7, 0.2, 0.6)
    for ob in (cam, sun):
        scene.collection.objects.link(ob)
    scene.camera = cam
    return cam
