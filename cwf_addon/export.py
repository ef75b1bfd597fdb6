"""The baked object out of Blender as USD or Alembic, with Blender's own exporters.

``wm.usd_export`` / ``wm.alembic_export`` write the evaluated mesh of the bake result (its Mesh
Cache or shape keys played) at every frame of the bake, as time-sampled points; everything else
of the scene stays out (only the result is selected while exporting, and the scene's frame range
is the bake's).  A MAPS bake has no result object: the object itself is exported, its own
modifiers evaluated (the unchanged base an engine plays the maps on: a Cloth or an Armature's
motion as time-sampled points), with its maps referenced as custom properties
(``cwf_maps_sidecar``, ``cwf_maps_height``, ``cwf_maps_normal``: the sidecar and the sequences'
paths with ``####`` for the frame), which both exporters write as user properties (USD
``userProperties:*``, Alembic ``.userProperties``); the USD exporter also writes the materials as
UsdPreviewSurface.

The operators' arguments changed across Blender 4.2..5.3 (e.g. USD ``export_textures`` became
``export_textures_mode``, ``export_shapekeys`` arrived), so only the arguments the running
Blender's operator has are passed (its RNA properties), and those the export relies on are
required.  The file is written beside its final name and renamed over it, so a failed export
leaves a previous file as it was.  Selection, active object, frame range and current frame are
restored, also on error.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

import bpy

from ..pipeline.errors import BakeError, SettingError

__all__ = ["FORMATS", "export", "check_path", "operator_arguments"]

FORMATS = {".usd": "USD", ".usda": "USD", ".usdc": "USD", ".abc": "ALEMBIC"}
MAP_PROPS = ("cwf_maps_sidecar", "cwf_maps_height", "cwf_maps_normal")


def operator_arguments(op, wanted: dict, required: tuple[str, ...]) -> dict:
    """``wanted`` limited to the properties operator ``op`` has in this Blender; raises
    :class:`BakeError` if one of ``required`` is missing."""
    have = {p.identifier for p in op.get_rna_type().properties}
    missing = [r for r in required if r not in have]
    if missing:
        raise BakeError(f"This Blender's {op.idname_py()} has no {', '.join(missing)}: cannot export the bake")
    return {k: v for k, v in wanted.items() if k in have}


@contextlib.contextmanager
def _only_selected(obj: bpy.types.Object, frames: tuple[int, int]) -> Iterator[None]:
    scene, vl = bpy.context.scene, bpy.context.view_layer
    selected = [o for o in vl.objects if o.select_get()]
    active = vl.objects.active
    keep = (scene.frame_start, scene.frame_end, scene.frame_current)
    hidden = obj.hide_viewport, obj.hide_render
    try:
        for o in selected:
            o.select_set(False)
        obj.hide_viewport = obj.hide_render = False
        obj.select_set(True)
        vl.objects.active = obj
        scene.frame_start, scene.frame_end = frames
        yield
    finally:
        obj.select_set(False)
        obj.hide_viewport, obj.hide_render = hidden
        for o in selected:
            if o.name in vl.objects:
                o.select_set(True)
        vl.objects.active = active
        scene.frame_start, scene.frame_end = keep[0], keep[1]
        scene.frame_set(keep[2])


@contextlib.contextmanager
def _map_properties(result: bpy.types.Object, source: bpy.types.Object) -> Iterator[None]:
    """The source's wrinkle maps as custom properties of the result while it is exported."""
    from . import maps

    rec = maps.maps_record(source)
    added = []
    try:
        if rec is not None:
            doc = maps.read_sidecar(rec["sidecar"])
            folder = Path(doc["_folder"])
            stem = doc["files"][0].split("_height.")[0].split("_normal.")[0]
            result["cwf_maps_sidecar"] = str(folder / Path(rec["sidecar"]).name)
            added.append("cwf_maps_sidecar")
            for kind, ext in (("height", "exr"), ("normal", "png")):
                if kind in doc["maps"]:
                    result[f"cwf_maps_{kind}"] = str(folder / f"{stem}_{kind}.####.{ext}")
                    added.append(f"cwf_maps_{kind}")
        yield
    finally:
        for k in added:
            if k in result:
                del result[k]


def _internal(key: str) -> bool:
    from .material_maps import TAG

    return key.startswith("_cwf_") or key == TAG


@contextlib.contextmanager
def _internals_hidden(result: bpy.types.Object) -> Iterator[None]:
    """The add-on's own data out of the export.  Its ID properties (keyframes' inner 1-forms, the
    solve, fingerprints, the materials' maps records) leave the exported object, mesh and materials
    while they are exported: both exporters write every custom property, these are of no use outside Blender (the
    USD exporter warned once per array and frame: 160 lines for 4 keyframes x 40 frames).  They
    are kept on a hidden Text meanwhile (a copy of an ID property keeps its types exactly) and put
    back, also on error.  The keyframes' mesh attributes (``cwf_k<uid>_omega``, ``_amp``, ``_z``, a
    patch's faces: USD primvars, time-sampled, three arrays per keyframe) get a leading '.' meanwhile,
    the mark of an internal attribute that the exporters leave out; the data stays as it is."""
    owners = [result, result.data] + [s.material for s in result.material_slots if s.material is not None]
    hold = bpy.data.texts.new(".cwf_export_hold")
    moved: list[tuple[bpy.types.ID, str, str]] = []
    renamed: list[str] = []
    attrs = result.data.attributes
    try:
        for name in [a.name for a in attrs if a.name.startswith("cwf_") and f".{a.name}" not in attrs]:
            attrs[name].name = f".{name}"
            renamed.append(name)
        for owner in dict.fromkeys(owners):  # a material in two slots once
            for key in [k for k in owner.keys() if _internal(k)]:
                slot = f"{len(moved)}"
                hold[slot] = owner[key]
                del owner[key]
                moved.append((owner, key, slot))
        yield
    finally:
        for owner, key, slot in moved:
            owner[key] = hold[slot]
        bpy.data.texts.remove(hold)
        for name in renamed:
            attrs[f".{name}"].name = name


def check_path(path: str | os.PathLike[str]) -> tuple[Path, str]:
    """``(absolute path, 'USD' | 'ALEMBIC')`` of an export to ``path`` ('//' = next to the .blend);
    :class:`SettingError` for another extension."""
    p = str(path)
    target = Path(bpy.path.abspath(p) if p.startswith("//") else p).expanduser()
    kind = FORMATS.get(target.suffix.lower())
    if kind is None:
        raise SettingError(f"Export path must end in {', '.join(FORMATS)}, got '{target.name}'")
    return target, kind


def export(obj: bpy.types.Object, path: str | os.PathLike[str]) -> Path:
    """Write the bake of ``obj`` (a source or its result; a MAPS bake: the object with its maps) to ``path`` (``.usd``, ``.usda``,
    ``.usdc`` or ``.abc``; '//' = next to the .blend).  Returns the absolute path.

    Raises :class:`SettingError` for another extension, :class:`BakeError` when ``obj`` has no
    bake, the folder cannot be written or the exporter fails (a previous file is kept).
    """
    from . import bake_scene

    target, kind = check_path(path)
    result = bake_scene.find_result(obj)
    if result is None and not obj.cwf_bake.is_result and obj.cwf_bake.baked_mode == "MAPS":
        result = obj  # the maps play on the object itself
    elif result is None or not result.cwf_bake.is_result:
        raise BakeError(f"'{obj.name}' has no bake to export: bake it first (PC2, shape keys or maps)")
    source = result.cwf_bake.source or obj
    rec = result.cwf_bake
    frames = (int(rec.baked_frame_start), int(rec.baked_frame_end))
    target = target.resolve()
    bake_scene.ensure_folder(target.parent)
    tmp = target.with_name(f".{target.stem}.partial{target.suffix}")
    try:
        with _only_selected(result, frames), _map_properties(result, source), _internals_hidden(result):
            _run(kind, tmp, frames)
        if not tmp.is_file() or tmp.stat().st_size == 0:
            raise BakeError(f"Blender's {kind} exporter wrote nothing to {target}")
        os.replace(tmp, target)
    except OSError as exc:
        raise BakeError(f"Cannot write {target}: {exc.strerror or exc}") from exc
    finally:
        tmp.unlink(missing_ok=True)
    return target


def _run(kind: str, tmp: Path, frames: tuple[int, int]) -> None:
    if kind == "USD":
        op = bpy.ops.wm.usd_export
        args = operator_arguments(op, {
            "filepath": str(tmp), "selected_objects_only": True, "export_animation": True,
            "export_uvmaps": True, "export_normals": True, "export_materials": True,
            "generate_preview_surface": True, "export_textures": False, "export_textures_mode": "KEEP",
            "relative_paths": False, "export_custom_properties": True, "export_shapekeys": False,
            "evaluation_mode": "RENDER", "check_existing": False,
        }, ("filepath", "selected_objects_only", "export_animation"))
    else:
        op = bpy.ops.wm.alembic_export
        args = operator_arguments(op, {
            "filepath": str(tmp), "selected": True, "start": frames[0], "end": frames[1], "uvs": True,
            "normals": True, "face_sets": True, "export_custom_properties": True, "evaluation_mode": "RENDER",
            "as_background_job": False, "init_scene_frame_range": False, "check_existing": False,
        }, ("filepath", "selected", "start", "end"))
    try:
        res = op(**args)
    except RuntimeError as exc:
        raise BakeError(f"Blender's {kind} exporter failed: {exc}") from exc
    if "FINISHED" not in res:
        raise BakeError(f"Blender's {kind} exporter did not finish ({', '.join(sorted(res))})")
