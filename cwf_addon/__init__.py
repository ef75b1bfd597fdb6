"""The bpy side of CWF: properties, mesh <-> array bridge, stored state, bakes, jobs."""

from . import bake, preferences, preview, properties
from .registry import register_classes, unregister_classes

CLASSES = (*preferences.CLASSES, *properties.CLASSES, *bake.CLASSES)


def register() -> None:
    register_classes(CLASSES)
    bake.register()
    properties.register()
    preview.register()


def unregister() -> None:
    bake.unregister()
    preview.unregister()
    properties.unregister()
    unregister_classes(CLASSES)
