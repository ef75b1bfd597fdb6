"""Complex Wrinkle Fields for Blender: register/unregister only.

The extension's code lives in ``cwf_addon`` (bpy model, bridge, bakes, jobs), ``operators``
(thin operators), ``ui`` (panels, lists) and ``solver`` (pure numpy/scipy/libigl core).
"""

from . import cwf_addon, operators, ui

_MODULES = (cwf_addon, operators, ui)
_registered = False


def register() -> None:
    global _registered
    if _registered:
        return
    for module in _MODULES:
        module.register()
    _registered = True


def unregister() -> None:
    global _registered
    if not _registered:
        return
    for module in reversed(_MODULES):
        module.unregister()
    _registered = False
