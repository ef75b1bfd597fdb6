"""Thin bpy operators over ``cwf_addon.api``, one module per operator group.

Each operator polls (with a message saying why it is disabled), takes the active object into
Object Mode, calls one API step and turns a ``CWFError`` into an error report; its properties are
the property groups' definitions (``cwf_addon.properties``), so the defaults are the same.
"""

from ..cwf_addon.registry import register_classes, unregister_classes
from . import _jobs, bake, edit, generate, keyframes, maps, patches, solve
from . import preview as preview_ops

CLASSES: tuple[type, ...] = (
    *keyframes.CLASSES,
    *generate.CLASSES,
    *patches.CLASSES,
    *edit.CLASSES,
    *solve.CLASSES,
    *preview_ops.CLASSES,
    *bake.CLASSES,
    *maps.CLASSES,
    *_jobs.CLASSES,
)


def register() -> None:
    register_classes(CLASSES)
    _jobs.register()


def unregister() -> None:
    _jobs.unregister()
    unregister_classes(CLASSES)
