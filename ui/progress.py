"""The running job's progress: a bar with a cancel button, in the status bar and in the panels.

What is drawn is ``WindowManager.cwf_job`` (the modal runner copies the task's progress there);
which panel draws it is decided by the job registry's kind (``cwf_addon.jobs``).  The button is
the ``cwf.job_cancel`` operator's, by its id: panels never import ``operators``.
"""

from __future__ import annotations

import bpy

CANCEL_OPERATOR = "cwf.job_cancel"


def draw_progress(layout: bpy.types.UILayout, job, *, cancel_text: str = "") -> None:
    """The job's bar (``UILayout.progress``, Blender >= 4.0) and a cancel button: beside the bar
    (status bar, icon only) or, with ``cancel_text`` (a panel), under it so the bar's text fits.
    ``job``: ``WindowManager.cwf_job``."""
    box = layout.column(align=True) if cancel_text else layout.row(align=True)
    text = f"{job.label}: {100 * job.progress:.0f}%"
    if job.provisional:  # the object shows the best result so far, not the result
        text += " (provisional result)"
    if hasattr(box, "progress"):
        box.progress(factor=job.progress, type="BAR", text=text)
    else:
        box.label(text=text)
    box.operator(CANCEL_OPERATOR, text=cancel_text, icon="CANCEL")


def draw_status_bar(self, context: bpy.types.Context) -> None:
    """``STATUSBAR_HT_header`` draw function: the bar while a modal job runs."""
    job = getattr(context.window_manager, "cwf_job", None)
    if job is None or not job.running:
        return
    self.layout.separator()
    row = self.layout.row()
    row.ui_units_x = 18 if job.provisional else 14  # a bar long enough to read its text
    draw_progress(row, job)


def register() -> None:
    bpy.types.STATUSBAR_HT_header.append(draw_status_bar)


def unregister() -> None:
    bpy.types.STATUSBAR_HT_header.remove(draw_status_bar)
