"""Thin bpy operators over ``cwf_addon`` and ``solver``; one module per operator group."""

from ..cwf_addon.registry import register_classes, unregister_classes
from . import _jobs, bake, edit, generate, keyframes, patches, solve
from . import preview as preview_ops

CLASSES: tuple[type, ...] = (
    *keyframes.CLASSES,
    *generate.CLASSES,
    *patches.CLASSES,
    *edit.CLASSES,
    *solve.CLASSES,
    *preview_ops.CLASSES,
    *bake.CLASSES,
    *_jobs.CLASSES,
)


def register() -> None:
    register_classes(CLASSES)
    _jobs.register()


def unregister() -> None:
    _jobs.unregister()
    unregister_classes(CLASSES)
