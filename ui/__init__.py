"""Panels (3D viewport sidebar tab "Wrinkles"), menus and lists."""

from ..cwf_addon.registry import register_classes, unregister_classes
from . import bake_panel, lists, panels

CLASSES = (*lists.CLASSES, *panels.CLASSES, *bake_panel.CLASSES)


def register() -> None:
    register_classes(CLASSES)


def unregister() -> None:
    unregister_classes(CLASSES)
