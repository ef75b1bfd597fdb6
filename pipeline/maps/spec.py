"""What a wrinkle-map bake is asked for (:class:`MapSpec`), checked by its settings in ``pipeline.settings``.

Every field's default and domain is a :class:`pipeline.settings.Setting` (``map_resolution``,
``maps``, ``uv_map``, ``map_margin``, ``normal_convention``, ``normal_depth``,
``height_precision``): the bake request (``pipeline.bake_request``, mode ``MAPS``), the panels
and the command line use the same entries; :meth:`BakeRequest.map_spec
<pipeline.bake_request.BakeRequest.map_spec>` makes the spec of a MAPS bake.  No bpy.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from ..errors import SettingError
from ..settings import SETTINGS, check, choice_ids, default

__all__ = ["MAP_NAMES", "CONVENTIONS", "MapSpec", "check_maps", "check_uv_map"]

#: the maps a bake can write, in the order they are written
MAP_NAMES: tuple[str, ...] = choice_ids(SETTINGS["maps"])
#: normal-map conventions: OPENGL (Y+: Blender, Unity, Maya) or DIRECTX (Y-: Unreal, 3ds Max)
CONVENTIONS: tuple[str, ...] = choice_ids(SETTINGS["normal_convention"])

MIN_RESOLUTION = int(SETTINGS["map_resolution"].lo)
MAX_RESOLUTION = int(SETTINGS["map_resolution"].hi)


def check_maps(maps: object) -> tuple[str, ...]:
    """The maps asked for, in :data:`MAP_NAMES` order (the ``maps`` setting).

    ``maps``: names as a sequence or one comma-separated string (``"height,normal"``, the
    command line's form).  Refuses (:class:`SettingError`) an unknown, empty or repeated name, or none
    at all.
    """
    if isinstance(maps, str):  # an empty name ('normal,') is kept, to be refused: nothing is ignored
        maps = [m.strip() for m in maps.split(",")]
    elif isinstance(maps, Iterable) and not isinstance(maps, (tuple, list, set, frozenset)):
        maps = list(maps)
    return check("maps", maps)


def check_uv_map(uv_map: object) -> str | None:
    """A UV map's name, or None (also for ``""``: the panel's empty field) for the active one."""
    if uv_map is None or uv_map == "":
        return None
    try:
        return check("uv_map", uv_map)
    except SettingError:
        raise SettingError(f"UV Map (uv_map) must be a UV map's name or None (the active one), got {uv_map!r}") from None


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

    resolution: int = default("map_resolution")
    maps: tuple[str, ...] = default("maps")
    uv_map: str | None = None
    margin: int = default("map_margin")
    normal_convention: str = default("normal_convention")
    normal_depth: int = default("normal_depth")
    height_precision: str = default("height_precision")

    def __post_init__(self) -> None:
        put = object.__setattr__
        put(self, "resolution", check("map_resolution", self.resolution))
        put(self, "margin", check("map_margin", self.margin))
        put(self, "maps", check_maps(self.maps))
        put(self, "uv_map", check_uv_map(self.uv_map))
        for name in ("normal_convention", "normal_depth", "height_precision"):
            put(self, name, check(name, getattr(self, name)))

    def replace(self, **changes: object) -> MapSpec:
        """A copy with ``changes`` (checked again)."""
        fields = {k: getattr(self, k) for k in self.__dataclass_fields__}
        fields.update(changes)
        return MapSpec(**fields)  # type: ignore[arg-type]

    def as_dict(self) -> dict:
        """JSON-ready fields (the sidecar's ``spec``)."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in
                ((k, getattr(self, k)) for k in self.__dataclass_fields__)}
