"""``cwf_addon.workflow``, the steps' logic on object data, headless: Generate's direction checks
(no wrinkles where the axis is along the normal), the size from the mesh, Regenerate on a frame."""

from __future__ import annotations

import numpy as np
import pytest
from workflow_helpers import assert_same, cwf_snapshot, faces_near, quad_sphere, select_faces


@pytest.fixture
def bpy_ext(factory_scene, registered_extension):
    return factory_scene, registered_extension


# ------------------------------------------------------------------------------ defaults and feedback
def test_direction_without_wrinkles_is_refused_or_reported(bpy_ext, capsys):
    bpy, ext = bpy_ext
    from complex_wrinkle_fields.cwf_addon import bridge, workflow

    bpy.ops.mesh.primitive_grid_add(x_subdivisions=10, y_subdivisions=10, size=2.0)
    grid = bpy.context.active_object
    before = cwf_snapshot(bpy, grid.name)
    with pytest.raises(RuntimeError, match=r"Direction: the axis \(0, 0, 1\) is perpendicular to the surface.*X or Y"):
        bpy.ops.cwf.generate(direction="AXIS", axis=(0, 0, 1), wavelength=0.3, amplitude=0.02, frame=1)
    assert_same(before, cwf_snapshot(bpy, grid.name))
    assert bpy.ops.cwf.generate(direction="AXIS", axis=(1, 0, 0), wavelength=0.3, amplitude=0.02, frame=1) == {"FINISHED"}
    # a sphere and the Z axis: no wrinkles near the poles, said in a warning; the keyframe is made
    sphere = quad_sphere(bpy, 24, 12)
    share = workflow.no_wrinkle_share(bridge.snapshot(sphere).mesh, np.array([0.0, 0.0, 1.0]))
    # |n.z| > cos(asin(0.25)) = 0.968: two caps of area 2 pi (1 - 0.968) each of 4 pi
    assert 0.01 < share < 0.08
    capsys.readouterr()
    assert bpy.ops.cwf.generate(direction="AXIS", axis=(0, 0, 1), wavelength=0.3, amplitude=0.02, frame=1) == {"FINISHED"}
    assert len(sphere.cwf.keyframes) == 1


def test_size_from_mesh(bpy_ext):
    bpy, ext = bpy_ext
    from complex_wrinkle_fields.cwf_addon import bridge, state, workflow

    bpy.ops.mesh.primitive_grid_add(x_subdivisions=20, y_subdivisions=20, size=2.0)  # edges 0.1
    grid = bpy.context.active_object
    grid.scale = (3.0, 3.0, 3.0)
    bpy.context.view_layer.update()
    snap = bridge.snapshot(grid)
    assert workflow.median_edge_length(snap.mesh) == pytest.approx(0.1)
    wl, amp = workflow.auto_size(snap.mesh, 3.0)
    assert wl == pytest.approx(workflow.AUTO_EDGES_PER_WAVE * 0.3) and amp == pytest.approx(0.05 * wl)
    assert bpy.ops.cwf.generate(direction="AXIS", axis=(1, 0, 0), auto_size=True, wavelength=99.0, frame=1) == {"FINISHED"}
    key = state.read_keyframe(grid, snap, 0)
    # along X the phase per (object-space) edge is 2 pi edge / wavelength
    k = 2 * np.pi / (workflow.AUTO_EDGES_PER_WAVE * 0.1)
    assert np.abs(key.omega).max() == pytest.approx(k * 0.1, rel=1e-3)
    assert np.abs(key.amp).max() == pytest.approx(amp / 3.0, rel=1e-5)


# ------------------------------------------------------------------------------ regenerate
def test_regenerate_replaces_the_keyframe_on_the_frame(bpy_ext):
    bpy, ext = bpy_ext
    from complex_wrinkle_fields.cwf_addon import bridge, state

    obj = quad_sphere(bpy)
    assert bpy.ops.cwf.generate(wavelength=0.6, amplitude=0.05, frame=1) == {"FINISHED"}
    select_faces(obj, faces_near(obj, (1, 0, 0), 4))
    assert bpy.ops.cwf.patch_from_selection(rotate_deg=90) == {"FINISHED"}
    snap = bridge.snapshot(obj)
    old = state.read_keyframe(obj, snap, 0)
    before = cwf_snapshot(bpy, obj.name)
    with pytest.raises(RuntimeError, match="already a keyframe at frame 1 on .*: Regenerate"):
        bpy.ops.cwf.generate(wavelength=0.3, amplitude=0.05, frame=1)
    assert_same(before, cwf_snapshot(bpy, obj.name))
    assert bpy.ops.cwf.generate(wavelength=0.3, amplitude=0.05, frame=1, replace=True) == {"FINISHED"}
    assert len(obj.cwf.keyframes) == 1 and obj.cwf.keyframes[0].uid == 0
    assert len(obj.cwf.keyframes[0].patches) == 1  # its patches are kept
    new = state.read_keyframe(obj, snap, 0)
    ratio = np.median(np.abs(new.omega)) / np.median(np.abs(old.omega))
    assert ratio == pytest.approx(2.0, rel=0.05)  # half the wavelength: twice the phase per edge
    assert bpy.ops.cwf.edit_keyframe(frame=9) == {"FINISHED"}
    with pytest.raises(RuntimeError, match="holds the edited keyframe 'Edit @9', which Generate cannot replace"):
        bpy.ops.cwf.generate(wavelength=0.3, amplitude=0.05, frame=9, replace=True)


# ------------------------------------------------------------------------------ the pieces, one by one
def test_picked_directions_and_the_patch_checks(bpy_ext):
    bpy, ext = bpy_ext
    from complex_wrinkle_fields.cwf_addon import bridge, workflow
    from complex_wrinkle_fields.pipeline.errors import SelectionError

    V = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0.0, 0], [1, 1, 0]])
    # edges 0-1 and 2-1 (opposite signs) meet at 1; edge 1-3 along y too: a vertex on several edges
    # gets their sign-aligned mean
    vids, dirs = workflow.picked_directions(V, np.array([[0, 1], [2, 1]]))
    assert vids.tolist() == [0, 1, 2]
    np.testing.assert_allclose(np.abs(dirs), [[1, 0, 0]] * 3, atol=1e-12)  # 2->1 flipped to agree, not cancelled
    vids, dirs = workflow.picked_directions(V, np.array([[0, 1], [1, 3]]))
    np.testing.assert_allclose(dirs[vids.tolist().index(1)], np.array([1.0, 1.0, 0]) / np.sqrt(2), atol=1e-12)
    with pytest.raises(SelectionError, match="select a few edges in Edit Mode"):
        workflow.picked_directions(V, np.zeros((0, 2), dtype=int))
    with pytest.raises(SelectionError, match="no weights above 0: paint the patch first"):
        workflow.check_patch_weights(np.zeros(4), "Vertex group 'g'")
    with pytest.raises(SelectionError, match="covers the whole mesh at full weight: use a global edit"):
        workflow.check_patch_weights(np.ones(4), "Vertex group 'g'")
    workflow.check_patch_weights(np.array([0.0, 0.5, 1.0, 1.0]), "Vertex group 'g'")
    obj = quad_sphere(bpy)
    snap = bridge.snapshot(obj)
    n = len(obj.data.polygons)
    with pytest.raises(SelectionError, match="No faces are selected"):
        workflow.check_patch_faces(snap, np.zeros(n, dtype=bool), 1)
    one = np.zeros(n, dtype=bool)
    one[0] = True
    workflow.check_patch_faces(snap, one, 1)
    with pytest.raises(SelectionError, match="The patch covers the whole mesh"):
        workflow.check_patch_faces(snap, one, 64)  # grown by 64 rings: everything


def test_the_solve_payload_pairs_consecutive_keyframes(bpy_ext):
    bpy, ext = bpy_ext
    from complex_wrinkle_fields.cwf_addon import bridge, workflow
    from complex_wrinkle_fields.pipeline.errors import SolveError

    obj = quad_sphere(bpy)
    assert bpy.ops.cwf.generate(wavelength=0.6, amplitude=0.05, frame=1) == {"FINISHED"}
    snap = bridge.snapshot(obj)
    with pytest.raises(SolveError, match="at least two keyframes"):
        workflow.build_payload(obj, snap, 5)
    select_faces(obj, faces_near(obj, (1, 0, 0), 4))
    assert bpy.ops.cwf.patch_from_selection(rotate_deg=90) == {"FINISHED"}
    assert bpy.ops.cwf.edit_keyframe(frame=9) == {"FINISHED"}  # local: its patch's face flags
    obj.cwf.active_keyframe = 1
    obj.cwf.keyframes[1].edit_rotate_deg = 20.0
    assert bpy.ops.cwf.edit_keyframe(frame=15) == {"FINISHED"}  # the edit's own global edit
    payload, kfs = workflow.build_payload(obj, bridge.snapshot(obj), 5)
    assert [k.frame for k in kfs] == [1, 9, 15]
    assert payload["omega"].shape == (3, snap.mesh.nE) and payload["z"].shape == (3, snap.mesh.nV)
    assert payload["has_flag"].tolist() == [True, False]  # pair 1 is local, pair 2 global
    assert (payload["face_flag"][0] == 1).sum() >= 4 and not payload["face_flag"][1].any()
    assert int(payload["n_frames"]) == 5 and "positions" not in payload  # a static base
