"""The wrinkle maps wired into an object's materials, and taken out again exactly.

:func:`apply` adds to every material of the object (a tagged one, ``<object> Wrinkles``, is made
for an object without any and put into every empty slot, whose faces would otherwise render
Blender's default surface without wrinkles):

- a UV Map node naming the maps' UV map, and an Image Texture per map playing its image sequence
  (``source = 'SEQUENCE'``, ``frame_start``/``frame_offset`` so scene frame ``f`` shows the file
  numbered ``f``, ``frame_duration`` = the baked frames, auto refresh on, Non-Color, linear
  interpolation, extend at the border);
- a Normal Map node (tangent space, the same UV map) into the ``Normal`` input of the surface
  shader(s) (every node with a ``Normal`` input reached from the Material Output's Surface
  through shader links, e.g. both BSDFs of a Mix Shader);
- a Displacement node (height in scene units: World space, midlevel 0, scale 1, since the map
  already holds the bake's scale) into the Material Output's Displacement, and the material's
  displacement method set to ``displacement``: *Displacement and Bump* (``BOTH``) by default,
  *Bump Only* (``BUMP``), *Displacement Only*, or (``NONE``) the node left unlinked.

Which one, measured (mean pixel difference to the PC2 bake's render of the same frame,
tests/blender/test_cloth.py and tests/blender/test_material_maps.py, docs/performance.md): Cycles, the 14 x 14
hanging cloth shaded smooth: BOTH 0.21%, BUMP 0.74-0.86% (the same as no displacement at all:
Cycles' Normal Map node reads the unbumped normal, so nothing is counted twice; true displacement
also moves the silhouette as the PC2 bake does); the same cloth shaded flat: BOTH 3.3-3.8% (true
displacement pulls the flat faces apart), BUMP 0.74%.  EEVEE on the demo ball: BOTH 2.1% with
cracks along the UV seams, BUMP 2.1% (EEVEE's bump adds to the normal map), NONE 0.58%.

Everything else of each node tree is left as it was.  Every node added carries the ID property
:data:`TAG`; a link it replaced (an existing normal or displacement input) and the previous
displacement method are kept on the material (:data:`PREV_KEY`), so :func:`remove` takes out
exactly the tagged nodes and puts those back, and empties the slots it filled (:data:`SLOTS_KEY`).
:func:`check` refuses, before anything changes, a material another object uses (a material holds
one object's maps), a UV map gone since the bake and a missing file of the sequence.  No file is
read or written here besides Blender loading the images.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import bpy

from ..pipeline.errors import BakeError

__all__ = ["TAG", "PREV_KEY", "SLOTS_KEY", "apply", "check", "remove", "has_maps", "added_nodes", "applied_displacement"]

log = logging.getLogger(__name__)

TAG = "cwf_maps"  # ID property on every node, image and material the maps added
PREV_KEY = "_cwf_maps_prev"  # on a material: what apply() replaced (JSON)
SLOTS_KEY = "_cwf_maps_slots"  # on the wrinkle material apply() made: the slots it added (JSON)
NODE_NAMES = {"uv": "CWF UV Map", "height": "CWF Height", "normal": "CWF Normal", "normal_map": "CWF Normal Map",
              "displacement": "CWF Displacement", "output": "CWF Material Output"}


def added_nodes(mat: bpy.types.Material) -> list[bpy.types.Node]:
    """The nodes of ``mat`` that :func:`apply` added (tagged)."""
    nt = mat.node_tree
    return [n for n in nt.nodes if n.get(TAG)] if nt is not None else []


def has_maps(obj: bpy.types.Object) -> bool:
    return any(added_nodes(m) for m in _materials(obj))


def _materials(obj: bpy.types.Object) -> list[bpy.types.Material]:
    out: list[bpy.types.Material] = []
    for slot in obj.material_slots:
        if slot.material is not None and slot.material not in out:
            out.append(slot.material)
    return out


def _has_flat_faces(me: bpy.types.Mesh) -> bool:
    import numpy as np

    smooth = np.zeros(len(me.polygons), dtype=bool)
    me.polygons.foreach_get("use_smooth", smooth)
    return not smooth.all()


def _sequence(doc: dict, kind: str) -> bpy.types.Image:
    """The image sequence of map ``kind`` (its first file), Non-Color, tagged."""
    folder = Path(doc["_folder"])
    first = int(doc["frame_start"])
    name = next(f for f in doc["files"] if f.startswith(f"{_file_stem(doc)}_{kind}.") and f".{first:04d}." in f)
    path = folder / name
    if not path.is_file():
        raise BakeError(f"The {kind} map {path} is missing: bake the maps again")
    img = bpy.data.images.load(str(path), check_existing=False)
    if bpy.data.filepath:  # '//'-relative, so the project folder can move
        try:
            img.filepath = bpy.path.relpath(str(path))
        except ValueError:  # another drive (Windows)
            pass
    img.source = "SEQUENCE"
    img.colorspace_settings.name = "Non-Color"
    img.name = f"{doc['object']}_{kind}"
    img[TAG] = 1
    return img


def _file_stem(doc: dict) -> str:
    return doc["files"][0].split("_height.")[0].split("_normal.")[0]


def _texture(nt: bpy.types.NodeTree, name: str, img: bpy.types.Image, doc: dict, loc: tuple[float, float]):
    node = _node(nt, "ShaderNodeTexImage", name, loc)
    node.image = img
    node.interpolation = "Linear"
    node.extension = "EXTEND"
    iu = node.image_user
    first = int(doc["frame_start"])
    iu.frame_start = first
    iu.frame_offset = first - 1  # the file numbered f plays at scene frame f
    iu.frame_duration = int(doc["frame_end"]) - first + 1
    iu.use_auto_refresh = True
    iu.use_cyclic = False
    return node


def _node(nt: bpy.types.NodeTree, kind: str, name: str, loc: tuple[float, float]) -> bpy.types.Node:
    node = nt.nodes.new(kind)
    node.name = node.label = name
    node.location = loc
    node[TAG] = 1
    return node


def _output(nt: bpy.types.NodeTree, added: list) -> bpy.types.Node:
    outs = [n for n in nt.nodes if n.type == "OUTPUT_MATERIAL"]
    for n in outs:
        if n.is_active_output:
            return n
    if outs:
        return outs[0]
    out = _node(nt, "ShaderNodeOutputMaterial", NODE_NAMES["output"], (300.0, 0.0))
    added.append(out)
    return out


def _shaders_with_normal(output: bpy.types.Node) -> list[bpy.types.Node]:
    """Nodes with a ``Normal`` input reached from the output's Surface through shader links."""
    found: list[bpy.types.Node] = []
    stack = [lk.from_node for lk in output.inputs["Surface"].links]
    seen: set[str] = set()
    while stack:
        node = stack.pop()
        if node.name in seen:
            continue
        seen.add(node.name)
        if "Normal" in node.inputs and node.inputs["Normal"].enabled:
            found.append(node)
        for sock in node.inputs:
            if sock.type == "SHADER":
                stack.extend(lk.from_node for lk in sock.links)
    return found


def _link_into(nt: bpy.types.NodeTree, src, node: bpy.types.Node, socket: str, prev: list) -> None:
    """Link ``src`` into ``node.inputs[socket]``, remembering a link it replaces."""
    dst = node.inputs[socket]
    for lk in dst.links:
        prev.append({"to": node.name, "socket": socket, "from": lk.from_node.name,
                     "from_socket": lk.from_socket.identifier})
    nt.links.new(src, dst)


def _displacement_method(mat: bpy.types.Material) -> tuple[object, str]:
    """The struct holding the material's displacement method (Material in 4.1+) and the value."""
    holder = mat if hasattr(mat, "displacement_method") else mat.cycles
    return holder, holder.displacement_method


def apply(obj: bpy.types.Object, doc: dict, displacement: str = "BOTH") -> list[bpy.types.Material]:
    """Wire the maps of sidecar ``doc`` (``maps.read_sidecar``) into ``obj``'s materials.

    ``displacement``: the materials' displacement method while the maps are on (``BOTH``,
    ``BUMP``, ``DISPLACEMENT``) or ``NONE`` (not linked), checked: the ``map_displacement`` setting.
    Re-applying replaces the previous CWF nodes.  Returns the materials changed.  Raises
    :class:`BakeError` (see :func:`check`) before anything is changed.
    """
    from ..pipeline import settings

    displacement = settings.check("map_displacement", displacement)
    check(obj, doc)
    if displacement in ("BOTH", "DISPLACEMENT") and _has_flat_faces(obj.data):
        log.warning("'%s' has flat-shaded faces: true displacement pulls them apart (use displacement='BUMP' or "
                    "shade it smooth)", obj.name)
    remove(obj, keep_material=True)
    images = {k: _sequence(doc, k) for k in doc["maps"]}
    _fill_empty_slots(obj)
    mats = _materials(obj)
    for mat in mats:
        _wire(mat, images, doc, displacement)
    return mats


def check(obj: bpy.types.Object, doc: dict) -> None:
    """What :func:`apply` refuses (:class:`BakeError`), checked before it changes anything: the
    UV map the maps were baked in gone from the mesh (renamed or removed), a file of the sequence
    missing (every map, every frame the textures play), a material or the mesh's material slots
    used by another object or data-block."""
    me = obj.data
    uv = str(doc["uv_map"])
    if uv not in me.uv_layers:
        have = ", ".join(u.name for u in me.uv_layers) or "none"
        raise BakeError(f"Mesh '{me.name}' has no UV map '{uv}', the one the wrinkle maps of '{obj.name}' were "
                        f"baked in (its UV maps: {have}): rename it back to '{uv}' or bake the maps again")
    missing, n = _missing_files(doc)
    if missing:
        head = ", ".join(missing[:3]) + (f" and {len(missing) - 3} more" if len(missing) > 3 else "")
        raise BakeError(f"{len(missing)} of the {n} wrinkle-map files of '{obj.name}' in {doc['_folder']} "
                        f"{'is' if len(missing) == 1 else 'are'} missing ({head}): bake the maps again")
    _check_single_user(obj)


def _missing_files(doc: dict) -> tuple[list[str], int]:
    """The files of the sequence (each map, each frame ``frame_start..frame_end`` its texture
    plays) not listed in the sidecar or not on disk, and how many files there should be."""
    folder, stem = Path(doc["_folder"]), _file_stem(doc)
    frames = range(int(doc["frame_start"]), int(doc["frame_end"]) + 1)
    missing: list[str] = []
    for kind in doc["maps"]:
        listed = {}
        for name in doc["files"]:
            head, number, _ = (name.rsplit(".", 2) + ["", ""])[:3]  # from the right: 'Ball.001_height.0001.exr'
            if head == f"{stem}_{kind}" and number.isdigit():
                listed[int(number)] = name
        for f in frames:
            name = listed.get(f)
            if name is None or not (folder / name).is_file():
                missing.append(name or f"{stem}_{kind}.{f:04d}")
    return missing, len(frames) * len(doc["maps"])


def _check_single_user(obj: bpy.types.Object) -> None:
    """Refuse a material of ``obj`` that anything else uses too, and (when :func:`apply` would
    add a material to the mesh's slots) a mesh other objects use.

    Why refuse rather than wire anyway: a material holds one set of maps, those of one object's
    UV map and frames, so the other users would render this object's wrinkles (and a later
    apply or remove on one of them would replace or take out the other's).  Making a copy for
    this object behind the artist's back would change which material it uses (and what an
    edit of "its" material affects): Blender's own Make Single User is the exact, visible way.
    """
    me = obj.data
    others = [o for o in bpy.data.objects if o != obj]
    via_mesh = [o for o in others if o.data == me]
    for mat in _materials(obj):
        objs = [o for o in others if any(s.material == mat for s in o.material_slots)]
        users = [f"object '{o.name}'" for o in objs]
        for idb in bpy.data.user_map(subset=[mat]).get(mat, ()):  # other meshes, curves, node groups, ...
            if idb != me and idb.id_type not in ("OBJECT", "MATERIAL") and all(o.data != idb for o in objs):
                users.append(f"{idb.id_type.lower().replace('nodetree', 'node group')} '{idb.name}'")
        if users:
            how = ("Object > Relations > Make Single User > Object & Data & Materials" if via_mesh else
                   "the user count next to its name in the Material properties, or Object > Relations > "
                   "Make Single User > Materials")
            raise BakeError(f"Material '{mat.name}' of '{obj.name}' is used by {', '.join(users)} too, which would "
                            f"render the wrinkle maps of '{obj.name}': make it single-user first ({how})")
    adds_to_mesh = not obj.material_slots or any(s.material is None and s.link == "DATA" for s in obj.material_slots)
    if via_mesh and adds_to_mesh:
        names = ", ".join(f"'{o.name}'" for o in via_mesh)
        raise BakeError(f"Mesh '{me.name}' of '{obj.name}' is used by {names} too, and the wrinkle material would "
                        f"go into its empty material slots: make it single-user first (Object > Relations > Make "
                        f"Single User > Object & Data)")


def _fill_empty_slots(obj: bpy.types.Object) -> None:
    """Put the object's wrinkle material (made here, tagged) into every empty material slot, or
    into a new slot when it has none: the faces of an empty slot render with Blender's default
    surface, which has no node tree to wire the maps into.  The slots it fills or adds are
    recorded on the material (:data:`SLOTS_KEY`) for :func:`remove`."""
    slots = obj.material_slots
    empty = [i for i, s in enumerate(slots) if s.material is None]
    if slots and not empty:
        return
    mat = next((m for m in _materials(obj) if m.get(TAG)), None)  # a re-apply: the one it made before
    if mat is None:
        mat = bpy.data.materials.new(f"{obj.name} Wrinkles")
        if mat.node_tree is None:  # Blender < 5.0: no node tree until use_nodes (deprecated in 5.0)
            mat.use_nodes = True
        mat[TAG] = 1
    record = json.loads(mat.get(SLOTS_KEY, '{"appended": []}'))
    if not slots:
        obj.data.materials.append(mat)
        record["appended"].append(len(obj.material_slots) - 1)
    for i in empty:
        slots[i].material = mat  # into the mesh's or the object's list, as the slot links
    mat[SLOTS_KEY] = json.dumps(record)


def _wire(mat: bpy.types.Material, images: dict, doc: dict, displacement: str) -> None:
    # Blender < 5.0: a material can have nodes switched off (or none yet); 5.0+ always uses them
    off = mat.node_tree is None or (bpy.app.version < (5, 0, 0) and not mat.use_nodes)
    prev: dict = {"links": [], "nodes_were_off": off, "displacement": displacement}
    if off:
        mat.use_nodes = True
    nt = mat.node_tree
    added: list = []
    out = _output(nt, added)
    x, y = out.location.x - 900.0, out.location.y - 300.0
    uv = _node(nt, "ShaderNodeUVMap", NODE_NAMES["uv"], (x - 250.0, y))
    uv.uv_map = doc["uv_map"]
    if "height" in images:
        tex = _texture(nt, NODE_NAMES["height"], images["height"], doc, (x, y - 150.0))
        nt.links.new(uv.outputs["UV"], tex.inputs["Vector"])
        disp = _node(nt, "ShaderNodeDisplacement", NODE_NAMES["displacement"], (x + 450.0, y - 150.0))
        disp.space = "WORLD"  # the map is in scene units
        disp.inputs["Midlevel"].default_value = 0.0
        disp.inputs["Scale"].default_value = 1.0  # the map holds the bake's scale already
        nt.links.new(tex.outputs["Color"], disp.inputs["Height"])
        if displacement != "NONE":
            _link_into(nt, disp.outputs["Displacement"], out, "Displacement", prev["links"])
            holder, method = _displacement_method(mat)
            prev["displacement_method"] = method
            holder.displacement_method = displacement
    if "normal" in images:
        tex = _texture(nt, NODE_NAMES["normal"], images["normal"], doc, (x, y + 150.0))
        nt.links.new(uv.outputs["UV"], tex.inputs["Vector"])
        nm = _node(nt, "ShaderNodeNormalMap", NODE_NAMES["normal_map"], (x + 300.0, y + 150.0))
        nm.space = "TANGENT"
        nm.uv_map = doc["uv_map"]
        nt.links.new(tex.outputs["Color"], nm.inputs["Color"])
        shaders = _shaders_with_normal(out)
        if not shaders:
            log.warning("Material '%s' has no shader with a Normal input on its surface: the normal map is not wired",
                        mat.name)
        for sh in shaders:
            _link_into(nt, nm.outputs["Normal"], sh, "Normal", prev["links"])
    mat[PREV_KEY] = json.dumps(prev)


def _empty_slots(obj: bpy.types.Object, mat: bpy.types.Material) -> None:
    """Take the wrinkle material ``mat`` out of the slots :func:`_fill_empty_slots` put it in:
    a slot it added goes, one it filled is empty again; ``mat`` is removed when nothing else
    uses it."""
    appended = set(json.loads(mat.get(SLOTS_KEY, '{"appended": []}'))["appended"])
    me = obj.data
    for i in reversed(range(len(obj.material_slots))):
        slot = obj.material_slots[i]
        if slot.material != mat:
            continue
        if i in appended and slot.link == "DATA" and i == len(me.materials) - 1:
            me.materials.pop(index=i)
        else:
            slot.material = None
    if len(me.materials) == 0 and len(obj.material_slots):
        # Mesh.materials.pop of the last one leaves the object an empty slot (bpy 5.0.1, 5.3.1),
        # which survives save and reload; clear() resizes every object of the mesh
        me.materials.clear()
    if mat.users == 0:
        bpy.data.materials.remove(mat)
    elif SLOTS_KEY in mat:
        del mat[SLOTS_KEY]


def applied_displacement(obj: bpy.types.Object) -> str | None:
    """The ``displacement`` the maps were applied with to ``obj``'s materials, or None when none
    has them (a re-bake re-applies the maps with it)."""
    for mat in _materials(obj):
        if added_nodes(mat) and PREV_KEY in mat:
            return str(json.loads(mat[PREV_KEY]).get("displacement", "BOTH"))
    return None


def remove(obj: bpy.types.Object, *, keep_material: bool = False) -> list[bpy.types.Material]:
    """Take out exactly what :func:`apply` added to ``obj``'s materials and restore what it
    replaced; a material it made is removed too (unless ``keep_material``, for a re-apply).
    Returns the materials changed."""
    changed = []
    for mat in _materials(obj):
        nodes = added_nodes(mat)
        if not nodes and PREV_KEY not in mat:
            continue
        changed.append(mat)
        nt = mat.node_tree
        for n in nodes:
            nt.nodes.remove(n)
        prev = json.loads(mat.get(PREV_KEY, "{}"))
        for lk in prev.get("links", []):
            src, dst = nt.nodes.get(lk["from"]), nt.nodes.get(lk["to"])
            if src is None or dst is None:
                continue
            out = next((s for s in src.outputs if s.identifier == lk["from_socket"]), None)
            if out is not None and lk["socket"] in dst.inputs:
                nt.links.new(out, dst.inputs[lk["socket"]])
        if "displacement_method" in prev:
            holder, _ = _displacement_method(mat)
            holder.displacement_method = prev["displacement_method"]
        if prev.get("nodes_were_off"):
            mat.use_nodes = False
        if PREV_KEY in mat:
            del mat[PREV_KEY]
        if mat.get(TAG) and not keep_material:
            _empty_slots(obj, mat)
    for img in [i for i in bpy.data.images if i.get(TAG) and i.users == 0]:
        bpy.data.images.remove(img)
    return changed
