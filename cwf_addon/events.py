"""Change notifications from property ``update=`` callbacks to the modules that react to them.

The property definitions (``properties``, ``preferences``) sit below the preview in the import
graph (the preview reads them), so their callbacks cannot import the preview without a cycle.
They :func:`emit` an event instead; the preview :func:`subscribe`\\ s to it when it registers.
Main thread only (property callbacks run there).  No bpy.
"""

from __future__ import annotations

from collections.abc import Callable

#: a setting the preview shows changed: ``(obj, scene)``
PREVIEW_SETTING_CHANGED = "preview_setting_changed"
#: the preview's vertex budget changed: ``(scene or None,)``
PREVIEW_BUDGET_CHANGED = "preview_budget_changed"

_LISTENERS: dict[str, list[Callable[..., None]]] = {}


def subscribe(event: str, fn: Callable[..., None]) -> None:
    """Call ``fn(*args)`` on every :func:`emit` of ``event`` (once, however often subscribed)."""
    fns = _LISTENERS.setdefault(event, [])
    if fn not in fns:
        fns.append(fn)


def unsubscribe(event: str, fn: Callable[..., None]) -> None:
    fns = _LISTENERS.get(event, [])
    if fn in fns:
        fns.remove(fn)


def emit(event: str, *args: object) -> None:
    """Tell every listener of ``event``; none registered (the add-on not registered) is no error."""
    for fn in list(_LISTENERS.get(event, ())):
        fn(*args)
