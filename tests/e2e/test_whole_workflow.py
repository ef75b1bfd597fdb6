"""The whole artist workflow headless on a Blender primitive, through the add-on's operators.

generate -> patch from selection -> edit (rotate 90 deg) -> add keyframe -> solve (execute) ->
preview a frame -> save -> reload: the CWF data and results are identical.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from workflow_helpers import assert_same, cwf_snapshot, faces_near, select_faces, working_sphere


@pytest.fixture
def bpy_ext(factory_scene, registered_extension):
    return factory_scene, registered_extension


def _preview_positions(bpy, obj):
    me = obj.cwf.preview_object.data
    co = np.empty(len(me.vertices) * 3, dtype=np.float32)
    me.vertices.foreach_get("co", co)
    return co.reshape(-1, 3)


def test_whole_flow_save_reload(bpy_ext, tmp_path, capsys, caplog):
    bpy, ext = bpy_ext
    timings = {}
    obj = working_sphere(bpy)
    name = obj.name
    t = time.perf_counter()
    assert bpy.ops.cwf.generate(direction="AXIS", axis=(0, 0, 1), wavelength=0.6, amplitude=0.05, frame=1) == {"FINISHED"}
    timings["generate"] = time.perf_counter() - t
    assert [k.frame for k in obj.cwf.keyframes] == [1]
    # the stored keyframe has the mesh's sizes on the right domains
    me = obj.data
    assert me.attributes["cwf_k0_omega"].domain == "EDGE"
    assert me.attributes["cwf_k0_z"].data_type == "FLOAT2" and me.attributes["cwf_k0_z"].domain == "POINT"
    assert me.attributes["cwf_k0_amp"].domain == "POINT"

    sel = select_faces(obj, faces_near(obj, (1.0, 0.0, 0.0), 4))
    assert bpy.ops.cwf.patch_from_selection(rotate_deg=90.0, radius=1, interface=2) == {"FINISHED"}
    kf0 = obj.cwf.keyframes[0]
    assert len(kf0.patches) == 1 and kf0.patches[0].rotate_deg == 90.0
    seeds = np.zeros(len(me.polygons), dtype=bool)
    me.attributes[kf0.patches[0].face_attribute].data.foreach_get("value", seeds)
    np.testing.assert_array_equal(seeds, sel)

    t = time.perf_counter()
    assert bpy.ops.cwf.edit_keyframe(frame=9) == {"FINISHED"}
    timings["edit"] = time.perf_counter() - t
    kf1 = obj.cwf.keyframes[1]
    assert kf1.frame == 9 and kf1.source_uid == kf0.uid and not kf1.is_global
    flag = np.empty(len(me.polygons), dtype=np.int8)
    me.attributes[f".cwf_k{kf1.uid}_flag"].data.foreach_get("value", flag)
    assert (flag == 1).sum() > sel.sum() and (flag == -1).any() and (flag == 0).any()

    # the edit rotated omega in the patch and left it alone far away
    from complex_wrinkle_fields.cwf_addon import bridge, state

    snap = bridge.snapshot(obj)
    k0 = state.read_keyframe(obj, snap, kf0.uid)
    k1 = state.read_keyframe(obj, snap, kf1.uid)
    near = np.zeros(snap.mesh.nV, dtype=bool)
    near[snap.mesh.F[flag != 0].ravel()] = True
    untouched = ~near[snap.mesh.E].any(axis=1)  # both ends away from patch and interface
    assert untouched.any()
    np.testing.assert_allclose(k1.omega[untouched], k0.omega[untouched], atol=1e-5)
    inside = np.zeros(snap.mesh.nE, dtype=bool)
    inside[snap.mesh.FE[flag == 1].ravel()] = True
    assert np.abs(k1.omega[inside] - k0.omega[inside]).max() > 0.5

    # add a keyframe (a copy of the edited one) at frame 15: three keyframes, two pairs
    bpy.context.scene.frame_set(15)
    assert bpy.ops.cwf.keyframe_add() == {"FINISHED"}
    assert sorted(k.frame for k in obj.cwf.keyframes) == [1, 9, 15]

    t = time.perf_counter()
    with caplog.at_level("INFO"):
        assert bpy.ops.cwf.solve(frames=7) == {"FINISHED"}
    timings["solve"] = time.perf_counter() - t
    printed = capsys.readouterr().out
    logged = [r.getMessage() for r in caplog.records if r.name.endswith("operators.solve")]
    # the log: the start and the end, and a line per progress report in between (how many the
    # polls of the two pairs' workers saw before the end is timing: maybe none on this small
    # solve), each naming its pair of two (never an empty report before the first: "1/1 ... nan")
    assert logged[0] == f"solve of '{name}': 2 keyframe pair(s), 7 frames each" and logged[-1].startswith(f"solve of '{name}' done in ")
    assert all(m.startswith(("solve pair 1/2 iteration", "solve pair 2/2 iteration")) for m in logged[1:-1]), logged
    assert "Solved 2 keyframe pair(s)" in printed
    sol = state.read_solution(obj)
    assert sol.z.shape == (2, 7, snap.mesh.nV) and sol.omega.shape == (2, 7, snap.mesh.nE)
    assert state.solution_is_current(obj)
    # the guide frames start and end at the keyframes (z up to float32 storage)
    np.testing.assert_allclose(sol.z[0, 0], k0.z, atol=1e-5)
    np.testing.assert_allclose(sol.z[0, -1], k1.z, atol=1e-5)

    bpy.context.scene.frame_set(5)
    t = time.perf_counter()
    assert bpy.ops.cwf.preview_update() == {"FINISHED"}
    timings["preview"] = time.perf_counter() - t
    prev = obj.cwf.preview_object
    assert prev is not None and len(prev.data.vertices) > len(me.vertices)
    pos5 = _preview_positions(bpy, obj)
    # frame change drives the preview (frame_change_post handler)
    bpy.context.scene.frame_set(12)
    pos12 = _preview_positions(bpy, obj)
    assert np.abs(pos12 - pos5).max() > 1e-4
    bpy.context.scene.frame_set(5)
    np.testing.assert_array_equal(_preview_positions(bpy, obj), pos5)
    for nm in ("cwf_amplitude", "cwf_phase", "cwf_singularities"):
        assert prev.data.color_attributes.get(nm) is not None

    before = cwf_snapshot(bpy, name)
    path = tmp_path / "flow.blend"
    assert bpy.ops.wm.save_as_mainfile(filepath=str(path)) == {"FINISHED"}
    assert bpy.ops.wm.open_mainfile(filepath=str(path)) == {"FINISHED"}
    after = cwf_snapshot(bpy, name)
    assert_same(before, after)
    obj = bpy.data.objects[name]
    assert state.solution_is_current(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.context.scene.frame_set(5)
    np.testing.assert_array_equal(_preview_positions(bpy, obj), pos5)
    print("timings (s):", {k: round(v, 3) for k, v in timings.items()})
    assert timings["solve"] < 60
