"""Complex Wrinkle Fields for Blender: register/unregister only.

Layers, each importing only the ones before it:

- ``solver``: the method, pure numpy/scipy/libigl (never bpy);
- ``pipeline``: bpy-free formats, bake core and workers (may import ``solver``; never bpy);
- ``cwf_addon``: the Blender data layer (properties, bridge, state, preview, bake writers) and
  ``cwf_addon.api``, the scripting API;
- ``operators`` (thin ``cwf.*`` operators over the API) and ``ui`` (panels, lists).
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
