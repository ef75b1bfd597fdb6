"""Thin bpy operators over ``cwf_addon.api``, one module per operator group.

Each operator polls (with a message saying why it is disabled), takes the active object into
Object Mode, calls one API step and turns a ``CWFError`` into an error report; its properties are
the property groups' definitions (``cwf_addon.properties``), so the defaults are the same.  The
background solve and bake run on ``modal.ModalJob``, the modal runner (timer, Esc, Cancel).
"""

from ..cwf_addon.registry import register_classes, unregister_classes
from . import bake, cloth, edit, generate, keyframes, maps, modal, patches, solve
from . import preview as preview_ops

CLASSES: tuple[type, ...] = (
    *keyframes.CLASSES,
    *generate.CLASSES,
    *cloth.CLASSES,
    *patches.CLASSES,
    *edit.CLASSES,
    *solve.CLASSES,
    *preview_ops.CLASSES,
    *bake.CLASSES,
    *maps.CLASSES,
    *modal.CLASSES,
)


def register() -> None:
    register_classes(CLASSES)


def unregister() -> None:
    unregister_classes(CLASSES)
