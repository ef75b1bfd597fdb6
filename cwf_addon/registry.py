"""Ordered registration of bpy classes, shared by the extension's sub-packages."""

from __future__ import annotations

from collections.abc import Sequence

import bpy


def register_classes(classes: Sequence[type]) -> None:
    """Register ``classes`` in order (property groups before their users)."""
    for cls in classes:
        bpy.utils.register_class(cls)


def unregister_classes(classes: Sequence[type]) -> None:
    """Unregister ``classes`` in reverse order; tolerate ones already gone."""
    for cls in reversed(classes):
        if getattr(cls, "is_registered", False):
            bpy.utils.unregister_class(cls)
