"""Every user setting of the workflow once: its default, its domain and its validation.

The property groups and operators (``cwf_addon.properties``), the scripting API
(``cwf_addon.api``) and the command line (``cwf_cli.py``) all take their defaults from
:data:`SETTINGS` and refuse a value outside its domain with :func:`check`, which raises a
:class:`SettingError` naming the setting, the value and the allowed range.  Nothing is clamped:
the UI only gets *soft* limits from here (the slider range), never hard ones that Blender would
clamp to in silence.  The domains follow the solver's own rules (a wavelength is a positive
length, an amplitude is >= 0, upsampling levels are ``0..solver.upsample.MAX_LEVELS``) and the
ranges in which an edit means something (a rotation within one turn either way, a frequency scale
that neither flattens the wrinkles to nothing nor puts several periods on one edge).  No bpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..solver.upsample import MAX_LEVELS
from .errors import SettingError

__all__ = ["Setting", "SETTINGS", "check", "default", "domain", "choice_ids", "frame_range", "MAX_FRAME",
           "AMPLITUDE_PER_WAVELENGTH"]

#: Blender's scene frame limits (``MINAFRAME``/``MAXFRAME`` in ``DNA_scene_types.h``)
MAX_FRAME = 1048574

#: The default wrinkle amplitude as a share of the wavelength (Size from Mesh, and the typed
#: defaults below).  The rule: the wrinkles take up as much extra length as a gently gathered
#: garment does.  A sine of amplitude ``A`` and wavelength ``L`` is longer than the flat surface
#: by about ``(pi A / L)**2`` (the first term of its arc length); a share of ``1/20`` makes that
#: 2.5%, within the few percent of compression at which fabric wrinkles instead of stretching
#: (the amplitude of a compressed sheet's wrinkles grows as ``sqrt(strain)``: Cerda & Mahadevan,
#: *Geometry and physics of wrinkling*, PRL 90, 074302, 2003).  The old share, a tenth, gathered
#: 9.9% (bellows-deep folds on a sleeve: issue 24).  Peak to trough the folds are a tenth of the
#: wavelength deep.
AMPLITUDE_PER_WAVELENGTH = 0.05


Value = float | int | bool | str | tuple[str, ...]


@dataclass(frozen=True)
class Setting:
    """One setting: ``lo``/``hi`` bound the domain (``None``: unbounded), ``lo_open`` excludes
    ``lo`` itself; ``soft_lo``/``soft_hi`` are the UI slider range (default: the domain).

    ``kind``: ``float``, ``int`` (with ``choices``: one of the integers they name, e.g. a bit
    depth), ``bool`` (a switch: no range), ``str`` (with ``choices``: one of them, an enum;
    without: any non-empty text, e.g. a folder) or ``tuple`` (a non-empty set of ``choices``,
    given as a sequence of ids, kept in the order of ``choices``).  ``choices``
    are ``(id, label, description)``, Blender's enum items (``cwf_addon.properties`` builds the
    ``EnumProperty`` from them).
    """

    name: str
    label: str
    description: str
    default: Value
    kind: type = float
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    soft_lo: float | None = None
    soft_hi: float | None = None
    unit: str = ""
    choices: tuple[tuple[str, str, str], ...] = ()
    #: a ``str`` setting without choices that may be empty (``""``: "none given", e.g. the active UV map)
    optional: bool = False

    def domain(self) -> str:
        """The allowed range as text, e.g. ``> 0``, ``0..6``, ``-360..360``, ``>= 1``."""
        if self.kind is bool:
            return "True or False"
        if self.kind is str:
            if self.choices:
                return f"one of {', '.join(choice_ids(self))}"
            return "a text (empty: none)" if self.optional else "a non-empty text"
        if self.kind is tuple:
            return f"one or more of {', '.join(choice_ids(self))}"
        if self.choices:  # an int out of a few (a bit depth)
            return f"one of {', '.join(choice_ids(self))}"
        what = "an integer" if self.kind is int else "a finite number"
        if self.lo is not None and self.hi is not None:
            if self.lo_open:
                return f"{what} > {_fmt(self.lo)} and <= {_fmt(self.hi)}"
            return f"{what} in {_fmt(self.lo)}..{_fmt(self.hi)}"
        if self.lo is not None:
            return f"{what} {'>' if self.lo_open else '>='} {_fmt(self.lo)}"
        if self.hi is not None:
            return f"{what} <= {_fmt(self.hi)}"
        return what

    def check(self, value: object) -> Value:
        """``value`` as ``kind`` if it lies in the domain; raise :class:`SettingError` otherwise."""
        if self.kind is bool:
            # a switch: only a real bool (numpy's too), so 'no' or 0.5 is refused, not read as truthy
            if not isinstance(value, (bool, np.bool_)):
                raise SettingError(f"{self.label} ({self.name}) must be {self.domain()}, got {value!r}")
            return bool(value)
        if self.kind is str:
            return _text(self, value)
        if self.kind is tuple:
            return _subset(self, value)
        v = _number(self, value)
        if self.choices and self.kind is int:
            if str(v) not in choice_ids(self):
                raise SettingError(f"{self.label} ({self.name}) must be {self.domain()}, got {value!r}")
            return v
        ok = (
            (self.lo is None or (v > self.lo if self.lo_open else v >= self.lo))
            and (self.hi is None or v <= self.hi)
        )
        if not ok:
            raise SettingError(f"{self.label} ({self.name}) must be {self.domain()}, got {value!r}")
        return v


def _fmt(x: float) -> str:
    return f"{int(x)}" if float(x).is_integer() else f"{x:g}"


def choice_ids(s: Setting) -> tuple[str, ...]:
    """The ids of a choice setting's ``choices``."""
    return tuple(c[0] for c in s.choices)


def _choice(s: Setting, value: object) -> str:
    """``value`` as one of ``s``'s choice ids; case does not matter (``'pc2'`` is ``'PC2'``)."""
    ids = choice_ids(s)
    if isinstance(value, str):
        for i in ids:
            if i.casefold() == value.casefold():
                return i
    raise SettingError(f"{s.label} ({s.name}) must be {s.domain()}, got {value!r}")


def _text(s: Setting, value: object) -> str:
    if s.choices:
        return _choice(s, value)
    if s.optional and value == "":
        return value
    if not isinstance(value, str) or not value.strip():
        raise SettingError(f"{s.label} ({s.name}) must be {s.domain()}, got {value!r}")
    return value


def _subset(s: Setting, value: object) -> tuple[str, ...]:
    if isinstance(value, str) or not isinstance(value, (tuple, list, set, frozenset)) or not value:
        raise SettingError(f"{s.label} ({s.name}) must be {s.domain()}, got {value!r}")
    picked = [_choice(s, v) for v in value]
    if len(set(picked)) != len(picked):  # a repeated name is refused, not merged (nothing is ignored)
        raise SettingError(f"{s.label} ({s.name}) must be {s.domain()}, each once, got {value!r}")
    return tuple(i for i in choice_ids(s) if i in picked)


def _number(s: Setting, value: object) -> float | int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) and not hasattr(value, "__float__"):
        raise SettingError(f"{s.label} ({s.name}) must be {s.domain()}, got {value!r}")
    f = float(value)  # numpy scalars too
    if not math.isfinite(f):
        raise SettingError(f"{s.label} ({s.name}) must be {s.domain()}, got {value!r}")
    if s.kind is int:
        if f != int(f):
            raise SettingError(f"{s.label} ({s.name}) must be {s.domain()}, got {value!r}")
        return int(f)
    return f


_ALL = (
    # generate
    Setting("wavelength", "Wavelength", "Distance between wrinkle crests (scene units)", 0.25,
            lo=0.0, lo_open=True, soft_lo=0.001, soft_hi=10.0, unit="LENGTH"),
    Setting("amplitude", "Amplitude", "Wrinkle height (scene units)", 0.25 * AMPLITUDE_PER_WAVELENGTH, lo=0.0,
            soft_hi=1.0, unit="LENGTH"),
    Setting("auto_size", "Size from Mesh",
            "Wavelength of four of the mesh's edges and an amplitude of a twentieth of it (folds a tenth of the "
            "wavelength deep: fabric gathered by 2.5%), so the wrinkles fit any model's scale; off: the values below",
            False, kind=bool),
    # patch and global edit operations
    Setting("rotate_deg", "Rotate", "Rotate the wrinkle direction about the normal (degrees)", 90.0,
            lo=-360.0, hi=360.0),
    Setting("global_rotate_deg", "Rotate", "Rotate the wrinkle direction everywhere (degrees; no patches)", 0.0,
            lo=-360.0, hi=360.0),
    Setting("freq_scale", "Frequency Scale", "Multiply the wrinkle frequency (1/wavelength)", 1.0,
            lo=0.05, hi=20.0),
    Setting("amp_scale", "Amplitude Scale", "Multiply the wrinkle amplitude", 1.0, lo=0.0, hi=20.0),
    Setting("keep_amp_freq", "Keep Amplitude x Frequency",
            "Divide the amplitude by the frequency scale so a*|omega| stays constant", False, kind=bool),
    Setting("radius", "Radius", "Edge-neighbour rings added to the patch's seed faces", 0, kind=int, lo=0, hi=64),
    Setting("interface", "Interface Width", "Rings of faces around the patch where the edit blends into the surroundings",
            2, kind=int, lo=0, hi=64),
    Setting("edit_frame_offset", "Frame Offset", "New edited keyframes go this many frames after the source", 10,
            kind=int, soft_lo=-500, soft_hi=500),
    # solve
    Setting("guide_frames", "Guide Frames", "Solver frames per keyframe pair (including both ends)", 9,
            kind=int, lo=3, hi=400),
    # bake (the fields of pipeline.bake_request.BakeRequest)
    Setting("mode", "Bake To", "What the bake writes", "PC2", kind=str, choices=(
        ("PC2", "Point Cache (PC2)", "Stream frames to a .pc2 file played by a Mesh Cache modifier (large meshes)"),
        ("SHAPE_KEYS", "Shape Keys", "One shape key per frame, stored in the .blend (small meshes, short clips)"),
        ("MAPS", "Wrinkle Maps", "Animated height and normal maps in the mesh's UV map (image sequences), played "
         "on the mesh itself with its own modifiers: for its material, or a game engine"),
    )),
    Setting("frame", "Frame", "A scene frame", 1, kind=int, lo=-MAX_FRAME, hi=MAX_FRAME),
    Setting("out", "Cache Folder", "Folder of the point cache ('//' = next to the .blend)", "//cwf_cache", kind=str),
    Setting("levels", "Levels", "CWF (Loop) upsampling levels of the baked mesh (x4 faces per level)", 2,
            kind=int, lo=0, hi=MAX_LEVELS),
    Setting("scale", "Wrinkle Scale", "Multiplier of the wrinkle displacement", 1.0, lo=0.0, soft_hi=5.0),
    Setting("workers", "Workers", "Upsampling processes (headless only; 1 inside Blender)", 1, kind=int, lo=1, hi=256),
    # small enough that a lost Dask worker costs little and two workers share the end of the range,
    # large enough that the per-task overhead (~10 ms) stays under 1% of a chunk
    Setting("chunk_frames", "Chunk Frames", "Frames per task of a bake on a Dask cluster", 10, kind=int, lo=1),
    # long enough for workers that are being started (a batch queue, a cloud autoscaler) to join,
    # short enough that a typo'd scheduler or a cluster whose workers all died ends the command
    Setting("worker_wait", "Worker Wait",
            "Seconds a bake or solve on a Dask cluster waits while the cluster has no worker (none started yet, or "
            "all lost) before it stops with an error", 60.0, lo=0.0, lo_open=True, soft_lo=1.0, soft_hi=3600.0),
    Setting("offset_only", "Wrinkle Offset Only",
            "Store only the wrinkle offset on the rest shape (Mesh Cache in Integrate mode), to stack on a "
            "deformation modifier above it instead of the full moving surface", False, kind=bool),
    # wrinkle maps (the MAPS bake: pipeline.maps)
    Setting("maps_out", "Maps Folder", "Folder of the wrinkle maps' image sequences ('//' = next to the .blend)",
            "//cwf_maps", kind=str),
    Setting("map_resolution", "Resolution", "Width and height of every map in pixels (square)", 2048,
            kind=int, lo=64, hi=16384, soft_lo=256, soft_hi=8192),
    Setting("maps", "Maps", "Which maps to bake", ("height", "normal"), kind=tuple, choices=(
        ("height", "Height", "Signed displacement along the surface normal in scene units (OpenEXR, one channel)"),
        ("normal", "Normal", "Tangent-space normal of the wrinkled surface (PNG, MikkTSpace as Blender's)"),
    )),
    Setting("uv_map", "UV Map", "The mesh's UV map the maps are baked in (empty: the active one)", "", kind=str,
            optional=True),
    Setting("map_margin", "Margin", "Pixels filled around every UV island (as Blender's bake margin), so filtering "
            "and mipmaps do not pull the background into the seams", 16, kind=int, lo=0, soft_hi=64),
    Setting("normal_convention", "Normal Convention", "Green channel of the normal map", "OPENGL", kind=str, choices=(
        ("OPENGL", "OpenGL", "Green = +Y (bitangent up): Blender, Unity, Maya"),
        ("DIRECTX", "DirectX", "Green = -Y (bitangent down): Unreal Engine, 3ds Max"),
    )),
    Setting("normal_depth", "Normal Bit Depth", "Bits per channel of the normal map PNG", 8, kind=int, choices=(
        ("8", "8-bit", "8 bits per channel (the usual normal map)"),
        ("16", "16-bit", "16 bits per channel (no banding on very shallow wrinkles; twice the size)"),
    )),
    Setting("height_precision", "Height Precision", "Float type of the height map EXR", "HALF", kind=str, choices=(
        ("HALF", "Half Float", "16-bit float (3 significant digits: plenty for a displacement)"),
        ("FULL", "Full Float", "32-bit float"),
    )),
    Setting("use_maps", "Use Wrinkle Maps", "Wire the maps into the object's material(s) when the bake is done "
            "(Use Wrinkle Maps)", False, kind=bool),
    Setting("map_displacement", "Displacement",
            "How the material uses the height map: BOTH (Displacement and Bump, Cycles: the silhouette moves too; a "
            "smooth-shaded base), BUMP (Bump Only: flat-shaded bases), NONE (the Displacement node is added but not "
            "linked to the output: EEVEE, whose bump adds to the normal map) or DISPLACEMENT (Displacement Only)",
            "BOTH", kind=str, choices=(
                ("BOTH", "Displacement and Bump", "Cycles: true displacement with bump (smooth-shaded meshes)"),
                ("BUMP", "Bump Only", "Bump mapping only (flat-shaded meshes)"),
                ("NONE", "None", "The Displacement node is added but not linked (EEVEE)"),
                ("DISPLACEMENT", "Displacement Only", "True displacement only"),
            )),
    Setting("hide_source", "Hide Source", "Hide the coarse object while the baked object exists", True, kind=bool),
    Setting("allow_provisional", "Bake Provisional",
            "Bake a provisional solve (the best result so far of a solve still refining or stopped before it "
            "finished) instead of refusing it", False, kind=bool),
    # render
    Setting("samples", "Samples", "Cycles samples per pixel", 16, kind=int, lo=1, soft_hi=4096),
    Setting("render_every", "Render Every", "Render every Nth frame", 1, kind=int, lo=1),
    Setting("resolution", "Resolution", "Width or height of a rendered image (pixels; Blender's range)", 1920,
            kind=int, lo=4, hi=65536),
    # preview
    Setting("preview_scale", "Wrinkle Scale", "Displacement scale of the preview", 1.0, lo=0.0, soft_hi=5.0),
    # preview budget (add-on preference; pipeline.preview_budget picks the level)
    Setting("preview_vertices", "Preview Vertices",
            "Vertex budget of the viewport preview: it is upsampled by the most levels whose mesh has at most this "
            "many vertices (the coarse mesh itself when even that has more). More vertices show finer wrinkles but "
            "make every frame change slower", 50_000, kind=int, lo=0, soft_lo=1_000, soft_hi=1_000_000),
    # wrinkles from the compression of a deforming mesh (solver.compression) and parallel pairs
    Setting("compression_threshold", "Compression Threshold",
            "Faces compressed by less than this share of their rest length get no wrinkles", 0.02,
            lo=0.0, hi=0.95, soft_hi=0.3),
    Setting("compression_gain", "Compression Gain",
            "Amplitude ramp: the full amplitude from the threshold plus 1/gain compression on (10: 10% more)", 10.0,
            lo=0.0, lo_open=True, soft_lo=0.5, soft_hi=100.0),
    Setting("compression_smoothing", "Smoothing",
            "Smoothing length of the compression direction, in wavelengths", 0.05,
            lo=0.0, lo_open=True, hi=20.0, soft_lo=0.01, soft_hi=2.0),
    Setting("keyframe_every", "Every", "Frames between the keyframes generated from the deformation", 10,
            kind=int, lo=1, soft_hi=100),
    Setting("solve_workers", "Solve Processes",
            "Keyframe pairs solved at once, one worker process each (0: one per CPU core)", 0, kind=int, lo=0, hi=256),
)

SETTINGS: dict[str, Setting] = {s.name: s for s in _ALL}


def check(name: str, value: object) -> Value:
    """Validate ``value`` for setting ``name`` (see :data:`SETTINGS`); returns it as its kind."""
    return SETTINGS[name].check(value)


def frame_range(value: object, name: str = "frames") -> tuple[int, int]:
    """``value`` as ``(first, last)`` integer scene frames (each in the ``frame`` setting's domain,
    ``first <= last``); a :class:`SettingError` naming ``name`` otherwise (non-integers refused)."""
    what = f"{name} must be (first, last) scene frames, each {domain('frame')}"
    try:
        first, last = value  # type: ignore[misc]
    except (TypeError, ValueError):
        raise SettingError(f"{what}, got {value!r}") from None
    try:
        first, last = check("frame", first), check("frame", last)
    except SettingError:
        raise SettingError(f"{what}, got {tuple(value)!r}") from None  # type: ignore[arg-type]
    if last < first:
        raise SettingError(f"{name} must be (first, last) with first <= last, got {(first, last)}")
    return int(first), int(last)


def default(name: str) -> Value:
    return SETTINGS[name].default


def domain(name: str) -> str:
    return SETTINGS[name].domain()
