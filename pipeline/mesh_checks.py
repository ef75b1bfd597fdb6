"""Checks a mesh must pass before any wrinkle work starts, so no later step refuses it.

``solver.mesh.TriMesh`` already refuses what the solve cannot use (out-of-range or repeated
indices, exactly degenerate faces, non-manifold edges).  Three more problems only surfaced at bake
time before, after the keyframes, edits and the solve were done:

- *loose vertices* (used by no face): the upsampler refuses them (``solver.loop_stencils``), and
  deleting them changes the topology, which discards every keyframe;
- *near-degenerate faces*: a face of area 7.8e-9 on a unit-sized mesh (float32 rounding in
  Blender) passes ``TriMesh`` but gives a solved frequency of 1.2e7 rad per edge.  A face is
  refused when its area is below :data:`MIN_AREA_RATIO` times the mesh's median face area, a
  threshold relative to the mesh's own scale (no unit assumed).

No bpy.
"""

from __future__ import annotations

import numpy as np

from ..solver.loop_stencils import vertex_rings
from ..solver.mesh import TriMesh
from .errors import MeshError

__all__ = ["MIN_AREA_RATIO", "check_mesh"]

#: a face whose area is below this fraction of the median face area is refused
MIN_AREA_RATIO = 1e-6


def check_mesh(V: np.ndarray, F: np.ndarray, name: str = "the mesh") -> None:
    """Raise :class:`MeshError` for loose vertices or near-degenerate faces of ``V (nV, 3)``,
    ``F (nF, 3)``; the message names the first offender and what to do."""
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    used = np.zeros(V.shape[0], dtype=bool)
    used[F.ravel()] = True
    if not used.all():
        loose = np.flatnonzero(~used)
        raise MeshError(
            f"'{name}' has {loose.size} loose vertices (used by no face; first: vertex {int(loose[0])}): the bake "
            "cannot upsample them. Delete them first (Edit Mode: Mesh > Clean Up > Delete Loose)"
        )
    area = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    limit = MIN_AREA_RATIO * float(np.median(area))
    tiny = np.flatnonzero(area < limit)
    if tiny.size:
        f = int(tiny[np.argmin(area[tiny])])
        raise MeshError(
            f"'{name}' has {tiny.size} near-degenerate faces (area below {MIN_AREA_RATIO:g} x the median face "
            f"area {np.median(area):.3g}; smallest: face {f}, area {area[f]:.3g}): wrinkles on them would get "
            "huge frequencies. Dissolve or merge them first (Mesh > Clean Up > Degenerate Dissolve, or Merge by "
            "Distance)"
        )
    try:
        vertex_rings(TriMesh(V, F))
    except ValueError as exc:  # the upsampler's refusal, at the step that takes the mesh
        raise MeshError(
            f"'{name}' cannot be subdivided for the bake and the preview: {exc}. Select it in Edit Mode (Select > "
            "Select All by Trait > Non Manifold) and split or dissolve it"
        ) from exc
