"""Panels (3D viewport sidebar tab "Wrinkles"), menus, lists and the status bar's job progress."""

from ..cwf_addon.registry import register_classes, unregister_classes
from . import bake_panel, lists, panels, progress

CLASSES = (*lists.CLASSES, *panels.CLASSES, *bake_panel.CLASSES)


def register() -> None:
    register_classes(CLASSES)
    progress.register()


def unregister() -> None:
    progress.unregister()
    unregister_classes(CLASSES)
