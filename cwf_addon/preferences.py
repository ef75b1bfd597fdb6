"""Add-on preferences, with defaults when the add-on is imported as a plain package."""

from __future__ import annotations

import inspect

import bpy
from bpy.props import EnumProperty

from .. import __package__ as _base_package
from . import events
from .properties import setting_property

ADDON_ID = _base_package


def _preview_budget_changed(self, context: bpy.types.Context) -> None:
    """A new vertex budget: the previews shown are rebuilt at their new level."""
    events.emit(events.PREVIEW_BUDGET_CHANGED, context.scene if context is not None else None)


class CWF_AddonPreferences(bpy.types.AddonPreferences):
    bl_idname = ADDON_ID

    # the preview's level follows from this budget (pipeline.preview_budget)
    preview_vertices: setting_property("preview_vertices", update=_preview_budget_changed)  # type: ignore[valid-type]
    worker_mode: EnumProperty(  # type: ignore[valid-type]
        name="Solver Worker",
        description="Where interactive solves run",
        items=[
            ("PROCESS", "Process", "A separate Python process (safest; can be stopped at once)"),
            ("THREAD", "Thread", "A numpy-only thread in Blender's process: the interface can lag during a solve "
             "(the solver's Python parts hold the interpreter)"),
        ],
        default="PROCESS",
    )

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        layout.prop(self, "preview_vertices")
        layout.prop(self, "worker_mode")


# What Blender uses when a property declares no ``default``.
_IMPLICIT_DEFAULTS = {"BoolProperty": False, "IntProperty": 0, "FloatProperty": 0.0, "StringProperty": ""}


def _declared_default(kind: str, keywords: dict) -> object:
    if "default" in keywords:
        return keywords["default"]
    if kind == "EnumProperty" and isinstance(keywords.get("items"), (list, tuple)) and keywords["items"]:
        return keywords["items"][0][0]
    return _IMPLICIT_DEFAULTS.get(kind)


class _DefaultPreferences:
    """Read-only stand-in when ``context.preferences.addons`` lacks us (imported as a plain package,
    e.g. tests or ``blender -b --python``): each property's declared ``default``, read from the
    class annotations so a new preference cannot be forgotten here."""

    def __init__(self) -> None:
        # eval_str: this module uses postponed (string) annotations, which Blender evaluates too.
        for name, prop in inspect.get_annotations(CWF_AddonPreferences, eval_str=True).items():
            keywords = getattr(prop, "keywords", None)
            if keywords is not None:  # a bpy.props deferred property
                object.__setattr__(self, name, _declared_default(prop.function.__name__, keywords))

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError("add-on preferences are read-only when the add-on is not installed")


def get_preferences(context: bpy.types.Context | None = None) -> CWF_AddonPreferences | _DefaultPreferences:
    """The add-on preferences, or their defaults when not installed as an add-on/extension."""
    context = context or bpy.context
    prefs = getattr(context, "preferences", None)
    addon = prefs.addons.get(ADDON_ID) if prefs is not None else None
    if addon is None or addon.preferences is None:
        return _DefaultPreferences()
    return addon.preferences


CLASSES = (CWF_AddonPreferences,)
