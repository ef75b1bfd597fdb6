"""Judge a ``CWF_RESULT`` of ``tests/blender_install_check.py``: a list of problems, empty when good.

Plain functions over the result dict (no bpy, no pytest), shared by
``tests/test_extension_install.py`` (asserts the lists are empty) and ``tools/matrix.py`` (prints
them per Blender), so both judge an install the same way.
"""

from __future__ import annotations

import os
import re

BUNDLED_VERSIONS = {"scipy": "1.16.3", "cvxopt": "1.3.3", "OpenEXR": "3.5.3", "png": "0.20220715.0"}  # igl has no __version__
EMPTY = {"types": [], "props": [], "handlers": []}


def install_problems(res: dict, user_dir: str, expected_classes: set[str] | None = None) -> list[str]:
    """Installed from the zip into ``user_dir``, every class registered, bundled wheels used,
    everything gone after disable and back after re-enable."""
    if "fatal" in res:
        return [f"the check script failed: {res['fatal']}"]
    p: list[str] = []
    if not res.get("user_extensions", "").startswith(user_dir):
        p.append(f"the Blender session is not using the temporary user folder ({res.get('user_extensions')})")
    if res.get("before") != EMPTY:
        p.append(f"CWF leftovers before install: {res.get('before')}")
    if not (res.get("imported") and res.get("enabled_after_install")):
        return [*p, f"not enabled after install ({res.get('install_error', 'see the output')})"]
    if not res["package_file"].startswith(user_dir):
        p.append(f"loaded another copy of the extension: {res['package_file']}")
    classes = res["classes"]
    if expected_classes is not None and set(classes) != expected_classes:
        p.append(f"installed CLASSES differ from the source tree: {sorted(set(classes) ^ expected_classes)}")
    if "ui.CWF_PT_main" not in classes:
        p.append("no ui.CWF_PT_main")
    unregistered = [n for n, c in classes.items() if not c["is_registered"] or c["in_bpy_types"] is False]
    if unregistered:
        p.append(f"not registered after install: {unregistered}")
    if res.get("preferences_type") != "CWF_AddonPreferences":
        p.append(f"preferences are {res.get('preferences_type')}, not the add-on's own")
    if not res.get("site_on_sys_path"):
        p.append("the extension's site-packages is not on sys.path")
    for name, info in res.get("wheels", {}).items():
        if "error" in info:
            p.append(f"bundled {name} not importable: {info['error']}")
        elif not info["file"].startswith(res["site_packages"]):
            p.append(f"{name} came from {info['file']}, not the extension's site-packages")
        elif name in BUNDLED_VERSIONS and info["version"] != BUNDLED_VERSIONS[name]:
            p.append(f"bundled {name} is {info['version']}, want {BUNDLED_VERSIONS[name]}")
    compute = res.get("compute", {})
    if "error" in compute:
        p.append(f"bundled wheels failed to compute: {compute['error']}")
    elif not (compute.get("cot_rowsum", 1.0) < 1e-12 and compute.get("cvxopt_sum") == 6.0):
        p.append(f"bundled wheels computed wrong values: {compute}")
    elif compute.get("maps") != {"exr": True, "png8": True, "png16": True}:
        p.append(f"the bundled map writers (OpenEXR, pypng) did not round-trip: {compute.get('maps')}")
    disabled = res.get("disabled", {})
    still = [n for n, c in disabled.get("classes", {}).items() if c["is_registered"] or c["in_bpy_types"]]
    if disabled.get("in_addons") or still:
        p.append(f"still enabled or registered after disable: {still}")
    if disabled.get("leftovers") != EMPTY:
        p.append(f"leftovers after disable: {disabled.get('leftovers')}")
    reenabled = res.get("reenabled", {})
    missing = [n for n, c in reenabled.get("classes", {}).items() if not c["is_registered"]]
    if not reenabled.get("in_addons") or missing:
        p.append(f"not registered after re-enable: {missing}")
    if res.get("disabled_again", {}).get("leftovers") != EMPTY:
        p.append(f"leftovers after the second disable: {res.get('disabled_again')}")
    return p


WORKFLOW_STEPS = ["generate", "patch", "edit", "solve", "preview", "save",
                  "bake_pc2", "playback", "bake_shape_keys", "playback_keys"]


def workflow_problems(res: dict) -> list[str]:
    """The ``--workflow`` job ran every step, wrote a cache, and both bakes played back finer,
    finite, moving frames."""
    wf = res.get("workflow")
    if wf is None:
        return ["the workflow did not run (no enabled add-on, or no --workflow)"]
    p: list[str] = []
    if "error" in wf:
        done = wf.get("steps") or ["nothing"]
        lines = wf["error"].strip().splitlines()  # the innermost "XError: ..." line says why
        why = [ln.strip() for ln in lines if re.match(r"\s*\w+(Error|Exception):", ln)] or lines[-1:]
        p.append(f"workflow failed after {done[-1]}: {why[-1]}")
    if wf.get("steps") != WORKFLOW_STEPS:
        p.append(f"workflow steps {wf.get('steps')}, want {WORKFLOW_STEPS}")
        return p
    if not (wf["preview_vertices"] or 0) > wf["coarse_vertices"]:
        p.append(f"no upsampled preview: {wf['preview_vertices']} vertices")
    if not any(f.endswith(".pc2") for f in wf.get("cache_files", [])):
        p.append(f"no .pc2 file written: {wf.get('cache_files')}")
    for tag in ("pc2", "keys"):
        if not wf[f"{tag}_vertices"] > wf["coarse_vertices"]:
            p.append(f"the {tag} bake is not finer than the coarse mesh: {wf[f'{tag}_vertices']} vertices")
        if not wf[f"{tag}_finite"]:
            p.append(f"the {tag} bake played back non-finite positions")
        if not min(wf[f"{tag}_moves"].values()) > 1e-4:
            p.append(f"the {tag} bake's frames do not move: {wf[f'{tag}_moves']}")
    return p


def _warnings(res: dict, own: bool) -> list[str]:
    root = os.path.dirname(res.get("package_file") or "/nonexistent/") + os.sep
    return sorted({f"{w['category']}: {w['message']} ({w['file']}:{w['line']})" for w in res.get("warnings", [])
                   if w["file"].startswith(root) == own})


def own_warnings(res: dict) -> list[str]:
    """Warnings raised from the installed extension's own files (deprecated Blender API and the
    like): each one is a problem. Warnings raised elsewhere are :func:`other_warnings`."""
    return _warnings(res, own=True)


def other_warnings(res: dict) -> list[str]:
    return _warnings(res, own=False)
