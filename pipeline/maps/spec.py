"""What a wrinkle-map bake is asked for (:class:`MapSpec`), with its settings' defaults and domains.

The numeric settings are :class:`pipeline.settings.Setting` entries (:data:`MAP_SETTINGS`), so
they are validated and shown exactly like every other setting; they are kept in this list until
the bake request (``pipeline.bake_request``) takes them as fields and ``pipeline.settings`` takes
the entries.  The settings whose value is one of a few names (which maps, the normal-map
convention, the bit depth, the float precision) are :class:`Choice` entries
(:data:`MAP_CHOICES`): ``Setting`` only knows numbers and switches.  No bpy.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from ..errors import SettingError
from ..settings import Setting

__all__ = [
    "MAP_NAMES",
    "CONVENTIONS",
    "MAP_SETTINGS",
    "MAP_CHOICES",
    "Choice",
    "MapSpec",
    "check_maps",
]

#: the maps a bake can write, in the order they are written
MAP_NAMES = ("height", "normal")
#: normal-map conventions: OPENGL (Y+: Blender, Unity, Maya) or DIRECTX (Y-: Unreal, 3ds Max)
CONVENTIONS = ("OPENGL", "DIRECTX")

MIN_RESOLUTION = 64
MAX_RESOLUTION = 16384

MAP_SETTINGS: tuple[Setting, ...] = (
    Setting("map_resolution", "Resolution", "Width and height of every map in pixels (square)", 2048,
            kind=int, lo=MIN_RESOLUTION, hi=MAX_RESOLUTION, soft_lo=256, soft_hi=8192),
    Setting("map_margin", "Margin", "Pixels filled around every UV island (as Blender's bake margin), so filtering "
            "and mipmaps do not pull the background into the seams", 16, kind=int, lo=0, soft_hi=64),
)
_SETTINGS = {s.name: s for s in MAP_SETTINGS}


@dataclass(frozen=True)
class Choice:
    """A setting whose value is one of ``items`` (upper- or lower-case names, as given)."""

    name: str
    label: str
    description: str
    default: str | int
    items: tuple[str | int, ...]

    def check(self, value: object) -> str | int:
        """``value`` if it is one of :attr:`items` (strings compared without case); else
        :class:`SettingError` naming the setting, the value and the allowed items."""
        for item in self.items:
            if isinstance(item, str) and isinstance(value, str) and value.upper() == item.upper():
                return item
            if not isinstance(item, str) and not isinstance(value, (str, bool)) and value == item:
                return item
        allowed = ", ".join(repr(i) for i in self.items)
        raise SettingError(f"{self.label} ({self.name}) must be one of {allowed}, got {value!r}")


MAP_CHOICES: dict[str, Choice] = {
    c.name: c
    for c in (
        Choice("normal_convention", "Normal Convention",
               "Green channel up (OPENGL: Blender, Unity) or down (DIRECTX: Unreal)", "OPENGL", CONVENTIONS),
        Choice("normal_depth", "Normal Bit Depth", "Bits per channel of the normal map PNG", 8, (8, 16)),
        Choice("height_precision", "Height Precision", "Float type of the height map EXR", "HALF", ("HALF", "FULL")),
        Choice("map_displacement", "Displacement",
               "How the material uses the height map: BOTH (Displacement and Bump, Cycles: the silhouette moves "
               "too; a smooth-shaded base), BUMP (Bump Only: flat-shaded bases), NONE (the Displacement node is "
               "added but not linked to the output: EEVEE, whose bump adds to the normal map) or DISPLACEMENT "
               "(Displacement Only)", "BOTH", ("BOTH", "BUMP", "NONE", "DISPLACEMENT")),
    )
}


def check_maps(maps: object) -> tuple[str, ...]:
    """The maps asked for, in :data:`MAP_NAMES` order.

    ``maps``: names as an iterable or one comma-separated string (``"height,normal"``).  Refuses
    (:class:`SettingError`) an unknown name, a repeated one or none at all.
    """
    if isinstance(maps, str):
        names = [m.strip() for m in maps.split(",") if m.strip()]
    elif isinstance(maps, Iterable):
        names = list(maps)
    else:
        raise SettingError(f"Maps (maps) must be names out of {', '.join(MAP_NAMES)}, got {maps!r}")
    bad = [m for m in names if not isinstance(m, str) or m.lower() not in MAP_NAMES]
    if bad:
        raise SettingError(f"Unknown map {bad[0]!r} in maps: the maps are {', '.join(MAP_NAMES)}")
    low = [m.lower() for m in names]
    if len(set(low)) != len(low):
        raise SettingError(f"Maps (maps) names a map twice: {names!r}")
    if not low:
        raise SettingError(f"Maps (maps) is empty: name at least one of {', '.join(MAP_NAMES)}")
    return tuple(m for m in MAP_NAMES if m in low)


@dataclass(frozen=True)
class MapSpec:
    """A checked wrinkle-map request; every field is validated on construction.

    Attributes:
        resolution: pixels per side (square maps), an integer in 64..16384.
        maps: which maps, a sub-tuple of :data:`MAP_NAMES` (given as names or ``"height,normal"``).
        uv_map: the mesh's UV map by name; ``None``: the active one (resolved by the Blender layer).
        margin: pixels filled outside every UV island, an integer >= 0.
        normal_convention: ``"OPENGL"`` (green = +bitangent) or ``"DIRECTX"`` (green flipped).
        normal_depth: 8 or 16 bits per channel of the normal PNG.
        height_precision: ``"HALF"`` (float16) or ``"FULL"`` (float32) EXR height.

    Raises :class:`SettingError` naming the setting, the value and what is allowed.
    """

    resolution: int = _SETTINGS["map_resolution"].default
    maps: tuple[str, ...] = MAP_NAMES
    uv_map: str | None = None
    margin: int = _SETTINGS["map_margin"].default
    normal_convention: str = MAP_CHOICES["normal_convention"].default
    normal_depth: int = MAP_CHOICES["normal_depth"].default
    height_precision: str = MAP_CHOICES["height_precision"].default

    def __post_init__(self) -> None:
        put = object.__setattr__
        put(self, "resolution", _SETTINGS["map_resolution"].check(self.resolution))
        put(self, "margin", _SETTINGS["map_margin"].check(self.margin))
        put(self, "maps", check_maps(self.maps))
        if self.uv_map is not None and (not isinstance(self.uv_map, str) or not self.uv_map):
            raise SettingError(f"UV Map (uv_map) must be a UV map's name or None (the active one), got {self.uv_map!r}")
        for name in ("normal_convention", "normal_depth", "height_precision"):
            put(self, name, MAP_CHOICES[name].check(getattr(self, name)))

    def replace(self, **changes: object) -> MapSpec:
        """A copy with ``changes`` (checked again)."""
        fields = {k: getattr(self, k) for k in self.__dataclass_fields__}
        fields.update(changes)
        return MapSpec(**fields)  # type: ignore[arg-type]

    def as_dict(self) -> dict:
        """JSON-ready fields (the sidecar's ``spec``)."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in
                ((k, getattr(self, k)) for k in self.__dataclass_fields__)}
