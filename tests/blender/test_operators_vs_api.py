"""The button and the function give the same result, step by step (as MolecularNodes' ``test_ops``):
every workflow step run once through its operator (``bpy.ops.cwf.*``, on the active object) and once
through ``cwf_addon.api`` (on an identical second object) leaves the same CWF data on the object
(``workflow_helpers.cwf_snapshot``), the same solve, preview, bake and materials.

Both objects share one mesh's copy (two triangulations of one primitive may order the triangles
differently, which changes a solve's last bits); before each step both are brought to the same
state through the API.  The preview step has no API function: the operator's is
``cwf_addon.preview.update_preview``, compared here."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from workflow_helpers import (
    assert_same,
    cwf_snapshot,
    faces_near,
    select_faces,
    squeezed_grid,
    working_sphere,
)


@pytest.fixture
def env(factory_scene, registered_extension):
    from complex_wrinkle_fields.cwf_addon import api, state

    bpy = factory_scene
    api_obj = working_sphere(bpy)
    op_obj = bpy.data.objects.new("Sphere.op", api_obj.data.copy())
    bpy.context.scene.collection.objects.link(op_obj)
    _activate(bpy, op_obj)
    return bpy, api, state, op_obj, api_obj


def _activate(bpy, obj) -> None:
    for o in bpy.context.selected_objects:
        o.select_set(False)
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj


def _data(bpy, obj) -> dict:
    """``cwf_snapshot`` without what depends on the object's name (the scene's object list, the
    preview object's name)."""
    snap = cwf_snapshot(bpy, obj.name)
    snap.pop("objects")
    *rest, preview = snap["object"]
    snap["object"] = (*rest, preview is not None)
    return snap


def _same(bpy, op_obj, api_obj) -> None:
    assert_same(_data(bpy, op_obj), _data(bpy, api_obj))


def _op(bpy, obj, name: str, **kwargs) -> None:
    """Run ``bpy.ops.cwf.<name>(**kwargs)`` on ``obj`` made the active object: it must finish."""
    _activate(bpy, obj)
    assert getattr(bpy.ops.cwf, name)(**kwargs) == {"FINISHED"}


def _both(api, objs, step: str, *args, **kwargs) -> None:
    for o in objs:
        getattr(api, step)(o, *args, **kwargs)


def _generated(api, *objs) -> None:
    _both(api, objs, "generate", direction="AXIS", axis=(0, 0, 1), wavelength=0.5, amplitude=0.0625, frame=1)


def _patched(bpy, api, *objs) -> np.ndarray:
    _generated(api, *objs)
    faces = faces_near(objs[0], (1, 0, 0), 4)
    _both(api, objs, "add_patch", faces=faces, rotate_deg=90, radius=1, interface=2)
    return faces


def _solved(bpy, api, *objs) -> None:
    _patched(bpy, api, *objs)
    _both(api, objs, "edit", frame=9)
    _both(api, objs, "solve", guide_frames=5)


# ------------------------------------------------------------------------------ authoring
def test_generate(env):
    bpy, api, state, op_obj, api_obj = env
    # values exact in float32 (operator properties are float32, the API takes Python floats)
    _op(bpy, op_obj, "generate", direction="AXIS", axis=(0, 0, 1), wavelength=0.5, amplitude=0.0625, frame=1)
    api.generate(api_obj, direction="AXIS", axis=(0, 0, 1), wavelength=0.5, amplitude=0.0625, frame=1)
    _same(bpy, op_obj, api_obj)
    assert len(op_obj.cwf.keyframes) == 1
    _op(bpy, op_obj, "generate", wavelength=0.25, amplitude=0.0625, frame=1, replace=True)  # Regenerate
    api.generate(api_obj, wavelength=0.25, amplitude=0.0625, frame=1, replace=True)
    _same(bpy, op_obj, api_obj)


def test_add_a_patch_from_selected_faces(env):
    bpy, api, state, op_obj, api_obj = env
    _generated(api, op_obj, api_obj)
    faces = faces_near(op_obj, (1, 0, 0), 4)
    select_faces(op_obj, faces)
    _op(bpy, op_obj, "patch_from_selection", rotate_deg=90, radius=1, interface=2, freq_scale=1.5)
    api.add_patch(api_obj, faces=faces, rotate_deg=90, radius=1, interface=2, freq_scale=1.5)
    _same(bpy, op_obj, api_obj)
    assert len(op_obj.cwf.keyframes[0].patches) == 1


def test_add_a_patch_from_a_vertex_group(env):
    bpy, api, state, op_obj, api_obj = env
    _generated(api, op_obj, api_obj)
    for o in (op_obj, api_obj):
        o.vertex_groups.new(name="Elbow").add([1, 2, 3, 14, 15], 0.75, "REPLACE")
    _op(bpy, op_obj, "patch_from_vertex_group", vertex_group="Elbow", rotate_deg=45, amp_scale=2.0)
    api.add_patch(api_obj, vertex_group="Elbow", rotate_deg=45, amp_scale=2.0)
    _same(bpy, op_obj, api_obj)


def test_remove_a_patch(env):
    bpy, api, state, op_obj, api_obj = env
    _patched(bpy, api, op_obj, api_obj)
    _op(bpy, op_obj, "patch_remove")
    api.remove_patch(api_obj)
    _same(bpy, op_obj, api_obj)
    assert len(op_obj.cwf.keyframes[0].patches) == 0


def test_local_edit(env):
    bpy, api, state, op_obj, api_obj = env
    _patched(bpy, api, op_obj, api_obj)
    _op(bpy, op_obj, "edit_keyframe", frame=9)
    api.edit(api_obj, frame=9)
    _same(bpy, op_obj, api_obj)
    assert not op_obj.cwf.keyframes[1].is_global


def test_global_edit(env):
    """The operator applies the keyframe's stored edit settings; the API sets them first."""
    bpy, api, state, op_obj, api_obj = env
    _generated(api, op_obj, api_obj)
    op_obj.cwf.keyframes[0].edit_rotate_deg = 30.0
    _op(bpy, op_obj, "edit_keyframe", frame=11)
    api.edit(api_obj, frame=11, rotate_deg=30.0)
    _same(bpy, op_obj, api_obj)
    assert op_obj.cwf.keyframes[1].is_global


def test_add_and_remove_a_keyframe_and_clear(env):
    bpy, api, state, op_obj, api_obj = env
    _patched(bpy, api, op_obj, api_obj)
    _op(bpy, op_obj, "keyframe_add", frame=15)
    api.add_keyframe(api_obj, 15)
    _same(bpy, op_obj, api_obj)
    assert [k.frame for k in op_obj.cwf.keyframes] == [1, 15]
    _op(bpy, op_obj, "keyframe_remove")
    api.remove_keyframe(api_obj)
    _same(bpy, op_obj, api_obj)
    assert [k.frame for k in op_obj.cwf.keyframes] == [1]
    _op(bpy, op_obj, "clear")
    api.clear(api_obj)
    _same(bpy, op_obj, api_obj)
    assert len(op_obj.cwf.keyframes) == 0


def test_keyframes_from_cloth(factory_scene, registered_extension):
    from complex_wrinkle_fields.cwf_addon import api

    bpy = factory_scene
    api_obj, op_obj = squeezed_grid(bpy, "Sheet"), squeezed_grid(bpy, "Sheet.op")
    # values exact in float32: the defaults of threshold (0.02) and smoothing (0.05) are not, and the
    # button's float32 copies of them change the keyframes' last bits
    _op(bpy, op_obj, "keyframes_from_cloth", use_simulation_range=False, frame_start=1, frame_end=9, rest="FRAME",
        rest_frame=1, solve=False, every=4, wavelength=0.5, amplitude=0.0625, compression_gain=4.0,
        compression_threshold=0.03125, compression_smoothing=0.0625)
    api.keyframes_from_deformation(api_obj, frames=(1, 9), every=4, rest=api.rest_choice("FRAME", 1), wavelength=0.5,
                                   amplitude=0.0625, gain=4.0, threshold=0.03125, smoothing=0.0625, solve=False)
    _same(bpy, op_obj, api_obj)
    assert [k.frame for k in op_obj.cwf.keyframes] == [1, 5, 9]
    assert op_obj.cwf.deforming and api_obj.cwf.deforming


# ------------------------------------------------------------------------------ solve, preview
def test_solve(env):
    bpy, api, state, op_obj, api_obj = env
    _patched(bpy, api, op_obj, api_obj)
    _both(api, (op_obj, api_obj), "edit", frame=9)
    _op(bpy, op_obj, "solve", frames=5)
    api.solve(api_obj, guide_frames=5)
    _same(bpy, op_obj, api_obj)
    a, b = state.read_solution(op_obj), state.read_solution(api_obj)
    np.testing.assert_array_equal(a.z, b.z)
    np.testing.assert_array_equal(a.omega, b.omega)
    np.testing.assert_array_equal(a.times, b.times)
    assert a.digest == b.digest and state.solution_is_current(op_obj)


def _preview_arrays(obj) -> dict:
    me = obj.cwf.preview_object.data
    co = np.empty(len(me.vertices) * 3, dtype=np.float32)
    me.vertices.foreach_get("co", co)
    out = {"co": co}
    for a in me.color_attributes:
        v = np.empty(len(a.data) * 4, dtype=np.float32)
        a.data.foreach_get("color", v)
        out[a.name] = v
    return out


def test_preview_and_visualise(env):
    bpy, api, state, op_obj, api_obj = env
    from complex_wrinkle_fields.cwf_addon import preview

    _solved(bpy, api, op_obj, api_obj)
    scene = bpy.context.scene
    scene.frame_set(5)
    _op(bpy, op_obj, "preview_update")
    preview.update_preview(api_obj, scene)
    _same(bpy, op_obj, api_obj)
    a, b = _preview_arrays(op_obj), _preview_arrays(api_obj)
    assert a.keys() == b.keys() and len(a) > 1
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    _op(bpy, op_obj, "visualize", kind="cwf_amplitude")
    api_obj.cwf.preview_color = "cwf_amplitude"
    preview.update_preview(api_obj, scene)
    _same(bpy, op_obj, api_obj)
    assert op_obj.cwf.preview_object.data.color_attributes.active_color.name == "cwf_amplitude"


# ------------------------------------------------------------------------------ bakes
def _saved(bpy, tmp_path) -> None:
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "shot.blend"))


def _result(bpy, src) -> dict:
    """What a bake installed for ``src``, without the names (the result object, cache, action)."""
    res = src.cwf_bake.result
    assert res is not None and res.cwf_bake.source == src
    rec = {f: getattr(src.cwf_bake, f) for f in ("baked_mode", "baked_frame_start", "baked_frame_end", "baked_levels",
                                                 "baked_vertices", "source_hidden")}
    mods = [(m.type, getattr(m, "cache_format", None), getattr(m, "frame_start", None)) for m in res.modifiers]
    return {"record": rec, "vertices": len(res.data.vertices), "faces": len(res.data.polygons), "modifiers": mods,
            "matrix": [list(r) for r in res.matrix_world], "hidden": (src.hide_viewport, src.hide_render),
            "files": len(json.loads(src.cwf_bake.baked_files or "[]")), "preview": src.cwf.preview_object is None}


def _files(src) -> list[Path]:
    from complex_wrinkle_fields.cwf_addon import bake_files

    return [bake_files.absolute_path(f) for f in json.loads(src.cwf_bake.baked_files or "[]")]


def test_bake_to_a_point_cache(env, tmp_path):
    bpy, api, state, op_obj, api_obj = env
    _solved(bpy, api, op_obj, api_obj)
    _saved(bpy, tmp_path)
    _op(bpy, op_obj, "bake_pc2", levels=1, output_dir="//op", use_keyframe_range=True)
    api.bake(api_obj, mode="PC2", levels=1, out="//api")
    assert _result(bpy, op_obj) == _result(bpy, api_obj)
    (a,), (b,) = _files(op_obj), _files(api_obj)
    assert a.parent.name == "op" and b.parent.name == "api"
    assert a.read_bytes() == b.read_bytes()
    _same(bpy, op_obj, api_obj)


def test_bake_to_shape_keys(env):
    bpy, api, state, op_obj, api_obj = env
    _solved(bpy, api, op_obj, api_obj)
    _op(bpy, op_obj, "bake_shape_keys", levels=1, use_keyframe_range=False, frame_start=1, frame_end=5)
    api.bake(api_obj, mode="SHAPE_KEYS", levels=1, frames=(1, 5))
    assert _result(bpy, op_obj) == _result(bpy, api_obj)
    ka, kb = op_obj.cwf_bake.result.data.shape_keys, api_obj.cwf_bake.result.data.shape_keys
    assert [k.name for k in ka.key_blocks] == [k.name for k in kb.key_blocks] and len(ka.key_blocks) == 6
    for x, y in zip(ka.key_blocks, kb.key_blocks, strict=True):
        cx, cy = (np.empty(len(k.data) * 3, dtype=np.float32) for k in (x, y))
        x.points.foreach_get("co", cx)
        y.points.foreach_get("co", cy)
        np.testing.assert_array_equal(cx, cy, err_msg=x.name)
    _same(bpy, op_obj, api_obj)


def test_remove_bake(env, tmp_path):
    bpy, api, state, op_obj, api_obj = env
    _solved(bpy, api, op_obj, api_obj)
    _saved(bpy, tmp_path)
    _both(api, (op_obj, api_obj), "bake", mode="PC2", levels=1, out="//cache")
    files = _files(op_obj) + _files(api_obj)
    results = {op_obj.cwf_bake.result.name, api_obj.cwf_bake.result.name}
    assert all(f.is_file() for f in files) and len(files) == 2
    _op(bpy, op_obj, "remove_bake")
    api.remove_bake(api_obj)
    assert not any(f.exists() for f in files) and not results & set(bpy.data.objects.keys())
    for o in (op_obj, api_obj):
        assert o.cwf_bake.result is None and not o.cwf_bake.baked_files and not o.hide_viewport
    _same(bpy, op_obj, api_obj)


# ------------------------------------------------------------------------------ wrinkle maps
def _tree(mat) -> tuple:
    """A material's nodes and links, without the images' names and files (each object's own)."""
    nt = mat.node_tree
    nodes = sorted((n.bl_idname, tuple(round(c, 3) for c in n.location),
                    getattr(getattr(n, "image", None), "source", None)) for n in nt.nodes)
    links = sorted((lk.from_node.bl_idname, lk.from_socket.identifier, lk.to_node.bl_idname, lk.to_socket.identifier)
                   for lk in nt.links)
    return nodes, links, mat.displacement_method


def test_apply_and_remove_wrinkle_maps(env, tmp_path):
    bpy, api, state, op_obj, api_obj = env
    from complex_wrinkle_fields.cwf_addon import maps, material_maps
    from complex_wrinkle_fields.pipeline.maps import MapSpec

    _solved(bpy, api, op_obj, api_obj)
    _saved(bpy, tmp_path)
    for o in (op_obj, api_obj):
        maps.bake_maps(o, MapSpec(resolution=64), levels=1, frames=(1, 3), out="//maps")
    _op(bpy, op_obj, "apply_maps")
    api.apply_maps(api_obj)
    (ma,), (mb,) = op_obj.data.materials, api_obj.data.materials
    assert ma != mb and material_maps.has_maps(op_obj) and material_maps.has_maps(api_obj)
    assert _tree(ma) == _tree(mb)
    for o, m in ((op_obj, ma), (api_obj, mb)):  # each material plays its own object's maps
        images = sorted(Path(n.image.filepath).name for n in m.node_tree.nodes if getattr(n, "image", None) is not None)
        assert images == [f"{o.name}_height.0001.exr", f"{o.name}_normal.0001.png"], images
    _op(bpy, op_obj, "remove_maps")
    api.remove_maps(api_obj)
    assert not material_maps.has_maps(op_obj) and not material_maps.has_maps(api_obj)
    assert [m.name for m in op_obj.data.materials if m] == [m.name for m in api_obj.data.materials if m] == []
    _same(bpy, op_obj, api_obj)
