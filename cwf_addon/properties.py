"""Property groups of the CWF workflow.

``Object.cwf`` (:class:`CWF_PG_object`) holds the keyframe list, each keyframe's patches and
edit settings (an edit belongs to the keyframe it is made from), and the solve and preview
settings; ``Object.cwf_bake`` (:class:`CWF_PG_bake`) the bake settings
and the record of a bake (on the source and on the result).  The heavy arrays live as mesh attributes (see ``state``);
these groups only hold names, frames and settings, so everything is saved with the .blend and
restored by undo.  ``WindowManager.cwf_job`` (:class:`CWF_PG_job`) is the progress of a
running solve or bake: window-manager data is never saved in the .blend.
"""

from __future__ import annotations

import bpy
from bpy.props import (
    BoolProperty,
    BoolVectorProperty,
    CollectionProperty,
    EnumProperty,
    FloatProperty,
    FloatVectorProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

from ..pipeline.settings import SETTINGS
from . import events

# The choices of Generate's direction, shared by the property group and the operator (one tooltip
# each); the bake's modes are the ``mode`` setting's choices.
DIRECTION_ITEMS = [
    ("AXIS", "World Axis", "Wave vector along a world axis (crests across it)"),
    ("VIEW", "View", "Wave vector along the view's horizontal (crests vertical on screen)"),
    ("CURVATURE", "Principal Curvature", "Wave vector along the maximal principal curvature direction"),
    ("PICKED", "Picked Directions", "Smooth field through the selected edges' directions"),
    ("COMPRESSION", "Compression",
     "Wave vector along the direction in which the deforming mesh is most compressed at this frame (crests across it)"),
]
# Compression's rest shape (what the deformation is measured from)
REST_ITEMS = [
    ("MESH", "Mesh", "The mesh before modifiers (the cloth's rest shape)"),
    ("FRAME", "Frame", "The evaluated shape at the rest frame"),
    ("OBJECT", "Object", "Another mesh object with the same vertices and faces in the same order (e.g. the pattern)"),
]


def setting_property(name: str, **overrides):
    """The bpy property of setting ``name`` (``pipeline.settings``): its label, tooltip and default,
    and its domain as *soft* limits only, so a typed or scripted value outside the domain reaches
    the validation (and is refused with a message) instead of being clamped by Blender.

    The property groups and the operators both build their properties here: one definition, one
    default."""
    s = SETTINGS[name]
    kw: dict = {"name": s.label, "description": s.description, "default": s.default}
    kw.update({k: overrides.pop(k) for k in ("default",) if k in overrides})  # e.g. a panel's own default
    if s.kind is bool:  # a switch: no range
        return BoolProperty(**kw, **overrides)
    if s.kind is str and s.choices:  # an enum: Blender offers only the choices
        return EnumProperty(**kw, items=list(s.choices), **overrides)
    if s.kind is tuple:  # a set of choices: an enum of flags (a set of their ids)
        return EnumProperty(**{**kw, "default": set(s.default)}, items=list(s.choices), options={"ENUM_FLAG"},
                            **overrides)
    if s.kind is int and s.choices:  # an integer out of a few (a bit depth): an enum of their texts
        return EnumProperty(**{**kw, "default": str(s.default)}, items=list(s.choices), **overrides)
    if s.kind is str:
        return StringProperty(**kw, **overrides)
    if s.kind not in (int, float):
        raise TypeError(f"setting {name!r} of kind {s.kind.__name__} has no Blender property here yet")
    soft_lo = s.soft_lo if s.soft_lo is not None else s.lo
    soft_hi = s.soft_hi if s.soft_hi is not None else s.hi
    if soft_lo is not None:
        kw["soft_min"] = s.kind(soft_lo)
    if soft_hi is not None:
        kw["soft_max"] = s.kind(soft_hi)
    if s.unit == "LENGTH":
        kw.update(subtype="DISTANCE", unit="LENGTH")
    kw.update(overrides)
    return (IntProperty if s.kind is int else FloatProperty)(**kw)


PREVIEW_COLOR_ITEMS = [
    ("cwf_amplitude", "Amplitude", "Colour by wrinkle amplitude |z|"),
    ("cwf_phase", "Phase", "Colour by wrinkle phase arg z (hue wheel)"),
    ("cwf_singularities", "Singularities", "Red on faces around which the phase winds"),
]


def auto_size_property(default: bool) -> BoolProperty:
    """Generate's "Size from Mesh": on in the panel (fits any model's scale), off for a script
    calling the operator with its own wavelength (the panel's value is copied in by ``invoke``)."""
    return setting_property("auto_size", default=default)


def copy_remembered(op: bpy.types.Operator, context: bpy.types.Context, names: dict[str, str]) -> None:
    """An operator's ``invoke``: the Generate panel's remembered settings (``Scene.cwf_generate``)
    for the properties the caller did not set (``names``: the operator's property -> the panel's)."""
    group = getattr(context.scene, "cwf_generate", None)
    for name, panel in names.items() if group is not None else ():
        if not op.properties.is_property_set(name):
            setattr(op, name, getattr(group, panel))


def _refresh_generate_hints(self, context: bpy.types.Context) -> None:
    """The panel's direction changed: recompute the active mesh's Generate hints here, not in
    ``draw()`` (an operator's copy of the setting has no hints: ``id_data`` is no Scene)."""
    if isinstance(self.id_data, bpy.types.Scene):
        from . import status

        status.refresh_hints(self.id_data)


class CompressionSettings:
    """The Compression direction's settings: Generate's (below) and Keyframes from Cloth's."""

    rest: EnumProperty(  # type: ignore[valid-type]
        name="Rest", description="The shape the compression is measured from", items=REST_ITEMS, default="MESH"
    )
    rest_frame: IntProperty(name="Rest Frame", description="Scene frame of the rest shape (Rest: Frame)", default=1)  # type: ignore[valid-type]
    rest_object: StringProperty(  # type: ignore[valid-type]
        name="Rest Object", description="Mesh object whose shape is the rest (Rest: Object); same vertices and faces"
    )
    compression_threshold: setting_property("compression_threshold", subtype="FACTOR")  # type: ignore[valid-type]
    compression_gain: setting_property("compression_gain")  # type: ignore[valid-type]
    compression_smoothing: setting_property("compression_smoothing")  # type: ignore[valid-type]


class GenerateSettings(CompressionSettings):
    """Generate's settings: ``CWF_PG_generate`` (the panel's remembered values) and
    ``CWF_OT_generate`` both inherit these definitions (Blender reads annotations of mixins)."""

    direction: EnumProperty(  # type: ignore[valid-type]
        name="Direction", items=DIRECTION_ITEMS, default="AXIS", update=_refresh_generate_hints
    )
    axis: FloatVectorProperty(  # type: ignore[valid-type]
        name="Axis", size=3, default=(0.0, 0.0, 1.0), subtype="XYZ", update=_refresh_generate_hints
    )
    wavelength: setting_property("wavelength")  # type: ignore[valid-type]
    amplitude: setting_property("amplitude")  # type: ignore[valid-type]
    mask_group: StringProperty(  # type: ignore[valid-type]
        name="Mask", description="Optional vertex group: its weights scale the amplitude"
    )


def _jump_to_keyframe(self: CWF_PG_object, context: bpy.types.Context) -> None:
    """Selecting a keyframe in the list moves the playhead to its frame (as Blender's markers do)."""
    if not self.jump_on_select:
        return
    if 0 <= self.active_keyframe < len(self.keyframes) and context.scene is not None:
        context.scene.frame_set(self.keyframes[self.active_keyframe].frame)


def _keyframes_changed(self: bpy.types.PropertyGroup, context: bpy.types.Context) -> None:
    """A keyframe moved in the list: the solve may be out of date now."""
    from . import state

    if isinstance(self.id_data, bpy.types.Object):
        state.refresh_flags(self.id_data)


def _refresh_preview(self: bpy.types.PropertyGroup, context: bpy.types.Context) -> None:
    """Live preview: re-show the preview after a setting changed (never raises into the UI)."""
    obj = self.id_data if isinstance(self.id_data, bpy.types.Object) else None
    if obj is not None:
        events.emit(events.PREVIEW_SETTING_CHANGED, obj, context.scene)


def _degrees_proxy(attr: str, name: str, description: str) -> FloatProperty:
    """An angle shown in the UI's rotation unit (degrees by default, with the unit sign) over the
    float ``attr`` stored in degrees (what the solver's edit takes)."""
    import math

    def get(self) -> float:
        return math.radians(getattr(self, attr))

    def set_(self, value: float) -> None:
        setattr(self, attr, math.degrees(value))  # the stored property's update callback runs

    return FloatProperty(
        name=name, description=description, subtype="ANGLE", unit="ROTATION", get=get, set=set_,
        min=-2 * math.pi, max=2 * math.pi, step=500,
    )


class PatchSettings:
    """A patch's operation: ``CWF_PG_patch`` and the patch operators share these definitions
    (the update re-shows the live preview; it does nothing on an operator)."""

    rotate_deg: setting_property("rotate_deg", update=_refresh_preview)  # type: ignore[valid-type]
    freq_scale: setting_property("freq_scale", update=_refresh_preview)  # type: ignore[valid-type]
    amp_scale: setting_property("amp_scale", update=_refresh_preview)  # type: ignore[valid-type]
    radius: setting_property("radius", update=_refresh_preview)  # type: ignore[valid-type]
    interface: setting_property("interface", update=_refresh_preview)  # type: ignore[valid-type]


class CWF_PG_patch(PatchSettings, bpy.types.PropertyGroup):
    """One edited region of a keyframe, with its own edit operation.

    ``source == 'VERTEX_GROUP'``: the patch is the vertex group's support, its weights are
    the falloff.  ``source == 'FACES'``: the seed faces (stored in the hidden FACE attribute
    ``face_attribute``) grown by ``radius`` edge-rings, plus ``interface`` rings of blending.
    """

    source: EnumProperty(  # type: ignore[valid-type]
        name="Source",
        items=[
            ("VERTEX_GROUP", "Vertex Group", "Weights painted in Weight Paint mode; weights are the falloff"),
            ("FACES", "Selected Faces", "Faces selected in Edit Mode, grown by a radius"),
        ],
        default="FACES",
    )
    vertex_group: StringProperty(name="Vertex Group", description="Vertex group whose weights define the patch")  # type: ignore[valid-type]
    face_attribute: StringProperty(name="Face Attribute", description="Hidden FACE attribute with the seed faces")  # type: ignore[valid-type]
    n_seed_faces: IntProperty(name="Seed Faces", min=0)  # type: ignore[valid-type]
    # the patch's Rotate as an angle in the UI's rotation unit (the mixin's rotate_deg stores it)
    rotate: _degrees_proxy("rotate_deg", "Rotate", "Turn the wrinkles about the surface normal in this patch")  # type: ignore[valid-type]
    keep_amp_freq: setting_property("keep_amp_freq", update=_refresh_preview)  # type: ignore[valid-type]


class CWF_PG_generated(bpy.types.PropertyGroup):
    """How a generated keyframe was made (``CWF_PG_keyframe.generated``), so it can be made again:
    saved with the .blend, restored by undo.  ``direction`` empty: not recorded (an edited or
    copied keyframe, or one from before this record existed)."""

    direction: StringProperty(name="Direction", description="Generate's direction (AXIS, VIEW, ..., COMPRESSION)")  # type: ignore[valid-type]
    frame: IntProperty(name="Frame", description="Scene frame the keyframe was generated on")  # type: ignore[valid-type]
    wavelength: FloatProperty(name="Wavelength", description="Wavelength used (scene units)")  # type: ignore[valid-type]
    amplitude: FloatProperty(name="Amplitude", description="Amplitude used (scene units)")  # type: ignore[valid-type]
    auto_size: BoolProperty(name="Size from Mesh", description="The wavelength and amplitude came from the mesh")  # type: ignore[valid-type]
    axis: FloatVectorProperty(name="Axis", size=3, description="The world axis (AXIS, VIEW)")  # type: ignore[valid-type]
    rest: StringProperty(name="Rest", description="Compression: MESH, FRAME or OBJECT")  # type: ignore[valid-type]
    rest_frame: IntProperty(name="Rest Frame")  # type: ignore[valid-type]
    rest_object: StringProperty(name="Rest Object")  # type: ignore[valid-type]
    threshold: FloatProperty(name="Compression Threshold")  # type: ignore[valid-type]
    gain: FloatProperty(name="Compression Gain")  # type: ignore[valid-type]
    smoothing: FloatProperty(name="Smoothing")  # type: ignore[valid-type]
    max_compression: FloatProperty(name="Largest Compression", description="The most compressed face's compression")  # type: ignore[valid-type]
    # a frame of a Keyframes from Cloth run where nothing was compressed: no wrinkles (amplitude 0),
    # with the direction of the keyframe at ``direction_frame``, so the wrinkles fade in or out
    empty: BoolProperty(name="No Compression", description="Nothing was compressed on this frame: amplitude 0")  # type: ignore[valid-type]
    direction_frame: IntProperty(name="Direction From", description="Frame whose wave direction an empty keyframe has")  # type: ignore[valid-type]


class CWF_PG_keyframe(bpy.types.PropertyGroup):
    """A CWF keyframe: (omega, a, z) in mesh attributes ``cwf_k<uid>_*`` at a timeline frame."""

    name: StringProperty(name="Name", default="Keyframe")  # type: ignore[valid-type]
    uid: IntProperty(name="Id", description="Stable id used in attribute names", min=0)  # type: ignore[valid-type]
    frame: IntProperty(  # type: ignore[valid-type]
        name="Frame", description="Timeline frame of this keyframe", default=1, update=_keyframes_changed
    )
    source_uid: IntProperty(  # type: ignore[valid-type]
        name="Edited From", description="Id of the keyframe this one was edited from (-1: generated)", default=-1
    )
    is_global: BoolProperty(name="Global Edit", default=True)  # type: ignore[valid-type]
    generated: PointerProperty(type=CWF_PG_generated)  # type: ignore[valid-type]
    patches: CollectionProperty(type=CWF_PG_patch)  # type: ignore[valid-type]
    active_patch: IntProperty(name="Active Patch", default=0)  # type: ignore[valid-type]
    # the global edit to make from this keyframe (used when it has no patches); a new keyframe
    # starts with no edit
    edit_rotate_deg: setting_property("global_rotate_deg", update=_refresh_preview)  # type: ignore[valid-type]
    edit_rotate: _degrees_proxy("edit_rotate_deg", "Rotate", "Turn the wrinkles about the surface normal everywhere")  # type: ignore[valid-type]
    edit_freq_scale: setting_property("freq_scale", update=_refresh_preview)  # type: ignore[valid-type]
    edit_amp_scale: setting_property("amp_scale", update=_refresh_preview)  # type: ignore[valid-type]
    edit_keep_amp_freq: BoolProperty(  # type: ignore[valid-type]
        name="Keep Amplitude x Frequency",
        description="Divide the amplitude by the frequency scale so a*|omega| stays constant",
        default=False, update=_refresh_preview,
    )

    def has_pending_edit(self) -> bool:
        """True when making an edited keyframe from this one would change something."""
        if len(self.patches):
            return True
        return self.edit_rotate_deg != 0.0 or self.edit_freq_scale != 1.0 or self.edit_amp_scale != 1.0


class CWF_PG_object(bpy.types.PropertyGroup):
    """Per-object CWF state (``bpy.types.Object.cwf``)."""

    keyframes: CollectionProperty(type=CWF_PG_keyframe)  # type: ignore[valid-type]
    active_keyframe: IntProperty(name="Active Keyframe", default=0, update=_jump_to_keyframe)  # type: ignore[valid-type]
    jump_on_select: BoolProperty(  # type: ignore[valid-type]
        name="Jump to Frame", description="Selecting a keyframe moves the playhead to its frame", default=True
    )
    next_uid: IntProperty(name="Next Id", default=0, min=0)  # type: ignore[valid-type]
    fingerprint: StringProperty(name="Topology", description="Topology fingerprint of the stored CWF data")  # type: ignore[valid-type]
    edit_frame_offset: setting_property("edit_frame_offset")  # type: ignore[valid-type]
    # solve settings
    frames_per_segment: setting_property("guide_frames")  # type: ignore[valid-type]
    deforming: BoolProperty(  # type: ignore[valid-type]
        name="Deforming Base",
        description=(
            "The mesh is animated (cloth, armature, shape keys, Mesh Cache, deform modifiers): solve and bake "
            "on its evaluated shape at every frame, so the wrinkles ride on the moving surface"
        ),
        default=False,
    )
    preview_object: PointerProperty(type=bpy.types.Object, name="Preview")  # type: ignore[valid-type]
    # the only hard limit: a negative preview exaggeration means nothing, and it is a UI-only value
    preview_scale: setting_property("preview_scale", min=0.0, update=_refresh_preview)  # type: ignore[valid-type]
    preview_color: EnumProperty(name="Colour", items=PREVIEW_COLOR_ITEMS, default="cwf_phase")  # type: ignore[valid-type]
    solved_digest: StringProperty(name="Solved Inputs")  # type: ignore[valid-type]
    # status flags kept by the steps and by ``status``'s handlers (``state.refresh_flags``): the
    # panels read these instead of hashing the mesh on every redraw
    topology_changed: BoolProperty(name="Topology Changed", default=False)  # type: ignore[valid-type]
    solve_current: BoolProperty(name="Solve Is Current", default=False)  # type: ignore[valid-type]
    # the Generate panel's hints (``hints.refresh_generate_hints``): valid while ``hint_key``
    # matches the mesh size, transform and the scene's direction settings
    hint_key: StringProperty(name="Hint Inputs")  # type: ignore[valid-type]
    hint_wavelength: FloatProperty(name="Auto Wavelength", default=0.0)  # type: ignore[valid-type]
    hint_amplitude: FloatProperty(name="Auto Amplitude", default=0.0)  # type: ignore[valid-type]
    hint_flat_share: FloatProperty(name="Share Without Wrinkles", default=0.0)  # type: ignore[valid-type]
    preview_mode: EnumProperty(  # type: ignore[valid-type]
        name="Preview Shows",
        items=[
            ("TIMELINE", "Timeline", "The solved wrinkles of the current frame (keyframes before a solve)"),
            ("EDIT", "Edit", "The active keyframe with its patches' edits applied (not yet a keyframe)"),
        ],
        default="TIMELINE",
        update=_refresh_preview,
    )


class CWF_PG_job(bpy.types.PropertyGroup):
    """Progress of the running solve or bake (``WindowManager.cwf_job``; never saved)."""

    running: BoolProperty(name="Running", default=False)  # type: ignore[valid-type]
    label: StringProperty(name="Job", default="Wrinkle solve")  # type: ignore[valid-type]
    progress: FloatProperty(name="Progress", default=0.0, min=0.0, max=1.0, subtype="FACTOR")  # type: ignore[valid-type]
    iteration: IntProperty(name="Iteration", default=0)  # type: ignore[valid-type]
    gnorm: FloatProperty(name="Gradient Norm", default=0.0)  # type: ignore[valid-type]
    energy: FloatProperty(name="Energy", default=0.0)  # type: ignore[valid-type]
    segment: IntProperty(name="Segment", default=0)  # type: ignore[valid-type]
    n_segments: IntProperty(name="Segments", default=0)  # type: ignore[valid-type]
    object_name: StringProperty(name="Object")  # type: ignore[valid-type]
    message: StringProperty(name="Message")  # type: ignore[valid-type]
    cancel_requested: BoolProperty(name="Cancel Requested", default=False)  # type: ignore[valid-type]
    # provisional results of the running solve applied to the object so far (status bar, panel)
    provisional: IntProperty(name="Provisional Results", default=0, min=0)  # type: ignore[valid-type]


class CWF_PG_generate(GenerateSettings, bpy.types.PropertyGroup):
    """Remembered settings of Generate Wrinkles (``Scene.cwf_generate``), shown in the panel."""

    auto_size: auto_size_property(True)  # type: ignore[valid-type]
    keyframe_every: setting_property("keyframe_every")  # type: ignore[valid-type]


class BakeSettings:
    """The bake settings both bake operators and ``CWF_PG_bake`` share (one definition each)."""

    levels: setting_property("levels")  # type: ignore[valid-type]
    use_keyframe_range: BoolProperty(  # type: ignore[valid-type]
        name="Keyframe Range", description="Bake from the first to the last CWF keyframe", default=True
    )
    frame_start: IntProperty(name="Start", description="First baked scene frame", default=1)  # type: ignore[valid-type]
    frame_end: IntProperty(name="End", description="Last baked scene frame", default=100)  # type: ignore[valid-type]
    scale: setting_property("scale")  # type: ignore[valid-type]
    hide_source: setting_property("hide_source")  # type: ignore[valid-type]
    allow_provisional: setting_property("allow_provisional")  # type: ignore[valid-type]


class CacheFolderSetting:
    """The PC2 cache folder (``CWF_PG_bake`` and the PC2 bake operator)."""

    output_dir: setting_property("out", subtype="DIR_PATH")  # type: ignore[valid-type]


class MapSettings:
    """The wrinkle-map settings (``CWF_PG_bake`` and the map bake operator), the MAPS bake's fields
    (``pipeline.bake_request``): ``map_*`` where the request's name alone would be unclear."""

    maps_dir: setting_property("maps_out", subtype="DIR_PATH")  # type: ignore[valid-type]
    map_resolution: setting_property("map_resolution")  # type: ignore[valid-type]
    maps: setting_property("maps")  # type: ignore[valid-type]
    uv_map: setting_property("uv_map")  # type: ignore[valid-type]
    map_margin: setting_property("map_margin")  # type: ignore[valid-type]
    normal_convention: setting_property("normal_convention")  # type: ignore[valid-type]
    normal_depth: setting_property("normal_depth")  # type: ignore[valid-type]
    height_precision: setting_property("height_precision")  # type: ignore[valid-type]
    use_maps: setting_property("use_maps")  # type: ignore[valid-type]

    def map_values(self) -> dict:
        """These properties as the bake request's MAPS fields (``api.bake_request`` keywords)."""
        return {"out": self.maps_dir, "resolution": self.map_resolution, "maps": tuple(sorted(self.maps)),
                "uv_map": self.uv_map or None, "margin": self.map_margin, "normal_convention": self.normal_convention,
                "normal_depth": int(self.normal_depth), "height_precision": self.height_precision,
                "use_maps": self.use_maps}


#: the MapSettings properties, remembered by the map bake operator on ``CWF_PG_bake``
MAP_SETTING_NAMES = ("maps_dir", "map_resolution", "maps", "uv_map", "map_margin", "normal_convention", "normal_depth",
                     "height_precision", "use_maps")


class CWF_PG_bake(BakeSettings, CacheFolderSetting, MapSettings, bpy.types.PropertyGroup):
    """Bake settings (on the coarse object) and the bake record (on both objects; a MAPS bake's on
    the object itself, which plays the maps)."""

    mode: setting_property("mode")  # type: ignore[valid-type]
    offset_only: setting_property("offset_only")  # type: ignore[valid-type]
    # --- record
    is_result: BoolProperty(name="Is Bake Result", default=False)  # type: ignore[valid-type]
    result: PointerProperty(type=bpy.types.Object, name="Baked Object")  # type: ignore[valid-type]
    source: PointerProperty(type=bpy.types.Object, name="Source Object")  # type: ignore[valid-type]
    baked_mode: StringProperty(name="Baked Mode")  # type: ignore[valid-type]
    baked_files: StringProperty(name="Baked Files", description="JSON list of files written ('//' relative)")  # type: ignore[valid-type]
    baked_frame_start: IntProperty(name="Baked Start")  # type: ignore[valid-type]
    baked_frame_end: IntProperty(name="Baked End")  # type: ignore[valid-type]
    baked_levels: IntProperty(name="Baked Levels")  # type: ignore[valid-type]
    baked_vertices: IntProperty(name="Baked Vertices")  # type: ignore[valid-type]
    baked_action: StringProperty(name="Baked Action")  # type: ignore[valid-type]
    source_hidden: BoolProperty(name="Source Hidden By Bake", default=False)  # type: ignore[valid-type]
    #: the source's (hide_viewport, hide_render) before the bake hid it: Remove Bake puts them back
    hidden_before: BoolVectorProperty(name="Hidden Before the Bake", size=2, default=(False, False))  # type: ignore[valid-type]
    # the object the bake was made of, by name (a duplicate's copied record names the original)
    baked_object: StringProperty(name="Baked Object Name")  # type: ignore[valid-type]
    # a MAPS bake: what the maps are (the rest is in their sidecar, the last of baked_files)
    baked_resolution: IntProperty(name="Baked Resolution")  # type: ignore[valid-type]
    baked_maps: StringProperty(name="Baked Maps", description="The maps baked, comma-separated")  # type: ignore[valid-type]
    baked_uv_map: StringProperty(name="Baked UV Map")  # type: ignore[valid-type]
    # the object's persistent id in its caches' names and owner records (pipeline.cache_files),
    # drawn at its first bake; a duplicate that shares it gets its own at its first bake
    cache_id: StringProperty(name="Cache Id")  # type: ignore[valid-type]
    # which bake of the object this record is (the bake id in its caches' owner records): undo
    # and redo put back the cache files of the bake the scene shows (``bake_undo``)
    bake_id: StringProperty(name="Bake Id")  # type: ignore[valid-type]



CLASSES = (CWF_PG_patch, CWF_PG_generated, CWF_PG_keyframe, CWF_PG_object, CWF_PG_job, CWF_PG_generate, CWF_PG_bake)

_POINTERS = (
    (bpy.types.Object, "cwf", CWF_PG_object),
    (bpy.types.Object, "cwf_bake", CWF_PG_bake),
    (bpy.types.WindowManager, "cwf_job", CWF_PG_job),
    (bpy.types.Scene, "cwf_generate", CWF_PG_generate),
)


def register() -> None:
    """Attach the pointers (called after ``CLASSES`` are registered)."""
    for owner, attr, group in _POINTERS:
        setattr(owner, attr, PointerProperty(type=group))


def unregister() -> None:
    for owner, attr, _ in _POINTERS:
        if hasattr(owner, attr):
            delattr(owner, attr)
