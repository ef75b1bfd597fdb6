"""Helpers shared by the workflow tests (test_workflow, test_state, test_jobs, test_undo, test_maps)."""

from __future__ import annotations

import numpy as np


def working_sphere(bpy, segments: int = 12, rings: int = 6):
    """A triangulated UV sphere (the active object).  Quad meshes work as they are (see
    tests/test_quads.py); a triangle mesh keeps these tests on the triangle storage path."""
    import bmesh

    bpy.ops.mesh.primitive_uv_sphere_add(segments=segments, ring_count=rings, radius=1.0)
    obj = bpy.context.active_object
    bm = bmesh.new()
    bm.from_mesh(obj.data)
    bmesh.ops.triangulate(bm, faces=bm.faces[:], quad_method="BEAUTY", ngon_method="BEAUTY")
    bm.to_mesh(obj.data)
    bm.free()
    return obj


def select_faces(obj, idx) -> np.ndarray:
    """Select exactly the faces ``idx`` (Object Mode data)."""
    sel = np.zeros(len(obj.data.polygons), dtype=bool)
    sel[np.asarray(idx, dtype=np.int64)] = True
    obj.data.polygons.foreach_set("select", sel)
    return sel


def faces_near(obj, point, n: int) -> np.ndarray:
    """Indices of the ``n`` faces whose centres are nearest ``point`` (object space)."""
    c = np.empty(len(obj.data.polygons) * 3, dtype=np.float64)
    obj.data.polygons.foreach_get("center", c)
    d = np.linalg.norm(c.reshape(-1, 3) - np.asarray(point, dtype=np.float64), axis=1)
    return np.argsort(d)[:n]


def quad_sphere(bpy, segments: int = 12, rings: int = 6):
    """A UV sphere as Blender makes it (quads, triangle fans at the poles), the active object."""
    bpy.ops.mesh.primitive_uv_sphere_add(segments=segments, ring_count=rings, radius=1.0)
    return bpy.context.active_object


def author(bpy, obj, solve: bool = True) -> None:
    """Through the operators: generate at frame 1 (Z axis), a 90 degree patch near +X, an edited keyframe
    at frame 9, and (``solve``) a 5-frame solve."""
    assert bpy.ops.cwf.generate(direction="AXIS", axis=(0, 0, 1), wavelength=0.6, amplitude=0.05, frame=1) == {"FINISHED"}
    select_faces(obj, faces_near(obj, (1, 0, 0), 4))
    assert bpy.ops.cwf.patch_from_selection(rotate_deg=90, interface=1) == {"FINISHED"}
    assert bpy.ops.cwf.edit_keyframe(frame=9) == {"FINISHED"}
    if solve:
        assert bpy.ops.cwf.solve(frames=5) == {"FINISHED"}


def drive(task, cancel_after: int | None = None) -> tuple[str, list[float]]:
    """Step a UI task (``SolveTask``, ``BakeTask``) to its end, or cancel it after ``cancel_after``
    steps; returns its final state and the fractions it showed on the way."""
    import time

    fractions = []
    n = 0
    while (st := task.step()) == "running":
        fractions.append(task.fraction)
        n += 1
        if cancel_after is not None and n >= cancel_after:
            task.cancel()
            return "cancelled", fractions
        time.sleep(0.005)
    return st, fractions


def squeezed_grid(bpy, name: str):
    """A 9 x 9 grid whose shape key squeezes it to 70% along x over frames 1..9 (a deforming base
    with compression, without a cloth simulation to bake)."""
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=8, y_subdivisions=8, size=2.0)
    obj = bpy.context.active_object
    obj.name = name
    obj.shape_key_add(name="Basis")
    kb = obj.shape_key_add(name="Squeeze")
    co = np.empty(len(obj.data.vertices) * 3)
    obj.data.vertices.foreach_get("co", co)
    kb.points.foreach_set("co", (co.reshape(-1, 3) * [0.7, 1.0, 1.0]).ravel())
    kb.value = 0.0
    kb.keyframe_insert("value", frame=1)
    kb.value = 1.0
    kb.keyframe_insert("value", frame=9)
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 9
    return obj


def cwf_snapshot(bpy, obj_name: str) -> dict:
    """Everything CWF stores for ``obj_name``, as plain Python/numpy values for comparison."""
    obj = bpy.data.objects.get(obj_name)
    if obj is None:
        return {"object": None}
    me = obj.data
    out: dict = {"objects": sorted(o.name for o in bpy.data.objects)}
    attrs = {}
    for a in me.attributes:
        if not a.name.startswith(("cwf_", ".cwf_")):
            continue
        width = {"FLOAT2": 2, "FLOAT_COLOR": 4}.get(a.data_type, 1)
        field = {"FLOAT2": "vector", "FLOAT_COLOR": "color"}.get(a.data_type, "value")
        dt = {"BOOLEAN": bool, "INT8": np.int8}.get(a.data_type, np.float32)
        v = np.empty(len(a.data) * width, dtype=dt)
        a.data.foreach_get(field, v)
        attrs[(a.name, a.domain, a.data_type)] = v
    out["attrs"] = attrs
    props = {}
    for key in me.keys():
        if key.startswith("_cwf"):
            val = me[key]
            if hasattr(val, "to_list"):
                props[key] = np.asarray(val.to_list())
            elif hasattr(val, "to_dict"):
                props[key] = {k: (np.asarray(v) if hasattr(v, "__len__") and not isinstance(v, str) else v) for k, v in val.to_dict().items()}
            else:
                props[key] = val
    out["props"] = props
    cwf = obj.cwf
    out["keyframes"] = [
        (
            k.name, k.uid, k.frame, k.source_uid, k.is_global,
            [(p.name, p.source, p.vertex_group, p.face_attribute, p.radius, p.interface, p.rotate_deg, p.freq_scale, p.amp_scale, p.keep_amp_freq) for p in k.patches],
        )
        for k in cwf.keyframes
    ]
    out["object"] = (cwf.active_keyframe, cwf.next_uid, cwf.fingerprint, cwf.solved_digest, cwf.preview_object.name if cwf.preview_object else None)
    prev = cwf.preview_object
    out["preview"] = (
        cwf.preview_color, cwf.preview_mode, cwf.preview_scale,
        None if prev is None else (len(prev.data.vertices), getattr(prev.data.color_attributes.active_color, "name", None)),
    )
    out["n_verts"] = (len(me.vertices), len(me.edges), len(me.polygons))
    return out


def assert_same(a: dict, b: dict) -> None:
    """Exact equality of two :func:`cwf_snapshot` results."""
    assert a.keys() == b.keys()
    for k in a:
        if k == "attrs":
            assert a[k].keys() == b[k].keys(), (sorted(a[k]), sorted(b[k]))
            for n in a[k]:
                np.testing.assert_array_equal(a[k][n], b[k][n], err_msg=str(n))
        elif k == "props":
            assert a[k].keys() == b[k].keys()
            for n in a[k]:
                x, y = a[k][n], b[k][n]
                if isinstance(x, dict):
                    assert x.keys() == y.keys()
                    for m in x:
                        np.testing.assert_array_equal(np.asarray(x[m]), np.asarray(y[m]), err_msg=f"{n}.{m}")
                elif isinstance(x, np.ndarray):
                    np.testing.assert_array_equal(x, y, err_msg=n)
                else:
                    assert x == y, n
        else:
            assert a[k] == b[k], k


class DrawnLayout:
    """Records what a panel's ``draw`` puts into its layout: progress-bar texts, operators,
    properties (``prop`` and ``prop_search``) and labels, from every sub-layout."""

    def __init__(self, root: DrawnLayout | None = None) -> None:
        self.root = root or self
        if root is None:
            self.bars: list[str] = []
            self.ops: list[str] = []
            self.props: list[str] = []
            self.labels: list[str] = []

    def __getattr__(self, name: str):
        if name in ("row", "column", "box", "split"):
            return lambda *a, **k: DrawnLayout(self.root)
        import types

        return lambda *a, **k: types.SimpleNamespace()

    def progress(self, text: str = "", **_) -> None:
        self.root.bars.append(text)

    def operator(self, idname: str, **_):
        import types

        self.root.ops.append(idname)
        return types.SimpleNamespace()

    def prop(self, data, name: str, **_) -> None:
        self.root.props.append(name)

    def prop_search(self, data, name: str, *_, **__) -> None:
        self.root.props.append(name)

    def label(self, text: str = "", **_) -> None:
        self.root.labels.append(text)


def draw_panel(panel, bpy, obj) -> DrawnLayout:
    """``panel.draw`` for active object ``obj`` into a :class:`DrawnLayout`."""
    import types

    layout = DrawnLayout()
    ctx = types.SimpleNamespace(active_object=obj, window_manager=bpy.context.window_manager, scene=bpy.context.scene)
    panel.draw(types.SimpleNamespace(layout=layout), ctx)
    return layout
