"""``ui.progress``: the status bar's job progress is registered, and the Cancel button
(``cwf.job_cancel``) asks the running job to stop while every step refuses to run."""

from __future__ import annotations

import pytest
from workflow_helpers import quad_sphere


@pytest.fixture
def bpy_ext(factory_scene, registered_extension):
    return factory_scene, registered_extension


def test_status_bar_and_cancel_operator_registered(bpy_ext):
    bpy, ext = bpy_ext
    from complex_wrinkle_fields.cwf_addon import jobs
    from complex_wrinkle_fields.ui import progress

    funcs = getattr(bpy.types.STATUSBAR_HT_header.draw, "_draw_funcs", [])
    assert progress.draw_status_bar in funcs
    assert not bpy.ops.cwf.job_cancel.poll()
    wm = bpy.context.window_manager
    quad_sphere(bpy)
    job = jobs.start(jobs.JobKind.SOLVE, "Sphere", task=object())  # a running job: the button asks the modal handler to cancel it
    try:
        wm.cwf_job.cancel_requested = False
        assert bpy.ops.cwf.job_cancel() == {"FINISHED"} and wm.cwf_job.cancel_requested
        with pytest.raises(RuntimeError, match="solve or bake is running"):
            bpy.ops.cwf.generate(frame=1)  # and nothing else changes the data meanwhile
    finally:
        jobs.end(job)
        wm.cwf_job.cancel_requested = False
