"""Redraw the Wrinkles sidebar after a step changed what its panels show (Blender data layer).

Blender redraws a region when a notifier it listens to arrives; a change made from Python (an
operator run by a script or a timer, a handler writing the Generate hints, a background job
ending) sends none the 3D view's sidebar listens to, so a panel that a step made available
appeared only at the next unrelated redraw (a mouse move).  :func:`sidebars` tags the sidebar
regions of every 3D view for a redraw (not the viewports: a big preview mesh is not redrawn).
Main thread only; a no-op without windows (``-b``, the bpy module).
"""

from __future__ import annotations

import bpy

__all__ = ["sidebars"]


def sidebars() -> int:
    """Tag the sidebar (``UI`` region) of every 3D view for a redraw; returns how many."""
    wm = getattr(bpy.context, "window_manager", None)
    n = 0
    for window in getattr(wm, "windows", ()):
        screen = window.screen
        for area in screen.areas if screen is not None else ():
            if area.type == "VIEW_3D":
                for region in area.regions:
                    if region.type == "UI":
                        region.tag_redraw()
                        n += 1
    return n
