"""The bpy side of CWF: properties, mesh <-> array bridge, stored state, bakes, jobs."""

from . import bake, preferences
from .registry import register_classes, unregister_classes

CLASSES = (*preferences.CLASSES, *bake.CLASSES)


def register() -> None:
    register_classes(CLASSES)
    bake.register()


def unregister() -> None:
    bake.unregister()
    unregister_classes(CLASSES)
