"""The artist's loop (issue 11), headless: every ``update=`` callback, edit settings per
keyframe, Regenerate, the no-wrinkle refusal and warning, the size from the mesh, the scene after
a bake, the background bake task (and its cancel) and the solve's progress estimate.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from _bake_helpers import cache_of
from workflow_helpers import assert_same, cwf_snapshot, faces_near, select_faces


@pytest.fixture
def bpy_ext(factory_scene, registered_extension):
    return factory_scene, registered_extension


def _quad_sphere(bpy, segments=12, rings=6):
    bpy.ops.mesh.primitive_uv_sphere_add(segments=segments, ring_count=rings, radius=1.0)
    return bpy.context.active_object


def _preview_co(obj) -> np.ndarray:
    me = obj.cwf.preview_object.data
    co = np.empty(len(me.vertices) * 3, dtype=np.float32)
    me.vertices.foreach_get("co", co)
    return co


def _authored(bpy, obj, solve=True):
    assert bpy.ops.cwf.generate(direction="AXIS", axis=(0, 0, 1), wavelength=0.6, amplitude=0.05, frame=1) == {"FINISHED"}
    select_faces(obj, faces_near(obj, (1, 0, 0), 4))
    assert bpy.ops.cwf.patch_from_selection(rotate_deg=90, interface=1) == {"FINISHED"}
    assert bpy.ops.cwf.edit_keyframe(frame=9) == {"FINISHED"}
    if solve:
        assert bpy.ops.cwf.solve(frames=5) == {"FINISHED"}


# ------------------------------------------------------------------------------ update callbacks
def _update_props(ext) -> dict[str, list[str]]:
    """Every property with an ``update=`` callback, per property group (from the class annotations)."""
    from complex_wrinkle_fields.cwf_addon import properties

    out = {}
    scope = vars(properties)
    for cls in properties.CLASSES:
        # the module uses ``from __future__ import annotations``: the annotations are source strings
        # the settings mixins' annotations count too (Blender registers them as the class's own)
        ann = {n: d for base in reversed(cls.__mro__) for n, d in vars(base).get("__annotations__", {}).items()}
        defs = {n: eval(d, scope) if isinstance(d, str) else d for n, d in ann.items()}  # noqa: S307
        names = [n for n, d in defs.items() if "update" in getattr(d, "keywords", {})]
        if names:
            out[cls.__name__] = sorted(names)
    return out


def test_every_update_callback_runs_and_refreshes(bpy_ext, capsys, caplog):
    bpy, ext = bpy_ext
    obj = _quad_sphere(bpy)
    _authored(bpy, obj)
    assert bpy.ops.cwf.preview_update() == {"FINISHED"}
    found = _update_props(ext)
    kf_src = obj.cwf.keyframes[0]
    # (owner, property, new value, preview mode the change shows in)
    cases = {
        ("CWF_PG_patch", "radius"): (kf_src.patches[0], 1, "EDIT"),
        ("CWF_PG_patch", "interface"): (kf_src.patches[0], 3, "EDIT"),
        ("CWF_PG_patch", "rotate_deg"): (kf_src.patches[0], 45.0, "EDIT"),
        ("CWF_PG_patch", "freq_scale"): (kf_src.patches[0], 1.5, "EDIT"),
        ("CWF_PG_patch", "amp_scale"): (kf_src.patches[0], 2.0, "EDIT"),
        ("CWF_PG_patch", "keep_amp_freq"): (kf_src.patches[0], True, "EDIT"),
        ("CWF_PG_keyframe", "edit_rotate_deg"): (obj.cwf.keyframes[1], 30.0, "EDIT"),
        ("CWF_PG_keyframe", "edit_freq_scale"): (obj.cwf.keyframes[1], 1.5, "EDIT"),
        ("CWF_PG_keyframe", "edit_amp_scale"): (obj.cwf.keyframes[1], 2.0, "EDIT"),
        ("CWF_PG_keyframe", "edit_keep_amp_freq"): (obj.cwf.keyframes[1], True, "EDIT"),
        ("CWF_PG_object", "preview_scale"): (obj.cwf, 2.0, "TIMELINE"),
        ("CWF_PG_object", "preview_mode"): (obj.cwf, "EDIT", "TIMELINE"),
        ("CWF_PG_object", "active_keyframe"): (obj.cwf, 1, None),
        ("CWF_PG_keyframe", "frame"): (obj.cwf.keyframes[1], 12, None),
        ("CWF_PG_generate", "direction"): (bpy.context.scene.cwf_generate, "CURVATURE", None),
        ("CWF_PG_generate", "axis"): (bpy.context.scene.cwf_generate, (1.0, 0.0, 0.0), None),
    }
    assert {(c, n) for c, names in found.items() for n in names} == set(cases), "a callback without a test case"
    for (cls, name), (owner, value, mode) in cases.items():
        if cls == "CWF_PG_keyframe":
            obj.cwf.jump_on_select = False
            obj.cwf.active_keyframe = 1  # a keyframe without patches: its global edit shows
            obj.cwf.jump_on_select = True
        elif cls == "CWF_PG_patch":
            obj.cwf.jump_on_select = False
            obj.cwf.active_keyframe = 0
            obj.cwf.jump_on_select = True
        if name == "keep_amp_freq" or name == "edit_keep_amp_freq":
            setattr(owner, "freq_scale" if cls == "CWF_PG_patch" else "edit_freq_scale", 2.0)
        if mode is not None and obj.cwf.preview_mode != mode:
            obj.cwf.preview_mode = mode
        capsys.readouterr()
        if name == "active_keyframe":
            bpy.context.scene.frame_set(3)
            obj.cwf.active_keyframe = 0
            obj.cwf.active_keyframe = value
            assert bpy.context.scene.frame_current == obj.cwf.keyframes[value].frame, name
            continue
        if cls == "CWF_PG_generate":  # the Generate panel's hints follow, computed here (not in draw)
            from complex_wrinkle_fields.cwf_addon import hints

            bpy.context.view_layer.objects.active = obj
            setattr(owner, name, value)
            assert obj.cwf.hint_key == hints.hint_key(obj, owner), name
            continue
        if name == "frame":  # a keyframe moved in the list: the panel's solve flag follows
            assert obj.cwf.solve_current
            setattr(owner, name, value)
            assert not obj.cwf.solve_current, name
            continue
        before = _preview_co(obj)
        caplog.clear()
        setattr(owner, name, value)
        assert not [r for r in caplog.records if "CWF preview" in r.getMessage()], name  # refresh_safely logs failures
        assert not np.array_equal(before, _preview_co(obj)), f"{cls}.{name} did not refresh the preview"
    # the degree proxies write the stored degrees (and so run their callbacks)
    p = kf_src.patches[0]
    p.rotate = math.radians(60.0)
    assert p.rotate_deg == pytest.approx(60.0)
    obj.cwf.keyframes[1].edit_rotate = math.radians(-20.0)
    assert obj.cwf.keyframes[1].edit_rotate_deg == pytest.approx(-20.0)


# ------------------------------------------------------------------------------ settings per keyframe
def test_global_edit_settings_belong_to_the_keyframe(bpy_ext):
    bpy, ext = bpy_ext
    obj = _quad_sphere(bpy)
    assert bpy.ops.cwf.generate(wavelength=0.6, amplitude=0.05, frame=1) == {"FINISHED"}
    k0 = obj.cwf.keyframes[0]
    assert not k0.has_pending_edit()
    k0.edit_rotate_deg = 45.0
    assert k0.has_pending_edit()
    assert bpy.ops.cwf.edit_keyframe(frame=11) == {"FINISHED"}
    k0, k1 = obj.cwf.keyframes[0], obj.cwf.keyframes[1]
    assert obj.cwf.active_keyframe == 1 and k1.name == "Edit @11"
    assert (k1.edit_rotate_deg, k1.edit_freq_scale, k1.edit_amp_scale) == (0.0, 1.0, 1.0)
    assert not k1.has_pending_edit()  # the new keyframe shows no edit waiting
    assert k0.edit_rotate_deg == 45.0  # the edit stays with the keyframe it was made from
    # names do not pile up: an edit of an edit is named by its frame only
    k1.edit_rotate_deg = 10.0
    assert bpy.ops.cwf.edit_keyframe(frame=21) == {"FINISHED"}
    assert [k.name for k in obj.cwf.keyframes] == ["Wrinkles @1", "Edit @11", "Edit @21"]


# ------------------------------------------------------------------------------ regenerate
def test_regenerate_replaces_the_keyframe_on_the_frame(bpy_ext):
    bpy, ext = bpy_ext
    from complex_wrinkle_fields.cwf_addon import bridge, state

    obj = _quad_sphere(bpy)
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
    with pytest.raises(RuntimeError, match="holds the edited keyframe .Edit @9., which Generate cannot replace"):
        bpy.ops.cwf.generate(wavelength=0.3, amplitude=0.05, frame=9, replace=True)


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
    sphere = _quad_sphere(bpy, 24, 12)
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


# ------------------------------------------------------------------------------ after a bake
def test_scene_after_bake_and_panels(bpy_ext, tmp_path):
    bpy, ext = bpy_ext
    from complex_wrinkle_fields.ui import bake_panel, panels

    obj = _quad_sphere(bpy)
    name = obj.name
    _authored(bpy, obj)
    assert bpy.ops.cwf.preview_update() == {"FINISHED"}
    prev_name = obj.cwf.preview_object.name
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "shot.blend"))
    obj = bpy.data.objects[name]
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.cwf.bake_pc2(levels=1) == {"FINISHED"}  # headless (no window): blocks
    res = bpy.data.objects[f"{name}_CWF"]
    assert prev_name not in bpy.data.objects and obj.cwf.preview_object is None  # the preview is gone
    ctx = bpy.context
    assert ctx.active_object == res and res.select_get() and not obj.select_get()
    assert obj.hide_viewport and obj.hide_render
    # a baked object offers no authoring panels, only its record
    for p in (panels.CWF_PT_generate, panels.CWF_PT_keyframes, panels.CWF_PT_solve):
        assert not p.poll(ctx), p.__name__
    assert bake_panel.CWF_PT_bake.poll(ctx)
    assert res.cwf_bake.source == obj and res.cwf_bake.baked_levels == 1
    assert bpy.ops.cwf.select_source() == {"FINISHED"}
    assert ctx.active_object == obj and obj.select_get() and not obj.hide_viewport
    assert panels.CWF_PT_generate.poll(ctx)
    bpy.context.view_layer.objects.active = res
    assert bpy.ops.cwf.remove_bake() == {"FINISHED"}
    assert f"{name}_CWF" not in bpy.data.objects and bpy.context.active_object == obj


def _drive(task, cancel_after: int | None = None) -> tuple[str, list[float]]:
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


@pytest.mark.parametrize("deforming", [False, True])
def test_background_bake_task_matches_blocking_bake(bpy_ext, tmp_path, deforming):
    bpy, ext = bpy_ext
    from complex_wrinkle_fields.cwf_addon.bake_session import BakeTask
    from complex_wrinkle_fields.pipeline import pc2

    obj = _quad_sphere(bpy)
    name = obj.name
    if deforming:  # a shape-key animation: the base breathes
        obj.shape_key_add(name="Basis")
        kb = obj.shape_key_add(name="Grow")
        co = np.empty(len(obj.data.vertices) * 3)
        obj.data.vertices.foreach_get("co", co)
        kb.points.foreach_set("co", co * 1.2)
        kb.value = 0.0
        kb.keyframe_insert("value", frame=1)
        kb.value = 1.0
        kb.keyframe_insert("value", frame=9)
        obj.cwf.deforming = True
    _authored(bpy, obj)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "shot.blend"))
    obj = bpy.data.objects[name]
    bpy.context.view_layer.objects.active = obj
    settings = dict(mode="PC2", levels=1, frames=None, out="//a", scale=1.0, hide_source=True)
    # a cancelled task leaves the scene and the files as they were
    before = cwf_snapshot(bpy, name)
    objects = sorted(o.name for o in bpy.data.objects)
    task = BakeTask(obj, **settings)
    st, _ = _drive(task, cancel_after=1)
    assert st == "cancelled"
    assert sorted(o.name for o in bpy.data.objects) == objects
    assert_same(before, cwf_snapshot(bpy, name))
    assert not list((tmp_path / "a").glob("*")) if (tmp_path / "a").exists() else True
    # the task to its end gives the blocking bake's file, byte for byte
    task = BakeTask(obj, **settings)
    st, fractions = _drive(task)
    assert st == "done", task.error
    assert fractions == sorted(fractions) and all(f < 1.0 for f in fractions)
    if deforming:
        assert any("Sampling" in m for m in [task.message]) or task.share > 0
    task.finish()
    res = bpy.data.objects[f"{name}_CWF"]
    assert bpy.context.active_object == res
    a = cache_of(tmp_path / "a", name).read_bytes()
    assert not list((tmp_path / "a").glob("*.new"))
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.cwf.bake_pc2(levels=1, output_dir="//b") == {"FINISHED"}
    b = cache_of(tmp_path / "b", name).read_bytes()
    assert a == b
    assert pc2.read_pc2_header(cache_of(tmp_path / "b", name)).n_frames == 9


# ------------------------------------------------------------------------------ progress
def test_solve_progress_is_steady(bpy_ext):
    """The estimate from a real solve's reports: monotone, and close to done when done."""
    bpy, ext = bpy_ext
    from complex_wrinkle_fields.cwf_addon.solve_session import SolveSession
    from complex_wrinkle_fields.pipeline.solve_progress import SolveProgress

    obj = _quad_sphere(bpy, 16, 8)
    _authored(bpy, obj, solve=False)
    sess = SolveSession(obj, 13, "THREAD")
    sess.start()
    fr = []
    import time

    while sess.step() == "running":
        fr.append(sess.fraction)
        time.sleep(0.002)
    assert sess.job.state == "done", sess.job.error
    sess.end()
    assert fr == sorted(fr) and fr[-1] < 1.0
    tr = sess.trace  # the estimate after every solver report
    assert len(tr) > 5 and tr == sorted(tr) and tr[-1] < 1.0
    assert tr[-1] >= 0.75, f"the bar would jump from {tr[-1]:.2f} to done"
    assert np.diff([0.0, *tr]).max() < 0.3, "no big step on the way"
    # synthetic, a local pair: the unit-weight stage (ends near 1e-1), the first time level (1e-2),
    # the second (to GRAD_TOL), the gradient jumping up at each new phase
    est = SolveProgress(13, [True])
    seq = [(1, 50.0), (2, 5.0), (3, 5e-2), (4, 40.0), (5, 2.0), (6, 1e-3), (7, 30.0), (8, 1e-2), (9, 1e-5), (10, 1e-9)]
    vals = [est.update(0, it, g) for it, g in seq]
    assert vals == sorted(vals) and vals[-1] <= 0.99 and vals[5] < 0.5 < vals[-2]
    assert (est.phase, est.level) == (2, 1)


def test_status_bar_and_cancel_operator_registered(bpy_ext):
    bpy, ext = bpy_ext
    from complex_wrinkle_fields.cwf_addon import jobs
    from complex_wrinkle_fields.ui import progress

    funcs = getattr(bpy.types.STATUSBAR_HT_header.draw, "_draw_funcs", [])
    assert progress.draw_status_bar in funcs
    assert not bpy.ops.cwf.job_cancel.poll()
    wm = bpy.context.window_manager
    _quad_sphere(bpy)
    job = jobs.start(jobs.JobKind.SOLVE, "Sphere", task=object())  # a running job: the button asks the modal handler to cancel it
    try:
        wm.cwf_job.cancel_requested = False
        assert bpy.ops.cwf.job_cancel() == {"FINISHED"} and wm.cwf_job.cancel_requested
        with pytest.raises(RuntimeError, match="solve or bake is running"):
            bpy.ops.cwf.generate(frame=1)  # and nothing else changes the data meanwhile
    finally:
        jobs.end(job)
        wm.cwf_job.cancel_requested = False


def test_deforming_solve_task_samples_in_slices(bpy_ext):
    """The UI's solve task on a moving base: guide frames sampled a slice per tick, then the
    worker; the result is the blocking solve's."""
    bpy, ext = bpy_ext
    from complex_wrinkle_fields.cwf_addon import state
    from complex_wrinkle_fields.cwf_addon.deform import SliceSampler
    from complex_wrinkle_fields.cwf_addon.solve_session import SolveTask

    obj = _quad_sphere(bpy)
    obj.modifiers.new("Twist", "SIMPLE_DEFORM").deform_method = "TWIST"
    mod = obj.modifiers["Twist"]
    mod.angle = 0.0
    mod.keyframe_insert("angle", frame=1)
    mod.angle = 1.0
    mod.keyframe_insert("angle", frame=9)
    obj.cwf.deforming = True
    _authored(bpy, obj, solve=False)
    frame = bpy.context.scene.frame_current  # the new edited keyframe's (Jump to Frame)
    old = SliceSampler.SLICE_S
    SliceSampler.SLICE_S = 0.0  # one chunk per step: several steps
    try:
        task = SolveTask(obj, 5, "THREAD")
        assert task.s is None and task.sampler is not None
        st, fractions = _drive(task)
    finally:
        SliceSampler.SLICE_S = old
    assert st == "done", task.error
    assert fractions == sorted(fractions) and any(f < task.SAMPLE_SHARE for f in fractions[:2])
    task.finish()
    ui = state.read_solution(obj)
    state.clear_solution(obj)
    assert bpy.ops.cwf.solve(frames=5) == {"FINISHED"}
    direct = state.read_solution(obj)
    np.testing.assert_allclose(ui.z, direct.z, atol=1e-8)
    assert bpy.context.scene.frame_current == frame  # sampling restored the frame


def test_background_bake_task_shape_keys(bpy_ext):
    bpy, ext = bpy_ext
    from complex_wrinkle_fields.cwf_addon.bake_session import BakeTask

    obj = _quad_sphere(bpy)
    name = obj.name
    _authored(bpy, obj)
    task = BakeTask(obj, mode="SHAPE_KEYS", levels=1, frames=(1, 5), out="", scale=1.0, hide_source=True)
    st, _ = _drive(task)
    assert st == "done", task.error
    task.finish()
    res = bpy.data.objects[f"{name}_CWF"]
    keys = res.data.shape_keys.key_blocks
    assert len(keys) == 1 + 5
    got = np.empty(len(res.data.vertices) * 3, dtype=np.float32)
    keys[3].points.foreach_get("co", got)
    bpy.context.view_layer.objects.active = bpy.data.objects[name]
    assert bpy.ops.cwf.bake_shape_keys(levels=1, use_keyframe_range=False, frame_start=1, frame_end=5) == {"FINISHED"}
    res = bpy.data.objects[f"{name}_CWF"]
    want = np.empty_like(got)
    res.data.shape_keys.key_blocks[3].points.foreach_get("co", want)
    np.testing.assert_array_equal(got, want)
