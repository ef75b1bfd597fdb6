"""``cwf_addon.redraw``: the sidebars tagged for a redraw after a step."""

from __future__ import annotations

import types


def test_sidebars_tags_the_ui_region_of_every_3d_view_and_nothing_else(factory_scene, registered_extension,
                                                                      monkeypatch):
    import bpy
    from complex_wrinkle_fields.cwf_addon import redraw

    tagged = []

    def region(kind: str):
        return types.SimpleNamespace(type=kind, tag_redraw=lambda: tagged.append(kind))

    def area(kind: str):
        return types.SimpleNamespace(type=kind, regions=[region("WINDOW"), region("UI"), region("HEADER")])

    screens = [types.SimpleNamespace(areas=[area("VIEW_3D"), area("PROPERTIES"), area("VIEW_3D")]),
               types.SimpleNamespace(areas=[area("VIEW_3D")]), None]
    wm = types.SimpleNamespace(windows=[types.SimpleNamespace(screen=s) for s in screens])
    monkeypatch.setattr(redraw, "bpy", types.SimpleNamespace(context=types.SimpleNamespace(window_manager=wm)))
    assert redraw.sidebars() == 3 and tagged == ["UI"] * 3  # three 3D views' sidebars, not their viewports
    assert bpy.context.window_manager is not wm
