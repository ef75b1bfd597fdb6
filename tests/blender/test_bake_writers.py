"""``cwf_addon.bake_writers``: a bake's arrays into Blender data: the fine mesh (smooth, exact
positions and faces), the evaluated positions read back, and one shape key per frame whose
F-curves show exactly that frame's key on its frame and blend two in between (headless bpy)."""

from __future__ import annotations

import numpy as np
import pytest
from _bake_helpers import grid


@pytest.fixture
def env(factory_scene, registered_extension):
    from complex_wrinkle_fields.cwf_addon import bake_writers
    from complex_wrinkle_fields.pipeline.errors import BakeError

    return factory_scene, bake_writers, BakeError


def _positions(me) -> np.ndarray:
    co = np.empty(len(me.vertices) * 3, dtype=np.float32)
    me.vertices.foreach_get("co", co)
    return co.reshape(-1, 3)


def test_the_mesh_holds_exactly_the_positions_and_triangles(env):
    bpy, bw, _ = env
    V, F = grid(5)
    me = bw.new_mesh("Fine", V, F)
    np.testing.assert_array_equal(_positions(me), V.astype(np.float32))
    loops = np.empty(len(me.loops), dtype=np.int32)
    me.loops.foreach_get("vertex_index", loops)
    np.testing.assert_array_equal(loops.reshape(-1, 3), F)
    assert len(me.edges) == 2 * 4 * 5 + 16  # the 4 x 4 squares' sides and one diagonal each (calc_edges)
    assert all(p.use_smooth for p in me.polygons)
    bw.fill_mesh(me, V[:9] * 2, np.array([[0, 1, 6], [0, 6, 5]]))  # an existing mesh (a preview rebuild): replaced
    assert (len(me.vertices), len(me.polygons), len(me.loops)) == (9, 2, 6)
    np.testing.assert_array_equal(_positions(me), (V[:9] * 2).astype(np.float32))
    other = bpy.data.meshes.new("Preview")
    bw.fill_mesh(other, V, F, smooth=False)  # the preview's call (its shading is Blender's default for new faces)
    assert len(other.polygons) == len(F) and len(other.vertices) == len(V)


def test_evaluated_positions_are_after_the_modifiers(env):
    bpy, bw, _ = env
    V, F = grid(4)
    ob = bpy.data.objects.new("Fine", bw.new_mesh("Fine", V, F))
    bpy.context.scene.collection.objects.link(ob)
    np.testing.assert_array_equal(bw.read_evaluated_positions(ob), V.astype(np.float32))
    mod = ob.modifiers.new("Move", "DISPLACE")
    mod.direction, mod.mid_level, mod.strength = "Z", 0.0, 0.25
    got = bw.read_evaluated_positions(ob)
    np.testing.assert_allclose(got, V + [0, 0, 0.25], atol=1e-6)


def _value_at(key, name, frame, bpy) -> float:
    bpy.context.scene.frame_set(int(frame), subframe=frame - int(frame))
    return key.key_blocks[name].value


def test_one_shape_key_per_frame_shown_on_its_frame_and_blended_between(env):
    bpy, bw, _ = env
    V, F = grid(4)
    ob = bpy.data.objects.new("Baked", bw.new_mesh("Baked", V, F))
    bpy.context.scene.collection.objects.link(ob)
    frames = [V + [0, 0, 0.1 * k] for k in range(3)]
    seen = []
    action = bw.add_shape_keys(ob, iter(frames), [4, 5, 6], progress=lambda i, n: seen.append((i, n)))
    key = ob.data.shape_keys
    assert [kb.name for kb in key.key_blocks] == ["Basis", "cwf_00004", "cwf_00005", "cwf_00006"]
    assert key.animation_data.action == action and action.name == "Baked_cwf_keys"
    np.testing.assert_allclose(_positions_of(key.key_blocks["cwf_00005"]), frames[1], atol=1e-7)
    assert seen and seen[-1][1] == 3
    for f, shown in ((4, "cwf_00004"), (5, "cwf_00005"), (6, "cwf_00006")):
        vals = {kb.name: _value_at(key, kb.name, f, bpy) for kb in key.key_blocks[1:]}
        assert vals == {n: (1.0 if n == shown else 0.0) for n in vals}, (f, vals)
    assert _value_at(key, "cwf_00004", 4.5, bpy) == pytest.approx(0.5)  # a subframe blends two keys
    assert _value_at(key, "cwf_00005", 4.5, bpy) == pytest.approx(0.5)
    assert _value_at(key, "cwf_00004", 1, bpy) == 1.0 and _value_at(key, "cwf_00006", 9, bpy) == 1.0  # held outside


def _positions_of(kb) -> np.ndarray:
    co = np.empty(len(kb.data) * 3, dtype=np.float32)
    kb.points.foreach_get("co", co)
    return co.reshape(-1, 3)


def test_shape_key_refusals(env):
    bpy, bw, BakeError = env
    V, F = grid(4)
    ob = bpy.data.objects.new("Baked", bw.new_mesh("Baked", V, F))
    bpy.context.scene.collection.objects.link(ob)
    bad = V.copy()
    bad[5, 1] = np.nan
    with pytest.raises(BakeError, match=r"shape key for frame 2: non-finite position at vertex 5 \(is the wrinkle scale finite\?\)"):
        bw.add_shape_keys(ob, [V, bad], [1, 2])
    with pytest.raises(BakeError, match="already has shape keys"):
        bw.add_shape_keys(ob, [V], [1])
    other = bpy.data.objects.new("Other", bw.new_mesh("Other", V, F))
    with pytest.raises(BakeError, match="1 frames given for 2 scene frames"):
        bw.add_shape_keys(other, [V], [1, 2])
    third = bpy.data.objects.new("Third", bw.new_mesh("Third", V, F))
    with pytest.raises(BakeError, match=r"more frames than scene frames \(1\)"):
        bw.add_shape_keys(third, [V, V], [1])
