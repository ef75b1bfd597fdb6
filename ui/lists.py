"""UI lists of keyframes and patches."""

from __future__ import annotations

import bpy


class CWF_UL_keyframes(bpy.types.UIList):
    """Wrinkle keyframes: name (double-click to rename) and timeline frame."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0):  # noqa: PLR0913
        # name and frame only: anything more is truncated in the default sidebar width
        split = layout.split(factor=0.66, align=True)
        split.prop(item, "name", text="", emboss=False, icon="KEYFRAME_HLT" if item.source_uid < 0 else "KEYFRAME")
        split.prop(item, "frame", text="")

    def filter_items(self, context, data, propname):
        items = getattr(data, propname)
        order = sorted(range(len(items)), key=lambda i: items[i].frame)
        new_order = [0] * len(items)
        for pos, i in enumerate(order):
            new_order[i] = pos
        return [self.bitflag_filter_item] * len(items), new_order


class CWF_UL_patches(bpy.types.UIList):
    """Patches of a keyframe with their edit."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0):  # noqa: PLR0913
        row = layout.row(align=True)
        row.prop(item, "name", text="", emboss=False, icon="GROUP_VERTEX" if item.source == "VERTEX_GROUP" else "FACESEL")
        sub = row.row()
        sub.alignment = "RIGHT"
        sub.label(text=f"{item.rotate_deg:.0f}\u00b0")


CLASSES = (CWF_UL_keyframes, CWF_UL_patches)
