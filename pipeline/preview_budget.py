"""The viewport preview's upsampling level from a vertex budget (issue 24, item 4).  No bpy.

One Loop level of a triangle mesh with ``V`` vertices, ``E`` edges and ``F`` faces adds one vertex
per edge and splits each face in four (supplement §2; ``solver.upsample``):
``V' = V + E``, ``E' = 2 E + 3 F``, ``F' = 4 F``, exact for any triangle mesh, with or without
boundary.  The preview uses the most levels whose mesh stays within the budget, so its cost per
frame change stays about the same on any mesh (a 10,242-vertex ball gets 1 level, 40,962 preview
vertices, at the default of 50,000; a 642-vertex one 3 levels, 40,962 too).

A moving base (Deforming Base) costs more per preview vertex: the upsampling's geometry is
recomputed on every frame for that frame's positions.  Measured on the two-bone sleeve
(``tests/_rigs.py``, bpy 5.0, main-thread CPU): ``Upsampler.frame`` 8.2 -> 22.4 ms at 11,616
vertices and 31.0 -> 82.4 ms at 46,272 (x2.7), so a moving base gets a third of the budget
(:data:`MOVING_BASE_COST`): the same frame-change cost, one level less on the sleeve.
"""

from __future__ import annotations

from ..solver.upsample import MAX_LEVELS

__all__ = ["fine_counts", "levels_for_budget", "MOVING_BASE_COST"]

#: a moving base's preview vertex costs about this many static ones (see the module doc)
MOVING_BASE_COST = 3


def fine_counts(n_vertices: int, n_edges: int, n_faces: int, levels: int) -> tuple[int, int, int]:
    """``(V, E, F)`` of a triangle mesh with these counts after ``levels`` Loop levels."""
    v, e, f = int(n_vertices), int(n_edges), int(n_faces)
    for _ in range(int(levels)):
        v, e, f = v + e, 2 * e + 3 * f, 4 * f
    return v, e, f


def levels_for_budget(n_vertices: int, n_edges: int, n_faces: int, budget: int, max_levels: int = MAX_LEVELS,
                      *, moving: bool = False) -> int:
    """The most levels (0..``max_levels``) whose fine mesh has at most ``budget`` vertices
    (``moving``: a moving base, ``budget / MOVING_BASE_COST``); 0 when even the coarse mesh has
    more (the preview is then the coarse mesh itself, displaced)."""
    if moving:
        budget = budget // MOVING_BASE_COST
    levels = 0
    while levels < max_levels and fine_counts(n_vertices, n_edges, n_faces, levels + 1)[0] <= budget:
        levels += 1
    return levels
