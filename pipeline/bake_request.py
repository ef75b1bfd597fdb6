"""One bake's settings as one frozen, checked object: what every bake path passes along.

The scripting API (``cwf_addon.api.bake``/``plan_bake``, whose keywords are this object's
fields), the operators (from their properties), the command lines (``cwf_cli.py``,
``bake-prepare``), the bake step (``cwf_addon.bake_scene``), the farm and Dask bakes
(``cwf_addon.farm``, ``pipeline.chunks``: the request is in the job's ``job.json``) and the UI's
bake process (``pipeline.bake_process``) all take a :class:`BakeRequest` instead of loose
keywords.  It is built and checked once, when it is made: every field's default and domain come
from ``pipeline.settings`` (a field names its setting), and a value outside the domain raises
:class:`~.errors.BakeSettingError` naming the field, the value and what is allowed.  Nothing is
clamped, truncated or ignored: ``frames=(1.5, 10)`` is refused, and a field the mode does not use
(``out`` of a shape-key bake) is refused unless it is left at its default (or empty).

Adding a bake mode (as ``MAPS`` was) takes three steps, all in ``pipeline``:

1. its choice in the ``mode`` setting of ``pipeline/settings.py`` (``(id, label, tooltip)``);
2. a :class:`~.settings.Setting` for each of its own settings there (``kind=str`` with
   ``choices`` for an enum, ``kind=tuple`` for a set of choices, ``int``, ``float``, ``bool``);
3. one field here per setting: ``resolution: int = _setting("map_resolution", modes=("MAPS",))``.

The checks, the defaults, the API keywords, ``job.json`` and the messages follow from the field.
No bpy.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable, Mapping
from dataclasses import Field, dataclass, field, fields, replace
from typing import Any

from . import settings
from .errors import BakeSettingError, SettingError

__all__ = ["BakeRequest", "MODES", "build", "field_names", "setting_of"]

#: the bake modes (the ``mode`` setting's choices)
MODES: tuple[str, ...] = settings.choice_ids(settings.SETTINGS["mode"])

Check = Callable[[str, str, Any], Any]


_THE_SETTINGS = object()  # a field's default is its setting's


def _setting(name: str, *, modes: tuple[str, ...] | None = None, check: Check | None = None,
             per_mode: Mapping[str, str] | None = None, default: Any = _THE_SETTINGS) -> Any:
    """A request field for setting ``name``: its default from ``pipeline.settings``; ``modes``:
    the modes that use it (None: every mode); ``check(field, setting, value)``: a check of its own
    (default: the setting's); ``per_mode``: ``{mode: setting}`` where a mode has a setting (and a
    default) of its own for the field (the MAPS bake's folder); ``default``: the field's default
    when it is not the setting's (None: left out, the mode's setting's default then)."""
    s = settings.SETTINGS[name]
    value = s.default if default is _THE_SETTINGS else default
    return field(default=value, metadata={"setting": name, "modes": modes, "check": check, "per_mode": per_mode or {}})


def _by_setting(name: str, setting: str, value: Any) -> Any:
    try:
        return settings.check(setting, value)
    except SettingError as exc:  # named by the field (the API keyword), e.g. "Resolution (resolution)"
        raise BakeSettingError(str(exc).replace(f"({setting})", f"({name})", 1)) from None


def _mode(name: str, setting: str, value: Any) -> str:
    try:
        return settings.check(setting, value)
    except SettingError as exc:
        raise BakeSettingError(f"Unknown bake mode {value!r}: {exc}") from None


def _path(name: str, setting: str, value: Any) -> str:
    return _by_setting(name, setting, os.fspath(value) if isinstance(value, os.PathLike) else value)


def _maps(name: str, setting: str, value: Any) -> tuple[str, ...]:
    """Map names as a sequence or one comma-separated text (``"height,normal"``)."""
    from .maps.spec import check_maps  # only a MAPS request gets here

    try:
        return check_maps(value)
    except SettingError as exc:
        raise BakeSettingError(str(exc)) from None


def _uv_map(name: str, setting: str, value: Any) -> str | None:
    """A UV map's name, or None (or empty) for the mesh's active UV map."""
    from .maps.spec import check_uv_map

    try:
        return check_uv_map(value)
    except SettingError as exc:
        raise BakeSettingError(str(exc)) from None


def _frames(name: str, setting: str, value: Any) -> tuple[int, int] | None:
    """``None`` (the keyframe range) or ``(first, last)`` integer scene frames, ``first <= last``."""
    if value is None:
        return None
    try:
        return settings.frame_range(value, name)
    except SettingError as exc:
        raise BakeSettingError(str(exc)) from None


def _shown(value: Any) -> str:
    try:
        return repr(tuple(value))
    except TypeError:
        return repr(value)


@dataclass(frozen=True)
class BakeRequest:
    """What to bake and how (every field checked when the request is made; see the module doc).

    ``mode``: ``'PC2'`` (a point cache played by a Mesh Cache modifier), ``'SHAPE_KEYS'`` (one
    shape key per frame in the .blend) or ``'MAPS'`` (animated height and normal maps in the
    mesh's UV map, played on the mesh itself); ``levels``: CWF upsampling levels of the baked
    mesh; ``frames``: ``(first, last)`` scene frames, or None for the first to the last keyframe;
    ``out``: the PC2 or maps folder (``//`` = next to the .blend; left out: ``//cwf_cache`` for
    PC2, ``//cwf_maps`` for maps); ``scale``: wrinkle displacement multiplier; ``workers``:
    upsampling processes (headless only); ``offset_only``: the cache holds only the wrinkle offset
    on the rest shape (Mesh Cache in Integrate mode); ``chunk_frames``: frames per task of a Dask
    bake; ``allow_provisional``: bake a provisional solve instead of refusing it;
    ``hide_source``: hide the coarse object while the bake exists (not for maps: they are on it).

    The maps (mode ``MAPS``, :meth:`map_spec`): ``resolution`` (pixels per side), ``maps`` (which:
    ``height``, ``normal``; a sequence or ``"height,normal"``), ``uv_map`` (a UV map's name; None:
    the active one), ``margin`` (pixels), ``normal_convention`` (``OPENGL``/``DIRECTX``),
    ``normal_depth`` (8/16), ``height_precision`` (``HALF``/``FULL``), ``use_maps`` (wire them
    into the materials when the bake is done).
    """

    mode: str = _setting("mode", check=_mode)  # first: the other fields' checks depend on it
    levels: int = _setting("levels")
    frames: tuple[int, int] | None = _setting("frame", check=_frames, default=None)
    out: str = _setting("out", modes=("PC2", "MAPS"), check=_path, per_mode={"MAPS": "maps_out"}, default=None)
    scale: float = _setting("scale")
    workers: int = _setting("workers")
    offset_only: bool = _setting("offset_only", modes=("PC2", "SHAPE_KEYS"))
    chunk_frames: int = _setting("chunk_frames", modes=("PC2", "MAPS"))
    allow_provisional: bool = _setting("allow_provisional")
    hide_source: bool = _setting("hide_source", modes=("PC2", "SHAPE_KEYS"))
    # the wrinkle maps (pipeline.maps): see map_spec()
    resolution: int = _setting("map_resolution", modes=("MAPS",))
    maps: tuple[str, ...] = _setting("maps", modes=("MAPS",), check=_maps)
    uv_map: str | None = _setting("uv_map", modes=("MAPS",), check=_uv_map, default=None)
    margin: int = _setting("map_margin", modes=("MAPS",))
    normal_convention: str = _setting("normal_convention", modes=("MAPS",))
    normal_depth: int = _setting("normal_depth", modes=("MAPS",))
    height_precision: str = _setting("height_precision", modes=("MAPS",))
    use_maps: bool = _setting("use_maps", modes=("MAPS",))

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, _checked(f, getattr(self, f.name), self.mode))

    # --- serialisation (job.json) ---------------------------------------------------------------
    def to_json(self) -> dict[str, Any]:
        """The fields as JSON values (tuples as lists), for ``job.json``."""
        return {f.name: list(v) if isinstance(v := getattr(self, f.name), tuple) else v for f in fields(self)}

    @classmethod
    def from_json(cls, data: Any, where: str = "the bake request") -> BakeRequest:
        """The request stored by :meth:`to_json`, every field checked again; a missing, unknown or
        malformed field raises :class:`BakeSettingError` naming it (and ``where``)."""
        if not isinstance(data, Mapping):
            raise BakeSettingError(f"{where}: the bake request must be a JSON object of its fields, got {data!r}")
        names = field_names()
        unknown = [k for k in data if k not in names]
        missing = [n for n in names if n not in data]
        if unknown or missing:
            parts = [f"unknown field(s) {', '.join(map(repr, unknown))}"] if unknown else []
            parts += [f"field(s) {', '.join(map(repr, missing))} missing"] if missing else []
            raise BakeSettingError(f"{where}: the bake request has {' and '.join(parts)} (its fields: {', '.join(names)})")
        try:
            return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})
        except BakeSettingError as exc:
            raise BakeSettingError(f"{where}: {exc}") from None

    def canonical(self) -> str:
        """The request as one canonical JSON text (sorted keys, no spaces): equal requests, equal text."""
        return json.dumps(self.to_json(), sort_keys=True, separators=(",", ":"))

    def digest(self) -> str:
        """SHA-256 (hex) of :meth:`canonical`."""
        return hashlib.sha256(self.canonical().encode()).hexdigest()

    def differences(self, other: BakeRequest) -> list[str]:
        """The names of the fields whose values differ from ``other``'s."""
        return [f.name for f in fields(self) if getattr(self, f.name) != getattr(other, f.name)]

    # --- derived requests -------------------------------------------------------------------------
    def with_frames(self, first: int, last: int) -> BakeRequest:
        """This request for scene frames ``first..last`` (checked as any request)."""
        return replace(self, frames=(first, last))

    def uses(self, name: str) -> bool:
        """True when field ``name`` matters for this request's mode."""
        modes = _field(name).metadata["modes"]
        return modes is None or self.mode in modes

    def map_spec(self) -> Any:
        """The :class:`~.maps.spec.MapSpec` of a MAPS bake (its map fields, already checked)."""
        from .maps.spec import MapSpec

        if self.mode != "MAPS":
            raise BakeSettingError(f"a {self.mode} bake has no wrinkle maps")
        return MapSpec(resolution=self.resolution, maps=self.maps, uv_map=self.uv_map, margin=self.margin,
                       normal_convention=self.normal_convention, normal_depth=self.normal_depth,
                       height_precision=self.height_precision)


def _default(f: Field, mode: str) -> Any:
    """The default of field ``f`` in a bake of ``mode`` (a field with ``per_mode`` settings and no
    default of its own takes the mode's setting's: ``out`` is ``//cwf_maps`` for MAPS)."""
    per_mode = f.metadata["per_mode"]
    if f.default is None and per_mode:
        return settings.default(per_mode.get(mode, f.metadata["setting"]))
    return f.default


def _checked(f: Field, value: Any, mode: str) -> Any:
    """``value`` of field ``f`` checked for a bake of ``mode``; a field the mode does not use must be
    left at its default (or empty, as a UI without the setting passes it) and is stored as that."""
    modes = f.metadata["modes"]
    setting = f.metadata["per_mode"].get(mode, f.metadata["setting"])
    if modes is not None and mode not in modes:
        defaults = [f.default, _default(f, mode), *(_default(f, m) for m in modes)]
        if value is None or (isinstance(value, str) and not value) or any(_same(value, d) for d in defaults):
            return _default(f, mode)
        label = settings.SETTINGS[setting].label
        raise BakeSettingError(
            f"{label} ({f.name}) is used by {', '.join(modes)} bakes only, not by a {mode} bake: leave it out, got {value!r}"
        )
    if value is None and f.default is None and f.metadata["per_mode"]:
        value = _default(f, mode)
    return (f.metadata["check"] or _by_setting)(f.name, setting, value)


def _same(value: Any, default: Any) -> bool:
    try:
        return bool(value == default) and isinstance(value, bool) == isinstance(default, bool)
    except (TypeError, ValueError):  # e.g. an array
        return False


def _field(name: str) -> Field:
    for f in fields(BakeRequest):
        if f.name == name:
            return f
    raise BakeSettingError(f"unknown bake setting {name!r} (the settings: {', '.join(field_names())})")


def field_names(mode: str | None = None) -> tuple[str, ...]:
    """The request's field names (those ``mode`` uses, if given), in order."""
    return tuple(f.name for f in fields(BakeRequest)
                 if mode is None or f.metadata["modes"] is None or mode in f.metadata["modes"])


def setting_of(name: str) -> settings.Setting:
    """The ``pipeline.settings`` entry behind request field ``name`` (label, tooltip, domain)."""
    return settings.SETTINGS[_field(name).metadata["setting"]]


def build(**values: Any) -> BakeRequest:
    """``BakeRequest(**values)``, an unknown keyword refused as a :class:`BakeSettingError` naming it
    (a mistyped ``levles=3`` is never ignored)."""
    unknown = [k for k in values if k not in field_names()]
    if unknown:
        raise BakeSettingError(
            f"unknown bake setting(s) {', '.join(map(repr, unknown))} (the settings: {', '.join(field_names())})"
        )
    return BakeRequest(**values)
