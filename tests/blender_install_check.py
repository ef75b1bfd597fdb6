"""Run inside a fresh bpy (or ``blender -b --python``) process: install, enable, inspect, disable.

Usage: ``python blender_install_check.py ZIP [PACKAGE_ID] [--workflow OUT_DIR]`` with
``BLENDER_USER_RESOURCES`` (and friends) pointing at a throw-away folder. Prints one JSON line
prefixed ``CWF_RESULT `` that ``tests/matrix/verdict.py`` judges (for
``tests/test_extension_install.py`` and ``tools/matrix.py``); this script itself only records facts.

``--workflow OUT_DIR`` also runs one small job through the installed add-on's operators between
enable and disable: generate, edit a patch, solve, save, bake to a PC2 cache in ``OUT_DIR`` and
play it back. Every Python warning raised meanwhile is recorded with the file that raised it.

The bundled packages (scipy, igl, cvxopt) may only be imported from the extension's own
site-packages: a ``sys.meta_path`` finder refuses any other copy (e.g. the test venv's), so an
import succeeding here proves the wheels in the zip were installed and work.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import json
import os
import sys
import time
import traceback
import warnings

import bpy  # isort: skip  (bpy first: it puts Blender's script modules on sys.path)
import addon_utils  # isort: skip

BUNDLED = ("scipy", "igl", "cvxopt", "OpenEXR", "png")


class OnlyFrom(importlib.abc.MetaPathFinder):
    """Find the top-level ``names`` only in ``folder``; submodules follow their package."""

    def __init__(self, names: tuple[str, ...], folder: str) -> None:
        self.names = names
        self.folder = folder

    def find_spec(self, fullname, path=None, target=None):
        if fullname not in self.names:
            return None
        spec = importlib.machinery.PathFinder.find_spec(fullname, [self.folder])
        if spec is None:
            raise ModuleNotFoundError(f"{fullname} is not in the extension's site-packages {self.folder}")
        return spec


def map_files_round_trip(pkg) -> dict:
    """The wrinkle maps' writers (bundled OpenEXR and pypng) write and read back a small map."""
    import tempfile

    import numpy as np

    w = pkg.pipeline.maps.writers
    h = np.linspace(-0.01, 0.01, 64, dtype=np.float32).reshape(8, 8)
    rgb = (np.arange(8 * 8 * 3) % 256).astype(np.uint8).reshape(8, 8, 3)
    with tempfile.TemporaryDirectory() as tmp:
        w.write_exr(os.path.join(tmp, "h.exr"), h, half=False)
        w.write_png(os.path.join(tmp, "n.png"), rgb)
        w.write_png(os.path.join(tmp, "n16.png"), rgb.astype(np.uint16) * 257)
        return {"exr": bool((w.read_exr(os.path.join(tmp, "h.exr")) == h).all()),
                "png8": bool((w.read_png(os.path.join(tmp, "n.png")) == rgb).all()),
                "png16": bool((w.read_png(os.path.join(tmp, "n16.png")) == rgb.astype(np.uint16) * 257).all())}


def cwf_leftovers(package: str) -> dict[str, list[str]]:
    """Everything of ours still visible in Blender: types, RNA properties, handlers."""
    types_left = [n for n in dir(bpy.types) if n.startswith("CWF_")]
    props_left = []
    for name in dir(bpy.types):
        rna = getattr(getattr(bpy.types, name, None), "bl_rna", None)
        if rna is None:
            continue
        for prop in rna.properties:
            if prop.identifier.lower().startswith("cwf"):
                props_left.append(f"{name}.{prop.identifier}")
    handlers_left = []
    for hname in dir(bpy.app.handlers):
        handlers = getattr(bpy.app.handlers, hname)
        if isinstance(handlers, list):
            handlers_left += [f"{hname}:{h.__name__}" for h in handlers if getattr(h, "__module__", "").startswith(package)]
    return {"types": types_left, "props": sorted(set(props_left)), "handlers": handlers_left}


def bpy_types_name(cls: type) -> str | None:
    """The name under which Blender lists a registered class in ``bpy.types``, if it does.

    Property groups and add-on preferences are not listed there (only ``is_registered`` tells).
    """
    if issubclass(cls, bpy.types.Operator):
        module, _, name = cls.bl_idname.partition(".")
        return f"{module.upper()}_OT_{name}"
    if issubclass(cls, (bpy.types.Panel, bpy.types.Menu, bpy.types.UIList, bpy.types.Header)):
        return getattr(cls, "bl_idname", cls.__name__)
    if issubclass(cls, (bpy.types.PropertyGroup, bpy.types.AddonPreferences)):
        return None
    return cls.__name__


def class_state(pkg) -> dict[str, dict]:
    """Every class in the ``CLASSES`` tuple of each sub-package, and whether Blender has it."""
    out = {}
    for sub_name, sub in sorted(vars(pkg).items()):
        classes = getattr(sub, "CLASSES", None)
        if not isinstance(classes, tuple) or not hasattr(sub, "__path__"):
            continue
        for cls in classes:
            rna_name = bpy_types_name(cls)
            out[f"{sub_name}.{cls.__name__}"] = {
                "is_registered": bool(getattr(cls, "is_registered", False)),
                "in_bpy_types": None if rna_name is None else hasattr(bpy.types, rna_name),
            }
    return out


def _op(fn, *args, **kw) -> None:
    """Run an operator; anything but FINISHED is an error naming the operator."""
    res = fn(*args, **kw)
    if "FINISHED" not in res:
        raise RuntimeError(f"{fn.idname_py()} returned {sorted(res)}")


def evaluated_positions(obj) -> list[list[float]]:
    """Vertex positions of ``obj`` after its modifiers, at the current frame."""
    import numpy as np

    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    me = ev.to_mesh()
    try:
        co = np.empty(len(me.vertices) * 3, dtype=np.float64)
        me.vertices.foreach_get("co", co)
    finally:
        ev.to_mesh_clear()
    return co.reshape(-1, 3)


def workflow(out_dir: str, out: dict) -> None:
    """Generate, edit, solve, preview, bake (PC2, then shape keys) and play back, through the
    installed operators.

    A 12 x 12 grid (its triangulated working copy), one keyframe at frame 1, a patch near the
    centre rotated 90 degrees as the keyframe at frame 10, 5 guide frames, the preview at frame
    5, one-level bakes of frames 1-10. Returns the steps done, their seconds and what the
    playback of each bake showed, into ``out`` as they happen (so a failure keeps the steps
    done before it).
    """
    import numpy as np

    out.update(steps=[], seconds={})

    def step(name: str, fn, *args, **kw):
        t = time.perf_counter()
        value = fn(*args, **kw)
        out["seconds"][name] = round(time.perf_counter() - t, 3)
        out["steps"].append(name)
        return value

    for ob in list(bpy.data.objects):  # an empty scene, keeping the preferences (enabled add-ons)
        bpy.data.objects.remove(ob)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 10
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=12, y_subdivisions=12, size=2.0)
    obj = bpy.context.active_object  # a quad grid: CWF triangulates it internally
    step("generate", _op, bpy.ops.cwf.generate, direction="AXIS", axis=(1, 0, 0), wavelength=0.5,
         amplitude=0.03, frame=1)
    centers = np.empty(len(obj.data.polygons) * 3, dtype=np.float64)
    obj.data.polygons.foreach_get("center", centers)
    sel = np.linalg.norm(centers.reshape(-1, 3), axis=1) < 0.5
    obj.data.polygons.foreach_set("select", sel)
    step("patch", _op, bpy.ops.cwf.patch_from_selection, rotate_deg=90.0)
    step("edit", _op, bpy.ops.cwf.edit_keyframe, frame=10)
    step("solve", _op, bpy.ops.cwf.solve, frames=5)
    scene.frame_set(5)
    step("preview", _op, bpy.ops.cwf.preview_update)
    preview = obj.cwf.preview_object
    out["preview_vertices"] = None if preview is None else len(preview.data.vertices)
    step("save", _op, bpy.ops.wm.save_as_mainfile, filepath=os.path.join(out_dir, "smoke.blend"))
    cache = os.path.join(out_dir, "cache")
    bpy.context.view_layer.objects.active = obj
    step("bake_pc2", _op, bpy.ops.cwf.bake_pc2, "EXEC_DEFAULT", levels=1, output_dir=cache)
    out["coarse_vertices"] = len(obj.data.vertices)
    out["cache_files"] = sorted(os.listdir(cache)) if os.path.isdir(cache) else []
    out.update(_playback(step, "playback", obj, "pc2"))
    bpy.context.view_layer.objects.active = obj
    step("bake_shape_keys", _op, bpy.ops.cwf.bake_shape_keys, "EXEC_DEFAULT", levels=1)
    out.update(_playback(step, "playback_keys", obj, "keys"))


def _playback(step, name: str, obj, tag: str) -> dict:
    """Frames 1, 5 and 10 of ``obj``'s bake result: vertex count, finite, how far they move."""
    import numpy as np

    result = obj.cwf_bake.result
    if result is None:
        return {f"{tag}_result": None}

    def play():
        frames = {}
        for f in (1, 5, 10):
            bpy.context.scene.frame_set(f)
            frames[f] = evaluated_positions(result)
        return frames

    frames = step(name, play)
    return {
        f"{tag}_result": result.name,
        f"{tag}_vertices": len(frames[1]),
        f"{tag}_finite": bool(all(np.isfinite(p).all() for p in frames.values())),
        f"{tag}_moves": {f"{a}-{b}": float(np.abs(frames[a] - frames[b]).max()) for a, b in ((1, 5), (5, 10))},
    }


def main() -> dict:
    args = sys.argv[1:]
    out_dir = None
    if "--workflow" in args:
        i = args.index("--workflow")
        out_dir = os.path.abspath(args[i + 1])
        del args[i : i + 2]
    zip_path = os.path.abspath(args[0])
    package_id = args[1] if len(args) > 1 else "complex_wrinkle_fields"
    module = f"bl_ext.user_default.{package_id}"
    res: dict = {"python": list(sys.version_info[:2]), "blender": list(bpy.app.version), "module": module}
    res["user_extensions"] = bpy.utils.user_resource("EXTENSIONS")
    site = bpy.utils.user_resource(
        "EXTENSIONS", path=os.path.join(".local", "lib", f"python{sys.version_info[0]}.{sys.version_info[1]}", "site-packages")
    )
    res["site_packages"] = site
    sys.meta_path.insert(0, OnlyFrom(BUNDLED, site))
    res["before"] = cwf_leftovers(module)

    try:
        res["install_result"] = sorted(
            bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
        )
    except RuntimeError as ex:  # e.g. Blender refusing an extension for another Python
        res["install_result"] = ["RuntimeError"]
        res["install_error"] = str(ex)
    res["enabled_after_install"] = module in bpy.context.preferences.addons
    pkg = sys.modules.get(module)
    res["imported"] = pkg is not None
    if pkg is None:
        return res
    res["package_file"] = pkg.__file__
    res["classes"] = class_state(pkg)
    res["site_on_sys_path"] = site in sys.path
    prefs = pkg.cwf_addon.preferences.get_preferences(bpy.context)
    res["preferences_type"] = type(prefs).__name__

    wheels = {}
    for name in BUNDLED:
        try:
            mod = __import__(name)
            wheels[name] = {"file": mod.__file__, "version": getattr(mod, "__version__", None)}
        except Exception as ex:  # record, the test reports it
            wheels[name] = {"error": f"{type(ex).__name__}: {ex}"}
    try:
        import numpy as np
        import scipy.sparse.linalg as sla

        V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64)
        F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], dtype=np.int64)
        L = __import__("igl").cotmatrix(V, F)
        x = sla.spsolve((-L + __import__("scipy").sparse.identity(4)).tocsc(), np.ones(4))
        cv = __import__("cvxopt")
        res["compute"] = {"cot_rowsum": float(abs(L.sum(axis=1)).max()), "solve": x.tolist(),
                          "cvxopt_sum": float(sum(cv.matrix([1.0, 2.0, 3.0])))}
        res["compute"]["maps"] = map_files_round_trip(pkg)
    except Exception:
        res["compute"] = {"error": traceback.format_exc(limit=3)}
    res["wheels"] = wheels

    if out_dir is not None:
        res["workflow"] = {}
        try:
            workflow(out_dir, res["workflow"])
        except Exception:
            res["workflow"]["error"] = traceback.format_exc(limit=4)

    addon_utils.disable(module, default_set=True)
    res["disabled"] = {
        "in_addons": module in bpy.context.preferences.addons,
        "classes": class_state(pkg),
        "leftovers": cwf_leftovers(module),
    }
    addon_utils.enable(module, default_set=True)
    pkg = sys.modules.get(module, pkg)
    res["reenabled"] = {"in_addons": module in bpy.context.preferences.addons, "classes": class_state(pkg)}
    addon_utils.disable(module, default_set=True)
    res["disabled_again"] = {"leftovers": cwf_leftovers(module)}
    return res


if __name__ == "__main__":
    # Blender passes its own argv; our arguments follow "--" there, or come directly under bpy.
    if "--" in sys.argv:
        sys.argv = [sys.argv[0], *sys.argv[sys.argv.index("--") + 1 :]]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            result = main()
        except Exception:
            result = {"fatal": traceback.format_exc()}
    result["warnings"] = [
        {"category": w.category.__name__, "message": str(w.message), "file": w.filename, "line": w.lineno}
        for w in caught
    ]
    # On a line of its own: Blender may have left a report without a newline on stdout.
    print("\nCWF_RESULT " + json.dumps(result), flush=True)
