"""The bpy side of CWF: properties, mesh <-> array bridge, stored state, bakes, jobs."""

from . import preferences
from .registry import register_classes, unregister_classes

CLASSES = (*preferences.CLASSES,)


def register() -> None:
    register_classes(CLASSES)


def unregister() -> None:
    unregister_classes(CLASSES)
