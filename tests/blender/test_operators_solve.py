"""``operators.solve`` (``cwf.solve``): its poll (two keyframes), the blocking solve of ``execute``
(and of ``invoke`` without a window to run a modal job in) with its report, the busy refusal, and the
guide frames: the operator's value or the object's setting."""

from __future__ import annotations

import pytest
from workflow_helpers import author, quad_sphere


@pytest.fixture
def env(factory_scene, registered_extension):
    from complex_wrinkle_fields.cwf_addon import jobs, state

    bpy = factory_scene
    obj = quad_sphere(bpy)
    return bpy, jobs, state, obj


def test_the_poll_needs_two_keyframes(env):
    bpy, jobs, state, obj = env
    with pytest.raises(RuntimeError, match="A solve needs at least two keyframes"):
        bpy.ops.cwf.solve()
    assert bpy.ops.cwf.generate(frame=1) == {"FINISHED"}
    assert not bpy.ops.cwf.solve.poll()
    assert bpy.ops.cwf.edit_keyframe(frame=9) == {"FINISHED"}
    assert bpy.ops.cwf.solve.poll()


def test_execute_blocks_and_reports(env, capfd):
    bpy, jobs, state, obj = env
    author(bpy, obj, solve=False)
    obj.cwf.frames_per_segment = 4
    capfd.readouterr()
    assert bpy.ops.cwf.solve() == {"FINISHED"}  # 0: the object's setting
    assert "Solved 1 keyframe pair(s) in " in capfd.readouterr().out
    assert state.read_solution(obj).z.shape[:2] == (1, 4) and state.solution_is_current(obj)
    assert bpy.ops.cwf.solve("INVOKE_DEFAULT", frames=6) == {"FINISHED"}  # no window to run a modal job in
    assert state.read_solution(obj).z.shape[:2] == (1, 6)
    assert not jobs.busy()


def test_a_running_job_refuses_it_and_leaves_the_solve(env):
    bpy, jobs, state, obj = env
    author(bpy, obj)
    before = state.read_solution(obj).z.copy()
    job = jobs.start(jobs.JobKind.BAKE, obj.name, task=None)
    try:
        with pytest.raises(RuntimeError, match="running"):
            bpy.ops.cwf.solve(frames=7)
    finally:
        jobs.end(job)
    assert (state.read_solution(obj).z == before).all()


def test_edit_mode_is_left_for_the_solve(env):
    bpy, jobs, state, obj = env
    author(bpy, obj, solve=False)
    bpy.ops.object.mode_set(mode="EDIT")
    assert bpy.ops.cwf.solve(frames=4) == {"FINISHED"}
    assert state.read_solution(obj) is not None and obj.mode == "OBJECT"
