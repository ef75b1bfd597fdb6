"""cwf_addon.export (``api.export``): the bake leaves Blender as USD or Alembic with the cache's
positions at every frame; USD is read back by the ``usd-core`` package in a plain Python process
(no bpy: two USD libraries in one process is asking for trouble), Alembic by Blender's importer."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from _maps_helpers import smart_unwrap

FRAMES = (1, 5, 9)
READ_USD = r"""
import json, sys
from pxr import Usd, UsdGeom
stage = Usd.Stage.Open(sys.argv[1])
meshes = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
mesh = UsdGeom.Mesh(meshes[0])
pts = mesh.GetPointsAttr()
out = {"n_meshes": len(meshes), "path": str(meshes[0].GetPath()), "samples": pts.GetTimeSamples(),
       "points": {str(f): [list(map(float, p)) for p in pts.Get(f)] for f in map(int, sys.argv[2].split(","))},
       "xform": [list(map(float, r)) for r in UsdGeom.Xformable(meshes[0]).ComputeLocalToWorldTransform(1)],
       "user": {a.GetName(): a.Get() for p in stage.Traverse() for a in p.GetAttributes()
                if a.GetName().startswith("userProperties:cwf_maps_")},
       "internal": sorted({a.GetName() for p in stage.Traverse() for a in p.GetAttributes()
                           if a.GetName().startswith(("userProperties:_cwf_", "primvars:cwf_", "primvars:.cwf_"))
                           or a.GetName() == "userProperties:cwf_maps"}),
       "primvars": sorted({a.GetName() for p in stage.Traverse() for a in p.GetAttributes()
                           if a.GetName().startswith("primvars:")})}
print(json.dumps(out))
"""


@pytest.fixture
def baked(registered_extension, factory_scene, tmp_path):
    """A solved 642-vertex ball (Smart UV) in a saved .blend, not baked yet."""
    import bpy
    from complex_wrinkle_fields.cwf_addon import api

    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=4)
    ball = bpy.context.active_object
    ball.name = "Ball"
    ball.location = (0.3, -0.2, 0.5)
    smart_unwrap(bpy, ball)
    bpy.context.view_layer.objects.active = None
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "shot.blend"))
    api.generate(ball, axis=(0, 0, 1), wavelength=0.3, amplitude=0.02, frame=1)
    api.edit(ball, frame=9, rotate_deg=90)
    api.solve(ball, guide_frames=5)
    return bpy, api, ball


def _cache(bpy, res):
    from complex_wrinkle_fields.pipeline import pc2

    _h, P = pc2.read_pc2(bpy.path.abspath(res.files[0]))
    return np.asarray(P, dtype=np.float64)


def _rel(a, b):
    return float(np.abs(a - b).max() / np.abs(b).max())


@pytest.mark.parametrize("ext", [".usdc", ".usda"])
def test_usd_holds_the_cache_positions_at_every_frame(baked, tmp_path, ext):
    bpy, api, ball = baked
    res = api.bake(ball, mode="PC2", levels=1, frames=(1, 9), out="//cache")
    P = _cache(bpy, res)
    selected = [o.name for o in bpy.context.view_layer.objects if o.select_get()]
    frame = bpy.context.scene.frame_current
    path = api.export(ball, str(tmp_path / f"wrinkles{ext}"))
    assert path.is_file() and not list(tmp_path.glob(".*partial*"))
    assert [o.name for o in bpy.context.view_layer.objects if o.select_get()] == selected
    assert bpy.context.scene.frame_current == frame and "cwf_maps_height" not in res.object
    proc = subprocess.run([sys.executable, "-c", READ_USD, str(path), ",".join(map(str, FRAMES))],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout)
    assert got["n_meshes"] == 1 and "Ball_CWF" in got["path"]
    assert len(got["samples"]) == 9  # time-sampled points, one per baked frame
    for k, f in enumerate(FRAMES):
        pts = np.array(got["points"][str(f)])
        assert _rel(pts, P[f - 1]) < 1e-5, f
    np.testing.assert_allclose(np.array(got["xform"])[3, :3], (0.3, -0.2, 0.5), atol=1e-6)
    assert not got["user"]  # a point cache has no maps
    assert k == 2


def test_a_maps_bake_exports_the_object_itself_with_its_maps(baked, tmp_path):
    """A MAPS bake has no baked object: the export is the object with its own modifiers (what an
    engine plays the maps on), its maps referenced (the CLI's --export does the same)."""
    bpy, api, ball = baked
    mod = ball.modifiers.new("Wave", "WAVE")  # its own, live deformation: in the export, per frame
    mod.height = 0.05
    played = {}
    for f in FRAMES:
        bpy.context.scene.frame_set(f)
        ev = ball.evaluated_get(bpy.context.evaluated_depsgraph_get())
        played[f] = np.array([v.co[:] for v in ev.data.vertices])
    api.bake(ball, mode="MAPS", resolution=128, levels=1, frames=(1, 9), out="//maps", use_maps=True)
    owners = [ball, ball.data, *(s.material for s in ball.material_slots)]
    ball.data.attributes.new("Mine", "FLOAT", "POINT")  # the user's own attribute goes out
    attrs = {a.name: (a.domain, a.data_type, _values(a)) for a in ball.data.attributes}
    assert {"cwf_k0_amp", "cwf_k0_z", "cwf_k0_omega"} <= set(attrs)
    internals = {(o.name, k): _idprop(o[k]) for o in owners for k in o.keys() if k.startswith("_cwf_") or k == "cwf_maps"}
    assert {k for _o, k in internals} >= {"_cwf_solve", "_cwf_fingerprint", "cwf_maps", "_cwf_maps_prev"}
    texts = len(bpy.data.texts)
    path = api.export(ball, str(tmp_path / "base.usdc"))
    proc = subprocess.run([sys.executable, "-c", READ_USD, str(path), ",".join(map(str, FRAMES))],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout)
    assert got["n_meshes"] == 1 and "Ball" in got["path"] and "Ball_CWF" not in got["path"]
    for f in FRAMES:
        assert _rel(np.array(got["points"][str(f)]), played[f]) < 1e-5, f
    assert got["user"]["userProperties:cwf_maps_height"].endswith("maps/Ball_height.####.exr")
    assert got["user"]["userProperties:cwf_maps_normal"].endswith("maps/Ball_normal.####.png")
    assert got["user"]["userProperties:cwf_maps_sidecar"].endswith("maps/Ball_maps.json")
    assert "cwf_maps_height" not in ball  # the properties were there for the export only
    assert got["internal"] == []  # the add-on's own properties stay in Blender ...
    assert {(o.name, k): _idprop(o[k]) for o in owners for k in o.keys()
            if k.startswith("_cwf_") or k == "cwf_maps"} == internals  # ... exactly as they were
    assert len(bpy.data.texts) == texts
    assert "primvars:Mine" in got["primvars"]
    after = {a.name: (a.domain, a.data_type, _values(a)) for a in ball.data.attributes}
    assert after.keys() == attrs.keys()
    for name, (domain, dtype, values) in attrs.items():
        assert after[name][:2] == (domain, dtype) and np.array_equal(after[name][2], values), name


def _values(attr):
    item = attr.data[0]
    key = next(k for k in ("vector", "color", "value") if k in item.bl_rna.properties)
    n = max(1, item.bl_rna.properties[key].array_length)
    out = np.empty(len(attr.data) * n, dtype=np.float64 if item.bl_rna.properties[key].type == "FLOAT" else np.int64)
    attr.data.foreach_get(key, out)
    return out


def _idprop(v):
    """An ID property as plain values with its array types (a copy must keep 'f' arrays 'f')."""
    if hasattr(v, "to_dict"):
        return {k: _idprop(v[k]) for k in v.keys()}
    if hasattr(v, "typecode"):
        return (v.typecode, tuple(v.to_list()))
    return v


def test_alembic_holds_the_cache_positions_and_shape_keys_export_too(baked, tmp_path):
    bpy, api, ball = baked
    res = api.bake(ball, mode="SHAPE_KEYS", levels=1, frames=(1, 9))
    played = {}
    for f in FRAMES:
        bpy.context.scene.frame_set(f)
        ev = res.object.evaluated_get(bpy.context.evaluated_depsgraph_get())
        played[f] = np.array([res.object.matrix_world @ v.co for v in ev.data.vertices])
    path = api.export(res.object, str(tmp_path / "wrinkles.abc"))
    names = {o.name for o in bpy.data.objects}
    bpy.ops.wm.alembic_import(filepath=str(path))
    (imported,) = [o for o in bpy.data.objects if o.name not in names]
    for f in FRAMES:
        bpy.context.scene.frame_set(f)
        dg = bpy.context.evaluated_depsgraph_get()
        ev = imported.evaluated_get(dg)
        got = np.array([imported.matrix_world @ v.co for v in ev.data.vertices])
        assert got.shape == played[f].shape
        assert _rel(got - (0.3, -0.2, 0.5), played[f] - (0.3, -0.2, 0.5)) < 1e-5, f


def test_bad_export_requests(baked, tmp_path, monkeypatch):
    bpy, api, ball = baked
    from complex_wrinkle_fields.cwf_addon import export as mod
    from complex_wrinkle_fields.pipeline.errors import BakeError, SettingError

    with pytest.raises(BakeError, match=r"'Ball' has no bake to export: bake it first \(PC2, shape keys or maps\)"):
        api.export(ball, str(tmp_path / "a.usdc"))
    api.bake(ball, mode="PC2", levels=1, frames=(1, 3), out="//cache")
    with pytest.raises(SettingError, match=r"must end in \.usd, \.usda, \.usdc, \.abc, got 'a\.obj'"):
        api.export(ball, str(tmp_path / "a.obj"))
    (tmp_path / "file").write_text("x")
    with pytest.raises(BakeError, match="Cannot create the output folder"):
        api.export(ball, str(tmp_path / "file" / "a.abc"))
    target = tmp_path / "keep.usdc"
    target.write_bytes(b"previous")

    def broken(kind, tmp, frames):
        tmp.write_bytes(b"half")
        raise BakeError("Blender's USD exporter failed: boom")

    monkeypatch.setattr(mod, "_run", broken)
    with pytest.raises(BakeError, match="boom"):
        api.export(ball, str(target))
    assert target.read_bytes() == b"previous" and not list(tmp_path.glob(".*partial*"))
    args = mod.operator_arguments(bpy.ops.wm.usd_export, {"filepath": "x", "no_such_argument": 1}, ("filepath",))
    assert args == {"filepath": "x"}
    with pytest.raises(BakeError, match="has no no_such_argument"):
        mod.operator_arguments(bpy.ops.wm.usd_export, {}, ("no_such_argument",))
