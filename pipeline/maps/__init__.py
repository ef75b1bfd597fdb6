"""Wrinkle maps: animated height and tangent-space normal maps in the mesh's own UVs (issue 20).

The bpy-free core of the MAPS bake, on plain arrays:

- ``spec``: :class:`MapSpec` (resolution, maps, UV map, margin, normal convention, bit depth,
  float precision), checked by its entries in ``pipeline.settings``;
- ``uv``: the fine mesh's corner UVs from the base mesh's (subdivision barycentrics);
- ``raster``: UV-space rasterisation of the fine triangles (exact coverage, overlaps counted);
- ``margin``: the bake margin (nearest island texel);
- ``tangent``: the base mesh's MikkTSpace frames at the fine corners, normals into tangent space;
- ``writers``: EXR and PNG files (OpenEXR, pypng), the staged all-or-nothing map sequence;
- ``bake``: :class:`MapBaker`, the per-frame hook of the bake loop, and :class:`MapInputs`.
"""

from .bake import MapBaker, MapInputs
from .spec import MAP_NAMES, MapSpec
from .tangent import CornerFrames

__all__ = ["MapBaker", "MapInputs", "MapSpec", "CornerFrames", "MAP_NAMES"]
