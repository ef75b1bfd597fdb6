"""cwf_addon.material_maps and the cwf.apply_maps / cwf.remove_maps operators: the maps wired into
the materials and taken out exactly; headless Cycles and EEVEE renders with maps against the PC2
bake's renders of the same frames."""

from __future__ import annotations

import json

import numpy as np
import pytest
from _maps_helpers import demo_ball

FRAMES = (1, 9)
MAPS_RESOLUTION = 1024


@pytest.fixture(scope="module")
def maps_blend(tmp_path_factory, extension):
    """The demo's ball, solved, with maps of frames 1..9 at 1024 x 1024 (levels 2), saved."""
    import bpy

    extension.register()
    try:
        bpy.ops.wm.read_factory_settings(use_empty=True)
        from complex_wrinkle_fields.cwf_addon import api

        folder = tmp_path_factory.mktemp("maps_shot")
        obj = demo_ball(bpy, api)
        bpy.ops.wm.save_as_mainfile(filepath=str(folder / "shot.blend"))
        res = api.bake(obj, mode="MAPS", resolution=MAPS_RESOLUTION, levels=2, frames=FRAMES, out="//maps")
        assert res.object == obj and obj.cwf_bake.baked_mode == "MAPS"
        bpy.ops.wm.save_mainfile()
    finally:
        extension.unregister()
    return folder / "shot.blend"


@pytest.fixture
def ball(maps_blend, registered_extension, tmp_path):
    """A copy of the shot and its maps in this test's folder (a test may bake over them)."""
    import shutil

    import bpy

    shutil.copytree(maps_blend.parent, tmp_path / "shot")
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "shot" / "shot.blend"))
    return bpy.data.objects["Ball"]


def _tree(mat):
    nt = mat.node_tree
    nodes = sorted((n.name, n.bl_idname, tuple(round(c, 3) for c in n.location)) for n in nt.nodes)
    links = sorted((lk.from_node.name, lk.from_socket.identifier, lk.to_node.name, lk.to_socket.identifier)
                   for lk in nt.links)
    return nodes, links, mat.displacement_method


def test_apply_wires_the_maps_and_remove_takes_out_exactly_that(ball):
    import bpy
    from complex_wrinkle_fields.cwf_addon import api, material_maps

    mat = ball.data.materials[0]
    nt = mat.node_tree
    bsdf = nt.nodes["Principled BSDF"]
    bump = nt.nodes.new("ShaderNodeBump")  # an existing normal input: replaced, then put back
    nt.links.new(bump.outputs["Normal"], bsdf.inputs["Normal"])
    mat.displacement_method = "DISPLACEMENT"  # the artist's own setting: put back by remove
    before = _tree(mat)
    changed = api.apply_maps(ball)
    assert changed == [mat] and material_maps.has_maps(ball)
    added = {n.name: n for n in material_maps.added_nodes(mat)}
    assert set(added) == {"CWF UV Map", "CWF Height", "CWF Normal", "CWF Normal Map", "CWF Displacement"}
    assert all(n.get(material_maps.TAG) == 1 for n in added.values())
    out = nt.nodes["Material Output"]
    assert out.inputs["Displacement"].links[0].from_node == added["CWF Displacement"]
    assert bsdf.inputs["Normal"].links[0].from_node == added["CWF Normal Map"]
    assert added["CWF Normal Map"].uv_map == "UVMap" and added["CWF Normal Map"].space == "TANGENT"
    assert added["CWF UV Map"].uv_map == "UVMap"
    disp = added["CWF Displacement"]
    assert disp.space == "WORLD" and disp.inputs["Midlevel"].default_value == 0.0
    assert disp.inputs["Scale"].default_value == 1.0 and mat.displacement_method == "BOTH"
    for kind, ext in (("Height", "exr"), ("Normal", "png")):
        tex = added[f"CWF {kind}"]
        img, iu = tex.image, tex.image_user
        assert img.source == "SEQUENCE" and img.colorspace_settings.name == "Non-Color"
        assert img.filepath.endswith(f"Ball_{kind.lower()}.0001.{ext}") and img.filepath.startswith("//")
        assert (iu.frame_start, iu.frame_offset, iu.frame_duration) == (1, 0, 9) and iu.use_auto_refresh
        assert tex.interpolation == "Linear" and tex.inputs["Vector"].links[0].from_node == added["CWF UV Map"]
    # that the file numbered f plays at scene frame f: the renders below (frame 9 against the PC2's)
    api.apply_maps(ball, displacement="BUMP")  # again: replaces, does not stack
    assert len(material_maps.added_nodes(mat)) == 5 and mat.displacement_method == "BUMP"
    from complex_wrinkle_fields.pipeline.errors import SettingError

    with pytest.raises(SettingError, match=r"Displacement \(map_displacement\) must be one of BOTH, BUMP, NONE, DISPLACEMENT, got 'TRUE'"):
        api.apply_maps(ball, displacement="TRUE")
    assert len(material_maps.added_nodes(mat)) == 5
    api.apply_maps(ball, displacement="NONE")  # the node is there, the output's Displacement is not linked
    assert not out.inputs["Displacement"].links and mat.displacement_method == "DISPLACEMENT"
    assert nt.nodes["CWF Displacement"].inputs["Height"].links
    api.remove_maps(ball)
    assert _tree(mat) == before
    assert not [i for i in bpy.data.images if i.get(material_maps.TAG)]
    from complex_wrinkle_fields.pipeline.errors import CWFError

    with pytest.raises(CWFError, match="has no wrinkle maps in its materials"):
        api.remove_maps(ball)


def test_an_object_without_material_gets_one_and_loses_it_again(ball):
    import bpy
    from complex_wrinkle_fields.cwf_addon import api, material_maps

    ball.data.materials.clear()
    n_mats = len(bpy.data.materials)
    (mat,) = api.apply_maps(ball)
    assert mat.get(material_maps.TAG) == 1 and list(ball.data.materials) == [mat]
    assert mat.node_tree.nodes["Principled BSDF"].inputs["Normal"].links
    api.remove_maps(ball)
    assert len(ball.data.materials) == 0 and len(bpy.data.materials) == n_mats
    assert len(ball.material_slots) == 0  # no empty slot left behind (Mesh.materials.pop leaves one)
    path = ball.id_data.name
    bpy.ops.wm.save_mainfile()
    bpy.ops.wm.open_mainfile(filepath=bpy.data.filepath)
    assert len(bpy.data.objects[path].material_slots) == 0


def _state(*objs):
    """Every slot, mesh material list, material (node tree, links, displacement method, its ID
    properties) and image: what a refusal must leave exactly as it was."""
    import bpy

    def mat(m):
        return (_tree(m) if m.node_tree is not None else None, {k: str(m[k]) for k in m.keys()})

    return {"slots": {o.name: [(s.link, s.material.name if s.material else None) for s in o.material_slots]
                      for o in objs},
            "mesh": {o.name: [m.name if m else None for m in o.data.materials] for o in objs},
            "mats": {m.name: mat(m) for m in bpy.data.materials},
            "images": sorted(i.name for i in bpy.data.images)}


def test_a_material_or_mesh_another_object_uses_is_refused(ball):
    import bpy
    from complex_wrinkle_fields.cwf_addon import api, material_maps
    from complex_wrinkle_fields.pipeline.errors import BakeError

    mat = ball.data.materials[0]
    other = bpy.data.objects.new("Other", ball.data.copy())  # its own mesh, the same material
    bpy.context.scene.collection.objects.link(other)
    before = _state(ball, other)
    with pytest.raises(BakeError, match=rf"Material '{mat.name}' of 'Ball' is used by object 'Other' too, which would "
                       r"render the wrinkle maps of 'Ball': make it single-user first \(the user count next to its "
                       r"name in the Material properties, or Object > Relations > Make Single User > Materials\)"):
        api.apply_maps(ball)
    assert _state(ball, other) == before
    twin = bpy.data.objects.new("Twin", ball.data)  # a linked duplicate: the same mesh
    bpy.context.scene.collection.objects.link(twin)
    other.data.materials[0] = None
    with pytest.raises(BakeError, match=r"used by object 'Twin' too.*Make Single User > Object & Data & Materials"):
        api.apply_maps(ball)
    ball.data.materials.clear()  # no material: the wrinkle material would go into the shared mesh
    before = _state(ball, other, twin)
    with pytest.raises(BakeError, match=rf"Mesh '{ball.data.name}' of 'Ball' is used by 'Twin' too, and the wrinkle "
                       r"material would go into its empty material slots: make it single-user first"):
        api.apply_maps(ball)
    assert _state(ball, other, twin) == before
    bpy.data.objects.remove(twin)
    ball.data.materials.append(mat)
    other.data.materials[0] = mat
    ball.material_slots[0].material = mat.copy()  # single-user now: wired, the other's untouched
    (mine,) = api.apply_maps(ball)
    assert mine != mat and material_maps.added_nodes(mine) and not material_maps.added_nodes(mat)


def test_missing_files_of_an_object_named_with_a_dot(registered_extension, tmp_path):
    from complex_wrinkle_fields.cwf_addon import material_maps

    files = [f"Ball.001_{k}.{f:04d}.{e}" for f in (1, 2, 3) for k, e in (("height", "exr"), ("normal", "png"))]
    for name in files[:-1]:
        (tmp_path / name).write_bytes(b"")
    doc = {"_folder": str(tmp_path), "files": [*files[:4], files[5]], "maps": ["height", "normal"],
           "frame_start": 1, "frame_end": 3}  # frame 3's height not listed, its normal not on disk
    assert material_maps._missing_files(doc) == (["Ball.001_height.0003", "Ball.001_normal.0003.png"], 6)


def test_faces_on_an_empty_slot_get_the_wrinkle_material_and_lose_it_again(ball):
    import bpy
    from complex_wrinkle_fields.cwf_addon import api, material_maps

    me = ball.data
    mat = me.materials[0]
    me.materials.append(None)  # slot 1 empty, on half of the faces
    z = np.array([p.center.z for p in me.polygons])
    me.polygons.foreach_set("material_index", (z > 0).astype(np.int32))
    ball.material_slots[1].link = "OBJECT"  # and an empty object-linked slot ...
    me.materials.append(None)  # ... and an empty data slot
    before = _state(ball)
    changed = api.apply_maps(ball)
    wrinkles = bpy.data.materials["Ball Wrinkles"]
    assert set(changed) == {mat, wrinkles} and wrinkles.get(material_maps.TAG) == 1
    assert [s.material for s in ball.material_slots] == [mat, wrinkles, wrinkles]
    assert [s.link for s in ball.material_slots] == ["DATA", "OBJECT", "DATA"]
    assert wrinkles.node_tree.nodes["Principled BSDF"].inputs["Normal"].links
    api.apply_maps(ball, displacement="BUMP")  # again: the same wrinkle material, no second one
    assert [s.material for s in ball.material_slots] == [mat, wrinkles, wrinkles]
    bpy.ops.wm.save_mainfile()
    bpy.ops.wm.open_mainfile(filepath=bpy.data.filepath)
    ball = bpy.data.objects["Ball"]
    api.remove_maps(ball)
    assert _state(ball) == before and "Ball Wrinkles" not in bpy.data.materials


def test_a_renamed_uv_map_or_a_missing_frame_file_is_refused(ball, tmp_path):
    from complex_wrinkle_fields.cwf_addon import api
    from complex_wrinkle_fields.pipeline.errors import BakeError

    doc = json.loads((tmp_path / "shot" / "maps" / "Ball_maps.json").read_text())
    assert doc["uv_map"] == "UVMap" and doc["frames"] == list(range(1, 10))
    api.apply_maps(ball)  # maps on already: a refused re-apply keeps them
    before = _state(ball)
    ball.data.uv_layers["UVMap"].name = "Renamed"
    with pytest.raises(BakeError, match=r"Mesh '.*' has no UV map 'UVMap', the one the wrinkle maps of 'Ball' were "
                       r"baked in \(its UV maps: Renamed\): rename it back to 'UVMap' or bake the maps again"):
        api.apply_maps(ball)
    assert _state(ball) == before
    ball.data.uv_layers["Renamed"].name = "UVMap"
    folder = tmp_path / "shot" / "maps"
    (folder / "Ball_normal.0003.png").unlink()
    with pytest.raises(BakeError, match=r"1 of the 18 wrinkle-map files of 'Ball' in .*maps is missing "
                       r"\(Ball_normal.0003.png\): bake the maps again"):
        api.apply_maps(ball)
    assert _state(ball) == before
    for f in (1, 5, 9):
        (folder / f"Ball_height.{f:04d}.exr").unlink()
    with pytest.raises(BakeError, match=r"4 of the 18 wrinkle-map files .* are missing \(Ball_height.0001.exr, "
                       r"Ball_height.0005.exr, Ball_height.0009.exr and 1 more\)"):
        api.apply_maps(ball)
    assert _state(ball) == before


def test_maps_survive_save_and_reload(ball, tmp_path):
    import bpy
    from complex_wrinkle_fields.cwf_addon import api, material_maps

    api.apply_maps(ball)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "saved.blend"))  # remaps the '//' image paths
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "saved.blend"))
    ball = bpy.data.objects["Ball"]
    assert len(material_maps.added_nodes(ball.data.materials[0])) == 5
    img = bpy.data.images["Ball_normal"]
    bpy.context.scene.frame_set(3)
    assert img.has_data or img.size[0] in (0, 1024)
    api.remove_maps(ball)
    assert not material_maps.has_maps(ball)


def test_operators_and_their_polls(ball):
    import bpy
    from complex_wrinkle_fields.cwf_addon import maps

    vl = bpy.context.view_layer
    vl.objects.active = ball
    assert not bpy.ops.cwf.remove_maps.poll()
    assert bpy.ops.cwf.apply_maps.poll()
    assert bpy.ops.cwf.apply_maps() == {"FINISHED"}
    assert bpy.ops.cwf.remove_maps.poll()
    assert bpy.ops.cwf.remove_maps() == {"FINISHED"}
    assert not bpy.ops.cwf.remove_maps.poll()
    assert maps.maps_record(ball) == {"sidecar": "//maps/Ball_maps.json"}
    ball.cwf_bake.baked_mode = "PC2"  # another bake recorded: no maps
    assert maps.maps_record(ball) is None and not bpy.ops.cwf.apply_maps.poll()
    ball.cwf_bake.baked_mode = "MAPS"
    ball.cwf_bake.baked_files = json.dumps(["//nowhere/Ball_maps.json"])
    with pytest.raises(RuntimeError, match="Cannot read the wrinkle-map sidecar"):
        bpy.ops.cwf.apply_maps()  # reported as an error, the material unchanged
    assert not bpy.ops.cwf.remove_maps.poll()


def _read_png(path):
    """A render as ``(H, W, 3)`` floats in 0..1 (pypng, bundled: Pillow is not in every test venv)."""
    from complex_wrinkle_fields.pipeline.maps.writers import read_png

    return read_png(path)[..., :3].astype(np.float64) / 255.0


def render_pair(bpy, api, ball, folder, engine, samples=16, resolution=(320, 240)):
    """PNG renders of FRAMES with the PC2 bake (levels 2) and with the maps on the base
    (Displacement and Bump in Cycles, the Displacement node unlinked in EEVEE: see
    cwf_addon/material_maps.py).  The PC2 bake replaces the maps, and the maps bake of the same
    frames replaces it again (one bake per object), wired into the material right away."""
    if hasattr(bpy.context.scene, "eevee"):
        bpy.context.scene.eevee.taa_render_samples = samples
    api.bake(ball, mode="PC2", levels=2, frames=FRAMES, out=str(folder / "cache"))
    pc2 = api.render(FRAMES, out=str(folder / f"pc2_{engine}"), engine=engine, resolution=resolution, samples=samples)
    api.bake(ball, mode="MAPS", resolution=MAPS_RESOLUTION, levels=2, frames=FRAMES, out="//maps", use_maps=True)
    assert "Ball_CWF" not in bpy.data.objects and not ball.hide_render
    api.apply_maps(ball, displacement="BOTH" if engine == "CYCLES" else "NONE")
    mp = api.render(FRAMES, out=str(folder / f"maps_{engine}"), engine=engine, resolution=resolution, samples=samples)
    return [_read_png(p) for p in pc2], [_read_png(p) for p in mp], pc2, mp


@pytest.mark.parametrize("engine", ["CYCLES", "EEVEE"])
def test_renders_with_maps_look_like_the_pc2_bake(ball, tmp_path, engine):
    import bpy
    from complex_wrinkle_fields.cwf_addon import api

    if engine == "EEVEE" and not api.egl_available():
        pytest.skip("EEVEE needs a GPU context (EGL) here")
    pc2, mp, *_ = render_pair(bpy, api, ball, tmp_path, engine)
    obj_px = (pc2[0].sum(axis=2) > 0.02) | (mp[0].sum(axis=2) > 0.02)  # the ball, not the black background
    diff = [float(np.abs(a - b)[obj_px].mean()) for a, b in zip(pc2, mp, strict=True)]
    moved = float(np.abs(mp[0] - mp[1])[obj_px].mean())
    moved_pc2 = float(np.abs(pc2[0] - pc2[1])[obj_px].mean())
    print(f"{engine}: mean |maps - pc2| per frame {diff}, maps frame 1 vs 9 {moved:.4f}, pc2 frame 1 vs 9 {moved_pc2:.4f}")
    assert moved > 0.5 * moved_pc2  # the wrinkles move between the frames, as in the PC2 bake
    assert max(diff) < 0.5 * moved  # each maps frame is much closer to its PC2 frame than to the other frame
    json.dumps(diff)
