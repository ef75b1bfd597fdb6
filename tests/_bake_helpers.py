"""Shared scene/data builders for the bake, CLI and bench tests (not a test module)."""

from __future__ import annotations

import numpy as np


def grid(n: int, size: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """An ``n x n``-vertex triangulated square in the XY plane: ``V (n*n, 3)``, ``F (2(n-1)^2, 3)``."""
    t = np.linspace(-size / 2, size / 2, n)
    X, Y = np.meshgrid(t, t, indexing="xy")
    V = np.stack([X.ravel(), Y.ravel(), np.zeros(n * n)], axis=1)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="xy")
    a = (j * n + i).ravel()
    b, c, d = a + 1, a + n, a + n + 1
    F = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    return V, F.astype(np.int64)


def grid_uvs(me, name: str = "UVMap") -> None:
    """A UV map on a :func:`grid` mesh (of size 2): ``u, v = 0.05 + 0.45 (x + 1, y + 1)``, one island
    inside the unit square (the wrinkle-map tests)."""
    vert = np.empty(len(me.loops), dtype=np.int64)
    me.loops.foreach_get("vertex_index", vert)
    co = np.empty(len(me.vertices) * 3)
    me.vertices.foreach_get("co", co)
    uv = me.uv_layers.new(name=name)
    uv.data.foreach_set("uv", (0.05 + 0.45 * (co.reshape(-1, 3)[vert, :2] + 1.0)).ravel())


def plane_wave_segments(V, F, key_frames, *, amp=0.05, wavelength=0.5, n_per_segment=None):
    """Guide frames of a plane wave whose direction turns 90 degrees over the keyframes.

    Returns ``[(frame_a, frame_b, z (n, nV) complex, omega (n, nE))]`` in solver edge order; each
    segment has ``frame_b - frame_a + 1`` frames unless ``n_per_segment`` is given.
    """
    from solver.mesh import TriMesh

    tm = TriMesh(V, F)
    out = []
    n_seg = len(key_frames) - 1
    for s in range(n_seg):
        fa, fb = key_frames[s], key_frames[s + 1]
        n = n_per_segment or fb - fa + 1
        t = (s + np.linspace(0.0, 1.0, n)) / n_seg
        ang = 0.5 * np.pi * t
        k = (2 * np.pi / wavelength) * np.stack([np.cos(ang), np.sin(ang), np.zeros(n)], 1)  # (n, 3)
        phase = k @ V.T  # (n, nV)
        z = amp * np.exp(1j * phase)
        E = tm.E
        omega = (V[E[:, 1]] - V[E[:, 0]]) @ k.T  # (nE, n)
        out.append((fa, fb, z, omega.T.copy()))
    return out


class LoopStandIn:
    """Linear Loop subdivision of positions and z with normal displacement Re(z) n.

    Only used where ``solver.upsample`` is not importable: the bake tests check that what is
    baked equals what the upsampler gives, whichever upsampler that is.
    """

    def __init__(self, V, F, levels, boundary="free"):
        import igl

        self.V = np.asarray(V, dtype=np.float64)
        S, Ff = igl.loop_matrix(np.asarray(F, dtype=np.int64), self.V.shape[0])
        S = S.tocsr()
        for _ in range(levels - 1):
            S2, Ff = igl.loop_matrix(Ff, S.shape[0])
            S = (S2 @ S).tocsr()
        self.S = S if levels > 0 else None
        self.faces = np.asarray(Ff if levels > 0 else F, dtype=np.int64)
        self.n_vertices = S.shape[0] if levels > 0 else self.V.shape[0]

    def frame(self, omega, z, V=None):
        import igl

        V = self.V if V is None else V
        P = self.S @ V if self.S is not None else V
        zf = self.S @ z if self.S is not None else z
        N = igl.per_vertex_normals(P, self.faces)

        class _Frame:
            positions = P
            normals = N

            def displaced(self_inner, scale=1.0):  # noqa: N805
                return P + scale * np.real(zf)[:, None] * N

        fr = _Frame()
        fr.z = zf
        return fr


def upsampler_class():
    try:
        from solver.upsample import Upsampler

        return Upsampler
    except ImportError:
        return LoopStandIn


def bake_modules():
    """The modules a bake goes through, by layer (call after the ``extension`` fixture):
    ``timeline``/``fine_positions`` (bpy-free pipeline), ``bake_writers``/``bake_scene`` (bpy)."""
    import types

    from complex_wrinkle_fields.cwf_addon import bake_scene, bake_writers
    from complex_wrinkle_fields.pipeline import fine_positions, timeline

    return types.SimpleNamespace(
        timeline=timeline, fine_positions=fine_positions, bake_writers=bake_writers, bake_scene=bake_scene
    )



def coarse_object(bpy, m, name: str, key_frames, *, n: int = 6, fingerprint: bool = True):
    """A linked ``n x n`` grid object ``name`` and its solved plane-wave animation over
    ``key_frames`` (a ``SolvedSource``: bake it with ``source=``); ``m`` from :func:`bake_modules`."""
    V, F = grid(n)
    me = m.bake_writers.new_mesh(name, V, F)
    obj = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(obj)
    segs = [m.timeline.Segment(fa, fb, m.timeline.guide_frames(z, om))
            for fa, fb, z, om in plane_wave_segments(V, F, key_frames)]
    fp = None
    if fingerprint:
        from complex_wrinkle_fields.cwf_addon.bridge import topology_fingerprint

        fp = topology_fingerprint(me)
    return obj, m.timeline.SolvedSource(V, F, segs, fp)


MAKE_SOLVED_GRID = """
import sys
sys.path[:0] = [sys.argv[1]]
import bpy
from _bake_helpers import grid, grid_uvs
sys.path.insert(0, sys.argv[2])
import cwf_cli
_, _, _, blend, n, last, guide, keys, uv = sys.argv
n, last, guide = int(n), int(last), int(guide)
keys = [int(k) for k in keys.split(",") if k] + [last]
bpy.ops.wm.read_factory_settings(use_empty=True)
cwf_cli.load_extension()
V, F = grid(n)
me = bpy.data.meshes.new("Cloth"); me.from_pydata(V.tolist(), [], F.tolist()); me.update()
if uv == "uv":
    grid_uvs(me)
ob = bpy.data.objects.new("Cloth", me); bpy.context.scene.collection.objects.link(ob)
bpy.context.view_layer.objects.active = ob; ob.select_set(True)
bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, last
assert bpy.ops.cwf.generate(direction="AXIS", axis=(1, 0, 0), wavelength=0.5, amplitude=0.03, frame=1) == {"FINISHED"}
for i, f in enumerate(keys):
    ob.cwf.active_keyframe = max(range(len(ob.cwf.keyframes)), key=lambda j: ob.cwf.keyframes[j].frame)
    ob.cwf.keyframes[ob.cwf.active_keyframe].edit_rotate_deg = 30.0  # the edit belongs to its keyframe
    assert bpy.ops.cwf.edit_keyframe(frame=f) == {"FINISHED"}
assert bpy.ops.cwf.solve(frames=guide) == {"FINISHED"}
bpy.ops.wm.save_as_mainfile(filepath=blend)
"""


def solved_grid_blend(folder, *, n: int = 10, last: int = 12, keys: tuple[int, ...] = (), guide: int = 5,
                      uv: bool = False):
    """A .blend in ``folder`` whose object ``Cloth`` (an ``n x n`` grid, scene frames 1..last) has a
    generated keyframe at 1, global 30-degree edits at each frame of ``keys`` and at ``last``
    (``len(keys) + 1`` keyframe pairs) and their solve with ``guide`` frames a pair (``uv``: and the
    UV map ``UVMap``, :func:`grid_uvs`).  Returns it."""
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parent.parent
    blend = Path(folder) / "solved.blend"
    r = subprocess.run(
        [sys.executable, "-c", MAKE_SOLVED_GRID, str(repo / "tests"), str(repo), str(blend), str(n), str(last),
         str(guide), ",".join(str(k) for k in keys), "uv" if uv else "-"],
        capture_output=True, text=True, timeout=300,
    )
    if r.returncode != 0:
        raise RuntimeError(f"making the solved .blend failed: {r.stdout[-1000:]} {r.stderr[-2000:]}")
    return blend


READ_STATE = """
import json, sys
import numpy as np
import bpy
bpy.ops.wm.open_mainfile(filepath=sys.argv[1])
sys.path.insert(0, sys.argv[3])
import cwf_cli
ext = cwf_cli.load_extension()
from importlib import import_module
state = import_module(ext.__name__ + ".cwf_addon.state")
ob = bpy.data.objects["Cloth"]
sol = state.read_solution(ob)
res = bpy.data.objects.get("Cloth_CWF")
mods = [(m.type, m.filepath, m.frame_start) for m in res.modifiers] if res else []
np.savez(sys.argv[2], z=sol.z, omega=sol.omega, times=sol.times, digest=sol.digest, mods=json.dumps(mods),
         current=state.solution_is_current(ob, sol))
"""


def read_state(blend, out_npz) -> dict:
    """The stored solve of ``Cloth`` and the modifiers of ``Cloth_CWF`` in ``blend`` (a fresh process)."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parent.parent
    r = subprocess.run([sys.executable, "-c", READ_STATE, str(blend), str(out_npz), str(repo)],
                       capture_output=True, text=True, timeout=120)
    if r.returncode != 0:
        raise RuntimeError(r.stderr[-2000:])
    with np.load(out_npz) as d:
        out = {k: d[k] for k in d.files}
    out["mods"] = json.loads(str(out["mods"]))
    return out


def installed_bake(bpy, source_name: str) -> dict:
    """What a finished bake of ``source_name`` installed, for comparing the install paths (a
    one-process bake, a farm finish, a cluster bake): the result object (mesh size, transform,
    modifiers, materials), the record on both objects, the source's visibility and preview, and
    the cache's bytes.  Paths are as stored in the .blend, the owner key in a cache's name
    (``<name>-<key>.pc2``: each shot's own) as ``<key>``."""
    import json
    import re
    from pathlib import Path

    def key(text: str) -> str:
        return re.sub(r"-[0-9a-f]{8}\.pc2", "-<key>.pc2", text)

    src = bpy.data.objects[source_name]
    res = src.cwf_bake.result
    assert res is not None and res.cwf_bake.source == src, "no bake installed"
    fields = ("is_result", "baked_mode", "baked_files", "baked_frame_start", "baked_frame_end", "baked_levels",
              "baked_vertices", "baked_action", "source_hidden")
    files = json.loads(src.cwf_bake.baked_files)
    mods = [(m.name, m.type, m.cache_format, key(m.filepath), m.time_mode, m.play_mode, m.frame_start, m.frame_scale,
             m.interpolation, m.deform_mode) if m.type == "MESH_CACHE" else (m.name, m.type, m.show_viewport, m.show_render)
            for m in res.modifiers]  # the cache, then the source's modifiers the bake keeps (a Mirror, ...)
    return {
        "name": res.name, "mesh": res.data.name, "vertices": len(res.data.vertices), "faces": len(res.data.polygons),
        "collections": sorted(c.name for c in res.users_collection), "parent": res.parent,
        "matrix": [list(r) for r in res.matrix_world], "materials": [m.name for m in res.data.materials],
        "modifiers": mods, "result_record": {f: key(str(getattr(res.cwf_bake, f))) for f in fields},
        "source_record": {f: key(str(getattr(src.cwf_bake, f))) for f in fields},
        "cache_id": (bool(src.cwf_bake.cache_id), src.cwf_bake.cache_id == res.cwf_bake.cache_id),
        "source_hidden": (src.hide_viewport, src.hide_render), "preview": src.cwf.preview_object,
        "preview_objects": sorted(o.name for o in bpy.data.objects if o.name.endswith("_CWF_Preview")),
        "cache": [Path(bpy.path.abspath(f)).read_bytes() for f in files],
        "owned": [Path(bpy.path.abspath(f)).with_name(f".{Path(f).name}.owner").is_file() for f in files],
    }


def open_with_preview(bpy, blend, folder):
    """A copy of ``blend`` in the new ``folder``, opened, with the preview of ``Cloth``'s current
    frame shown (a bake must remove it); returns the object."""
    import shutil
    from pathlib import Path

    from complex_wrinkle_fields.cwf_addon import preview

    Path(folder).mkdir()
    copy = Path(folder) / "shot.blend"
    shutil.copy(blend, copy)
    bpy.ops.wm.open_mainfile(filepath=str(copy))
    obj = bpy.data.objects["Cloth"]
    preview.update_preview(obj, bpy.context.scene)
    assert obj.cwf.preview_object is not None and not obj.hide_viewport
    return obj


def bare_module(dotted: str):
    """Module ``dotted`` (e.g. ``'pipeline.settings'``) of the source tree, imported from the tree as
    a bare package ``cwf_bare_tree`` (its ``__init__``, which registers bpy classes, is not run):
    the bpy-free layers as a farm machine without Blender imports them."""
    import sys
    import types
    from pathlib import Path

    name = "cwf_bare_tree"
    if name not in sys.modules:
        root = types.ModuleType(name)
        root.__path__ = [str(Path(__file__).resolve().parent.parent)]
        sys.modules[name] = root
    return __import__(f"{name}.{dotted}", fromlist=["_"])


def cache_of(folder, name: str = "Cloth"):
    """The one point cache of object ``name`` in ``folder`` (``<name>-<owner key>.pc2``,
    ``pipeline.cache_files``), which must exist."""
    from pathlib import Path

    found = sorted(Path(folder).glob(f"{name}-" + "[0-9a-f]" * 8 + ".pc2"))
    assert len(found) == 1, f"{len(found)} caches of {name} in {folder}: {sorted(p.name for p in Path(folder).iterdir())}"
    return found[0]


#: the hidden folder where caches a step deleted or replaced are kept for undo
#: (``pipeline.kept_caches.STORE``; removed when the session ends)
UNDO_STORE = ".cwf_undo"


def listing(folder) -> list[str]:
    """The names in ``folder`` but the undo store (:data:`UNDO_STORE`), sorted."""
    from pathlib import Path

    return sorted(p.name for p in Path(folder).iterdir() if p.name != UNDO_STORE)


def kept_for_undo(cache) -> list:
    """The kept generations of ``cache`` in its folder's undo store (any session), oldest first."""
    from pathlib import Path

    cache = Path(cache)
    return sorted((cache.parent / UNDO_STORE).glob(f"*/*/{cache.name}"))


def cache_files_of(cache) -> list[str]:
    """The names a finished cache leaves in its folder: itself and its hidden owner record."""
    return sorted([cache.name, f".{cache.name}.owner"])
