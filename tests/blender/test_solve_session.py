"""``cwf_addon.solve_session``: the UI's solve (``SolveSession``, ``SolveTask``) headless on the bpy module.

The modal operator's logic gives the ``execute()`` result, a cancel leaves no data, a result for
keyframes that changed meanwhile is discarded, the progress estimate is steady, a moving base is
sampled a slice per tick. Results that appear while the solve refines (issue 13, item 3):

The UI's solve task (``cwf_addon.solve_session.SolveTask``, what the modal operator runs; a test has no
window for the modal handler itself) stores each provisional result on the object, flagged, and
rebuilds the preview with it; the final result clears the flag and is bit for bit the result
without provisional reporting; the bake (API, operators, command line, farm) refuses a provisional
solve unless asked; a cancelled or failed solve puts back the last complete one (or none) and its
preview; save/reload keeps the flag; undo after a solve goes back to the solve before it.
"""

from __future__ import annotations

import subprocess
import sys
import time
import types
from pathlib import Path

import numpy as np
import pytest
from workflow_helpers import (
    assert_same,
    author,
    cwf_snapshot,
    drive,
    faces_near,
    quad_sphere,
    select_faces,
    working_sphere,
)

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def bpy_ext(factory_scene, registered_extension):
    return factory_scene, registered_extension


def _ball(bpy, subdivisions: int):
    """An icosphere: subdivisions 5 is the issue's 2,562-vertex mesh."""
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=subdivisions, radius=1.0)
    return bpy.context.active_object


def _authored(bpy, obj, wavelength: float = 0.25) -> None:
    assert bpy.ops.cwf.generate(direction="AXIS", axis=(0, 0, 1), wavelength=wavelength, amplitude=0.02, frame=1) == {"FINISHED"}
    select_faces(obj, faces_near(obj, (0, -1, 0), max(4, len(obj.data.polygons) // 12)))
    assert bpy.ops.cwf.patch_from_selection(rotate_deg=90, interface=2) == {"FINISHED"}
    assert bpy.ops.cwf.edit_keyframe(frame=9) == {"FINISHED"}
    obj.cwf.preview_mode = "TIMELINE"
    bpy.context.scene.frame_set(5)  # between the keyframes: a solve changes what shows here
    assert bpy.ops.cwf.preview_update() == {"FINISHED"}


def _preview_co(obj) -> np.ndarray:
    me = obj.cwf.preview_object.data
    co = np.empty(len(me.vertices) * 3, dtype=np.float32)
    me.vertices.foreach_get("co", co)
    return co


def _run_until_provisional(task, n: int = 1, *, preview: bool = False) -> None:
    """Step the UI task until ``n`` provisional results were applied (the solve still running);
    ``preview``: then wait for the preview's refresh, which follows in a worker thread (the solve
    may finish meanwhile)."""
    t_end = time.perf_counter() + 300
    while task.provisional < n:
        assert task.step() == "running", task.error
        assert time.perf_counter() < t_end, "no provisional result"
        time.sleep(0.005)
    if preview:
        from complex_wrinkle_fields.cwf_addon import preview as preview_mod

        preview_mod.apply_pending(wait=True)


def _solved_arrays(state, obj):
    sol = state.read_solution(obj)
    return sol.z.copy(), sol.omega.copy(), sol.times.copy()


# ------------------------------------------------------------------------------ arrives, flagged, final
def test_provisional_preview_appears_before_the_final_result_on_the_2562_vertex_ball(bpy_ext, capsys):
    """The UI solve (worker process) on the issue's mesh: the first provisional result is applied
    to the object and its preview long before the final one; every applied one is flagged; the
    final result clears the flag and is bit for bit the solve without provisional reporting."""
    bpy, ext = bpy_ext
    from complex_wrinkle_fields.cwf_addon import preview, state
    from complex_wrinkle_fields.cwf_addon.solve_session import SolveSession, SolveTask
    from complex_wrinkle_fields.operators import modal

    obj = _ball(bpy, 5)
    assert len(obj.data.vertices) == 2562
    _authored(bpy, obj)
    keyframe_preview = _preview_co(obj)
    wm = bpy.context.window_manager
    t0 = time.perf_counter()  # what the operator's invoke does from here: build the task, start the worker
    task = SolveTask(obj, 9, "PROCESS")
    seen = []  # (provisional results applied, flag, preview changed) at each step
    while (st := task.step()) == "running":
        if task.provisional and (not seen or seen[-1][0] != task.provisional):
            modal.show_progress(wm, task, True)  # what the modal handler does at each tick
            assert wm.cwf_job.provisional == task.provisional
            preview.apply_pending(wait=True)  # the preview is refreshed in a worker thread
            seen.append((task.provisional, state.is_provisional(obj),
                         not np.array_equal(_preview_co(obj), keyframe_preview)))
        time.sleep(0.01)
    assert st == "done", task.error
    t_done = time.perf_counter()
    s = task.s
    assert s.t_first_provisional is not None and s.t_first_provisional < s.job.finished
    first = s.t_first_provisional - t0
    print(f"\n2562-vertex ball, PROCESS worker: first provisional preview applied {first:.2f} s after the start, "
          f"final result {t_done - t0:.2f} s; {s.provisional_applied} provisional results applied, "
          f"{s.previews_rebuilt} preview rebuilds, {s.job.provisional_received} reported by the worker")
    assert seen and all(flag and changed for _, flag, changed in seen)
    assert s.previews_rebuilt == s.provisional_applied  # a Timeline preview follows each one
    assert state.is_provisional(obj)  # up to the final apply
    task.finish()
    assert not state.is_provisional(obj) and state.solution_is_current(obj)
    final = _solved_arrays(state, obj)
    final_preview = _preview_co(obj)
    # the same solve without provisional reporting: the same arrays, bit for bit
    state.clear_solution(obj)
    plain = SolveSession(obj, 9, "PROCESS")
    plain.start()
    assert plain.job.wait(timeout=600) == "done", plain.job.error
    assert plain.job.provisional_received == 0
    plain.apply()
    plain.end()
    for a, b in zip(final, _solved_arrays(state, obj)):
        assert np.array_equal(a, b)
    assert bpy.ops.cwf.preview_update() == {"FINISHED"}
    assert np.array_equal(_preview_co(obj), final_preview)


def test_thread_worker_reports_provisional_results_too(bpy_ext):
    """The thread worker hands its provisional arrays over the queue; several pairs: the pairs not
    reached yet show a linear blend of their keyframes, the pairs done their final frames."""
    bpy, ext = bpy_ext
    from complex_wrinkle_fields.cwf_addon import solve_session as solve_mod
    from complex_wrinkle_fields.cwf_addon import state

    obj = _ball(bpy, 3)
    _authored(bpy, obj, wavelength=0.6)
    obj.cwf.keyframes[1].edit_rotate_deg = 45.0  # a second pair: the edited keyframe turned everywhere
    assert bpy.ops.cwf.edit_keyframe(frame=17) == {"FINISHED"}
    old = solve_mod.PROVISIONAL_APPLY_INTERVAL
    solve_mod.PROVISIONAL_APPLY_INTERVAL = 0.0  # apply every one: the second pair's arrive too
    try:
        sess = solve_mod.SolveSession(obj, 7, "THREAD", provisional=True)
        sess.start()
        first = None
        while sess.step() == "running":
            if sess.provisional_applied and first is None:
                first = sess.provisional_result()
            time.sleep(0.002)
    finally:
        solve_mod.PROVISIONAL_APPLY_INTERVAL = old
    assert sess.job.state == "done", sess.job.error
    assert first is not None and first["z"].shape == (2, 7, len(obj.data.vertices))
    # the second pair had not started: the linear blend of its keyframes
    p = sess.payload
    np.testing.assert_allclose(first["z"][1, 3], 0.5 * (p["z"][1] + p["z"][2]))
    np.testing.assert_allclose(first["z"][1, 0], p["z"][1])
    final = sess.job.result()
    for msg in sess.job.take_provisional():  # reports that came in the poll that saw the result
        sess._pairs[msg["seg"]] = msg
    assert sess._pairs[0] is not None and sess._pairs[0]["stage"] == "pair"  # the first pair's final frames
    assert np.array_equal(sess._pairs[0]["z"], final["z"][0])
    sess.apply()
    sess.end()
    assert not state.is_provisional(obj)


# ------------------------------------------------------------------------------ cancel and failure
@pytest.mark.parametrize("had_solve", [True, False])
def test_cancel_puts_back_the_last_complete_solve_and_its_preview(bpy_ext, had_solve):
    bpy, ext = bpy_ext
    from complex_wrinkle_fields.cwf_addon import state
    from complex_wrinkle_fields.cwf_addon.solve_session import SolveTask

    obj = _ball(bpy, 3)
    _authored(bpy, obj, wavelength=0.6)
    if had_solve:
        assert bpy.ops.cwf.solve(frames=5) == {"FINISHED"}
        assert bpy.ops.cwf.preview_update() == {"FINISHED"}
    before, preview_before = cwf_snapshot(bpy, obj.name), _preview_co(obj)
    task = SolveTask(obj, 9, "THREAD")
    _run_until_provisional(task, preview=True)
    assert state.is_provisional(obj) and state.read_solution(obj).z.shape[1] == 9
    assert not np.array_equal(_preview_co(obj), preview_before)
    task.cancel()  # what Esc, the Cancel button and a closed window do (ModalJob.modal / .cancel)
    assert task.s.job.state == "cancelled"
    assert_same(before, cwf_snapshot(bpy, obj.name))
    assert np.array_equal(_preview_co(obj), preview_before)
    assert (state.SOLVE_KEY in obj.data) == had_solve and not state.is_provisional(obj)
    assert obj.cwf.solve_current == had_solve


def test_a_failed_worker_or_a_stale_result_puts_back_the_last_complete_solve(bpy_ext):
    bpy, ext = bpy_ext
    from complex_wrinkle_fields.cwf_addon import state
    from complex_wrinkle_fields.cwf_addon.solve_session import SolveTask

    obj = _ball(bpy, 3)
    _authored(bpy, obj, wavelength=0.6)
    assert bpy.ops.cwf.solve(frames=5) == {"FINISHED"}
    before = cwf_snapshot(bpy, obj.name)
    # the worker fails after a provisional result was applied
    task = SolveTask(obj, 9, "THREAD")
    _run_until_provisional(task)
    task.s.job._queue.put({"type": "error", "message": "RuntimeError: the worker died"})
    assert task.step() == "error" and "died" in task.error
    task.s.job._cancel.set()  # stop the (still running) thread
    assert_same(before, cwf_snapshot(bpy, obj.name))
    # the result arrives, but the keyframes were moved meanwhile: refused, and no provisional left
    task = SolveTask(obj, 9, "THREAD")
    _run_until_provisional(task)
    while task.step() == "running":
        time.sleep(0.005)
    obj.cwf.keyframes[1].frame = 12
    moved = cwf_snapshot(bpy, obj.name)
    with pytest.raises(ValueError, match="changed during the solve"):
        task.finish()
    after = cwf_snapshot(bpy, obj.name)
    assert not state.is_provisional(obj)
    assert after["keyframes"] == moved["keyframes"]  # the move stays; the solve is the complete one again
    for k, v in before["props"]["_cwf_solve"].items():
        np.testing.assert_array_equal(np.asarray(v), np.asarray(after["props"]["_cwf_solve"][k]), err_msg=k)
    assert not obj.cwf.solve_current  # out of date now (a keyframe moved)


def test_undo_after_a_solve_with_provisional_results_restores_the_solve_before(bpy_ext):
    """Provisional writes push no undo step: the solve's one step (pushed when the modal operator
    finishes) goes from the solve before it to the final result."""
    bpy, ext = bpy_ext
    from complex_wrinkle_fields.cwf_addon import state
    from complex_wrinkle_fields.cwf_addon.solve_session import SolveTask

    obj = _ball(bpy, 3)
    name = obj.name
    _authored(bpy, obj, wavelength=0.6)
    assert bpy.ops.cwf.solve(frames=5) == {"FINISHED"}
    bpy.ops.ed.undo_push(message="solve 5")
    before = cwf_snapshot(bpy, name)
    task = SolveTask(obj, 9, "THREAD")
    _run_until_provisional(task)
    while task.step() == "running":
        time.sleep(0.005)
    task.finish()
    bpy.ops.ed.undo_push(message="Solve Wrinkle Animation")  # what the window does for a FINISHED modal
    after = cwf_snapshot(bpy, name)
    assert not state.is_provisional(bpy.data.objects[name])
    assert bpy.ops.ed.undo() == {"FINISHED"}
    assert_same(before, cwf_snapshot(bpy, name))
    assert bpy.ops.ed.redo() == {"FINISHED"}
    assert_same(after, cwf_snapshot(bpy, name))


# ------------------------------------------------------------------------------ the bake refuses it
@pytest.fixture
def provisional_blend(bpy_ext, tmp_path):
    """A .blend saved while a UI solve was refining (the flag is saved with the data), reopened."""
    bpy, ext = bpy_ext
    from complex_wrinkle_fields.cwf_addon import state
    from complex_wrinkle_fields.cwf_addon.solve_session import SolveTask

    obj = _ball(bpy, 3)
    name = obj.name
    _authored(bpy, obj, wavelength=0.6)
    task = SolveTask(obj, 5, "THREAD")
    _run_until_provisional(task)
    path = tmp_path / "mid_solve.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True)
    task.cancel()
    assert state.SOLVE_KEY not in obj.data  # cancelled: no solve here (there was none)
    bpy.ops.wm.open_mainfile(filepath=str(path))
    obj = bpy.data.objects[name]
    bpy.context.view_layer.objects.active = obj
    return bpy, obj, path


def test_save_and_reload_keep_the_flag_and_the_panels_say_so(provisional_blend):
    bpy, obj, _ = provisional_blend
    from complex_wrinkle_fields.cwf_addon import state
    from complex_wrinkle_fields.ui import bake_panel, panels, progress

    assert state.is_provisional(obj) and state.read_solution(obj).provisional
    assert obj.cwf.solve_current  # current (the keyframes are those it was solved from), but provisional
    ctx = types.SimpleNamespace(active_object=obj, window_manager=bpy.context.window_manager, scene=bpy.context.scene)
    layout = _Layout()
    panels.CWF_PT_solve.draw(types.SimpleNamespace(layout=layout), ctx)
    assert ("Provisional result: solve again", "ERROR") in layout.labels
    layout = _Layout()
    bake_panel.CWF_PT_bake.draw(types.SimpleNamespace(layout=layout), ctx)
    assert "allow_provisional" in layout.props
    # while a solve runs: the panel's label and the bar's text (panel and status bar)
    job = bpy.context.window_manager.cwf_job
    job.running, job.label, job.provisional, job.object_name, job.progress = True, "Wrinkle solve", 2, obj.name, 0.4
    runner = sys.modules["complex_wrinkle_fields.pipeline.solve_jobs"].RUNNER
    runner.active = types.SimpleNamespace(running=True, poll=lambda: "running", cleanup=lambda: None)
    try:
        layout = _Layout()
        panels.CWF_PT_solve.draw(types.SimpleNamespace(layout=layout), ctx)
        assert ("Provisional result (solving…)", "SORTTIME") in layout.labels
        assert "Wrinkle solve: 40% (provisional result)" in layout.bars
        layout = _Layout()
        progress.draw_status_bar(types.SimpleNamespace(layout=layout), ctx)
        assert "Wrinkle solve: 40% (provisional result)" in layout.bars
    finally:
        runner.active = None
        job.running, job.provisional = False, 0


def test_bake_refuses_a_provisional_solve_unless_asked(provisional_blend, tmp_path):
    bpy, obj, path = provisional_blend
    from complex_wrinkle_fields.cwf_addon import api, farm
    from complex_wrinkle_fields.pipeline.errors import ProvisionalSolveError, SettingError

    name = obj.name
    msg = rf"The solve of '{name}' is provisional \(still refining, or stopped before it finished\): solve again"
    before = cwf_snapshot(bpy, name)
    for call in (
        lambda: api.bake(name, mode="SHAPE_KEYS", levels=0),
        lambda: api.bake(name, mode="PC2", levels=0, out=str(tmp_path / "c")),
        lambda: api.plan_bake(name, mode="SHAPE_KEYS", levels=0),
        lambda: api.bake(name, levels=0, scheduler="tcp://127.0.0.1:1"),  # refused before connecting
        lambda: farm.prepare_bake(obj, api.BakeRequest(levels=0, out=str(tmp_path / "f"))),
    ):
        with pytest.raises(ProvisionalSolveError, match=msg):
            call()
    with pytest.raises(RuntimeError, match=msg + ".*'Bake Provisional'"):
        bpy.ops.cwf.bake_shape_keys(levels=0)
    with pytest.raises(RuntimeError, match=msg):
        bpy.ops.cwf.bake_pc2(levels=0, output_dir=str(tmp_path / "c"))
    with pytest.raises(SettingError, match=r"Bake Provisional \(allow_provisional\) must be True or False, got 'yes'"):
        api.bake(name, mode="SHAPE_KEYS", levels=0, allow_provisional="yes")
    assert_same(before, cwf_snapshot(bpy, name))  # nothing changed on refusal
    assert not (tmp_path / "c").exists() and not (tmp_path / "f").exists()
    # asked: the API and the operators (their invoke takes the Bake panel's switch, cwf_bake's)
    res = api.bake(name, mode="SHAPE_KEYS", levels=0, allow_provisional=True)
    assert res.object.name == f"{name}_CWF"
    obj = bpy.data.objects[name]
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.cwf.bake_shape_keys(levels=0, allow_provisional=True) == {"FINISHED"}
    assert not obj.cwf_bake.allow_provisional  # not remembered for the next bake
    assert bpy.data.objects[f"{name}_CWF"].cwf_bake.source == obj


def test_cli_refuses_a_provisional_solve_unless_asked(provisional_blend):
    _, obj, path = provisional_blend
    cli = [sys.executable, str(REPO / "cwf_cli.py"), "--blend", str(path), "--object", obj.name,
           "--mode", "shape_keys", "--levels", "0"]
    r = subprocess.run(cli, capture_output=True, text=True, timeout=300)
    assert r.returncode == 1 and "is provisional" in r.stderr and "--allow-provisional" in r.stderr, r.stderr
    r = subprocess.run([*cli, "--allow-provisional"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "baked 9 frames" in r.stdout


def test_allow_provisional_is_one_setting(bpy_ext):
    bpy, ext = bpy_ext
    from complex_wrinkle_fields.cwf_addon import properties
    from complex_wrinkle_fields.pipeline import settings

    s = settings.SETTINGS["allow_provisional"]
    assert s.default is False and s.domain() == "True or False"
    assert settings.check("allow_provisional", np.bool_(True)) is True
    for bad in (1, 0.0, "False", None):
        with pytest.raises(settings.SettingError, match=r"allow_provisional\) must be True or False"):
            settings.check("allow_provisional", bad)
    for rna in (properties.CWF_PG_bake.bl_rna, bpy.ops.cwf.bake_pc2.get_rna_type(), bpy.ops.cwf.bake_shape_keys.get_rna_type()):
        p = rna.properties["allow_provisional"]
        assert (p.type, p.default, p.name, p.description) == ("BOOLEAN", False, s.label, s.description)


class _Layout:
    """Records what a panel draws (labels with icons, properties, progress-bar texts)."""

    def __init__(self, root: _Layout | None = None) -> None:
        self.root = root or self
        if root is None:
            self.labels: list[tuple[str, str]] = []
            self.props: list[str] = []
            self.bars: list[str] = []

    def __getattr__(self, name: str):
        if name in ("row", "column", "box", "split"):
            return lambda *a, **k: _Layout(self.root)
        return lambda *a, **k: types.SimpleNamespace()  # operator (its properties get set), separator, ...

    def __setattr__(self, name: str, value) -> None:
        object.__setattr__(self, name, value)  # enabled, scale_y, ui_units_x, ...

    def label(self, text: str = "", icon: str = "NONE", **_) -> None:
        self.root.labels.append((text, icon))

    def prop(self, data, name: str, **_) -> None:
        self.root.props.append(name)

    def progress(self, text: str = "", **_) -> None:
        self.root.bars.append(text)


# ------------------------------------------------------------------------------ the modal session
@pytest.fixture
def flow(factory_scene, registered_extension):
    bpy = factory_scene
    obj = working_sphere(bpy, segments=16, rings=8)
    assert bpy.ops.cwf.generate(wavelength=0.6, amplitude=0.05, frame=1) == {"FINISHED"}
    select_faces(obj, faces_near(obj, (1, 0, 0), 4))
    assert bpy.ops.cwf.patch_from_selection(rotate_deg=90, radius=1, interface=2) == {"FINISHED"}
    assert bpy.ops.cwf.edit_keyframe(frame=11) == {"FINISHED"}
    return bpy, obj


def test_modal_session_matches_execute(flow, capsys):
    """The modal operator's logic (SolveSession) in a worker process gives the execute() result."""
    bpy, obj = flow
    from complex_wrinkle_fields.cwf_addon import state
    from complex_wrinkle_fields.cwf_addon.solve_session import SolveSession

    wm = bpy.context.window_manager
    t = time.perf_counter()
    sess = SolveSession(obj, 9, "PROCESS")
    sess.start(wm)
    assert wm.cwf_job.running
    fractions = []
    while sess.step(wm) == "running":
        fractions.append(wm.cwf_job.progress)
        time.sleep(0.02)
    assert sess.job.state == "done", sess.job.error
    sess.step(wm)
    assert wm.cwf_job.progress == 1.0 and wm.cwf_job.iteration > 0
    assert fractions == sorted(fractions)
    sol = sess.apply()
    sess.end(wm)
    t_modal = time.perf_counter() - t
    assert not wm.cwf_job.running
    modal = state.read_solution(obj)
    state.clear_solution(obj)
    t = time.perf_counter()
    assert bpy.ops.cwf.solve(frames=9) == {"FINISHED"}
    t_exec = time.perf_counter() - t
    direct = state.read_solution(obj)
    np.testing.assert_allclose(modal.z, direct.z, atol=1e-8)
    np.testing.assert_allclose(modal.omega, direct.omega, atol=1e-8)
    assert sol.digest == direct.digest
    print(f"modal (process) {t_modal:.2f} s, execute {t_exec:.2f} s")


def test_modal_cancel_leaves_no_data(flow):
    bpy, obj = flow
    from complex_wrinkle_fields.cwf_addon.solve_session import SolveSession

    before = cwf_snapshot(bpy, obj.name)
    wm = bpy.context.window_manager
    sess = SolveSession(obj, 9, "PROCESS")
    sess.start(wm)
    sess.step(wm)
    sess.cancel()
    sess.end(wm)
    assert sess.job.state == "cancelled" and not wm.cwf_job.running
    assert_same(before, cwf_snapshot(bpy, obj.name))


def test_modal_result_discarded_if_mesh_changed(flow):
    bpy, obj = flow
    from complex_wrinkle_fields.cwf_addon.solve_session import SolveSession

    sess = SolveSession(obj, 5, "THREAD")
    sess.start()
    assert sess.job.wait(timeout=120) == "done"
    obj.cwf.keyframes[1].frame = 20  # the keyframes changed while the solve ran
    before = cwf_snapshot(bpy, obj.name)
    with pytest.raises(ValueError, match="changed during the solve"):
        sess.apply()
    sess.end()
    assert_same(before, cwf_snapshot(bpy, obj.name))


# ------------------------------------------------------------------------------ progress, a moving base
# ------------------------------------------------------------------------------ progress
def test_solve_progress_is_steady(bpy_ext):
    """The estimate from a real solve's reports: monotone, and close to done when done."""
    bpy, ext = bpy_ext
    from complex_wrinkle_fields.cwf_addon.solve_session import SolveSession
    from complex_wrinkle_fields.pipeline.solve_progress import SolveProgress

    obj = quad_sphere(bpy, 16, 8)
    author(bpy, obj, solve=False)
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


def test_deforming_solve_task_samples_in_slices(bpy_ext):
    """The UI's solve task on a moving base: guide frames sampled a slice per tick, then the
    worker; the result is the blocking solve's."""
    bpy, ext = bpy_ext
    from complex_wrinkle_fields.cwf_addon import state
    from complex_wrinkle_fields.cwf_addon.deform import SliceSampler
    from complex_wrinkle_fields.cwf_addon.solve_session import SolveTask

    obj = quad_sphere(bpy)
    obj.modifiers.new("Twist", "SIMPLE_DEFORM").deform_method = "TWIST"
    mod = obj.modifiers["Twist"]
    mod.angle = 0.0
    mod.keyframe_insert("angle", frame=1)
    mod.angle = 1.0
    mod.keyframe_insert("angle", frame=9)
    obj.cwf.deforming = True
    author(bpy, obj, solve=False)
    bpy.context.scene.frame_set(1)  # Jump to Frame took the playhead to the edited keyframe
    old = SliceSampler.SLICE_S
    SliceSampler.SLICE_S = 0.0  # one chunk per step: several steps
    try:
        task = SolveTask(obj, 5, "THREAD")
        assert task.s is None and task.sampler is not None
        st, fractions = drive(task)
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
    assert bpy.context.scene.frame_current == 1  # sampling restored the frame
