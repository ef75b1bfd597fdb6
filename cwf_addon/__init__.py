"""The Blender data layer of CWF: properties, mesh bridge, stored state, preview, bake writers.

Everything here reads or writes bpy data on the main thread; the numerics are ``solver``'s and
the bpy-free pipeline (formats, bake core, workers) is ``pipeline``'s.  ``api`` is the scripting
API over the whole workflow, which the operators and ``cwf_cli.py`` call.
"""

from . import preferences, preview, properties, status
from .registry import register_classes, unregister_classes

CLASSES = (*preferences.CLASSES, *properties.CLASSES)


def register() -> None:
    register_classes(CLASSES)
    properties.register()
    preview.register()
    status.register()


def unregister() -> None:
    status.unregister()
    preview.unregister()
    properties.unregister()
    unregister_classes(CLASSES)
