"""Thin bpy operators over ``cwf_addon`` and ``solver``; one module per operator group."""

from ..cwf_addon.registry import register_classes, unregister_classes

CLASSES: tuple[type, ...] = ()


def register() -> None:
    register_classes(CLASSES)


def unregister() -> None:
    unregister_classes(CLASSES)
