"""The Blender data layer of CWF: properties, mesh bridge, stored state, preview, bake writers.

Everything here reads or writes bpy data on the main thread; the numerics are ``solver``'s and
the bpy-free pipeline (formats, bake core, workers) is ``pipeline``'s.  ``api`` is the scripting
API over the whole workflow, which the operators and ``cwf_cli.py`` call; ``jobs`` the one
registry of the running solve or bake, which the API, the operators and the panels ask.
"""

from . import bake_undo, jobs, preferences, preview, properties, status
from .registry import register_classes, unregister_classes

CLASSES = (*preferences.CLASSES, *properties.CLASSES)


def register() -> None:
    register_classes(CLASSES)
    properties.register()
    preview.register()
    status.register()
    bake_undo.register()


def unregister() -> None:
    jobs.clear()  # the modal runner of a job still registered is gone with the operators
    bake_undo.unregister()
    status.unregister()
    preview.unregister()
    properties.unregister()
    unregister_classes(CLASSES)
