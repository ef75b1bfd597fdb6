"""Procedural meshes of the upsampling and stencil tests (``test_upsample``, ``test_loop_stencils``):
grids, a torus, icospheres, and disc fans around interior and boundary vertices of every valence."""

from __future__ import annotations

import numpy as np

from solver.loop_stencils import fine_faces
from solver.mesh import TriMesh, icosahedron


def grid(nx: int, ny: int, jitter: float = 0.0, seed: int = 0, size: float = 1.0):
    x, y = np.meshgrid(np.linspace(0, size, nx), np.linspace(0, size, ny), indexing="xy")
    V = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], 1)
    rng = np.random.default_rng(seed)
    V[:, :2] += jitter * size * rng.uniform(-1, 1, (V.shape[0], 2)) / max(nx, ny)
    idx = np.arange(nx * ny).reshape(ny, nx)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return V, F


def torus(n: int = 12, m: int = 8, R: float = 1.0, r: float = 0.4):
    u, v = np.meshgrid(np.arange(n) * 2 * np.pi / n, np.arange(m) * 2 * np.pi / m, indexing="ij")
    V = np.stack(
        [(R + r * np.cos(v)) * np.cos(u), (R + r * np.cos(v)) * np.sin(u), r * np.sin(v)], -1
    ).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")
    a = (i * m + j).ravel()
    b = (((i + 1) % n) * m + j).ravel()
    c = (((i + 1) % n) * m + (j + 1) % m).ravel()
    d = (i * m + (j + 1) % m).ravel()
    return V, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


def icosphere(subdiv: int = 1):
    V, F = icosahedron()
    for _ in range(subdiv):  # midpoint split, projected to the sphere
        m = TriMesh(V, F)
        V = np.vstack([V, 0.5 * (V[m.E[:, 0]] + V[m.E[:, 1]])])
        F = fine_faces(m)
    return V / np.linalg.norm(V, axis=1, keepdims=True), F


def fan(k: int, closed: bool):
    """A disc fan of k triangles: ``closed`` -> interior centre vertex of valence k (k >= 3);
    else an open fan whose centre is a boundary vertex with k faces (k >= 1)."""
    if closed:
        t = np.arange(k) * 2 * np.pi / k
        V = np.vstack([[0, 0, 0.3], np.stack([np.cos(t), np.sin(t), np.zeros(k)], 1)])
        F = np.array([[0, 1 + i, 1 + (i + 1) % k] for i in range(k)])
    else:
        t = np.linspace(0, np.pi * min(1.5, 0.4 * k), k + 1)
        V = np.vstack([[0, 0, 0], np.stack([np.cos(t), np.sin(t), np.zeros(k + 1)], 1)])
        F = np.array([[0, 1 + i, 2 + i] for i in range(k)])
    return V, F


MESHES = {
    "icosphere": lambda: icosphere(1),
    "torus": lambda: torus(),
    "grid": lambda: grid(6, 5, jitter=0.3),
    **{f"interior_fan{k}": (lambda k=k: fan(k, True)) for k in range(3, 10)},
    **{f"boundary_fan{k}": (lambda k=k: fan(k, False)) for k in range(1, 10)},
}
